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
import os
import socket
import sys
import tempfile
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from experiments.grid import (  # the grid's names are the sweep's too (__all__)
    ERROR_FIELDS,
    FLOAT_AXES,
    GRIDS,
    KEY_FIELDS,
    METRIC_FIELDS,
    RESULT_FIELDS,
    TOPOLOGIES,
    TRANSPORTS,
    ZENOH_METHODS,
    Grid,
    GridError,
    cell_name,
    load_grid,
    matches,
    network_overrides,
    norm_key,
    parse_filter,
    sort_key,
)
from experiments.reproduce import (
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
from experiments.stats import UNSTABLE_MM
from experiments.sweep_plot import CI_METHOD, condition_means, plot_error_vs_delay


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


__all__ = ["CI_METHOD", "ERROR_FIELDS", "FLOAT_AXES", "GRIDS", "KEY_FIELDS", "METRIC_FIELDS",
           "RESULT_FIELDS", "TOPOLOGIES", "TRANSPORTS", "ZENOH_METHODS", "Grid", "GridError",
           "ResultsStore", "cell_name", "condition_means", "load_grid", "matches",
           "network_overrides", "norm_key", "parse_filter", "plot_error_vs_delay", "read_rows",
           "run_zenoh_cell", "sort_key", "sweep"]


if __name__ == "__main__":  # ``python -m experiments.sweep``: a shim onto the command line
    from cathlab.cli import main as cathlab_main

    sys.exit(cathlab_main(["sweep", *sys.argv[1:]]))
