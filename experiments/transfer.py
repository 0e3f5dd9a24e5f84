"""Episodic policy transfer, measured: how many episodes a trained policy needs on a new plant
to reach re-autotuned Ziegler-Nichols there, against training from scratch; and the live
``--online`` tuner on the same plant.

For each training seed and each new condition (a plant outside the training ranges):

* ``transfer``: the trained policy's weights, fine-tuned on the new plant one episode at a time
  (:func:`cathlab.training.train` with ``agent=``: fresh optimiser and replay, exploration at
  its final rate, learning from the first minibatch on);
* ``scratch``: a new agent of the same config trained on the new plant;
* after every episode the greedy policy is evaluated on held-out setpoints (the benchmark's
  scoring: windows after the warm-up); "episodes to ZN" is the first episode whose evaluation
  error is at most ZN's on that plant (``>K`` if it never is within the budget);
* ``online``: the trained policy deployed as ``cathlab tuner --online`` would run it (learning
  from live transitions) for one long run on the new plant, its error over the last windows.

Example:
    >>> NEW_PLANTS
    ('mass_x4', 'tau_x3')
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from experiments.store import CsvStore

#: New plants, outside the adaptive scenario's training ranges (mass x0.5-2, lag x1-2).
NEW_PLANTS = ("mass_x4", "tau_x3")
FIELDS = ("condition", "train_seed", "mode", "episodes_to_zn", "budget", "zn_mm", "final_mm",
          "curve")


def new_plant(base: Any, name: str) -> Any:
    """``base`` (without its training ranges) on a plant of :data:`NEW_PLANTS`."""
    s = replace(base, train=None)
    a = s.plant.axial
    if name == "mass_x4":
        return s.edit(plant=replace(s.plant, axial=replace(a, mass=a.mass * 4.0)))
    if name == "tau_x3":
        return s.edit(plant=replace(s.plant, axial=replace(a, motor_tau=a.motor_tau * 3.0)))
    raise ValueError(f"new plant {name!r}: expected one of {', '.join(NEW_PLANTS)}")


@dataclass(frozen=True)
class TransferJob:
    base: dict
    condition: str
    train_seed: int
    policy: str
    mode: str            # transfer | scratch | online
    budget: int          # episodes
    eval_setpoints: int = 40
    warmup: int = 20
    eval_seed: int = 20_001
    #: ZN's error on the new plant, when the caller has it (:func:`transfer` tunes once per
    #: plant, not once per curve); ``None``: re-autotuned here
    zn_mm: float | None = None


def _eval_error(policy: Any, s: Any, job: TransferJob) -> float:
    from cathlab.lockstep import run_lockstep
    from tuner.drl import DrlTuner

    ev = s.edit(setpoints={**s.setpoints, "count": job.eval_setpoints})
    r = run_lockstep(ev, tuner=DrlTuner(policy), seed=job.eval_seed, trace=False)
    fe = r.metrics.final_errors_mm()[job.warmup:]
    return float(np.mean(fe)) if r.metrics.max_error_mm < 2.0 else math.inf


def _zn_error(s: Any, job: TransferJob) -> float:
    from cathlab.autotune import autotune_zn
    from cathlab.lockstep import run_lockstep
    from cathlab.tuners import TunedGains

    g = autotune_zn(s).gains
    ev = s.edit(setpoints={**s.setpoints, "count": job.eval_setpoints})
    r = run_lockstep(ev, tuner=TunedGains("zn", {"axial": g, "rotation": s.controller.rotation}),
                     seed=job.eval_seed, trace=False)
    return float(np.mean(r.metrics.final_errors_mm()[job.warmup:]))


def run_job(job: TransferJob) -> dict[str, Any]:
    """One (condition, seed, mode) curve."""
    import torch

    from cathlab.scenario import load_scenario_data
    from cathlab.training import fine_tune_agent, from_scenario, train
    from tuner.drl import Policy, load_policy

    torch.set_num_threads(1)
    s = new_plant(load_scenario_data(job.base), job.condition)
    zn = _zn_error(s, job) if job.zn_mm is None else job.zn_mm
    trained = load_policy(job.policy)
    cfg, kw = from_scenario(s, trained.config)
    curve: list[float] = []
    if job.mode == "online":
        from cathlab.lockstep import run_lockstep
        from tuner.drl import DrlTuner

        ev = s.edit(setpoints={**s.setpoints, "count": job.budget * s.setpoints.get("count", 100)})
        r = run_lockstep(ev, tuner=DrlTuner(trained, online=True), seed=job.eval_seed,
                         trace=False)
        fe = r.metrics.final_errors_mm()
        per = s.setpoints.get("count", 100)
        curve = [float(np.mean(fe[i * per + job.warmup:(i + 1) * per]))
                 for i in range(job.budget)]
    else:
        agent = None
        if job.mode == "transfer":  # what cathlab train --init does
            agent = fine_tune_agent(trained, cfg, seed=job.train_seed)
        cfg1 = replace(cfg, episodes=1)
        for ep in range(job.budget):
            agent, _ = train(cfg1, kw, seed=job.train_seed + 1000 * (ep + 1), progress=False,
                             agent=agent)
            curve.append(_eval_error(Policy.from_agent(agent), s, job))
    hit = next((i + 1 for i, e in enumerate(curve) if e <= zn), None)
    return {"condition": job.condition, "train_seed": job.train_seed, "mode": job.mode,
            "episodes_to_zn": hit if hit is not None else -1, "budget": job.budget,
            "zn_mm": zn, "final_mm": curve[-1] if curve else math.nan,
            "curve": " ".join(f"{e:.3g}" for e in curve)}


def transfer(base: Any, policies: list[tuple[int, str]], out: Path, *, budget: int = 20,
             jobs: int = 2, conditions: tuple[str, ...] = NEW_PLANTS,
             say: Callable[[str], None] = print) -> Path:
    """All curves into ``out/transfer.csv`` (resumable) and the table ``out/transfer.md``."""
    from experiments.benchmark import map_jobs

    store = CsvStore(Path(out) / "transfer.csv", FIELDS, key=("condition", "train_seed", "mode"))
    data = base.to_data(resolved=True)
    todo = [TransferJob(data, c, seed, path, mode, budget)
            for c in conditions for seed, path in policies
            for mode in ("transfer", "scratch", "online")
            if (c, str(seed), mode) not in store.done]
    # ZN re-autotuned once per new plant (the same for every seed and mode), not once per curve
    zn = {c: _zn_error(new_plant(base, c), todo[0]) for c in {j.condition for j in todo}}
    todo = [replace(j, zn_mm=zn[j.condition]) for j in todo]
    say(f"transfer: {len(todo)} curve(s) to do")
    for row in map_jobs(run_job, todo, jobs):
        store.append(row)
        say(f"  {row['condition']} seed {row['train_seed']} {row['mode']}: episodes to ZN "
            f"{row['episodes_to_zn'] if row['episodes_to_zn'] > 0 else '>' + str(row['budget'])}")
    store.finish()
    return write_table(store.read(), Path(out) / "transfer.md")


def write_table(rows: list[dict[str, str]], path: Path) -> Path:
    """Episodes to reach ZN per condition and mode, over training seeds."""
    from tuner.files import atomic_write

    lines = ["| new plant | mode | episodes to reach ZN, per training seed | median | final error "
             "(mm), median | ZN (mm) |", "|---|---|---|---|---|---|"]
    for c in sorted({r["condition"] for r in rows}):
        for mode in ("transfer", "scratch", "online"):
            rs = sorted((r for r in rows if r["condition"] == c and r["mode"] == mode),
                        key=lambda r: int(r["train_seed"]))
            if not rs:
                continue
            eps = [int(r["episodes_to_zn"]) for r in rs]
            shown = [str(e) if e > 0 else f">{r['budget']}" for e, r in zip(eps, rs, strict=True)]
            big = [e if e > 0 else int(r["budget"]) + 1 for e, r in zip(eps, rs, strict=True)]
            med = float(np.median(big))
            med_s = f"{med:g}" if med <= int(rs[0]["budget"]) else f">{rs[0]['budget']}"
            finals = float(np.median([float(r["final_mm"]) for r in rs]))
            lines.append(f"| {c} | {mode} | {', '.join(shown)} | {med_s} | {finals:.4f} | "
                         f"{float(rs[0]['zn_mm']):.4f} |")
    with atomic_write(path) as fh:
        fh.write("\n".join(lines) + "\n")
    return path


def run_transfer(*, scenario: str = "adaptive", policies: Path | None = None,
                 out: Path = Path("results/transfer"), budget: int = 20, jobs: int = 2,
                 conditions: tuple[str, ...] = NEW_PLANTS,
                 say: Callable[[str], None] = print) -> Path:
    """``cathlab transfer``: every ``adaptive-s<k>.pt`` of ``policies`` (default
    ``policies/<scenario name>``) on each new plant; returns the path of ``transfer.md``.
    Raises ``ValueError`` naming a bad condition, budget or an empty policy folder."""
    from cathlab.scenario import load_scenario, resolve_scenario
    from experiments.benchmark import find_policies

    bad = [c for c in conditions if c not in NEW_PLANTS]
    if bad:
        raise ValueError(f"--conditions {bad[0]!r}: expected a subset of {', '.join(NEW_PLANTS)}")
    if not 1 <= budget <= 1000:
        raise ValueError(f"--budget {budget}: expected an integer in [1, 1000] episodes")
    base = load_scenario(resolve_scenario(scenario))
    folder = Path("policies") / base.name if policies is None else Path(policies)
    found = find_policies(folder, "adaptive")
    if not found:
        raise ValueError(f"--policies {str(folder)!r}: no adaptive-s<k>.pt policy files there "
                         f"(make them with cathlab train {base.name} --agent adaptive)")
    say(f"transfer: {len(found)} policy file(s) in {folder}, new plants {', '.join(conditions)}, "
        f"{budget} episodes each")
    return transfer(base, found, Path(out), budget=budget, jobs=jobs, conditions=tuple(conditions),
                    say=say)


__all__ = ["NEW_PLANTS", "new_plant", "run_job", "run_transfer", "transfer", "write_table"]

