"""What every ``cathlab`` command shares: the scenario arguments, checked integer types, the run
summary table and when to show a progress bar.

Example:
    >>> int_in(1, 10)("11")
    Traceback (most recent call last):
    ...
    argparse.ArgumentTypeError: '11': expected an integer in [1, 10]
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import replace

from cathlab.scenario import DEFAULT_SCENARIO, SHIPPED, Scenario, load_scenario, resolve_scenario

MAX_SEED = 2**31 - 1


def int_in(lo: int, hi: int | None = None):
    """An argparse ``type``: an integer in ``[lo, hi]``, else a usage error naming the range."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < lo or (hi is not None and value > hi):
            rng = f"in [{lo}, {hi}]" if hi is not None else f">= {lo}"
            raise argparse.ArgumentTypeError(f"{text!r}: expected an integer {rng}")
        return value

    parse.__name__ = "integer"
    return parse


SEED = int_in(0, MAX_SEED)


def scenario_args(sp: argparse.ArgumentParser, optional: bool = False) -> None:
    """The ``SCENARIO`` positional (a file or a shipped name) and ``--set KEY=VALUE``."""
    from cathlab.cli.tools import complete_scenario

    if optional:
        a = sp.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                            help=f"scenario file or shipped name (default: {DEFAULT_SCENARIO})")
    else:
        a = sp.add_argument("scenario", help="scenario file or shipped name (e.g. paper)")
    a.completer = complete_scenario  # type: ignore[attr-defined]  (argcomplete)
    sp.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="override a scenario key, e.g. --set setpoints.count=10 (repeatable)")


def load(args: argparse.Namespace) -> Scenario:
    """The scenario a command names, with its ``--set`` overrides and ``--tuner`` (unless the
    command's ``--tuner`` only says how to tune: ``tuner_override=False``)."""
    scenario = load_scenario(resolve_scenario(args.scenario), overrides=args.set or None)
    if getattr(args, "tuner", None) and getattr(args, "tuner_override", True):
        scenario = scenario.edit(tuner=replace(scenario.tuner, name=args.tuner))
    return scenario


def tuner_for(args: argparse.Namespace, scenario: Scenario, *, quiet: bool = False):
    """The tuner a run command asks for (``--gains``, ``--policy``), built for ``scenario``;
    an ``optimal`` tuner without saved gains searches now, with a progress bar on a terminal
    unless ``quiet``."""
    from cathlab.tuners import build_tuner

    with search_bar(show_progress(quiet=quiet), f"tuning {scenario.name} (optimal)") as progress:
        return build_tuner(scenario.tuner.name, scenario, gains_file=getattr(args, "gains", None),
                           policy=getattr(args, "policy", None), progress=progress,
                           identify=getattr(args, "identify", False),
                           rank=getattr(args, "rank", None),
                           shape=getattr(args, "shape", False),
                           rank_periods=getattr(args, "rank_periods", None))


def show_progress(*, quiet: bool = False) -> bool:
    """Whether a long command draws a progress bar (tqdm, on stderr): only when both stdout and
    stderr are a terminal, and never when the command was asked for ``--json`` or quiet."""
    return not quiet and sys.stdout.isatty() and sys.stderr.isatty()


@contextmanager
def search_bar(enabled: bool, desc: str) -> Iterator[Callable[[int, int, float], None] | None]:
    """A tqdm bar (with an ETA) over the generations of an ``optimal`` search: the ``progress``
    callback of :func:`cathlab.tuners.tune`, or ``None`` when not ``enabled``. It shows from
    the start (the first generation comes after the initial population has been scored)."""
    if not enabled:
        yield None
        return
    from tqdm.auto import tqdm

    bar = tqdm(total=None, desc=desc, unit="gen")

    def progress(generation: int, maxiter: int, best: float) -> None:
        if bar.total != maxiter:
            bar.total = maxiter
        bar.set_postfix_str(f"best cost {best:.4g}", refresh=False)
        bar.update(generation - bar.n)

    try:
        yield progress
    finally:
        bar.close()


def format_table(summary: dict) -> str:
    """A human table of a run summary (mm)."""
    fe = summary["final_error_mm"]
    rows = [
        ("scenario", summary["scenario"]),
        ("plant", summary["plant"]),
        ("tuner", summary["tuner"]),
        ("seed", summary["seed"]),
        ("setpoints", summary["n_setpoints"]),
        ("final error (mm)", f"{fe['mean']:.4f} +- {fe['std']:.4f}  (max {fe['max']:.4f})"),
        ("RMS error (mm)", f"{summary['rms_error_mm']:.4f}"),
        ("IAE (mm s)", f"{summary['iae_mm_s']:.4f}"),
        ("max error (mm)", f"{summary['max_error_mm']:.4f}"),
    ]
    if summary.get("overshoot_pct_mean") is not None:
        rows.append(("overshoot (mean %)", f"{summary['overshoot_pct_mean']:.1f}"))
    st = summary.get("settling_time_s_mean")
    rows.append(("2% settling (mean s)",
                 f"{st:.3f} ({summary['settled_fraction'] * 100:.0f}% settled)" if st is not None
                 else f"never within the hold ({summary['settled_fraction'] * 100:.0f}% settled)"))
    if "tip" in summary:
        t = summary["tip"]["final_error_mm"]
        rows.append(("tip final error (mm)", f"{t['mean']:.4f} +- {t['std']:.4f}"))
    for axis, g in summary.get("final_gains", {}).items():
        rows.append((f"gains {axis}", f"kp={g['kp']:.4g} ki={g['ki']:.4g} kd={g['kd']:.4g}"))
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"{k.ljust(w)}  {v}" for k, v in rows)


__all__ = ["DEFAULT_SCENARIO", "MAX_SEED", "SEED", "SHIPPED", "format_table", "int_in", "load",
           "resolve_scenario", "scenario_args", "search_bar", "show_progress", "tuner_for"]
