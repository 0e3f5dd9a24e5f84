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

The run machinery (methods, one run in a worker, the pool, atomic files) is in
:mod:`experiments.runs`, shared with the sweep, the benchmark and the transfer measurement.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from experiments.runs import (  # the run machinery's names are the reproduction's too (__all__)
    DEFAULT_POLICY,
    DEFAULT_SCENARIO,
    METHODS,
    OPTIMAL_SEED,
    ROOT,
    MethodSpec,
    Prepared,
    RunTask,
    drl_unavailable,
    fmt,
    fmt_field,
    gain_overrides,
    init_worker,
    map_tasks,
    prepare_methods,
    resolve_path,
    result_metrics,
    run_task,
    versions,
    write_csv_atomic,
    write_json_atomic,
)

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


__all__ = ["DEFAULT_POLICY", "DEFAULT_SCENARIO", "ERROR_FIELDS", "LABELS", "METHODS",
           "OPTIMAL_SEED", "PAPER", "PAPER_DRL_FIG5A", "RESULT_FIELDS", "ROOT", "TRAINING_FIELDS",
           "MethodSpec", "Prepared", "RunTask", "drl_unavailable", "fig5", "fmt", "fmt_field",
           "gain_overrides", "init_worker", "map_tasks", "pooled", "prepare_methods",
           "reproduce", "resolve_path", "result_metrics", "run_task", "table_md",
           "training_rows", "training_rows_from", "versions", "write_csv_atomic",
           "write_json_atomic"]


if __name__ == "__main__":  # ``python -m experiments.reproduce``: a shim onto the command line
    from cathlab.cli import main as cathlab_main

    sys.exit(cathlab_main(["reproduce", *sys.argv[1:]]))
