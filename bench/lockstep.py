"""Full control ticks per second (sensors + both PIDs + actuators + physics) against raw
``mj_step`` on the same MuJoCo model, measured in the same run.

The loops are timed in rounds, each round timing every loop once, and the best round of each is
kept, so a noisy neighbour slows all of them alike (before, the runner's rounds came after all
the others: load that changed between the two phases moved runner/tick by a factor of two). The
ratio tick/mj_step is the goal (>= 0.3). The last figure is the whole lockstep runner on the
paper scenario (master, slave and tuner nodes over a ``LocalBus``, messages encoded and
decoded as on the wire, the scenario's perfect link): its ticks per second against the bare
control tick, i.e. what the nodes and the protocol cost on top (goal >= 0.35), and its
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
    runner = LockstepRun() if args.variant == "rigid" else None
    best_raw = best_tick = 0.0
    run_s = math.inf
    for _ in range(args.rounds):
        best_raw = max(best_raw, raw_steps_per_s(core.plant.model, raw_data, args.ticks))
        best_tick = max(best_tick, ticks_per_s(core, args.ticks))
        if runner is not None:
            run_s = min(run_s, runner.wall_s())
    print(f"variant            {args.variant}")
    print(f"raw mj_step        {best_raw:12,.0f} steps/s")
    print(f"full control tick  {best_tick:12,.0f} ticks/s  ({1e6 / best_tick:.2f} us/tick)")
    print(f"ratio tick/mj_step {best_tick / best_raw:.3f}")
    if runner is not None:
        n_ticks, sim_s = runner.ticks, runner.sim_s
        print(f"lockstep runner    {n_ticks / run_s:12,.0f} ticks/s  (paper scenario, "
              f"{sim_s:.0f} s simulated in {run_s:.2f} s: {sim_s / run_s:.0f}x real time)")
        print(f"ratio runner/tick  {n_ticks / run_s / best_tick:.3f}")


class LockstepRun:
    """A paper-scenario lockstep run of ``setpoints`` setpoints, timed by :meth:`wall_s`."""

    def __init__(self, setpoints: int = 40) -> None:
        from pathlib import Path

        from cathlab.lockstep import run_lockstep
        from cathlab.scenario import load_scenario

        self._run = run_lockstep
        self.scenario = load_scenario(Path(__file__).resolve().parents[1] / "scenarios"
                                      / "paper.toml", overrides=[f"setpoints.count={setpoints}"])
        run_lockstep(self.scenario.with_overrides(["setpoints.count=2"]))  # imports, first MJCF
        self.ticks = 0
        self.sim_s = 0.0

    def wall_s(self) -> float:
        """One run's wall time (s); sets :attr:`ticks` (one sample per control tick) and
        :attr:`sim_s`."""
        t0 = time.perf_counter()
        res = self._run(self.scenario)
        wall = time.perf_counter() - t0
        self.ticks = len(res.t)
        self.sim_s = self.ticks * self.scenario.controller.dt
        return wall


if __name__ == "__main__":
    main()
