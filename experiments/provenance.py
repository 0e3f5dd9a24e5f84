"""Where the report's evidence comes from: artefacts shipped with cathlab vs made by this run.

A verdict drawn from a shipped artefact (the training record inside ``policies/*.pt``) only
repeats what the people who made that file saw; the report marks it, so nobody mistakes a
shipped curve for a training they ran. The check is by content: a ``training.csv`` whose curve
equals a shipped policy's record is that record, wherever the CSV was found (the reproduction
copies it out of the policy; a previous report converted it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from experiments.reproduce import ROOT, training_rows

#: Artefacts that ship with the repository.
SHIPPED_POLICIES = ROOT / "policies"
_KEY = "mean_last10_final_error_mm"


def _same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-15)


def shipped_source_of_curve(rows: Sequence[dict]) -> Path | None:
    """The shipped policy whose training record ``rows`` (``training.csv`` rows, strings or
    numbers) reproduces, or ``None`` if the curve is no shipped record."""
    try:
        ys = [float(r[_KEY]) for r in rows]
    except (KeyError, TypeError, ValueError):
        return None
    for policy in sorted(SHIPPED_POLICIES.glob("*.pt")):
        shipped = [float(r[_KEY]) for r in training_rows(policy)]
        if len(shipped) == len(ys) and all(_same(a, b) for a, b in zip(ys, shipped, strict=True)):
            return policy
    return None


def shipped_note(policy: Path) -> str:
    """The sentence the report prints beside a verdict drawn from ``policy``'s record."""
    rel = policy.relative_to(ROOT) if policy.is_relative_to(ROOT) else policy
    return (f"**From a shipped artefact**: this curve is the training record inside `{rel}`, which "
            "ships with cathlab; nothing was trained in this run, so the verdict repeats what that "
            "training showed. Train a policy (`cathlab train`) and report again to judge it afresh.")


__all__ = ["SHIPPED_POLICIES", "shipped_note", "shipped_source_of_curve"]
