"""Delay sweeps: a grid of network impairments x tuning method x seed x topology, resumable.

``cathlab sweep --grid small|default|FILE`` / ``python -m experiments.sweep``. A grid file
(TOML, ``experiments/grids/``) lists the axes::

    name = "default"
    scenario = "scenarios/paper.toml"   # a path (cwd, else the repository root) or shipped name
    setpoints = 40                      # setpoints.count (optional)
    hold_s = 1.0                        # setpoints.hold_s (optional)
    overrides = []                      # any other scenario key=value (optional)
    delay_ms = [0, 20, 50, 100, 200, 500]
    jitter_ms = [0]
    loss = [0.0]
    methods = ["fixed", "zn", "fuzzy", "drl"]   # also "optimal" (tuned once, see [optimal])
    seeds = [0, 1, 2, 3, 4]             # or a count: seeds = 5 means 0..4
    topologies = ["slave", "master"]
    policy = "policies/paper-drl.pt"    # for drl (missing: drl is skipped with a note)
    [optimal]                           # optional: the optimal method's tuning budget
    seed = 1000
    maxiter = 8
    popsize = 6

**Topologies.** ``slave`` (the PID is local to the slave, as on the real card): the cell's
delay / jitter / loss go on all four links, master<->slave and tuner<->slave, so they delay the
setpoints, the state the master and tuner see, and the gains. ``master`` (the PID loop closes
across the network, as in the teleoperation systems the paper cites): ``network.topology =
"master"`` with the impairments on master_to_slave (commands) and slave_to_master (feedback);
the tuner sits with the PID, its links unimpaired.

**Methods** are set up once per sweep, on the grid's scenario without network: zn (relay
autotune) and optimal (differential evolution on a held-out seed) are tuned once and their gains
deployed on the slave's PID in every cell (tuned once, then run across the network); fixed,
fuzzy and drl run as built (fuzzy and drl tune live, through the impaired links).

**Outputs** in OUT: ``results.csv`` (one row per cell and seed: every axis value, final error
mean/std/max, RMS, IAE, max error (mm), ``unstable`` = 1 when the max error exceeds 2 mm, gain
rejects), ``errors.csv`` (one row per cell, seed and setpoint: its final error, for paired
statistics; lockstep cells only), ``error_vs_delay_<topology>.png`` (mean final error vs delay
per method, 95 % t-intervals across seeds, log y when it spans decades), ``meta.json``, and
``recordings/<cell>.rrd`` for ``--record-cells``. ``meta.json``'s ``nodes`` names, per cell run in
this invocation, the node that ran it (``local:<hostname>``, or ``ray:<ip>:<node id>``), and
``ray_nodes`` the Ray cluster's alive nodes.

**Resumable.** Each finished cell is appended to the CSVs at once (flushed and fsynced: errors
rows first, then its results row, so a results row means the cell is complete); a rerun skips the
cells already in ``results.csv``, drops half-written rows, and at the end rewrites both files
sorted by cell key, so an interrupted sweep, rerun, ends with the same files as an uninterrupted
one (lockstep runs are deterministic; wall times are not written to the CSVs).

**Transports.** ``lockstep`` (default): every cell on a virtual clock, in a pool of ``jobs``
spawned processes, or on a Ray cluster with ``ray=ADDRESS`` (``local`` starts one here).
Ray spreads the cells over the cluster's nodes (``SPREAD``); every node must run this
checkout's code in the same environment (e.g. one venv on a shared file system).
``zenoh``: the selected cells (``--only``) run through real processes - router, slave, tuner and
master over Zenoh, via :func:`cathlab.demo.run_demo` - one at a time, in real time. Over Zenoh
only the ``slave`` topology and the methods fixed, zn, optimal and fuzzy are supported (the
tuner process takes no policy file yet, and the processes always close the loop on the slave);
other cells are skipped with a note, and no per-setpoint rows are written (the master reports
run-level metrics only).
"""

from __future__ import annotations

import csv
import math
import os
import socket
import sys
import tempfile
import time
import tomllib
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from experiments.reproduce import (
    METHODS,
    OPTIMAL_SEED,
    MethodSpec,
    RunTask,
    fmt_field,
    init_worker,
    map_tasks,
    prepare_methods,
    resolve_path,
    run_task,
    versions,
    write_csv_atomic,
    write_json_atomic,
)
from experiments.stats import MIN_CI_GROUPS, UNSTABLE_MM, bootstrap_mean_ci

GRIDS = Path(__file__).resolve().parent / "grids"  # package data
TOPOLOGIES = ("slave", "master")
TRANSPORTS = ("lockstep", "zenoh")
KEY_FIELDS = ("transport", "topology", "method", "delay_ms", "jitter_ms", "loss", "seed")
METRIC_FIELDS = ("n", "final_mean_mm", "final_std_mm", "final_max_mm", "rms_mm", "iae_mm_s",
                 "max_error_mm", "unstable", "gain_rejects")
RESULT_FIELDS = KEY_FIELDS + METRIC_FIELDS
ERROR_FIELDS = KEY_FIELDS + ("setpoint", "setpoint_mm", "final_error_mm")
#: Methods a zenoh cell can run (the tuner process has no --policy option).
ZENOH_METHODS = ("fixed", "zn", "optimal", "fuzzy")
FLOAT_AXES = ("delay_ms", "jitter_ms", "loss")


class GridError(ValueError):
    """A grid file that cannot be run: the message names the key and what is allowed."""


@dataclass(frozen=True)
class Grid:
    """The axes of a sweep (validated by :func:`load_grid`)."""

    name: str
    scenario: str
    delay_ms: tuple[float, ...]
    jitter_ms: tuple[float, ...] = (0.0,)
    loss: tuple[float, ...] = (0.0,)
    methods: tuple[str, ...] = ("fixed", "zn")
    seeds: tuple[int, ...] = (0,)
    topologies: tuple[str, ...] = ("slave",)
    setpoints: int | None = None
    hold_s: float | None = None
    overrides: tuple[str, ...] = ()
    policy: str = "policies/paper-drl.pt"
    description: str = ""
    optimal: dict = field(default_factory=lambda: {"seed": OPTIMAL_SEED, "maxiter": 8, "popsize": 6})

    def base_overrides(self) -> list[str]:
        """Scenario overrides every cell shares (setpoint count and hold, extra keys)."""
        out = []
        if self.setpoints is not None:
            out.append(f"setpoints.count={self.setpoints}")
        if self.hold_s is not None:
            out.append(f"setpoints.hold_s={self.hold_s!r}")
        return out + list(self.overrides)

    def cells(self, transport: str = "lockstep") -> list[dict[str, Any]]:
        """Every (cell, seed) as a dict of axis values, in key order."""
        return [{"transport": transport, "topology": t, "method": m, "delay_ms": d,
                 "jitter_ms": j, "loss": p, "seed": s}
                for t in self.topologies for m in self.methods for d in self.delay_ms
                for j in self.jitter_ms for p in self.loss for s in self.seeds]


def _numbers(data: dict, key: str, lo: float, hi: float, default: Any = None) -> tuple[float, ...]:
    v = data.get(key, default)
    if v is None:
        raise GridError(f"{key}: missing (expected a list of numbers in [{lo:g}, {hi:g}])")
    vals = v if isinstance(v, list) else [v]
    if not vals or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                           and lo <= x <= hi for x in vals):
        raise GridError(f"{key} = {v!r}: expected a non-empty list of numbers in [{lo:g}, {hi:g}]")
    return tuple(float(x) for x in vals)


def _strings(data: dict, key: str, allowed: Sequence[str], default: Sequence[str]) -> tuple[str, ...]:
    v = data.get(key, list(default))
    vals = v if isinstance(v, list) else [v]
    bad = [x for x in vals if x not in allowed]
    if not vals or bad:
        raise GridError(f"{key} = {v!r}: expected a non-empty list of {', '.join(allowed)}")
    return tuple(dict.fromkeys(vals))


def load_grid(grid: str | Path) -> Grid:
    """Read and validate a grid: a TOML path, or the name of a shipped grid (``small``)."""
    p = Path(grid)
    if not p.is_file() and (GRIDS / f"{grid}.toml").is_file():
        p = GRIDS / f"{grid}.toml"
    if not p.is_file():
        shipped = ", ".join(sorted(f.stem for f in GRIDS.glob("*.toml")))
        raise GridError(f"grid {grid!r}: not a file nor a shipped grid ({shipped})")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise GridError(f"{p}: not valid TOML: {exc}") from None
    known = {f for f in Grid.__dataclass_fields__}
    unknown = sorted(set(data) - known)
    if unknown:
        raise GridError(f"{p}: {unknown[0]}: unknown key (allowed: {', '.join(sorted(known))})")
    seeds = data.get("seeds", [0])
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        seeds = list(range(seeds))
    if not (isinstance(seeds, list) and seeds and all(isinstance(s, int) and not isinstance(s, bool)
                                                      and s >= 0 for s in seeds)):
        raise GridError(f"seeds = {seeds!r}: expected a count or a non-empty list of integers >= 0")
    setpoints = data.get("setpoints")
    if setpoints is not None and not (isinstance(setpoints, int) and setpoints >= 1):
        raise GridError(f"setpoints = {setpoints!r}: expected an integer >= 1")
    hold = data.get("hold_s")
    if hold is not None and not (isinstance(hold, (int, float)) and hold > 0):
        raise GridError(f"hold_s = {hold!r}: expected a number > 0 s")
    overrides = data.get("overrides", [])
    if not (isinstance(overrides, list) and all(isinstance(o, str) for o in overrides)):
        raise GridError(f"overrides = {overrides!r}: expected a list of \"key=value\" strings")
    optimal = {"seed": OPTIMAL_SEED, "maxiter": 8, "popsize": 6, **data.get("optimal", {})}
    if set(optimal) - {"seed", "maxiter", "popsize"}:
        raise GridError(f"optimal = {optimal!r}: expected the keys seed, maxiter, popsize")
    if optimal["seed"] in seeds:
        raise GridError(f"optimal.seed = {optimal['seed']}: one of the grid's seeds; the optimal "
                        "gains must be tuned on held-out setpoints")
    g = Grid(
        name=str(data.get("name", p.stem)),
        description=str(data.get("description", "")),
        scenario=str(data.get("scenario", "scenarios/paper.toml")),
        delay_ms=_numbers(data, "delay_ms", 0, 10000),
        jitter_ms=_numbers(data, "jitter_ms", 0, 10000, [0]),
        loss=_numbers(data, "loss", 0, 1, [0.0]),
        methods=_strings(data, "methods", METHODS, ("fixed", "zn")),
        seeds=tuple(dict.fromkeys(seeds)),
        topologies=_strings(data, "topologies", TOPOLOGIES, ("slave",)),
        setpoints=setpoints, hold_s=None if hold is None else float(hold),
        overrides=tuple(overrides), policy=str(data.get("policy", "policies/paper-drl.pt")),
        optimal=optimal,
    )
    from cathlab.scenario import load_scenario

    load_scenario(resolve_path(g.scenario, what="scenario"), overrides=g.base_overrides())
    return g


def network_overrides(topology: str, delay_ms: float, jitter_ms: float, loss: float) -> list[str]:
    """The scenario overrides of one cell's network (nothing for a perfect network).

    Example:
        >>> network_overrides("master", 100, 0, 0.0)
        ['network.topology="master"', 'network.master_to_slave.delay_s=0.1', \
'network.slave_to_master.delay_s=0.1']
    """
    if topology == "slave":
        dirs = ("master_to_slave", "slave_to_master", "tuner_to_slave", "slave_to_tuner")
        out = []
    else:
        dirs = ("master_to_slave", "slave_to_master")
        out = ['network.topology="master"']
    for d in dirs:
        if delay_ms:
            out.append(f"network.{d}.delay_s={delay_ms / 1000.0!r}")
        if jitter_ms:
            out.append(f"network.{d}.jitter_s={jitter_ms / 1000.0!r}")
        if loss:
            out.append(f"network.{d}.loss={float(loss)!r}")
    return out


# -- cell keys and CSV rows -------------------------------------------------------------
def norm_key(cell: dict[str, Any]) -> tuple[str, ...]:
    """A cell's identity as CSV strings (floats as ``repr(float)``, the seed as an int)."""
    out = []
    for f in KEY_FIELDS:
        v = cell[f]
        if f in FLOAT_AXES:
            v = repr(float(v))
        elif f == "seed":
            v = str(int(v))
        out.append(str(v))
    return tuple(out)


def sort_key(key: Sequence[str]) -> tuple:
    """Numeric order of a normalised key (transport, topology, method, delay, jitter, loss, seed)."""
    return (key[0], key[1], key[2], float(key[3]), float(key[4]), float(key[5]), int(key[6]))


def cell_name(key: Sequence[str]) -> str:
    """A file-name-safe name of a cell, e.g. ``lockstep-slave-zn-d100-j0-l0-s3``."""
    d, j, p = (f"{float(x):g}" for x in key[3:6])
    return f"{key[0]}-{key[1]}-{key[2]}-d{d}-j{j}-l{p}-s{key[6]}"


def parse_filter(text: str) -> dict[str, str]:
    """``"method=zn,delay_ms=100"`` -> ``{"method": "zn", "delay_ms": "100"}`` (keys checked)."""
    out = {}
    for part in filter(None, (s.strip() for s in text.split(","))):
        if "=" not in part:
            raise GridError(f"cell filter {text!r}: expected key=value[,key=value], e.g. "
                            "method=zn,delay_ms=100")
        k, v = (s.strip() for s in part.split("=", 1))
        if k not in KEY_FIELDS:
            raise GridError(f"cell filter {text!r}: {k!r} is not an axis ({', '.join(KEY_FIELDS)})")
        out[k] = v
    return out


def matches(cell: dict[str, Any], filters: Sequence[dict[str, str]] | None) -> bool:
    """True when ``cell`` matches any filter (no filters: everything matches)."""
    if not filters:
        return True
    for f in filters:
        ok = True
        for k, v in f.items():
            c = cell[k]
            if k in FLOAT_AXES or k == "seed":
                try:
                    ok = math.isclose(float(c), float(v), rel_tol=1e-12, abs_tol=1e-12)
                except ValueError:
                    ok = False
            else:
                ok = str(c) == v
            if not ok:
                break
        if ok:
            return True
    return False


def read_rows(path: Path, fields: Sequence[str]) -> list[dict[str, str]]:
    """The complete, well-formed rows of a CSV written by this module (a half-written last line,
    or a file with another header, yields nothing for those lines)."""
    if not path.is_file():
        return []
    rows = []
    with path.open(newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header != list(fields):
            return []
        for rec in reader:
            if len(rec) != len(fields) or any(x == "" for x in rec):
                continue
            row = dict(zip(fields, rec, strict=True))
            try:
                sort_key(norm_key(row))
                for f in fields[len(KEY_FIELDS):]:
                    float(row[f])
            except (ValueError, KeyError):
                continue
            rows.append(row)
    return rows


def _row_sort(row: dict[str, str]) -> tuple:
    extra = (int(row["setpoint"]),) if "setpoint" in row else ()
    return sort_key(norm_key(row)) + extra


class ResultsStore:
    """``results.csv`` and ``errors.csv`` of one sweep: load, append one cell durably, sort."""

    def __init__(self, out: Path, resume: bool = True) -> None:
        self.results_path = out / "results.csv"
        self.errors_path = out / "errors.csv"
        if not resume:
            self.results_path.unlink(missing_ok=True)
            self.errors_path.unlink(missing_ok=True)
        results = read_rows(self.results_path, RESULT_FIELDS)
        self.done = {norm_key(r): r for r in results}  # later duplicates win; all are equal
        errors = [e for e in read_rows(self.errors_path, ERROR_FIELDS) if norm_key(e) in self.done]
        uniq = {(norm_key(e), e["setpoint"]): e for e in errors}
        self.rewrite(list(self.done.values()), list(uniq.values()))
        self._res = self.results_path.open("a", newline="")
        self._err = self.errors_path.open("a", newline="")
        self._wres = csv.DictWriter(self._res, fieldnames=list(RESULT_FIELDS), lineterminator="\n")
        self._werr = csv.DictWriter(self._err, fieldnames=list(ERROR_FIELDS), lineterminator="\n")

    def rewrite(self, results: list[dict], errors: list[dict]) -> None:
        """Rewrite both files atomically, sorted by cell key (and setpoint)."""
        write_csv_atomic(self.results_path, RESULT_FIELDS, sorted(results, key=_row_sort))
        write_csv_atomic(self.errors_path, ERROR_FIELDS, sorted(errors, key=_row_sort))

    def append(self, row: dict[str, Any], errors: Iterable[dict[str, Any]]) -> None:
        """Add one finished cell: its error rows, then its results row, each flushed + fsynced."""
        for e in errors:
            self._werr.writerow({k: fmt_field(e[k]) for k in ERROR_FIELDS})
        self._err.flush()
        os.fsync(self._err.fileno())
        self._wres.writerow({k: fmt_field(row[k]) for k in RESULT_FIELDS})
        self._res.flush()
        os.fsync(self._res.fileno())
        self.done[norm_key({k: fmt_field(row[k]) for k in KEY_FIELDS})] = row

    def finish(self) -> None:
        """Close the files and rewrite them sorted."""
        self._res.close()
        self._err.close()
        self.rewrite(read_rows(self.results_path, RESULT_FIELDS),
                     read_rows(self.errors_path, ERROR_FIELDS))


def rows_of(cell: dict[str, Any], r: dict[str, Any]) -> tuple[dict, list[dict]]:
    """The results row and the per-setpoint rows of a finished cell."""
    row = {**{k: cell[k] for k in KEY_FIELDS}, **{k: r[k] for k in METRIC_FIELDS if k in r}}
    for f in FLOAT_AXES:
        row[f] = float(row[f])
    row["unstable"] = bool(r["max_error_mm"] > UNSTABLE_MM)
    row.setdefault("gain_rejects", 0)
    errors = [{**{k: row[k] for k in KEY_FIELDS}, "setpoint": i, "setpoint_mm": float(sp),
               "final_error_mm": float(fe)}
              for i, (sp, fe) in enumerate(zip(r.get("setpoints_mm", []), r.get("final_errors", []),
                                               strict=True))]
    return row, errors


# -- transports -------------------------------------------------------------------------
def require_ray() -> Any:
    """The ``ray`` module, or a RuntimeError that says how to get it."""
    try:
        import ray
    except ImportError:
        raise RuntimeError("--ray needs Ray, which is not installed: pip install ray "
                           "(or leave out --ray to use a local process pool)") from None
    return ray


def run_here(task: RunTask) -> dict:
    """One cell in a local worker, its result naming the node that ran it."""
    r = run_task(task)
    r["node"] = f"local:{socket.gethostname()}"
    return r


def run_on_ray_node(task: RunTask) -> dict:
    """One cell in a Ray worker, its result naming the node (IP and id) that ran it."""
    import ray

    init_worker()
    r = run_task(task)
    r["node"] = f"ray:{ray.util.get_node_ip_address()}:{ray.get_runtime_context().get_node_id()[:12]}"
    return r


def ray_map(address: str, tasks: list[RunTask], nodes: list[str] | None = None) -> Iterator[dict]:
    """Run ``tasks`` on a Ray cluster at ``address`` (``local``: start one here), spread over
    its nodes; ``nodes`` (if given) gets the cluster's alive nodes as ``ip:id``."""
    ray = require_ray()
    # The cluster's workers must import this checkout (same venv / an editable install).
    ray.init(address=None if address == "local" else address, ignore_reinit_error=True,
             log_to_driver=False)
    try:
        if nodes is not None:
            nodes += [f"{n['NodeManagerAddress']}:{n['NodeID'][:12]}" for n in ray.nodes() if n["Alive"]]
        remote = ray.remote(run_on_ray_node).options(scheduling_strategy="SPREAD")
        pending = [remote.remote(t) for t in tasks]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        if address != "local":
            ray.shutdown()  # disconnect this driver; the cluster stays up


def run_zenoh_cell(scenario: Path, overrides: list[str], method: MethodSpec, seed: int,
                   record: Path | None = None) -> dict[str, Any]:
    """One cell through real processes (router, slave, tuner, master over Zenoh, real time)."""
    from cathlab.demo import run_demo
    from cathlab.scenario import load_scenario

    sets = [f"seed={seed}", *overrides, *method.overrides()]
    scen = load_scenario(scenario, overrides=sets)  # validate before starting processes
    tuner = "fixed" if method.name in ("zn", "optimal") else method.name
    with tempfile.TemporaryDirectory(prefix="cathlab-sweep-") as tmp:
        res = run_demo(str(scenario), overrides=sets, net_args=[], tuner=tuner,
                       duration=scen.duration(), workdir=Path(tmp), live=False, record=record)
        master, slave = res.get("master") or {}, res.get("slave") or {}
        if "final_error_mm" not in master:
            logs = {c: (Path(tmp) / f"{c}.err").read_text()[-1500:]
                    for c in ("router", "slave", "tuner", "master") if (Path(tmp) / f"{c}.err").is_file()}
            detail = "; ".join(f"{k}: {v.strip()}" for k, v in logs.items() if v.strip())
            raise RuntimeError(f"zenoh cell (method {method.name}, seed {seed}) did not complete: "
                               f"{detail or 'no output'}")
    fe = master["final_error_mm"]
    return {"n": int(master["n_setpoints"]), "final_mean_mm": float(fe["mean"]),
            "final_std_mm": float(fe["std"]), "final_max_mm": float(fe["max"]),
            "rms_mm": float(master["rms_error_mm"]), "iae_mm_s": float(master["iae_mm_s"]),
            "max_error_mm": float(master["max_error_mm"]),
            "gain_rejects": int(slave.get("gains_rejected", slave.get("rejects", 0)) or 0)}


# -- the sweep ---------------------------------------------------------------------------
def sweep(grid: str | Path | Grid, out: Path, jobs: int = 2, ray: str | None = None,
          transport: str = "lockstep", resume: bool = True, progress: bool = True, *,
          only: Sequence[str] | None = None, record_cells: Sequence[str] | None = None,
          say: Any = print) -> Path:
    """Run the grid's cells not yet in ``OUT/results.csv``; write the CSVs and plots; return
    the path of ``results.csv``. ``only`` / ``record_cells``: filters ``"key=value,..."`` (any
    matching filter selects a cell) of the cells to run / to record to ``OUT/recordings``."""
    from tqdm.auto import tqdm

    from cathlab.scenario import load_scenario

    if transport not in TRANSPORTS:
        raise GridError(f"transport {transport!r}: expected one of {', '.join(TRANSPORTS)}")
    if ray is not None and transport != "lockstep":
        raise GridError("--ray runs lockstep cells only (zenoh cells run here, in real time)")
    if ray is not None:
        require_ray()
    g = grid if isinstance(grid, Grid) else load_grid(grid)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    only_f = [parse_filter(s) for s in only or ()]
    rec_f = [parse_filter(s) for s in record_cells or ()]
    scen_path = resolve_path(g.scenario, what="scenario")
    base_ov = g.base_overrides()
    base = load_scenario(scen_path, overrides=base_ov)
    t0 = time.perf_counter()
    cpu0 = os.times()
    prep = prepare_methods(base, g.methods, policy=Path(g.policy),
                           optimal_seed=int(g.optimal["seed"]),
                           optimal_maxiter=int(g.optimal["maxiter"]),
                           optimal_popsize=int(g.optimal["popsize"]), workers=max(1, jobs), say=say)
    notes = list(prep.notes)
    cells = [c for c in g.cells(transport) if c["method"] in prep.methods and matches(c, only_f)]
    if transport == "zenoh":
        skipped = [c for c in cells if c["topology"] != "slave" or c["method"] not in ZENOH_METHODS]
        if skipped:
            why = {f"{c['topology']}/{c['method']}" for c in skipped}
            note = (f"zenoh: skipped {len(skipped)} cell(s) ({', '.join(sorted(why))}): only topology "
                    f"'slave' and methods {', '.join(ZENOH_METHODS)} run over Zenoh")
            notes.append(note)
            say(f"note: {note}")
        cells = [c for c in cells if c not in skipped]
    store = ResultsStore(out, resume=resume)
    todo = [c for c in cells if norm_key(c) not in store.done]
    if rec_f:
        (out / "recordings").mkdir(exist_ok=True)

    def record_path(c: dict) -> Path | None:
        return out / "recordings" / f"{cell_name(norm_key(c))}.rrd" if matches(c, rec_f) and rec_f else None

    by_key = {norm_key(c): c for c in todo}
    ran_on: dict[str, str] = {}    # cell name -> the node that ran it
    ray_nodes: list[str] = []
    bar = tqdm(total=len(todo), desc=f"sweep {g.name}", unit="cell", disable=not progress)
    try:
        if transport == "zenoh":
            for c in todo:
                r = run_zenoh_cell(scen_path, [*base_ov, *network_overrides(
                    c["topology"], c["delay_ms"], c["jitter_ms"], c["loss"])],
                    prep.methods[c["method"]], int(c["seed"]), record=record_path(c))
                row, _ = rows_of(c, r)
                store.append(row, [])
                ran_on[cell_name(norm_key(c))] = f"local:{socket.gethostname()}"
                bar.update(1)
        else:
            tasks = [RunTask(str(scen_path), tuple(base_ov + network_overrides(
                c["topology"], c["delay_ms"], c["jitter_ms"], c["loss"])), prep.methods[c["method"]],
                seed=int(c["seed"]), key=norm_key(c),
                record=str(record_path(c)) if record_path(c) else None) for c in todo]
            results = ray_map(ray, tasks, ray_nodes) if ray is not None else map_tasks(run_here, tasks, jobs)
            for r in results:
                row, errors = rows_of(by_key[tuple(r["key"])], r)
                store.append(row, errors)
                ran_on[cell_name(norm_key(by_key[tuple(r["key"])]))] = r.get("node", "?")
                bar.update(1)
    finally:
        bar.close()
        store.finish()
    wall = time.perf_counter() - t0
    cpu1 = os.times()
    cpu = (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system) + \
        (cpu1.children_user - cpu0.children_user) + (cpu1.children_system - cpu0.children_system)
    rows = read_rows(store.results_path, RESULT_FIELDS)
    plots = plot_error_vs_delay(rows, out)
    meta = {"kind": "sweep", "grid": asdict(g), "transport": transport, "jobs": jobs, "ray": ray,
            "only": list(only or ()), "record_cells": list(record_cells or ()),
            "methods_run": [m for m in g.methods if m in prep.methods],
            "methods": {m: asdict(s) for m, s in prep.methods.items()}, "tuned": prep.details,
            "notes": notes, "cells_run": len(todo), "cells_skipped_done": len(cells) - len(todo),
            "nodes": dict(sorted(ran_on.items())), "ray_nodes": ray_nodes,
            "wall_s": wall, "cpu_s": cpu, "plots": [p.name for p in plots], "versions": versions()}
    write_json_atomic(out / "meta.json", meta)
    say(f"sweep {g.name}: {len(todo)} cell(s) run, {len(cells) - len(todo)} already done; "
        f"wall {wall:.1f} s, cpu {cpu:.1f} s; {store.results_path}")
    return store.results_path


#: How the sweep's intervals are made (said on every plot and in the report).
CI_METHOD = "95 % percentile bootstrap CI over seeds (never below zero for an error)"


def condition_means(rows: list[dict[str, str]]) -> dict[tuple, dict[str, Any]]:
    """Per (transport, topology, method, delay, jitter, loss): the per-seed mean final errors,
    their mean and its 95 % percentile bootstrap CI over seeds (:data:`CI_METHOD`: resampled
    means of non-negative errors stay within the data, so the interval never goes below zero,
    as a t-interval of a skewed error does), and the unstable count."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        k = norm_key(r)
        groups.setdefault(k[:6], []).append(r)
    out = {}
    for k, rs in groups.items():
        rs = sorted(rs, key=lambda r: int(r["seed"]))
        vals = [float(r["final_mean_mm"]) for r in rs]
        m = float(np.mean(vals))
        lo, hi = bootstrap_mean_ci(vals, seed=0)
        out[k] = {"seeds": [int(r["seed"]) for r in rs], "values": vals, "mean": m, "lo": lo,
                  "hi": hi, "unstable": sum(int(r["unstable"]) for r in rs), "n": len(rs)}
    return out


def _shared_limits(cond: dict[tuple, dict[str, Any]]) -> tuple[bool, tuple[float, float]]:
    """One y scale for every topology's figure (log when the means span > 100x), so the two
    topologies can be compared by eye."""
    allv = [v for d in cond.values() for v in (d["mean"], d["lo"], d["hi"]) if v > 0]
    if not allv:
        return False, (0.0, 1.0)
    lo, hi = min(allv), max(allv)
    logy = max(d["mean"] for d in cond.values()) / max(min(d["mean"] for d in cond.values()
                                                          if d["mean"] > 0), 1e-300) > 100
    if logy:
        return True, (lo / 1.5, hi * 1.5)
    return False, (0.0, hi * 1.08)


def plot_error_vs_delay(rows: list[dict[str, str]], out: Path) -> list[Path]:
    """``error_vs_delay_<topology>.png``: mean final error vs delay per method (one panel per
    jitter x loss), with :data:`CI_METHOD` intervals; hollow markers where most seeds went
    unstable. Every topology's figure has the same y scale and limits."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cond = condition_means(rows)
    logy, ylim = _shared_limits(cond)
    delays = sorted({float(k[3]) for k in cond})
    pad = 0.04 * (delays[-1] - delays[0] or 1.0) if delays else 1.0
    n_min = min((d["n"] for d in cond.values()), default=0)
    paths = []
    for topo in sorted({k[1] for k in cond}, key=lambda t: TOPOLOGIES.index(t) if t in TOPOLOGIES else 9):
        keys = [k for k in cond if k[1] == topo]
        panels = sorted({(float(k[4]), float(k[5])) for k in keys})
        fig, axes = plt.subplots(1, len(panels), figsize=(6.5 * len(panels), 4.5), squeeze=False)
        series = sorted({(k[0], k[2]) for k in keys},
                        key=lambda s: (s[0], METHODS.index(s[1]) if s[1] in METHODS else 9))
        for ax, (jit, loss) in zip(axes[0], panels, strict=True):
            for i, (tr, m) in enumerate(series):
                ks = sorted((k for k in keys if k[0] == tr and k[2] == m and float(k[4]) == jit
                             and float(k[5]) == loss), key=lambda k: float(k[3]))
                if not ks:
                    continue
                x = np.array([float(k[3]) for k in ks])
                y = np.array([cond[k]["mean"] for k in ks])
                lo = np.array([cond[k]["lo"] for k in ks])
                hi = np.array([cond[k]["hi"] for k in ks])
                color = f"C{METHODS.index(m) if m in METHODS else i}"
                label = m if tr == "lockstep" else f"{m} ({tr})"
                ax.errorbar(x, y, yerr=[y - lo, hi - y], fmt="-" if tr == "lockstep" else ":",
                            color=color, capsize=3, label=label)
                bad = np.array([cond[k]["unstable"] * 2 > cond[k]["n"] for k in ks])
                ax.plot(x[~bad], y[~bad], "o", color=color, ms=5)
                ax.plot(x[bad], y[bad], "o", mfc="none", color=color, ms=7)
            if logy:
                ax.set_yscale("log")
            ax.set_ylim(*ylim)
            if delays:
                ax.set_xlim(delays[0] - pad, delays[-1] + pad)
            ax.set_xlabel("one-way delay (ms)")
            ax.set_ylabel("mean final error (mm)")
            ax.set_title(f"topology {topo}: jitter {jit:g} ms, loss {loss:g}")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
        import textwrap

        few = (f" Only {n_min} seed(s) per point: the CI is indicative (fewer than "
               f"{MIN_CI_GROUPS})." if n_min < MIN_CI_GROUPS else "")
        text = (f"Final error vs delay: mean over seeds; bars: {CI_METHOD}.{few} Hollow: most "
                f"seeds unstable (max error > {UNSTABLE_MM:g} mm). Same y scale for every topology.")
        fig.suptitle(textwrap.fill(text, width=int(95 * len(panels))), fontsize=8)
        fig.tight_layout()
        p = out / f"error_vs_delay_{topo}.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    return paths


if __name__ == "__main__":  # ``python -m experiments.sweep``: a shim onto the command line
    from cathlab.cli import main as cathlab_main

    sys.exit(cathlab_main(["sweep", *sys.argv[1:]]))
