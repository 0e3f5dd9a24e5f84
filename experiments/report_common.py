"""What every section of ``cathlab report`` shares: number formats, finding and reading the
experiments' outputs under a folder, and the paired comparisons of two methods (Wilcoxon,
cluster bootstrap) with their tables.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from experiments import stats as st


def fmt(x: float) -> str:
    """A measured number (4 significant digits); NaN as n/a."""
    return "n/a" if not math.isfinite(x) else f"{x:.4g}"


def fmt_p(p: float) -> str:
    """A p-value (3 significant digits)."""
    return "n/a" if not math.isfinite(p) else f"{p:.3g}"


def fmt_axis(x: str | float) -> str:
    """An axis value from the CSV (``100.0`` -> ``100``)."""
    return f"{float(x):g}"


def bold(v: str) -> str:
    """Markdown bold (how verdicts are printed)."""
    return f"**{v}**"


# -- finding the inputs ------------------------------------------------------------------
def read_csv(path: Path) -> list[dict[str, str]]:
    """All rows of a CSV as dicts of strings."""
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def _kind(folder: Path) -> str | None:
    meta = folder / "meta.json"
    if meta.is_file():
        try:
            k = json.loads(meta.read_text()).get("kind")
            if k in ("reproduce", "sweep"):
                return k
        except (json.JSONDecodeError, OSError, AttributeError):
            pass
    res = folder / "results.csv"
    if res.is_file():
        with res.open() as fh:
            header = fh.readline().strip().split(",")
        if "trial" in header:
            return "reproduce"
        if "transport" in header:
            return "sweep"
    return None


def find_outputs(root: Path) -> tuple[Path | None, list[Path]]:
    """(the reproduction folder or None, the sweep folders) under ``root`` (2 levels deep)."""
    folders = [root] + sorted(p for p in root.glob("*") if p.is_dir()) + \
        sorted(p for p in root.glob("*/*") if p.is_dir())
    repro, sweeps = None, []
    for f in folders:
        k = _kind(f)
        if k == "reproduce" and repro is None:
            repro = f
        elif k == "sweep":
            sweeps.append(f)
    return repro, sweeps


def _meta(folder: Path | None) -> dict:
    """``folder/meta.json``, or ``{}`` when there is none, it is unreadable or not an object."""
    try:
        data = json.loads((folder / "meta.json").read_text()) if folder else {}
    except (OSError, json.JSONDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def _rel(root: Path, p: Path) -> str:
    return os.path.relpath(p, root)


# -- claim 1 ----------------------------------------------------------------------------
@dataclass
class Comparison:
    """One paired comparison A vs B and its verdict for the claim "A is lower"."""

    a: str
    b: str
    result: st.PairedResult
    verdict: str


def paired_by(errors: list[dict[str, str]], a: str, b: str, group: str,
              where: dict[str, str] | None = None) -> tuple[list[float], list[float], list[str]]:
    """Final errors of methods ``a`` and ``b`` paired by (``group``, setpoint), sorted, with the
    group label of each pair; ``where`` restricts to rows whose fields equal the given values."""
    def pick(m: str) -> dict[tuple[str, int], float]:
        out = {}
        for e in errors:
            if e["method"] != m or any(e.get(k) != v for k, v in (where or {}).items()):
                continue
            out[(e[group], int(e["setpoint"]))] = float(e["final_error_mm"])
        return out

    xa, xb = pick(a), pick(b)
    keys = sorted(set(xa) & set(xb), key=lambda k: (float(k[0]), k[1]))
    return [xa[k] for k in keys], [xb[k] for k in keys], [k[0] for k in keys]


def compare(errors: list[dict[str, str]], a: str, b: str, group: str,
            where: dict[str, str] | None = None) -> Comparison | None:
    """Paired comparison of ``a`` vs ``b`` (see :func:`paired_by`); ``None`` without pairs."""
    xa, xb, g = paired_by(errors, a, b, group, where)
    if not xa:
        return None
    r = st.paired_comparison(xa, xb, groups=g, seed=0)
    return Comparison(a, b, r, st.verdict(r))


def comparison_table(comps: Sequence[Comparison], group_name: str, with_verdict: bool = True) -> str:
    """Markdown table of paired comparisons."""
    head = (f"| comparison | pairs | {group_name} | mean A (mm) | mean B (mm) | mean A − B (mm) | "
            f"95 % CI of A − B | Wilcoxon p | {group_name} won by A |"
            + (" verdict |" if with_verdict else ""))
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for c in comps:
        r = c.result
        lines.append(f"| {c.a} vs {c.b} | {r.n} | {r.n_groups} | {fmt(r.mean_a)} | {fmt(r.mean_b)} | "
                     f"{fmt(r.mean_diff)} | [{fmt(r.ci_lo)}, {fmt(r.ci_hi)}] | {fmt_p(r.p_value)} | "
                     f"{r.groups_won} of {r.n_groups} |" + (f" {c.verdict} |" if with_verdict else ""))
    return "\n".join(lines)


def few_groups_note(n_groups: Sequence[int], what: str) -> list[str]:
    """A warning line when an interval rests on fewer than ``st.MIN_CI_GROUPS`` groups."""
    few = min(n_groups, default=st.MIN_CI_GROUPS)
    if few >= st.MIN_CI_GROUPS:
        return []
    return [f"⚠ Only {few} {what} behind some intervals above, fewer than {st.MIN_CI_GROUPS}: "
            "those CIs are indicative at best (one gives a zero-width interval); run more "
            f"{what} for a CI worth reading.", ""]
