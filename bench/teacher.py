"""The DQN teacher's cost (tuner/drl/teacher.py): its wall time against the same number of
plain env steps, measured in the same run.

The teacher takes env steps (probing every grid set on a draw, then one demonstration episode)
and gradient steps (the pre-training). Its env steps are counted in the budget; this bench says
what the rest costs: ``ratio = teacher wall time / wall time of as many random env steps on the
same env``. 1.0 would mean the probes, demonstrations and pre-training cost no more than the
env steps themselves. Goal: <= 1.5 with the preset's 1,000 pre-training steps.

    python bench/teacher.py [--draws 2] [--probe-steps 8] [--pretrain-steps 1000]
                            [--dagger-rounds 0] [--twin-steps 0] [--quick]

``--dagger-rounds 2`` measures the ``adaptive-dagger`` preset's teacher (its roll-ins are env
steps too, and each round adds the pre-training steps once more). ``--twin-steps 20`` measures
the ``adaptive-robust`` preset's teacher (its 6 best sets per draw also held 20 windows on the
draw's frictionless twin: env steps only).

Figures quoted in the README: one run, 2 draws.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def measure(draws: int, probe_steps: int, pretrain_steps: int, seed: int = 0,
            dagger_rounds: int = 0, twin_steps: int = 0) -> dict:
    """Wall times of the teacher and of as many random env steps, and the ratio."""
    import torch

    from bench.sample_efficiency import random_steps_s
    from cathlab.scenario import load_scenario, resolve_scenario
    from cathlab.training import from_scenario, make_env
    from tuner.drl.agent import DqnAgent
    from tuner.drl.config import PRESETS
    from tuner.drl.spec import EnvSpec
    from tuner.drl.teacher import teach

    cfg, kw = from_scenario(load_scenario(resolve_scenario("adaptive")), PRESETS["adaptive-teacher"])
    cfg = replace(cfg, teacher_draws=draws, teacher_probe_steps=probe_steps,
                  pretrain_steps=pretrain_steps, teacher_dagger_rounds=dagger_rounds,
                  teacher_twin_steps=twin_steps)
    env = make_env(cfg, kw)
    threads = torch.get_num_threads()
    torch.set_num_threads(cfg.torch_threads)
    try:
        agent = DqnAgent(cfg, EnvSpec.from_env(env), seed=seed)
        t0 = time.perf_counter()
        info = teach(agent, env, seed=seed)
        t_teacher = time.perf_counter() - t0
        t0 = time.perf_counter()
        if pretrain_steps:  # the pre-training alone, once more
            agent.pretrain(pretrain_steps)
        t_pretrain = time.perf_counter() - t0
    finally:
        torch.set_num_threads(threads)
    n = info["env_steps"]
    t_raw = random_steps_s(env, n, seed=seed)
    env.close()
    return {"env_steps": n, "teacher_s": t_teacher, "raw_s": t_raw, "pretrain_s": t_pretrain,
            "ratio": t_teacher / t_raw}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench/teacher.py", description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=2)
    ap.add_argument("--probe-steps", type=int, default=8)
    ap.add_argument("--pretrain-steps", type=int, default=1000)
    ap.add_argument("--dagger-rounds", type=int, default=0,
                    help="DAgger rounds after pre-training (the adaptive-dagger preset: 2)")
    ap.add_argument("--twin-steps", type=int, default=0,
                    help="windows the best sets are also held on each draw's frictionless twin "
                    "(the adaptive-robust preset: 20)")
    ap.add_argument("--quick", action="store_true", help="tiny smoke run: 1 draw, 1-window "
                    "probes, 20 pre-training steps")
    args = ap.parse_args(argv)
    if args.quick:
        args.draws, args.probe_steps, args.pretrain_steps = 1, 1, 20
    for name in ("draws", "probe_steps"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} {getattr(args, name)}: expected an integer >= 1")
    for name in ("pretrain_steps", "dagger_rounds", "twin_steps"):
        if getattr(args, name) < 0:
            ap.error(f"--{name.replace('_', '-')} {getattr(args, name)}: expected an integer >= 0")
    r = measure(args.draws, args.probe_steps, args.pretrain_steps,
                dagger_rounds=args.dagger_rounds, twin_steps=args.twin_steps)
    print(f"teacher: {args.draws} draw(s), {r['env_steps']} env steps, {args.pretrain_steps} "
          f"pre-training steps x {1 + args.dagger_rounds} ({args.dagger_rounds} DAgger rounds, "
          f"twin probes of {args.twin_steps} windows): "
          f"{r['teacher_s']:.1f} s (pre-training alone {r['pretrain_s']:.1f} s)")
    print(f"the same number of random env steps: {r['raw_s']:.1f} s")
    print(f"ratio teacher / env steps: {r['ratio']:.2f} (goal <= 1.5)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
