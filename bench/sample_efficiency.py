"""Sample efficiency of the DRL-PID agent against the Stable-Baselines3 peers, measured in one run.

For each algorithm and seed, one training run up to the largest budget; at every budget on the
way (``--budgets``, env steps) the current policy is evaluated greedily on held-out setpoints
(env seed ``10_000 + seed``, ``--eval-episodes`` episodes, starting from the paper's base gains
clipped into the bounds): the mean |final error| of the tracking windows, in mm. The table shows
mean +- std across seeds. Evaluating one run at nested budgets is the usual learning-curve
protocol; it differs from separate runs per budget only where a schedule depends on the total
budget (SB3 DQN's exploration fraction is of the largest budget).

Algorithms (all on the paper's MDP: rigid plant, 1 s tuning period, 100-step episodes, random
base gains at every reset, Eq. 8-9 reward; all with the paper's gamma = 0.85, the discount that
defines the objective):

* ``drl``: ours (:mod:`tuner.drl`, paper defaults) on ``cathlab/PidTuningDiscrete-v0``;
* ``sac``, ``td3``: SB3 defaults on ``cathlab/PidTuning-v0`` (continuous); TD3 with
  ``NormalActionNoise(0, 0.1)`` as in the SB3 docs (its default has no exploration noise);
* ``dqn``: SB3 defaults on ``cathlab/PidTuningDiscrete-v0`` except ``target_update_interval=100``
  (one episode, our tau: the default 10 000 exceeds the smaller budgets, so the target would
  never be updated).

Also printed: the wall time of a 2,000-step training run of ours against 2,000 raw env steps
with random actions, measured in the same run before the workers start (goal: <= 60 s).

    python bench/sample_efficiency.py [--budgets 2000,5000,20000] [--seeds 5] [--workers 2]
                                      [--algos drl,sac,td3,dqn] [--eval-episodes 3] [--quick]
                                      [--json results.json]
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

ALGOS = ("drl", "sac", "td3", "dqn")
EVAL_SEED0 = 10_000


def _env_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    return {"period_s": args.period}


def _drl_config(args: argparse.Namespace):
    from tuner.drl import DrlConfig

    return DrlConfig(steps=args.steps, zero_first=min(10, args.steps - 1))


def _sb3_env(args: argparse.Namespace, *, discrete: bool, base_gains: str):
    from cathlab.env import PidTuningEnv

    cfg = _drl_config(args)
    return PidTuningEnv(discrete=discrete, episode_steps=args.steps, zero_first=cfg.zero_first,
                        base_gains=base_gains, **_env_kwargs(args))


def run_job(job: tuple[str, int, dict]) -> dict[str, Any]:
    """Train one algorithm with one seed; evaluate at every budget. Runs in a worker."""
    algo, seed, a = job
    args = argparse.Namespace(**a)
    import torch

    torch.set_num_threads(1)
    from cathlab.training import evaluate, train
    from tuner.drl.train import FunctionChooser, rollout_final_errors

    budgets = sorted(args.budgets)
    out: dict[str, Any] = {"algo": algo, "seed": seed, "errors": {}, "steps_at": {}}
    eval_seed = EVAL_SEED0 + seed
    t0 = time.perf_counter()
    if algo == "drl":
        cfg = _drl_config(args)
        pending = list(budgets)

        def cb(ep: int, row: dict, agent) -> bool:
            while pending and agent.steps >= pending[0]:
                b = pending.pop(0)
                r = evaluate(agent, _env_kwargs(args), seed=eval_seed, episodes=args.eval_episodes)
                out["errors"][b] = r.mean_mm
                out["steps_at"][b] = agent.steps
            return bool(pending)

        episodes = math.ceil(budgets[-1] / args.steps) + 5  # unstable episodes end early
        train(replace(cfg, episodes=episodes), _env_kwargs(args), seed=seed, progress=False,
              callback=cb)
    else:
        from stable_baselines3 import DQN, SAC, TD3
        from stable_baselines3.common.callbacks import BaseCallback
        from stable_baselines3.common.noise import NormalActionNoise

        discrete = algo == "dqn"
        env = _sb3_env(args, discrete=discrete, base_gains="random")
        eval_env = _sb3_env(args, discrete=discrete, base_gains="paper")
        common = {"gamma": 0.85, "seed": seed, "verbose": 0, "device": "cpu"}
        if algo == "sac":
            model = SAC("MlpPolicy", env, **common)
        elif algo == "td3":
            model = TD3("MlpPolicy", env, action_noise=NormalActionNoise(np.zeros(3), 0.1 * np.ones(3)),
                        **common)
        else:
            model = DQN("MlpPolicy", env, target_update_interval=100, **common)
        skip = _drl_config(args).zero_first

        def predict(obs: np.ndarray) -> Any:
            act = model.predict(obs, deterministic=True)[0]
            return int(act) if discrete else act

        class Checkpoints(BaseCallback):
            def __init__(self) -> None:
                super().__init__()
                self.pending = list(budgets)

            def _on_step(self) -> bool:
                while self.pending and self.num_timesteps >= self.pending[0]:
                    b = self.pending.pop(0)
                    r = rollout_final_errors(eval_env, FunctionChooser(predict, discrete=discrete),
                                             seed=eval_seed, episodes=args.eval_episodes, skip=skip)
                    out["errors"][b] = r.mean_mm
                    out["steps_at"][b] = self.num_timesteps
                return bool(self.pending)

        model.learn(total_timesteps=budgets[-1], callback=Checkpoints())
    out["wall_s"] = time.perf_counter() - t0
    return out


def base_gains_error(args: argparse.Namespace) -> list[float]:
    """The paper's base gains (clipped into the bounds), never tuned, per seed."""
    from cathlab.training import evaluate

    return [evaluate(None, _env_kwargs(args), seed=EVAL_SEED0 + s, episodes=args.eval_episodes,
                     config=_drl_config(args)).mean_mm for s in range(args.seeds)]


def timing(args: argparse.Namespace, n: int) -> tuple[float, float]:
    """(wall time of n raw env steps with random actions, of an n-step training run of ours)."""
    import torch

    from cathlab.training import make_env, train
    from tuner.drl.agent import DqnAgent
    from tuner.drl.spec import EnvSpec

    cfg = _drl_config(args)
    env = make_env(cfg, _env_kwargs(args))
    DqnAgent(cfg, EnvSpec.from_env(env), seed=0)  # warm-up: first Adam imports torch._dynamo
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(n):
        _, _, term, trunc, _ = env.step(int(rng.integers(env.action_space.n)))
        if term or trunc:
            env.reset()
    raw = time.perf_counter() - t0
    threads = torch.get_num_threads()
    t0 = time.perf_counter()
    train(cfg, _env_kwargs(args), seed=0, episodes=math.ceil(n / args.steps), progress=False)
    ours = time.perf_counter() - t0
    torch.set_num_threads(threads)
    return raw, ours


def fmt(vals: list[float]) -> str:
    v = np.asarray([x for x in vals if x is not None], dtype=float)
    if v.size == 0:
        return "n/a"
    return f"{v.mean():.4f} ± {v.std():.4f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budgets", default="2000,5000,20000",
                    help="comma-separated env-step budgets (default 2000,5000,20000)")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--algos", default=",".join(ALGOS))
    ap.add_argument("--eval-episodes", type=int, default=3)
    ap.add_argument("--period", type=float, default=1.0, help="tuning period (s); paper: 1")
    ap.add_argument("--steps", type=int, default=100, help="steps per episode; paper: 100")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--timing-steps", type=int, default=2000)
    ap.add_argument("--json", type=Path, help="also write the results here")
    ap.add_argument("--quick", action="store_true",
                    help="tiny smoke run: budgets 100,200, 1 seed, 0.1 s periods, 50-step episodes")
    args = ap.parse_args(argv)
    if args.quick:
        args.budgets, args.seeds, args.eval_episodes = "100,200", 1, 1
        args.period, args.steps, args.workers, args.timing_steps = 0.1, 50, 1, 200
    try:
        args.budgets = sorted({int(b) for b in str(args.budgets).split(",") if b.strip()})
    except ValueError:
        ap.error(f"--budgets {args.budgets!r}: expected comma-separated integers")
    algos = [a.strip() for a in args.algos.split(",") if a.strip()]
    bad = sorted(set(algos) - set(ALGOS))
    if bad or not algos:
        ap.error(f"--algos: unknown {bad}; expected some of {', '.join(ALGOS)}")
    if not args.budgets or args.budgets[0] < 1 or args.seeds < 1 or args.workers < 1:
        ap.error("--budgets, --seeds and --workers must be positive")

    raw, ours = timing(args, args.timing_steps)
    print(f"wall time, {args.timing_steps} env steps ({args.period:g} s periods): raw env with "
          f"random actions {raw:.2f} s, training ours {ours:.2f} s, ratio {ours / raw:.2f} "
          f"(goal: training <= 60 s)", flush=True)

    base = base_gains_error(args)
    # the slowest learners first, so the workers finish together
    order = {"sac": 0, "td3": 1, "drl": 2, "dqn": 3}
    jobs = [(algo, s, vars(args) | {"json": None})
            for algo in sorted(algos, key=order.__getitem__) for s in range(args.seeds)]
    t0 = time.perf_counter()
    results: list[dict[str, Any]] = []

    def done(r: dict[str, Any]) -> None:
        results.append(r)
        errs = ", ".join(f"{b}: {e:.4f}" for b, e in sorted(r["errors"].items()))
        print(f"  [{len(results)}/{len(jobs)}] {r['algo']} seed {r['seed']}: {errs} mm "
              f"({r['wall_s']:.0f} s; {time.perf_counter() - t0:.0f} s elapsed)", flush=True)
        if args.json:
            args.json.write_text(json.dumps({"partial": True, "results": results}, indent=1))

    if args.workers == 1:
        for j in jobs:
            done(run_job(j))
    else:
        ctx = multiprocessing.get_context("spawn")  # never fork (torch / zenoh state)
        with ctx.Pool(args.workers) as pool:
            for r in pool.imap_unordered(run_job, jobs, chunksize=1):
                done(r)
    wall = time.perf_counter() - t0

    names = {"drl": "drl (ours, DQN+LSTM)", "sac": "SB3 SAC (continuous)",
             "td3": "SB3 TD3 (continuous)", "dqn": "SB3 DQN (discrete)"}
    w = max(len(v) for v in names.values())
    cols = [f"{b:>6d} steps" for b in args.budgets]
    print(f"\nmean final error (mm) on held-out setpoints, {args.seeds} seed(s), "
          f"{args.eval_episodes} eval episode(s) each, mean ± std across seeds")
    print(f"{'algorithm'.ljust(w)}  " + "  ".join(c.rjust(17) for c in cols) + "   wall/run")
    table: dict[str, Any] = {}
    for algo in algos:
        rs = [r for r in results if r["algo"] == algo]
        row = {b: [r["errors"].get(b) for r in rs] for b in args.budgets}
        table[algo] = {"errors": {str(b): v for b, v in row.items()},
                       "wall_s": [r["wall_s"] for r in rs]}
        print(f"{names[algo].ljust(w)}  " + "  ".join(fmt(row[b]).rjust(17) for b in args.budgets)
              + f"   {np.mean([r['wall_s'] for r in rs]):6.1f} s")
    print(f"{'base gains (untuned)'.ljust(w)}  " + "  ".join(fmt(base).rjust(17) for _ in args.budgets))
    print(f"total worker time {wall:.0f} s with {args.workers} worker(s)")
    if args.json:
        args.json.write_text(json.dumps({"budgets": args.budgets, "seeds": args.seeds,
                                         "timing": {"raw_s": raw, "ours_s": ours},
                                         "base": base, "table": table, "results": results},
                                        indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
