"""Sample efficiency of the adaptive DRL-PID against the Stable-Baselines3 peers, measured in one
run, on the same env, budgets and evaluation.

For each algorithm and seed, one training run up to the largest budget on the adaptive MDP
(``scenarios/adaptive.toml``: plant and link drawn per episode, the adaptive observation, the
log-error reward, tuning bounds [0.01, 10], 50-step episodes of 1 s periods); at
every budget on the way (``--budgets``, env steps) the current greedy policy is evaluated on
held-out conditions of the benchmark suite (``--conditions``, evaluation seeds disjoint from
training, start at the paper's base gains) and scored as the benchmark scores: the final error
of the windows after the warm-up, normalised by re-autotuned ZN's on the same condition and
seed (``ZN / algorithm``: > 1 beats ZN). The table shows the IQM over seeds x conditions with
a stratified-bootstrap 95 % CI (rliable). Algorithms:

* ``drl``: ours, :data:`tuner.drl.config.PRESETS` ``adaptive`` (discrete, 55 actions, the
  stability shield);
* ``drl-paper``: the paper's agent (``paper`` preset) on the same env;
* ``drl-robust``: ours taught by the robust teacher alone (``adaptive-robust`` with one env step
  of its own, the shipped ``drl-robust-only`` policies' command), scored once, after the
  teacher. Its budget is every env step the teacher took (probes, twin probes,
  demonstrations); it is shown at each budget that covers them (at most 8,864 steps at the
  preset's 16 draws), ``-`` below that;
* ``sac``, ``ppo``: SB3 defaults on the continuous env (``cathlab/PidTuning-v0``);
* ``rppo``: sb3-contrib's RecurrentPPO (LSTM policy) on the continuous env.

Also printed: the wall time of a 2,000-step training run of ours against 2,000 raw env steps
with random actions, measured in the same run before the workers start (goal: <= 60 s).

    python bench/sample_efficiency.py [--budgets 5000,20000] [--seeds 5] [--workers 2]
                                      [--algos drl,drl-paper,drl-robust,sac,ppo,rppo] [--quick]
                                      [--conditions nominal,mass_x2,tau_x2,loop_50]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

ALGOS = ("drl", "drl-paper", "drl-robust", "sac", "ppo", "rppo")
NAMES = {"drl": "drl (ours, adaptive DQN)", "drl-paper": "drl (the paper's DQN)",
         "drl-robust": "drl (ours, robust teacher alone)",
         "sac": "SB3 SAC", "ppo": "SB3 PPO", "rppo": "sb3-contrib RecurrentPPO"}
EVAL_SEED0 = 40_000
WARMUP = 20


def _base():
    from cathlab.scenario import load_scenario

    return load_scenario(ROOT / "scenarios" / "adaptive.toml")


def _config(algo: str, steps: int, quick: bool = False):
    from tuner.drl.config import PRESETS

    cfg = PRESETS[{"drl-paper": "paper", "drl-robust": "adaptive-robust"}.get(algo, "adaptive")]
    if algo == "drl-robust" and quick:  # a teacher small enough for --quick's budgets
        cfg = replace(cfg, teacher_draws=1, teacher_probe_steps=1, teacher_twin_steps=2,
                      teacher_twin_candidates=2, pretrain_steps=20)
    return replace(cfg, steps=steps, zero_first=min(10, steps - 1), gain_bounds=(0.01, 10.0))


def _eval_env(cond: str, setpoints: int, *, discrete: bool, algo: str):
    """The held-out condition as a (non-randomised) env, from the paper's base gains."""
    from cathlab.env import PidTuningEnv
    from experiments.conditions import condition

    cfg = _config(algo, setpoints)
    s = condition(_base(), cond)
    return PidTuningEnv(s, discrete=discrete, episode_steps=setpoints, zero_first=10,
                        base_gains="paper", features=cfg.features, actions=cfg.actions,
                        reward=cfg.reward, randomize=False)


def zn_errors(args: argparse.Namespace) -> dict[tuple[str, int], float]:
    """Re-autotuned ZN's scored error per (condition, evaluation seed)."""
    from cathlab.autotune import autotune_zn
    from cathlab.lockstep import run_lockstep
    from cathlab.tuners import TunedGains
    from experiments.conditions import condition

    out = {}
    for c in args.conditions:
        s = condition(_base(), c)
        s = s.edit(setpoints={**s.setpoints, "count": args.setpoints})
        g = autotune_zn(s).gains
        for k in range(args.seeds):
            r = run_lockstep(s, tuner=TunedGains("zn", {"axial": g, "rotation": s.controller.rotation}),
                             seed=EVAL_SEED0 + k, trace=False)
            out[(c, k)] = float(r.metrics.final_errors_mm()[WARMUP:].mean())
    return out


def _score(chooser_for, algo: str, args: argparse.Namespace, seed: int, discrete: bool
           ) -> dict[str, float]:
    from tuner.drl.train import rollout_final_errors

    out = {}
    for c in args.conditions:
        env = _eval_env(c, args.setpoints, discrete=discrete, algo=algo)
        r = rollout_final_errors(env, chooser_for(env), seed=EVAL_SEED0 + seed, episodes=1,
                                 skip=WARMUP)
        out[c] = r.mean_mm
        env.close()
    return out


def run_job(job: tuple[str, int, dict]) -> dict[str, Any]:
    """Train one algorithm with one seed; evaluate at every budget. Runs in a worker."""
    algo, seed, a = job
    args = argparse.Namespace(**a)
    import torch

    torch.set_num_threads(1)
    budgets = sorted(args.budgets)
    out: dict[str, Any] = {"algo": algo, "seed": seed, "errors": {}}
    t0 = time.perf_counter()
    base = _base()
    if algo.startswith("drl"):
        from cathlab.training import from_scenario, train
        from tuner.drl.train import GreedyChooser

        cfg, kw = from_scenario(base, _config(algo, args.steps, args.quick))
    if algo == "drl-robust":  # the teacher alone, scored once: every budget that covers it
        agent, _ = train(replace(cfg, env_steps=1), kw, seed=seed, progress=False)
        used = agent.teacher["env_steps"] + agent.steps
        score = _score(lambda env: GreedyChooser(agent), algo, args, seed, True)
        out["env_steps"] = used
        out["errors"] = {b: (score if b >= used else None) for b in budgets}
    elif algo.startswith("drl"):
        pending = list(budgets)

        def cb(ep: int, row: dict, agent) -> bool:
            while pending and agent.steps >= pending[0]:
                b = pending.pop(0)
                out["errors"][b] = _score(lambda env: GreedyChooser(agent), algo, args, seed, True)
            return bool(pending)

        # Stopped by the callback at the last budget: unstable episodes end early, so the
        # episode count is only an upper bound (every episode takes at least one step).
        train(replace(cfg, episodes=budgets[-1]), kw, seed=seed, progress=False, callback=cb)
    else:
        from stable_baselines3 import PPO, SAC
        from stable_baselines3.common.callbacks import BaseCallback

        from cathlab.env import PidTuningEnv
        from tuner.drl.train import FunctionChooser

        cfg = _config("drl", args.steps)
        env = PidTuningEnv(base, discrete=False, episode_steps=args.steps,
                           zero_first=cfg.zero_first, base_gains="log-uniform",
                           features=cfg.features, reward=cfg.reward)
        common = {"gamma": 0.85, "seed": seed, "verbose": 0, "device": "cpu"}
        if algo == "sac":
            model = SAC("MlpPolicy", env, **common)
        elif algo == "ppo":
            model = PPO("MlpPolicy", env, **common)
        else:
            from sb3_contrib import RecurrentPPO

            model = RecurrentPPO("MlpLstmPolicy", env, **common)
        recurrent = algo == "rppo"

        def chooser(_env):
            state = {"h": None, "start": True}

            def predict(obs: np.ndarray) -> Any:
                if recurrent:
                    act, state["h"] = model.predict(obs, state=state["h"],
                                                    episode_start=np.array([state["start"]]),
                                                    deterministic=True)
                    state["start"] = False
                    return act
                return model.predict(obs, deterministic=True)[0]
            return FunctionChooser(predict, discrete=False)

        class Checkpoints(BaseCallback):
            def __init__(self) -> None:
                super().__init__()
                self.pending = list(budgets)

            def _on_step(self) -> bool:
                while self.pending and self.num_timesteps >= self.pending[0]:
                    b = self.pending.pop(0)
                    out["errors"][b] = _score(chooser, algo, args, seed, False)
                return bool(self.pending)

        model.learn(total_timesteps=budgets[-1], callback=Checkpoints())
        env.close()
    out["wall_s"] = time.perf_counter() - t0
    return out


def random_steps_s(env: Any, n: int, *, seed: int) -> float:
    """Wall time of ``n`` env steps with uniformly random discrete actions (a reset at each
    episode's end): the reference the benches' ratios divide by."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for _ in range(n):
        _, _, term, trunc, _ = env.step(int(rng.integers(env.action_space.n)))
        if term or trunc:
            env.reset()
    return time.perf_counter() - t0


def timing(args: argparse.Namespace, n: int) -> tuple[float, float]:
    """(wall time of n raw env steps with random actions, of an n-step training run of ours)."""
    import torch

    from cathlab.training import from_scenario, make_env, train
    from tuner.drl.agent import DqnAgent
    from tuner.drl.spec import EnvSpec

    cfg, kw = from_scenario(_base(), _config("drl", args.steps))
    env = make_env(cfg, kw)
    DqnAgent(cfg, EnvSpec.from_env(env), seed=0)  # warm-up: first Adam imports torch._dynamo
    raw = random_steps_s(env, n, seed=0)
    threads = torch.get_num_threads()
    t0 = time.perf_counter()
    train(cfg, kw, seed=0, episodes=math.ceil(n / args.steps), progress=False)
    ours = time.perf_counter() - t0
    torch.set_num_threads(threads)
    return raw, ours


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budgets", default="5000,20000")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--algos", default=",".join(ALGOS))
    ap.add_argument("--conditions", default="nominal,mass_x2,tau_x2,loop_50")
    ap.add_argument("--setpoints", type=int, default=40, help="setpoints per evaluation run")
    ap.add_argument("--steps", type=int, default=50,
                    help="steps per training episode (the adaptive scenario's 50)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--timing-steps", type=int, default=2000)
    ap.add_argument("--json", type=Path, help="also write the results here")
    ap.add_argument("--quick", action="store_true",
                    help="tiny smoke run: budgets 60,120, 1 seed, 30-step episodes, 1 condition")
    args = ap.parse_args(argv)
    if args.quick:
        args.budgets, args.seeds, args.conditions, args.setpoints = "60,120", 1, "nominal", 24
        args.steps, args.workers, args.timing_steps = 30, 1, 60
    try:
        args.budgets = sorted({int(b) for b in str(args.budgets).split(",") if b.strip()})
    except ValueError:
        ap.error(f"--budgets {args.budgets!r}: expected comma-separated integers")
    args.conditions = tuple(c for c in args.conditions.split(",") if c)
    algos = [a.strip() for a in args.algos.split(",") if a.strip()]
    bad = sorted(set(algos) - set(ALGOS))
    if bad or not algos:
        ap.error(f"--algos: unknown {bad}; expected some of {', '.join(ALGOS)}")

    raw, ours = timing(args, args.timing_steps)
    print(f"wall time, {args.timing_steps} env steps: raw env with random actions {raw:.2f} s, "
          f"training ours {ours:.2f} s, ratio {ours / raw:.2f} (goal: training <= 60 s)",
          flush=True)
    zn = zn_errors(args)
    order = {"sac": 0, "rppo": 1, "drl-robust": 2, "drl": 3, "drl-paper": 4, "ppo": 5}
    jobs = [(algo, s, vars(args) | {"json": None})
            for algo in sorted(algos, key=order.__getitem__) for s in range(args.seeds)]
    from experiments.bench_report import iqm_ci
    from experiments.reproduce import map_tasks

    t0 = time.perf_counter()
    results = []
    for r in map_tasks(run_job, jobs, args.workers):
        results.append(r)
        print(f"  [{len(results)}/{len(jobs)}] {r['algo']} seed {r['seed']} "
              f"({r['wall_s']:.0f} s; {time.perf_counter() - t0:.0f} s elapsed)", flush=True)
    w = max(len(NAMES[a]) for a in algos)
    print(f"\nZN-normalised score (ZN's error / the algorithm's, > 1 beats ZN) on "
          f"{', '.join(args.conditions)}: IQM [95 % CI] over {args.seeds} seed(s) x conditions")
    print(f"{'algorithm'.ljust(w)}  " + "  ".join(f"{b:>7d} steps".rjust(24) for b in args.budgets)
          + "   wall/run")
    table: dict[str, Any] = {}
    for algo in algos:
        rs = sorted((r for r in results if r["algo"] == algo), key=lambda r: r["seed"])
        cells = []
        for b in args.budgets:
            if any(r["errors"][b] is None for r in rs):  # a budget below the teacher's steps
                table.setdefault(algo, {})[str(b)] = None
                cells.append("-")
                continue
            m = np.array([[zn[(c, r["seed"])] / max(r["errors"][b][c], 1e-12)
                           for c in args.conditions] for r in rs])
            point, lo, hi = iqm_ci(m)
            table.setdefault(algo, {})[str(b)] = [point, lo, hi]
            cells.append(f"{point:.3f} [{lo:.3f}, {hi:.3f}]")
        used = [r["env_steps"] for r in rs if "env_steps" in r]
        print(f"{NAMES[algo].ljust(w)}  " + "  ".join(c.rjust(24) for c in cells)
              + f"   {np.mean([r['wall_s'] for r in rs]):6.0f} s"
              + (f" ({min(used)}-{max(used)} env steps)" if used else ""))
    b = str(args.budgets[-1])
    for algo in ("drl", "drl-robust"):  # not `ours`: that is the timing the JSON records
        if table.get(algo, {}).get(b) and "sac" in table:
            ratio = table[algo][b][0] / max(table["sac"][b][0], 1e-12)
            print(f"ratio {algo}/SAC (IQM score at {b} steps) {ratio:.2f}")
    if args.json:
        args.json.write_text(json.dumps({"budgets": args.budgets, "seeds": args.seeds,
                                         "timing": {"raw_s": raw, "ours_s": ours},
                                         "table": table, "results": results,
                                         "zn": {f"{c}/{k}": e for (c, k), e in zn.items()}},
                                        indent=1,
                                        default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
