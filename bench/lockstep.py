"""Full control ticks per second (sensors + both PIDs + actuators + physics) against raw
``mj_step`` on the same MuJoCo model, measured in the same run.

The two loops are timed alternately, several rounds, and the best round of each is kept, so a
noisy neighbour slows both alike. The ratio line is the goal (>= 0.3). A last figure is the
whole lockstep runner on the paper scenario (master, slave and tuner nodes over a ``LocalBus``,
100 ms channel delay, messages encoded and decoded as on the wire): its ticks per second
against the bare control tick, i.e. what the nodes and the protocol cost on top, and its
real-time factor.

    python bench/lockstep.py [--ticks N] [--rounds R] [--variant rigid|friction|backlash]
"""

from __future__ import annotations

import argparse
import math
import time

import mujoco

from sim import PlantParams
from slave import ControllerConfig, SlaveCore


def raw_steps_per_s(model, data, n: int) -> float:
    step = mujoco.mj_step
    t0 = time.perf_counter()
    for _ in range(n):
        step(model, data)
    return n / (time.perf_counter() - t0)


def ticks_per_s(core: SlaveCore, n: int) -> float:
    tick = core.tick
    t0 = time.perf_counter()
    for _ in range(n):
        tick()
    return n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=100_000)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--variant", default="rigid")
    args = ap.parse_args()

    core = SlaveCore.build(PlantParams.for_variant(args.variant), ControllerConfig())
    core.set_setpoint(1e-4, 0.0)
    raw_data = mujoco.MjData(core.plant.model)
    best_raw = best_tick = 0.0
    for _ in range(args.rounds):
        best_raw = max(best_raw, raw_steps_per_s(core.plant.model, raw_data, args.ticks))
        best_tick = max(best_tick, ticks_per_s(core, args.ticks))
    print(f"variant            {args.variant}")
    print(f"raw mj_step        {best_raw:12,.0f} steps/s")
    print(f"full control tick  {best_tick:12,.0f} ticks/s  ({1e6 / best_tick:.2f} us/tick)")
    print(f"ratio tick/mj_step {best_tick / best_raw:.3f}")
    if args.variant == "rigid":
        run_s, n_ticks, rtf = lockstep_run()
        print(f"lockstep runner    {n_ticks / run_s:12,.0f} ticks/s  (paper scenario, "
              f"{n_ticks * 1e-3:.0f} s simulated in {run_s:.2f} s: {rtf:.0f}x real time)")
        print(f"ratio runner/tick  {n_ticks / run_s / best_tick:.3f}")


def lockstep_run(setpoints: int = 40, rounds: int = 3) -> tuple[float, int, float]:
    """Wall time, control ticks and real-time factor of a paper-scenario lockstep run."""
    from pathlib import Path

    from cathlab.lockstep import run_lockstep
    from cathlab.scenario import load_scenario

    sc = load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml",
                       overrides=[f"setpoints.count={setpoints}"])
    run_lockstep(sc.with_overrides(["setpoints.count=2"]))  # warm-up: imports, first MJCF
    wall = math.inf
    for _ in range(rounds):  # the best of a few, like the loops above
        t0 = time.perf_counter()
        res = run_lockstep(sc)
        wall = min(wall, time.perf_counter() - t0)
    n = len(res.t)  # one sample per control tick
    sim_s = n * sc.controller.dt
    return wall, n, sim_s / wall


if __name__ == "__main__":
    main()
