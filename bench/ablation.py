"""Ablation of the adaptive DRL-PID: the adaptive preset, the paper's agent, and the adaptive
preset with each of its pieces switched back to the paper's, trained with the same seeds and
budget and scored on the same held-out conditions, in one run.

Each variant is trained on ``scenarios/adaptive.toml`` (domain randomisation on) for
``--episodes`` episodes of the scenario's 50 steps, one run per seed, then evaluated like the benchmark (the
runs' final error after the warm-up windows, evaluation seeds disjoint from training) on
``--conditions``. The table gives, per variant, the IQM over seeds x conditions of the
ZN-normalised score (ZN's error / the variant's: > 1 beats ZN), with a stratified-bootstrap
95 % CI, and the unstable runs. The ratio line compares the adaptive preset with the paper's.

    python bench/ablation.py [--episodes 300] [--seeds 3] [--workers 2]
                             [--conditions nominal,mass_x2,tau_x2,loop_50] [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: variant -> changes to the adaptive preset (the paper's value of one piece at a time)
VARIANTS = {
    "adaptive": {},
    "- features": {"features": "paper"},
    "- grid actions": {"actions": "paper"},
    "- log reward": {"reward": "paper"},
    "- n-step": {"n_step": 1},
    "- double DQN": {"double_dqn": False},
    "- dueling": {"dueling": False},
    "- shield": {"shield": False},
    "- short discount": {"gamma": 0.85},
    "paper agent": None,
}


def train_and_score(job: tuple) -> dict:
    name, changes, seed, episodes, conditions, setpoints = job
    import torch

    from cathlab.lockstep import run_lockstep
    from cathlab.scenario import load_scenario
    from cathlab.training import from_scenario, train
    from cathlab.tuners import TunedGains
    from experiments.conditions import condition
    from tuner.drl import DrlTuner, Policy
    from tuner.drl.config import PRESETS

    torch.set_num_threads(1)
    base = load_scenario(ROOT / "scenarios" / "adaptive.toml")
    cfg0 = PRESETS["paper"] if changes is None else replace(PRESETS["adaptive"], **changes)
    cfg, kw = from_scenario(base, cfg0)
    t0 = time.perf_counter()
    agent, _ = train(cfg, kw, seed=seed, episodes=episodes, progress=False)
    wall = time.perf_counter() - t0
    policy = Policy.from_agent(agent)
    scores, unstable = [], 0
    from cathlab.autotune import autotune_zn

    for c in conditions:
        s = condition(base, c)
        s = s.edit(setpoints={**s.setpoints, "count": setpoints})
        zn_g = autotune_zn(s).gains
        es = 30_000 + seed
        zn = run_lockstep(s, tuner=TunedGains("zn", {"axial": zn_g, "rotation": s.controller.rotation}),
                          seed=es, trace=False).metrics.final_errors_mm()[20:].mean()
        r = run_lockstep(s, tuner=DrlTuner(policy), seed=es, trace=False)
        unstable += int(r.metrics.max_error_mm > 2.0)
        scores.append(float(zn / max(r.metrics.final_errors_mm()[20:].mean(), 1e-12)))
    return {"variant": name, "seed": seed, "scores": scores, "unstable": unstable, "wall_s": wall}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--conditions", default="nominal,mass_x2,tau_x2,loop_50")
    ap.add_argument("--setpoints", type=int, default=40)
    ap.add_argument("--quick", action="store_true", help="2 episodes, 1 seed, 1 condition")
    args = ap.parse_args()
    if args.quick:
        args.episodes, args.seeds, args.conditions, args.setpoints = 2, 1, "nominal", 24
    conds = tuple(args.conditions.split(","))
    from experiments.bench_report import iqm_ci
    from experiments.reproduce import map_tasks

    jobs = [(name, ch, seed, args.episodes, conds, args.setpoints)
            for name, ch in VARIANTS.items() for seed in range(args.seeds)]
    rows = list(map_tasks(train_and_score, jobs, args.workers))
    print(f"ablation: {args.episodes} episodes of 50 steps, {args.seeds} seed(s), conditions "
          f"{', '.join(conds)}; score = ZN's error / the variant's (> 1 beats ZN)")
    print(f"{'variant':18s} {'IQM [95% CI]':>26s}  unstable  train wall/run")
    iqms = {}
    for name in VARIANTS:
        rs = [r for r in rows if r["variant"] == name]
        m = np.array([r["scores"] for r in rs])
        point, lo, hi = iqm_ci(m)
        iqms[name] = point
        print(f"{name:18s} {point:8.3f} [{lo:7.3f}, {hi:7.3f}]  {sum(r['unstable'] for r in rs):8d}"
              f"  {np.mean([r['wall_s'] for r in rs]):8.0f} s")
    print(f"ratio adaptive/paper agent (IQM score) {iqms['adaptive'] / max(iqms['paper agent'], 1e-12):.2f}")


if __name__ == "__main__":
    main()
