"""The experiments' run machinery, shared by the reproduction, the sweep, the benchmark and
the transfer measurement: paths, :class:`MethodSpec` and :func:`prepare_methods` (tune once,
check DRL), :class:`RunTask` and :func:`run_task` (one lockstep run in a worker),
:func:`map_tasks` (a spawn pool, or in-process for one job), and atomic CSV / JSON writers.
"""

from __future__ import annotations

import contextlib
import csv
import json
import logging
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

from tuner.files import atomic_write

ROOT = Path(__file__).resolve().parents[1]

#: Every method the reproduction knows, in table order.
METHODS = ("drl", "zn", "fuzzy", "fixed", "optimal")
DEFAULT_POLICY = Path("policies/paper-drl.pt")
DEFAULT_SCENARIO = "scenarios/paper.toml"
#: The separate seed the optimal gains are tuned on (the trials are held out).
OPTIMAL_SEED = 1000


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
