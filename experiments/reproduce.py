"""The paper's evaluation protocol (Omisore et al., Sec. IV-B) and the run machinery the sweep shares.

``cathlab reproduce`` / ``python -m experiments.reproduce``: 10 trials of 100 setpoints
~ N(0.1, 0.05) mm per tuning method. Trial k uses seed k, so the setpoints (and the sensor
noise) differ between trials and are the same for every method within a trial: the methods are
compared on *paired* setpoints.

How each method is set up (once, in the parent process, before the trials):

* ``fixed``: the paper's base gains (1.2, 1.0, 0.01), as the scenario has them.
* ``zn``: the relay (Astrom-Hagglund) autotune on the plant, then the Ziegler-Nichols table. It
  depends on the plant, not on the setpoints, so it runs once; the gains are deployed on the
  slave (``controller.axial``) for every trial.
* ``optimal``: differential evolution on IAE, run ONCE on a separate training seed (1000 by
  default, same setpoint count) and evaluated on the trial seeds (held out), with a modest
  budget (``maxiter`` 8, ``popsize`` 6). Deployed like ``zn``.
* ``fuzzy``: the 49-rule self-tuning fuzzy PID, live, as built.
* ``drl``: the trained DQN policy (``--policy``), live. If the tuner is not registered or the
  policy file is missing or unusable, ``drl`` is skipped with a printed note.

Outputs in OUT:

=================  =============================================================================
``results.csv``    one row per method x trial: seed, n, final error mean/std/max (mm), RMS (mm),
                   IAE (mm s), max error (mm), gain rejects
``errors.csv``     one row per method x trial x setpoint: the setpoint and its final error (mm)
``table.md``       mean +- std final error over all setpoints of all trials, RMS, max, beside
                   the paper's numbers
``fig5.png``       the analogue of the paper's Fig. 5: (a) setpoint vs actual in trial 0 per
                   method, (b)-(d) the per-method final-error distributions
``training.csv``   the DRL policy's per-episode training curve (from the policy's metadata),
                   when a DRL policy was used
``meta.json``      arguments, seeds, package versions, the tuned gains of zn and optimal, notes
=================  =============================================================================

Run machinery used by :mod:`experiments.sweep` too: :class:`MethodSpec` and
:func:`prepare_methods` (tune once, check DRL), :class:`RunTask` and :func:`run_task` (one
lockstep run in a worker), :func:`map_tasks` (a spawn pool, or in-process for one job).
"""

from __future__ import annotations

import contextlib
import csv
import json
import logging
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import numpy as np

from tuner.files import atomic_write

ROOT = Path(__file__).resolve().parents[1]

#: Every method the reproduction knows, in table order.
METHODS = ("drl", "zn", "fuzzy", "fixed", "optimal")
DEFAULT_POLICY = Path("policies/paper-drl.pt")
DEFAULT_SCENARIO = "scenarios/paper.toml"
#: The separate seed the optimal gains are tuned on (the trials are held out).
OPTIMAL_SEED = 1000

#: The paper's reported final error (mm), mean and std over 10 trials x 100 setpoints.
PAPER = {"drl": (0.003, 0.0058), "zn": (0.012, 0.009), "fuzzy": (0.015, 0.011)}
#: The paper's Fig. 5a (one DRL trial): "maximum navigation and RMS errors" (mm), as printed.
PAPER_DRL_FIG5A = {"max": 0.004, "rms": 0.007}
LABELS = {"drl": "DRL-PID", "zn": "Ziegler-Nichols", "fuzzy": "fuzzy-PID", "fixed": "base gains",
          "optimal": "optimal fixed"}

RESULT_FIELDS = ("method", "trial", "seed", "n", "final_mean_mm", "final_std_mm", "final_max_mm",
                 "rms_mm", "iae_mm_s", "max_error_mm", "gain_rejects")
ERROR_FIELDS = ("method", "trial", "seed", "setpoint", "setpoint_mm", "final_error_mm")
TRAINING_FIELDS = ("episode", "steps", "total_reward", "mean_reward", "final_error_mm",
                   "mean_last10_final_error_mm", "epsilon", "terminated")


# -- paths ---------------------------------------------------------------------------------
def resolve_path(path: str | Path, *, what: str = "file") -> Path:
    """``path`` as given if it exists, else relative to the repository root; a bare scenario
    name (``paper``) or ``scenarios/<name>.toml`` means the shipped scenario. Missing: the path
    as given, absolute."""
    from cathlab.scenario import SHIPPED

    p = Path(path)
    candidates = [p]
    if not p.is_absolute():
        candidates.append(ROOT / p)
        if what == "scenario" and p.suffix == "" and len(p.parts) == 1:
            candidates.append(SHIPPED / f"{p.name}.toml")
        elif what == "scenario" and p.parts[:1] == ("scenarios",) and len(p.parts) == 2:
            candidates.append(SHIPPED / p.name)  # an installed package has no repository root
    for c in candidates:
        if c.exists():
            return c.resolve()
    return p.absolute()


# -- methods ------------------------------------------------------------------------------
@dataclass(frozen=True)
class MethodSpec:
    """How to run one tuning method: ``gains`` (kp, ki, kd) deployed on the slave's axial PID
    for the tuned-once methods (zn, optimal); ``policy`` for drl."""

    name: str
    gains: tuple[float, float, float] | None = None
    policy: str | None = None

    def overrides(self) -> list[str]:
        """Scenario overrides that deploy this method's fixed gains (none for live tuners)."""
        return gain_overrides(self.gains) if self.gains is not None else []


def gain_overrides(gains: Sequence[float]) -> list[str]:
    """``controller.axial.kp/ki/kd`` overrides for fixed axial gains (kp, ki, kd).

    Example:
        >>> gain_overrides((1.5, 0.25, 1.0))
        ['controller.axial.kp=1.5', 'controller.axial.ki=0.25', 'controller.axial.kd=1.0']
    """
    return [f"controller.axial.{k}={float(v)!r}" for k, v in zip(("kp", "ki", "kd"), gains,
                                                                  strict=True)]


def drl_unavailable(policy: Path) -> str | None:
    """Why the DRL tuner cannot run with ``policy`` (``None``: it can)."""
    from tuner import known_tuners

    if "drl" not in known_tuners():
        return "the drl tuner is not registered (tuner/drl is not installed yet)"
    if not Path(policy).is_file():
        return f"policy file {policy} not found (train one first)"
    try:
        from tuner.drl.policy import load_policy

        load_policy(policy)
    except Exception as exc:  # a corrupt or incompatible file: skip, never fail the whole run
        return f"policy file {policy} is unusable: {str(exc).splitlines()[0]}"
    return None


@dataclass
class Prepared:
    """The methods that will run, what tuning found, and notes about skipped methods."""

    methods: dict[str, MethodSpec]
    details: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def prepare_methods(scenario: Any, methods: Sequence[str], *, policy: Path = DEFAULT_POLICY,
                    optimal_seed: int = OPTIMAL_SEED, optimal_maxiter: int = 8,
                    optimal_popsize: int = 6, workers: int = 1,
                    say: Callable[[str], None] = print) -> Prepared:
    """Tune zn and optimal once on ``scenario`` (no network), check drl; return the specs.

    ``optimal`` is tuned on ``optimal_seed``'s setpoints (held out from the evaluation seeds).
    A DRL tuner that cannot run is skipped with a note (printed through ``say``).
    """
    from cathlab.tuners import tune

    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"method {unknown[0]!r}: expected one of {', '.join(METHODS)}")
    out = Prepared(methods={})
    for m in dict.fromkeys(methods):
        if m == "drl":
            policy = resolve_path(policy)
            why = drl_unavailable(policy)
            if why:
                note = f"drl skipped: {why}"
                out.notes.append(note)
                say(f"note: {note}")
                continue
            out.methods[m] = MethodSpec("drl", policy=str(policy))
        elif m == "zn":
            gains, det = tune(scenario, "zn")
            g = gains["axial"].as_tuple()
            out.methods[m] = MethodSpec("zn", gains=g)
            out.details["zn"] = {"gains_axial": list(g), **_plain(det)}
        elif m == "optimal":
            train = scenario.with_overrides([f"seed={optimal_seed}"])
            t0 = time.perf_counter()
            gains, det = tune(train, "optimal", seed=optimal_seed, maxiter=optimal_maxiter,
                              popsize=optimal_popsize, workers=max(1, workers))
            g = gains["axial"].as_tuple()
            out.methods[m] = MethodSpec("optimal", gains=g)
            out.details["optimal"] = {"gains_axial": list(g), "training_seed": optimal_seed,
                                      "maxiter": optimal_maxiter, "popsize": optimal_popsize,
                                      "tuning_wall_s": time.perf_counter() - t0, **_plain(det)}
        else:
            out.methods[m] = MethodSpec(m)
    return out


def _plain(d: dict) -> dict:
    """``d`` as plain JSON data."""
    return json.loads(json.dumps(d, default=str))


# -- one run (in a worker) ---------------------------------------------------------------
@dataclass(frozen=True)
class RunTask:
    """One lockstep run: scenario file + overrides, a method, a seed; optionally keep the
    trajectory (downsampled to ``keep_every`` ticks) or record telemetry to ``record``."""

    scenario: str
    overrides: tuple[str, ...]
    method: MethodSpec
    seed: int
    key: tuple = ()
    keep_trajectory: bool = False
    keep_every: int = 10
    record: str | None = None


@contextlib.contextmanager
def _quiet_run(drl: bool) -> Iterator[None]:
    """Silence per-message warnings (e.g. rejected gains: they are counted instead) and keep
    torch to one thread per process (the pool already uses every core)."""
    lg = logging.getLogger("cathlab")
    level = lg.level
    lg.setLevel(logging.ERROR)
    threads = None
    if drl:
        import torch

        threads = torch.get_num_threads()
        torch.set_num_threads(1)
    try:
        yield
    finally:
        lg.setLevel(level)
        if threads is not None:
            import torch

            torch.set_num_threads(threads)


def run_task(task: RunTask) -> dict[str, Any]:
    """Run ``task`` in lockstep; return its metrics (mm) and per-setpoint final errors."""
    from cathlab.lockstep import run_lockstep
    from cathlab.scenario import load_scenario
    from cathlab.tuners import build_tuner

    m = task.method
    scenario = load_scenario(task.scenario, overrides=[*task.overrides, *m.overrides()])
    t0 = time.perf_counter()
    with _quiet_run(m.name == "drl"):
        if m.name == "drl":
            tuner = build_tuner("drl", scenario, policy=Path(m.policy or DEFAULT_POLICY))
        elif m.name in ("zn", "optimal"):
            tuner = build_tuner("fixed", scenario)  # its gains are in the scenario
        else:
            tuner = build_tuner(m.name, scenario)
        tel = None
        if task.record:
            from net.telemetry import Telemetry, TelemetryConfig

            tel = Telemetry(TelemetryConfig(record_path=task.record), "lockstep",
                            send_blueprint=True)
        try:
            r = run_lockstep(scenario, tuner=tuner, seed=task.seed, telemetry=tel)
        finally:
            if tel is not None:
                tel.close()
    out = result_metrics(r.metrics, r.link)
    out.update(key=task.key, method=m.name, seed=task.seed, wall_s=time.perf_counter() - t0,
               final_errors=r.metrics.final_errors_mm().tolist(),
               setpoints_mm=[w.setpoint_mm for w in r.metrics.windows])
    if task.keep_trajectory:
        k = max(1, task.keep_every)
        out["trajectory"] = {"t": r.t[::k].tolist(), "setpoint_mm": (r.setpoint[::k] * 1e3).tolist(),
                             "actual_mm": (r.carriage[::k] * 1e3).tolist()}
    return out


def result_metrics(metrics: Any, link: dict | None = None) -> dict[str, Any]:
    """The per-run figures of a :class:`master.metrics.RunMetrics` as CSV fields."""
    fe = metrics.final_errors_mm()
    return {"n": int(fe.size), "final_mean_mm": float(fe.mean()), "final_std_mm": float(fe.std()),
            "final_max_mm": float(fe.max()), "rms_mm": float(metrics.rms_error_mm),
            "iae_mm_s": float(metrics.iae_mm_s), "max_error_mm": float(metrics.max_error_mm),
            "gain_rejects": int((link or {}).get("gains_rejected", 0))}


def init_worker() -> None:
    """Pool initializer: one BLAS / torch thread per worker process."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = "1"


def map_tasks(fn: Callable[[Any], dict], tasks: Iterable[Any], jobs: int) -> Iterator[dict]:
    """``fn`` over ``tasks``, results as they complete: in this process for ``jobs`` <= 1,
    else in a pool of ``jobs`` spawned processes (never fork: Zenoh and torch dislike it)."""
    tasks = list(tasks)
    if jobs <= 1 or len(tasks) <= 1:
        for t in tasks:
            yield fn(t)
        return
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(min(jobs, len(tasks)), initializer=init_worker) as pool:
        yield from pool.imap_unordered(fn, tasks, chunksize=1)


# -- files --------------------------------------------------------------------------------
def write_csv_atomic(path: Path, fields: Sequence[str], rows: Iterable[dict]) -> Path:
    """Write a CSV atomically (temporary file in the same folder, fsync, ``os.replace``)."""
    path = Path(path)
    with atomic_write(path, make_parents=True, newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(fields), lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: fmt_field(r[k]) for k in fields})
    return path


def fmt_field(v: Any) -> str:
    """A CSV field: floats round-trip exactly (``repr``), booleans as 0/1."""
    if isinstance(v, bool):
        return str(int(v))
    if isinstance(v, float):
        return repr(v)
    return str(v)


def write_json_atomic(path: Path, doc: Any) -> Path:
    """Write ``doc`` as JSON atomically (temporary file, fsync, ``os.replace``)."""
    with atomic_write(path) as fh:
        json.dump(doc, fh, indent=2, default=str)
        fh.write("\n")
    return path


def versions() -> dict[str, str]:
    """Versions of the packages that shape the numbers (no import needed)."""
    out = {"python": sys.version.split()[0]}
    for pkg in ("cathlab", "numpy", "scipy", "mujoco", "torch", "matplotlib", "eclipse-zenoh"):
        try:
            out[pkg] = importlib_metadata.version(pkg)
        except importlib_metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def fmt(x: float) -> str:
    """How every measured number is printed in tables and the report (4 significant digits)."""
    return f"{x:.4g}"


# -- the reproduction -------------------------------------------------------------------
def pooled(rows: list[dict], errors: list[dict], method: str) -> dict[str, float]:
    """Pooled figures of one method: mean/std (ddof 0)/max final error over every setpoint of
    every trial, RMS over all trials (equal durations: sqrt of the mean squared per-trial RMS),
    mean per-trial IAE."""
    fe = np.array([float(e["final_error_mm"]) for e in errors if e["method"] == method])
    rms = np.array([float(r["rms_mm"]) for r in rows if r["method"] == method])
    iae = np.array([float(r["iae_mm_s"]) for r in rows if r["method"] == method])
    return {"mean": float(fe.mean()), "std": float(fe.std()), "max": float(fe.max()),
            "rms": float(math.sqrt(float(np.mean(rms ** 2)))), "iae": float(iae.mean()),
            "n": int(fe.size), "trials": int(rms.size)}


def table_md(rows: list[dict], errors: list[dict], methods: Sequence[str]) -> str:
    """The error table (ours beside the paper's), markdown."""
    lines = ["| method | final error (mm), mean ± std | RMS (mm) | max final error (mm) | "
             "setpoints | paper: final error (mm), mean ± std |",
             "|---|---|---|---|---|---|"]
    for m in methods:
        p = pooled(rows, errors, m)
        paper = f"{PAPER[m][0]} ± {PAPER[m][1]}" if m in PAPER else "not reported"
        lines.append(f"| {m} ({LABELS[m]}) | {fmt(p['mean'])} ± {fmt(p['std'])} | {fmt(p['rms'])} | "
                     f"{fmt(p['max'])} | {p['n']} | {paper} |")
    return "\n".join(lines) + "\n"


def fig5(path: Path, results: dict[tuple[str, int], dict], methods: Sequence[str],
         errors: list[dict]) -> Path:
    """(a) setpoint vs actual in trial 0 per method; (b) box plots, (c) per-trial means
    (paired across methods), (d) ECDFs of the final errors."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(12, 8))
    gs = fig.add_gridspec(2, 3, height_ratios=[1.1, 1])
    ax = fig.add_subplot(gs[0, :])
    colors = {m: f"C{i}" for i, m in enumerate(METHODS)}
    first = results.get((methods[0], 0)) if methods else None
    if first is not None and "trajectory" in first:
        tr = first["trajectory"]
        ax.step(tr["t"], tr["setpoint_mm"], where="post", color="k", lw=1.2, label="setpoint")
    for m in methods:
        tr = (results.get((m, 0)) or {}).get("trajectory")
        if tr:
            ax.plot(tr["t"], tr["actual_mm"], color=colors[m], lw=0.9, label=f"{m} actual")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position (mm)")
    ax.set_title("(a) setpoint vs actual, trial 0 (seed 0)")
    ax.legend(loc="upper right", fontsize=8, ncol=len(methods) + 1)
    data = {m: np.array([float(e["final_error_mm"]) for e in errors if e["method"] == m])
            for m in methods}
    floor = 1e-6
    bx = fig.add_subplot(gs[1, 0])
    bx.boxplot([np.maximum(data[m], floor) for m in methods], tick_labels=list(methods))
    bx.set_yscale("log")
    bx.set_ylabel("final error (mm)")
    bx.set_title("(b) final error per setpoint")
    cx = fig.add_subplot(gs[1, 1])
    trials = sorted({k[1] for k in results})
    for m in methods:
        means = [results[(m, k)]["final_mean_mm"] for k in trials if (m, k) in results]
        cx.plot(trials[:len(means)], means, "o-", color=colors[m], label=m, ms=4)
    from matplotlib.ticker import MaxNLocator

    cx.xaxis.set_major_locator(MaxNLocator(integer=True))  # trials are whole numbers
    cx.set_xlabel("trial (seed)")
    cx.set_ylabel("mean final error (mm)")
    cx.set_yscale("log")
    cx.set_title("(c) per-trial mean (paired)")
    cx.legend(fontsize=8)
    dx = fig.add_subplot(gs[1, 2])
    for m in methods:
        x = np.sort(np.maximum(data[m], floor))
        dx.step(x, np.arange(1, x.size + 1) / x.size, where="post", color=colors[m], label=m)
    dx.set_xscale("log")
    dx.set_xlabel("final error (mm)")
    dx.set_ylabel("fraction of setpoints")
    dx.set_title("(d) distribution (ECDF)")
    dx.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def training_rows(policy: Path) -> list[dict]:
    """The per-episode training curve in a DRL policy's metadata (``[]`` if it has none)."""
    try:
        from tuner.drl.policy import load_policy

        metrics = load_policy(policy).metadata.get("metrics") or []
    except Exception:
        return []
    return training_rows_from(metrics)


def training_rows_from(metrics: Sequence[dict]) -> list[dict]:
    """Per-episode dicts (``tuner.drl.train`` keys) as ``training.csv`` rows; episodes 1-based."""
    rows = []
    for i, e in enumerate(metrics):
        if not isinstance(e, dict):
            continue
        rows.append({
            "episode": int(e.get("episode", i)) + 1,
            "steps": int(e.get("steps", 0) or 0),
            "total_reward": _num(e.get("total_reward")),
            "mean_reward": _num(e.get("mean_reward")),
            "final_error_mm": _num(e.get("final_error_mm")),
            "mean_last10_final_error_mm": _num(e.get("mean_last10_final_error_mm",
                                                     e.get("final_error_mm"))),
            "epsilon": _num(e.get("epsilon")),
            "terminated": bool(e.get("terminated", False)),
        })
    return rows


def _num(v: Any) -> float:
    return math.nan if v is None else float(v)


def reproduce(trials: int = 10, setpoints: int = 100, out: Path = Path("results/reproduce"),
              methods: Sequence[str] = METHODS, policy: Path = DEFAULT_POLICY,
              scenario: str | Path = DEFAULT_SCENARIO, jobs: int = 2, *,
              optimal_seed: int = OPTIMAL_SEED, optimal_maxiter: int = 8, optimal_popsize: int = 6,
              progress: bool = True) -> Path:
    """Run the paper's protocol and write OUT (see the module docstring); returns OUT."""
    from tqdm.auto import tqdm

    from cathlab.scenario import load_scenario

    if trials < 1 or setpoints < 1:
        raise ValueError(f"trials = {trials}, setpoints = {setpoints}: expected >= 1 each")
    if optimal_seed < trials:
        raise ValueError(f"optimal seed {optimal_seed} is one of the trial seeds 0..{trials - 1}: "
                         "the optimal gains must be tuned on held-out setpoints")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    scen_path = resolve_path(scenario, what="scenario")
    overrides = (f"setpoints.count={setpoints}",)
    base = load_scenario(scen_path, overrides=list(overrides))
    t_start = time.perf_counter()
    prep = prepare_methods(base, methods, policy=policy, optimal_seed=optimal_seed,
                           optimal_maxiter=optimal_maxiter, optimal_popsize=optimal_popsize,
                           workers=jobs)
    names = [m for m in METHODS if m in prep.methods]
    if not names:
        raise ValueError("no method left to run: " + "; ".join(prep.notes))
    tasks = [RunTask(str(scen_path), overrides, prep.methods[m], seed=k, key=(m, k),
                     keep_trajectory=(k == 0)) for k in range(trials) for m in names]
    results: dict[tuple[str, int], dict] = {}
    bar = tqdm(total=len(tasks), desc="reproduce", unit="run", disable=not progress)
    for r in map_tasks(run_task, tasks, jobs):
        results[tuple(r["key"])] = r
        bar.update(1)
    bar.close()
    rows, errors = [], []
    for m in names:
        for k in range(trials):
            r = results[(m, k)]
            rows.append({"method": m, "trial": k, "seed": k,
                         **{f: r[f] for f in RESULT_FIELDS[3:]}})
            for i, (sp, fe) in enumerate(zip(r["setpoints_mm"], r["final_errors"], strict=True)):
                errors.append({"method": m, "trial": k, "seed": k, "setpoint": i,
                               "setpoint_mm": float(sp), "final_error_mm": float(fe)})
    write_csv_atomic(out / "results.csv", RESULT_FIELDS, rows)
    write_csv_atomic(out / "errors.csv", ERROR_FIELDS, errors)
    str_rows = [{k: fmt_field(v) for k, v in r.items()} for r in rows]
    str_err = [{k: fmt_field(v) for k, v in e.items()} for e in errors]
    (out / "table.md").write_text(table_md(str_rows, str_err, names))
    fig5(out / "fig5.png", results, names, str_err)
    if "drl" in prep.methods:
        trows = training_rows(Path(prep.methods["drl"].policy or policy))
        if trows:
            write_csv_atomic(out / "training.csv", TRAINING_FIELDS, trows)
    meta = {
        "kind": "reproduce",
        "arguments": {"trials": trials, "setpoints": setpoints, "methods": list(methods),
                      "policy": str(policy), "scenario": str(scen_path), "jobs": jobs,
                      "optimal_seed": optimal_seed, "optimal_maxiter": optimal_maxiter,
                      "optimal_popsize": optimal_popsize},
        "seeds": list(range(trials)),
        "methods_run": names,
        "methods": {m: asdict(s) for m, s in prep.methods.items()},
        "tuned": prep.details,
        "notes": prep.notes,
        "versions": versions(),
        "wall_s": time.perf_counter() - t_start,
    }
    write_json_atomic(out / "meta.json", meta)
    return out


if __name__ == "__main__":  # ``python -m experiments.reproduce``: a shim onto the command line
    from cathlab.cli import main as cathlab_main

    sys.exit(cathlab_main(["reproduce", *sys.argv[1:]]))
