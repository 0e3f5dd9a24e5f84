"""Two diagnostics of the adaptive DRL-PID on its TRAINING distribution (the adaptive scenario's
``[train]`` draws, never an evaluation condition of the benchmark).

``alignment``: does a reward rank gain sets as the benchmark's score does? For each draw, each
gain set of a fixed panel is held for an episode (action ``keep``); per reward kind, the Spearman
correlation across the panel of the mean reward per window with minus the mean final error
(1: the same order). The panel spans the grid's corners, ZN's and the oracle's nominal gains.

``early-ends``: where a trained policy's episodes end. A policy runs greedily on draws; per
draw, its topology, the step it went unstable at (or the episode's end) and its final gains.
Also, from the policy file's training curve, the fraction of episodes that ended unstable
before step 20, in the first and the last 100 episodes.

``preferences``: does a trained policy prefer different actions on different draws? It runs
greedily to the decision after the first tracking window (the first time the response to a
setpoint is seen) and takes the Q-values there; per draw, the greedy action and the top three.
Then the mean Spearman correlation of the Q-values over the actions between two draws of the
same topology, and between a loop draw and a slave-side one. 1 means the same ranking of
actions everywhere: a policy whose state value follows the draw but whose choice does not.

``panel``: what holding one gain set of the action grid does on each draw (the same draws as
``early-ends`` and ``preferences``: the adaptive agent's env, its shield on), so a policy's
choice can be set against the sets that survive. Per draw: how many of the 48 sets reach the
end, the best one and its mean final error; per topology, the commonest best set.

    python bench/drl_diagnostics.py alignment [--seeds 500-519] [--steps 40]
    python bench/drl_diagnostics.py early-ends POLICY.pt [--seeds 600-611] [--steps 25]
    python bench/drl_diagnostics.py preferences POLICY.pt [--seeds 600-611]
    python bench/drl_diagnostics.py panel [--seeds 600-611] [--steps 20]

Figures quoted in the README (one run each): alignment over seeds 500-519, mean Spearman 0.960
(Eq. 8-9), 0.962 (log), 0.977 (final); early-ends of policies/adaptive/adaptive-s0.pt on seeds
600-611, 6 of 6 slave-side draws to the end, 2 of 6 loop draws (s1-s4: 1, 3, 3, 0 of 6);
panel on seeds 600-611, the best held set with kp 10 on 6 of 6 slave-side draws and kp 0.8 on 4
of 6 loop draws; preferences of adaptive-s0..s3, Spearman across topologies 0.655, 0.690,
0.814, 0.538 against 0.717, 0.706, 0.842, 0.709 within one.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: gain sets held for a whole episode: the oracle's and ZN's on nominal, grid corners, the base
PANEL = ((9.4575, 1.0729, 9.1147), (10, 1.5, 10), (3, 1.5, 3), (0.8, 1.5, 0.8), (3, 1.5, 0.8),
         (1.4095, 4.3644, 1.1380), (1.2, 1.0, 0.01), (0.8, 0.3, 3), (3, 0.3, 10), (10, 0.3, 3))
SKIP = 10  # the zero-setpoint windows


def _seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-", 1)
        return list(range(int(a), int(b) + 1))
    return [int(s) for s in text.split(",") if s]


def _env(config, steps: int, base_gains=None):
    from cathlab.scenario import load_scenario, resolve_scenario
    from cathlab.training import from_scenario, make_env

    cfg, kw = from_scenario(load_scenario(resolve_scenario("adaptive")), config)
    return make_env(cfg, {**kw, "randomize": True}, steps=steps, base_gains=base_gains)


def alignment(seeds: list[int], steps: int = 40, panel=PANEL) -> list[dict]:
    """Per draw: Spearman correlation of each reward kind's mean reward with minus the mean
    final error, across ``panel``."""
    from dataclasses import replace

    from scipy.stats import spearmanr

    from slave import Gains
    from tuner.drl.config import PRESETS
    from tuner.features import REWARD_KINDS

    out = []
    for seed in seeds:
        rewards = {k: [] for k in REWARD_KINDS}
        errors = []
        for g in panel:
            env = _env(PRESETS["adaptive"], steps, Gains(*g))
            # every kind with the env's own widths (epsilon, sigma, fast-convergence fraction)
            kinds = {k: replace(env.reward_params, kind=k) for k in REWARD_KINDS}
            env.reset(seed=seed)  # the same draw for every gain set
            rs = {k: [] for k in kinds}
            es = []
            for i in range(steps):
                _, _, term, _, info = env.step(0)
                if i >= SKIP:
                    for k, p in kinds.items():
                        rs[k].append(env.unstable_reward if term else p.reward(info["errors_mm"])[0])
                    es.append(env.error_limit_mm if term else info["final_error_mm"])
                if term:
                    break
            for k in kinds:
                rewards[k].append(float(np.mean(rs[k])) if rs[k] else env.unstable_reward)
            errors.append(float(np.mean(es)) if es else env.error_limit_mm)
        rho = {k: float(spearmanr(rewards[k], -np.asarray(errors)).statistic) for k in kinds}
        out.append({"seed": seed, "topology": env.last_draw.topology, "rho": rho,
                    "errors_mm": errors})
        print(json.dumps({"seed": seed, "topology": out[-1]["topology"],
                          "rho": {k: round(v, 3) for k, v in rho.items()}}), flush=True)
    for k in kinds:
        v = np.array([r["rho"][k] for r in out])
        print(f"reward {k:6s}: Spearman mean {v.mean():.3f}, median {np.median(v):.3f}, "
              f"min {v.min():.3f} over {v.size} draws")
    return out


def _rollout(env, chooser, seed: int, steps: int) -> tuple[np.ndarray, int]:
    """Run ``chooser`` greedily on the draw of ``seed`` for up to ``steps`` decisions; returns
    the last observation and the step it went unstable at (``steps``: it did not)."""
    obs, info = env.reset(seed=seed)
    chooser.begin(obs, info)
    for t in range(steps):
        a = chooser.act(obs)
        obs, _, term, _, _ = env.step(a)
        chooser.after(a, obs)
        if term:
            return obs, t
    return obs, steps


def _commonest(items: list):
    """The most frequent item; of tied ones, the first seen (a set's order changes from run to
    run with PYTHONHASHSEED)."""
    return max(items, key=items.count)


def early_ends(policy: str, seeds: list[int], steps: int = 25) -> list[dict]:
    """Greedy rollouts of ``policy`` on training draws, and its training curve's early ends."""
    from tuner.drl.policy import load_policy
    from tuner.drl.train import GreedyChooser

    pol = load_policy(policy)
    m = pol.metadata.get("metrics") or []
    if m:
        early = np.array([bool(r["terminated"]) and r["steps"] < 20 for r in m])
        print(f"training: episodes ended unstable before step 20: first 100 "
              f"{early[:100].mean():.2f}, last 100 {early[-100:].mean():.2f}")
    env = _env(pol.config, steps)
    chooser = GreedyChooser(pol)
    out = []
    for seed in seeds:
        _, end = _rollout(env, chooser, seed, steps)
        d = env.last_draw
        row = {"seed": seed, "topology": d.topology,
               "loop_delay_ms": round(1e3 * d.loop_delay_s, 1) if d.topology == "master" else 0.0,
               "ended_at": end, "unstable": end < steps,
               "gains": [round(g, 4) for g in env.gains.as_tuple()]}
        out.append(row)
        print(json.dumps(row), flush=True)
    for topo in sorted({r["topology"] for r in out}):
        rs = [r for r in out if r["topology"] == topo]
        print(f"topology {topo}: {sum(not r['unstable'] for r in rs)} of {len(rs)} draws to the end")
    return out


def preferences(policy: str, seeds: list[int]) -> dict:
    """Q-values of ``policy`` at the decision after the first tracking window, per draw, and
    how alike their action rankings are within and across topologies."""
    from itertools import combinations

    from scipy.stats import spearmanr

    from tuner.actions import ACTION_SETS, action_names
    from tuner.drl.policy import load_policy
    from tuner.drl.train import GreedyChooser

    pol = load_policy(policy)
    names = action_names(ACTION_SETS[pol.config.actions])
    at = pol.config.zero_first + 1  # decisions taken before it: the zero windows and one more
    env = _env(pol.config, at + 1)
    chooser = GreedyChooser(pol)
    draws = []
    for seed in seeds:
        obs, end = _rollout(env, chooser, seed, at)
        if end < at:
            print(json.dumps({"seed": seed, "topology": env.last_draw.topology,
                              "ended_before": at}), flush=True)
            continue
        q = np.asarray(pol.q_values(chooser.state.stack()), dtype=float)
        top = [names[i] for i in np.argsort(-q)[:3]]
        d = env.last_draw
        greedy = names[chooser.act(obs)]
        draws.append({"seed": seed, "topology": d.topology, "q": q, "greedy": greedy})
        print(json.dumps({"seed": seed, "topology": d.topology,
                          "loop_delay_ms": round(1e3 * d.loop_delay_s, 1) if d.topology == "master"
                          else 0.0, "greedy": greedy, "top3": top,
                          "value": round(float(q.max()), 2)}), flush=True)
    ended = len(seeds) - len(draws)
    for topo in ("master", "slave"):
        picks = [r["greedy"] for r in draws if r["topology"] == topo]
        if picks:
            best = _commonest(picks)
            print(f"topology {topo}: {len(picks)} draws reached it, {len(set(picks))} distinct "
                  f"greedy action(s), most often {best} ({picks.count(best)} of {len(picks)})")
    if ended:
        print(f"{ended} draw(s) ended unstable before it")
    same, cross = [], []
    for a, b in combinations(draws, 2):
        rho = float(spearmanr(a["q"], b["q"]).statistic)
        (same if a["topology"] == b["topology"] else cross).append(rho)
    out = {"same_topology": float(np.mean(same)) if same else math.nan,
           "across_topologies": float(np.mean(cross)) if cross else math.nan,
           "pairs": (len(same), len(cross))}
    print(f"Spearman of the Q-values over the actions: same topology {out['same_topology']:.3f} "
          f"({len(same)} pairs), loop vs slave-side {out['across_topologies']:.3f} "
          f"({len(cross)} pairs)")
    return out


def panel(seeds: list[int], steps: int = 20) -> list[dict]:
    """Each grid set held (its ``set`` action every step) on each draw: survival and the mean
    final error of the tracking windows."""
    from tuner.actions import ACTION_SETS, GRID
    from tuner.drl.config import PRESETS
    from tuner.drl.teacher import grid_set_actions

    cfg = PRESETS["adaptive"]
    sets = grid_set_actions(cfg.actions)
    env = _env(cfg, steps)
    out = []
    for seed in seeds:
        rows = []
        for a in sets:
            env.reset(seed=seed)
            errors, survived = [], True
            for t in range(steps):
                _, _, term, _, info = env.step(a)
                if term:
                    survived = False
                    break
                if t >= SKIP:
                    errors.append(info["final_error_mm"])
            rows.append((GRID[ACTION_SETS[cfg.actions][a][1]], survived,
                         float(np.mean(errors)) if errors else math.nan))
        d = env.last_draw
        ok = sorted((r for r in rows if r[1]), key=lambda r: r[2])
        row = {"seed": seed, "topology": d.topology,
               "loop_delay_ms": round(1e3 * d.loop_delay_s, 1) if d.topology == "master" else 0.0,
               "survive": len(ok), "of": len(rows),
               "best": list(ok[0][0]) if ok else None,
               "best_mm": round(ok[0][2], 5) if ok else None,
               "next": [list(r[0]) for r in ok[1:4]]}
        out.append(row)
        print(json.dumps(row), flush=True)
    for topo in ("master", "slave"):
        best = [tuple(r["best"]) for r in out if r["topology"] == topo and r["best"]]
        if best:
            common = _commonest(best)
            print(f"topology {topo}: best held set {common} on {best.count(common)} of "
                  f"{len(best)} draws; kp of the best: {sorted({b[0] for b in best})}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench/drl_diagnostics.py",
                                 description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    a = sub.add_parser("alignment", help="reward kinds vs the final error, on training draws")
    a.add_argument("--seeds", default="500-519")
    a.add_argument("--steps", type=int, default=40)
    e = sub.add_parser("early-ends", help="where a policy's episodes end, on training draws")
    e.add_argument("policy")
    e.add_argument("--seeds", default="600-611")
    e.add_argument("--steps", type=int, default=25)
    q = sub.add_parser("preferences", help="whether a policy's action ranking follows the draw")
    q.add_argument("policy")
    q.add_argument("--seeds", default="600-611")
    g = sub.add_parser("panel", help="each gain set of the grid held on each draw")
    g.add_argument("--seeds", default="600-611")
    g.add_argument("--steps", type=int, default=20)
    args = ap.parse_args(argv)
    if args.what == "preferences":
        preferences(args.policy, _seeds(args.seeds))
        return 0
    if args.steps <= SKIP:
        ap.error(f"--steps {args.steps}: expected more than the {SKIP} zero-setpoint windows")
    if args.what == "alignment":
        alignment(_seeds(args.seeds), args.steps)
    elif args.what == "panel":
        panel(_seeds(args.seeds), args.steps)
    else:
        early_ends(args.policy, _seeds(args.seeds), args.steps)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
