"""``cathlab reproduce | sweep | report | robustness | figures | recording-plot | benchmark |
transfer | links``: the experiments' command lines.

The experiments sit above ``cathlab`` in the layers (``experiments`` imports ``cathlab``, never
the reverse; checked by lint-imports), so this module declares their flags and reaches each one
only through :func:`importlib.import_module` in :func:`cmd_experiment`, when the command runs:
the one place the command line calls into ``experiments``. An experiment module holds no
argument parsing: it offers a typed function (keyword arguments) that the command calls.

Options an experiment's function has a default for are left out of the call unless given
(``argparse.SUPPRESS``), so that default is the only one; the ``(default X)`` of each help text
is checked against the function's signature by the tests.

Adding an experiment (``benchmark``, say): a function ``add_X(parser)`` declaring its flags, a
function ``run_X(module, options) -> int`` making the call and printing what it wrote, and a row
in :data:`EXPERIMENTS`; the bad-input table and the defaults check cover it from then on.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

from cathlab.cli.common import int_in, show_progress
from cathlab.errors import UsageError


def _csv(text: str) -> list[str]:
    """``a,b, c`` -> ``['a', 'b', 'c']`` (an argparse ``type``)."""
    items = [s.strip() for s in text.split(",") if s.strip()]
    if not items:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a comma-separated list")
    return items


def _out_dir(flag: str, options: dict[str, Any]) -> None:
    """An output folder, checked (made if missing) before the experiment starts anything."""
    if "out" in options:
        from cathlab.edge import check_out_dir

        options["out"] = check_out_dir(flag, options["out"])


# -- reproduce ---------------------------------------------------------------------------------
def add_reproduce(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trials", type=int_in(1), help="trials; trial k uses seed k (default 10)")
    p.add_argument("--setpoints", type=int_in(1), help="setpoints per trial (default 100)")
    p.add_argument("--out", type=Path, help="output folder (default results/reproduce)")
    p.add_argument("--methods", type=_csv, metavar="M[,M]",
                   help="comma-separated subset of drl,zn,fuzzy,fixed,optimal (default: all)")
    p.add_argument("--policy", type=Path, metavar="FILE",
                   help="DRL policy file (default policies/paper-drl.pt); missing: drl is skipped")
    p.add_argument("--scenario", help="scenario file or shipped name (default scenarios/paper.toml)")
    p.add_argument("--jobs", type=int_in(1), help="worker processes (default 2)")
    p.add_argument("--optimal-seed", type=int_in(0),
                   help="held-out seed the optimal gains are tuned on (default 1000)")
    p.add_argument("--optimal-maxiter", type=int_in(1), help="optimal: DE generations (default 8)")
    p.add_argument("--optimal-popsize", type=int_in(1),
                   help="optimal: DE population factor (default 6)")


def run_reproduce(mod: ModuleType, options: dict[str, Any]) -> int:
    _out_dir("--out", options)
    out = mod.reproduce(**options)
    print((out / "table.md").read_text(), end="")
    print(f"wrote {out}/results.csv, errors.csv, table.md, fig5.png, meta.json")
    return 0


# -- sweep -------------------------------------------------------------------------------------
def add_sweep(p: argparse.ArgumentParser) -> None:
    p.add_argument("--grid", default="small",
                   help="grid file or shipped name (small, default; default: small)")
    p.add_argument("--out", type=Path, help="output folder (default results/sweep-<grid name>)")
    p.add_argument("--jobs", type=int_in(1), help="worker processes (default 2)")
    p.add_argument("--ray", metavar="ADDRESS",
                   help="run lockstep cells on a Ray cluster (e.g. auto, ray://host:10001; local "
                   "starts one here); needs `pip install ray`")
    p.add_argument("--transport", choices=("lockstep", "zenoh"),
                   help="lockstep (virtual clock, default) or zenoh (real processes; use --only)")
    p.add_argument("--only", action="append", metavar="KEY=V[,KEY=V]",
                   help="run only cells matching (repeatable: any), e.g. method=fixed,delay_ms=100,seed=0")
    p.add_argument("--record-cells", action="append", metavar="KEY=V[,KEY=V]",
                   help="write a Rerun recording OUT/recordings/<cell>.rrd of matching cells")
    p.add_argument("--no-resume", dest="resume", action="store_false",
                   help="start over (delete OUT's CSVs first)")


def run_sweep(mod: ModuleType, options: dict[str, Any]) -> int:
    grid = mod.load_grid(options.pop("grid"))
    options.setdefault("out", Path("results") / f"sweep-{grid.name}")
    _out_dir("--out", options)
    path = mod.sweep(grid, **options)
    print(f"wrote {path} and {path.parent}/error_vs_delay_*.png")
    return 0


# -- report ------------------------------------------------------------------------------------
def add_report(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", type=Path, help="folder holding the reproduce and/or sweep outputs")


def run_report(mod: ModuleType, options: dict[str, Any]) -> int:
    print(mod.report(options["dir"]))
    return 0


# -- robustness --------------------------------------------------------------------------------
def add_robustness(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=Path("results/robustness"),
                   help="output folder (default results/robustness)")
    p.add_argument("--seeds", type=int_in(1), help="seeds per plant and method (default 3)")
    p.add_argument("--setpoints", type=int_in(1), help="setpoints per run (default 20)")
    p.add_argument("--methods", type=_csv, metavar="M[,M]",
                   help="comma-separated tuners (default fixed,zn,fuzzy,drl)")
    p.add_argument("--plants", type=_csv, metavar="P[,P]",
                   help="comma-separated plant changes (default: all; see experiments/robustness.py)")
    p.add_argument("--policy", type=Path, metavar="FILE",
                   help="DRL policy file (default policies/paper-drl.pt); missing: drl is skipped")
    p.add_argument("--jobs", type=int_in(1), help="worker processes (default 2)")


def run_robustness(mod: ModuleType, options: dict[str, Any]) -> int:
    _out_dir("--out", options)
    for key in ("methods", "plants"):
        if key in options:
            options[key] = tuple(options[key])
    out = mod.robustness(options.pop("out"), **options)
    print((out / "table.md").read_text())
    return 0


# -- the README's pictures ---------------------------------------------------------------------
def add_figures(p: argparse.ArgumentParser) -> None:
    p.add_argument("out", type=Path, nargs="?", metavar="OUT_DIR", help="output folder (default docs/img)")


def run_figures(mod: ModuleType, options: dict[str, Any]) -> int:
    from cathlab.edge import check_out_dir

    print(mod.lockstep_paper(check_out_dir("OUT_DIR", options.get("out") or mod.ROOT / "docs" / "img")))
    return 0


def add_recording_plot(p: argparse.ArgumentParser) -> None:
    p.add_argument("out", type=Path, nargs="?", metavar="OUT_PNG",
                   help="picture to write (default docs/img/rerun_demo.png)")
    p.add_argument("--from", dest="source", type=Path, metavar="FILE.rrd",
                   help="picture this recording (e.g. one made by cathlab demo --record) instead "
                   "of a short synthetic run")


def run_recording_plot(mod: ModuleType, options: dict[str, Any]) -> int:
    from cathlab.edge import check_out_path

    out = check_out_path("OUT_PNG", options.get("out") or mod.ROOT / "docs" / "img" / "rerun_demo.png")
    source = options.get("source")
    if source is not None:
        from cathlab.viewer import check_recording

        source = check_recording(source)
    print(mod.picture(out, source=source))
    return 0


def add_benchmark(p: argparse.ArgumentParser) -> None:
    p.add_argument("--suite", choices=("small", "full", "nominal", "loops", "loops-fresh",
                                        "loops-fresh2", "loops-fresh3", "loops-fresh4",
                                        "full-fresh", "full-fresh2", "loops-fresh5"),
                   help="condition suite (experiments/benchmark.py SUITES; default full)")
    p.add_argument("--out", type=Path, help="output folder (default results/benchmark)")
    p.add_argument("--jobs", type=int_in(1), help="worker processes (default 2)")
    p.add_argument("--ray", metavar="ADDRESS",
                   help="run the cells on a Ray cluster ('local' starts one here)")
    p.add_argument("--scenario", help="base scenario, file or shipped name (default adaptive)")
    p.add_argument("--policies", type=Path, metavar="DIR",
                   help="folder of the policy files adaptive-s<k>.pt (drl), "
                   "adaptive-final-s<k>.pt (drl-final), adaptive-15k-s<k>.pt (drl-15k), "
                   "adaptive-teacher-s<k>.pt (drl-teacher), adaptive-teacher-only-s<k>.pt "
                   "(drl-teacher-only), adaptive-dagger-only-s<k>.pt (drl-dagger-only), "
                   "adaptive-robust-only-s<k>.pt (drl-robust-only), "
                   "adaptive-shield-free-only-s<k>.pt (drl-shield-free-only), "
                   "adaptive-perturbed-only-s<k>.pt (drl-perturbed-only), "
                   "adaptive-shield-free-32-only-s<k>.pt (drl-shield-free-32-only), "
                   "adaptive-shield-free-dagger-only-s<k>.pt (drl-shield-free-dagger-only), "
                   "adaptive-loop-flag-only-s<k>.pt (drl-loop-flag-only), "
                   "adaptive-tracking-dagger-only-s<k>.pt (drl-tracking-dagger-only), "
                   "adaptive-loop-flag-23-only-s<k>.pt (drl-loop-flag-23-only), "
                   "adaptive-gentlest-only-s<k>.pt (drl-gentlest-only), "
                   "adaptive-loop-stratified-only-s<k>.pt (drl-loop-stratified-only), "
                   "adaptive-loop-cap-only-s<k>.pt (drl-loop-cap-only), "
                   "adaptive-loop-cap-150-only-s<k>.pt (drl-loop-cap-150-only), "
                   "adaptive-loop-cap-twin-only-s<k>.pt (drl-loop-cap-twin-only), "
                   "adaptive-loop-cap-in-force-only-s<k>.pt (drl-loop-cap-in-force-only), "
                   "adaptive-loop-cap-only-s<k>.pt (drl-loop-cap-ident-only) again (the loop "
                   "identified by ZN's relay first), "
                   "adaptive-loop-cap-only-s<k>.pt (drl-loop-cap-ident-rank-only) again (the "
                   "model picks among the policy's 4 best sets), "
                   "adaptive-loop-cap-only-s<k>.pt (drl-loop-cap-ident-rank48-only) again (the "
                   "model picks among all 48), "
                   "adaptive-loop-cap-only-s<k>.pt (drl-loop-cap-ident-rank48-p10-only) again "
                   "(scored over 10 periods), "
                   "adaptive-loop-cap-only-s<k>.pt (drl-loop-cap-shape-only) again (the plant's "
                   "shape identified too), "
                   "adaptive-loop-cap-only-s<k>.pt (drl-loop-cap-shape-rank-only) again (and the "
                   "model picks among the policy's 4 best over 10 periods), "
                   "adaptive-loop-cap-only-s<k>.pt (drl-loop-cap-shape-rank48-only) again (among "
                   "all 48) and "
                   "paper-s<k>.pt (drl-paper) (when "
                   "omitted: policies/<scenario name>)")
    p.add_argument("--methods", type=_csv, metavar="M[,M]",
                   help="comma-separated subset of fixed,zn,fuzzy,oracle,oracle-final,oracle-nominal,drl,"
                   "drl-final,drl-15k,drl-teacher,drl-teacher-only,drl-dagger-only,drl-robust-only,"
                   "drl-shield-free-only,drl-perturbed-only,drl-shield-free-32-only,"
                   "drl-shield-free-dagger-only,drl-loop-flag-only,drl-tracking-dagger-only,"
                   "drl-loop-flag-23-only,drl-gentlest-only,drl-loop-stratified-only,drl-loop-cap-only,"
                   "drl-loop-cap-150-only,drl-loop-cap-twin-only,"
                   "drl-loop-cap-in-force-only,drl-loop-cap-ident-only,drl-loop-cap-ident-rank-only,"
                   "drl-loop-cap-ident-rank48-only,drl-loop-cap-ident-rank48-p10-only,"
                   "drl-loop-cap-shape-only,drl-loop-cap-shape-rank-only,"
                   "drl-loop-cap-shape-rank48-only,drl-paper "
                   "(default: all)")
    p.add_argument("--conditions", type=_csv, metavar="C[,C]",
                   help="a subset of the suite's conditions (default: the whole suite)")


def run_benchmark(mod: ModuleType, options: dict[str, Any]) -> int:
    _out_dir("--out", options)
    table = mod.run_benchmark(**options)
    print(table.read_text(), end="")
    print(f"wrote {table.parent}/results.csv, tuned.csv, table.md, profiles.png, meta.json "
          f"(verdicts: cathlab report {table.parent})")
    return 0


def add_transfer(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", help="base scenario, file or shipped name (default adaptive)")
    p.add_argument("--policies", type=Path, metavar="DIR",
                   help="folder of the trained adaptive-s<k>.pt files (when omitted: "
                   "policies/<scenario name>)")
    p.add_argument("--out", type=Path, help="output folder (default results/transfer)")
    p.add_argument("--budget", type=int_in(1), help="episodes per curve (default 20)")
    p.add_argument("--jobs", type=int_in(1), help="worker processes (default 2)")
    p.add_argument("--conditions", type=_csv, metavar="C[,C]",
                   help="new plants, a subset of mass_x4,tau_x3 (default: both)")


def run_transfer(mod: ModuleType, options: dict[str, Any]) -> int:
    _out_dir("--out", options)
    if "conditions" in options:
        options["conditions"] = tuple(options["conditions"])
    table = mod.run_transfer(**options)
    print(table.read_text(), end="")
    print(f"wrote {table.parent}/transfer.csv, transfer.md")
    return 0


def add_links(p: argparse.ArgumentParser) -> None:
    p.add_argument("--loss", type=float, help="packet / message loss (default 0.05)")
    p.add_argument("--tcp-duration", type=float, help="TCP kernel run, s (default 180.0)")
    p.add_argument("--udp-duration", type=float, help="each UDP run, s (default 60.0)")
    p.add_argument("--json", action="store_true", help="one JSON object per row instead")


def run_links(mod: ModuleType, options: dict[str, Any]) -> int:
    import json
    from dataclasses import asdict

    as_json = options.pop("json", False)
    rows = mod.links(**options)
    print("\n".join(json.dumps(asdict(r)) for r in rows) if as_json else mod.markdown(rows))
    return 0


# -- the table ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Experiment:
    """One experiment command: ``experiments.<module>``, its flags and its call."""

    module: str
    #: The typed function ``run`` calls (its defaults are the options' defaults).
    function: str
    help: str
    add_args: Callable[[argparse.ArgumentParser], None]
    run: Callable[[ModuleType, dict[str, Any]], int]
    #: Whether the command draws a progress bar (``--no-progress`` turns it off).
    progress: bool = False


EXPERIMENTS: dict[str, Experiment] = {
    "reproduce": Experiment(
        "reproduce", "reproduce",
        "the paper's table: 100 setpoints x 10 trials for drl, zn, fuzzy, fixed, optimal",
        add_reproduce, run_reproduce, progress=True),
    "sweep": Experiment(
        "sweep", "sweep", "delay x jitter x loss x method x seed grid, both topologies, resumable",
        add_sweep, run_sweep, progress=True),
    "report": Experiment(
        "report", "report", "a markdown report of reproduce and sweep results with verdicts per claim",
        add_report, run_report),
    "robustness": Experiment(
        "robustness", "robustness", "the same tuners on perturbed plants (mass, damping, friction, backlash, "
        "flexible)", add_robustness, run_robustness),
    "figures": Experiment(
        "figures", "lockstep_paper",
        "the README's lockstep figure, made from real runs (docs/img/lockstep_paper.png)",
        add_figures, run_figures),
    "recording-plot": Experiment(
        "recording_plot", "picture", "a picture of a Rerun recording: the viewer's screenshot, or a "
        "matplotlib fallback (docs/img/rerun_demo.png)", add_recording_plot, run_recording_plot),
    "benchmark": Experiment(
        "benchmark", "run_benchmark", "every tuner on every condition of a suite, 5 training "
        "seeds per learned method, IQM and CIs; parallel, resumable",
        add_benchmark, run_benchmark),
    "transfer": Experiment(
        "transfer", "run_transfer", "episodic policy transfer: episodes a trained adaptive "
        "policy needs on a new plant to reach ZN, vs from scratch and online", add_transfer,
        run_transfer),
    "links": Experiment(
        "links", "links", "kernel packet loss on Zenoh TCP and UDP links between network hosts "
        "against the channel model (root)", add_links, run_links),
}

#: Errors an experiment raises for bad input (a grid, a method, a folder without outputs): one
#: line, exit 2.
_USAGE_ERRORS = (ValueError, KeyError, OSError, RuntimeError)


def cmd_experiment(args: argparse.Namespace) -> int:
    """Run ``args.command``'s experiment: import its module now (never at import time: the
    layers put experiments above cathlab) and call its typed function with the given options."""
    exp = EXPERIMENTS[args.command]
    options = {k: v for k, v in vars(args).items() if k not in ("command", "func")}
    if exp.progress:
        options["progress"] = show_progress(quiet=options.pop("no_progress", False))
    module = importlib.import_module(f"experiments.{exp.module}")
    try:
        return exp.run(module, options)
    except UsageError:
        raise
    except _USAGE_ERRORS as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        raise UsageError(str(message)) from None


def add_commands(sub: argparse._SubParsersAction) -> None:
    """One subparser per row of :data:`EXPERIMENTS`."""
    for name, exp in EXPERIMENTS.items():
        p = sub.add_parser(name, help=exp.help, description=exp.help,
                           argument_default=argparse.SUPPRESS)
        exp.add_args(p)
        if exp.progress:
            p.add_argument("--no-progress", action="store_true",
                           help="no progress bar (there is none either when not on a terminal)")
        p.set_defaults(func=cmd_experiment)


__all__ = ["EXPERIMENTS", "Experiment", "add_commands", "cmd_experiment"]
