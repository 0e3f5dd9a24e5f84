"""Full control ticks per second (sensors + both PIDs + actuators + physics) against raw
``mj_step`` on the same MuJoCo model, measured in the same run.

The two loops are timed alternately, several rounds, and the best round of each is kept, so a
noisy neighbour slows both alike. The last line is the ratio (goal: >= 0.3).

    python bench/lockstep.py [--ticks N] [--rounds R] [--variant rigid|friction|backlash]
"""

from __future__ import annotations

import argparse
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


if __name__ == "__main__":
    main()
