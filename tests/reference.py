"""The lockstep reference of a fault case: what the same system does on the lockstep runner under
the same impairment schedule, to compare a real run against.

A :class:`Schedule` says, in the setpoint source's time (s since its origin, the clock both runs
share), what the fault did to the nodes and links:

* ``outages``: per direction, windows in which nothing arrives (a cut link, a dead router);
* ``model``: per direction, channel-model fields (loss, delay, ``active`` windows, ...) - the
  same seeded model the real slave applies, or the model of a kernel fault (iptables loss);
* ``down``: per role, windows in which the node does not run (killed until restarted); a slave
  comes back as a new process would: a fresh plant at rest, a fresh supervisor;
* ``stalls``: per role, windows in which the node is frozen (SIGSTOP) and after which it
  catches up on the missed ticks at once, as the realtime pacer does.

:func:`reference` runs the scenario's stack (:func:`cathlab.stack.build_stack`) on the one
lockstep runner with those nodes wrapped, and returns the carriage position after every tick.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from cathlab.lockstep import Lockstep
from cathlab.scenario import Scenario
from cathlab.stack import build_stack, channel_for
from cathlab.tuners import build_tuner

Windows = list[tuple[float, float]]


@dataclass
class Schedule:
    """What a fault did, in source time (see the module docstring)."""

    outages: dict[str, Windows] = field(default_factory=dict)
    model: dict[str, dict] = field(default_factory=dict)
    down: dict[str, Windows] = field(default_factory=dict)
    stalls: dict[str, Windows] = field(default_factory=dict)

    def scenario(self, scenario: Scenario) -> Scenario:
        """``scenario`` with the schedule's channel models and outages on its directions."""
        net = scenario.network
        changed = {}
        for d in {*self.outages, *self.model}:
            imp = replace(net.impairments(d), **self.model.get(d, {}))
            extra = tuple(tuple(w) for w in self.outages.get(d, ()))
            changed[d] = replace(imp, outages=imp.outages + extra)
        return scenario.edit(network=replace(net, **changed)) if changed else scenario


def _inside(windows: Windows, t: float) -> bool:
    return any(a <= t < b for a, b in windows)


class Scheduled:
    """A node run to a schedule: skipped while down, frozen then caught up around a stall,
    rebuilt by ``fresh`` (if given) when it comes back up. ``after_step(self)`` (if given) runs
    after each of the node's own steps; :attr:`start` is when the current node was made and
    :attr:`steps` how many steps it has taken (its own clock: ``start + steps * period``)."""

    def __init__(self, node, down: Windows = (), stalls: Windows = (),
                 fresh: Callable[[], object] | None = None,
                 after_step: Callable[[Scheduled], None] | None = None) -> None:
        self.node = node
        self.role, self.period = node.role, node.period
        self.down, self.stalls, self.fresh = list(down), list(stalls), fresh
        self.after_step = after_step
        self.alive = True
        self.start, self.steps = 0.0, 0
        self._missed = 0

    def _step(self, now: float) -> None:
        self.node.step(now)
        self.steps += 1
        if self.after_step is not None:
            self.after_step(self)

    def step(self, now: float) -> None:
        if _inside(self.down, now):
            self.alive = False
            return
        if not self.alive:  # back up: a new process
            self.alive = True
            if self.fresh is not None:
                self.node = self.fresh()
                self.start, self.steps = now, 0
        if _inside(self.stalls, now):
            self._missed += 1
            return
        for _ in range(self._missed):  # the pacer runs the missed ticks back to back
            self._step(now)
        self._missed = 0
        self._step(now)

    def summary(self) -> dict:
        return self.node.summary()


@dataclass
class Reference:
    """The reference trajectory on the plant's own clock: ``x[k]`` is the carriage position (m)
    after the slave's step that its plant took as the one starting at ``k * dt`` (a stalled
    slave's plant stands still and then catches up; NaN where no plant ran). A real slave's
    State gives the same clock: its ``sim_t`` plus when its loop started."""

    dt: float
    x: np.ndarray

    def at(self, t: np.ndarray) -> np.ndarray:
        """The position at source times ``t`` (NaN outside the run)."""
        k = np.round(np.asarray(t) / self.dt).astype(int)
        ok = (k >= 0) & (k < len(self.x))
        out = np.full(len(k), np.nan)
        out[ok] = self.x[k[ok]]
        return out


def reference(scenario: Scenario, schedule: Schedule, until_s: float) -> Reference:
    """Run ``scenario`` under ``schedule`` for ``until_s`` s of source time on the lockstep
    runner and return the carriage trajectory."""
    from slave import SlaveCore
    from slave.node import SlaveNode

    sc = schedule.scenario(scenario)
    seed = sc.seed
    stack = build_stack(sc, tuner=build_tuner(sc.tuner.name, sc), seed=seed)
    if stack.device is not None:
        raise ValueError("the reference models the slave topology only (the PID on the slave)")
    restarts = [0]

    def fresh_slave() -> SlaveNode:  # what a restarted slave process builds
        restarts[0] += 1
        return SlaveNode(SlaveCore.build(sc.plant, sc.controller, seed=seed), stack.bus,
                         stack.keys, sender=f"slave-{restarts[0]}", state_hz=sc.network.state_hz,
                         safety=sc.safety,
                         setpoint_channel=channel_for(sc, "master_to_slave", seed),
                         gains_channel=channel_for(sc, "tuner_to_slave", seed))

    dt = stack.dt
    n = int(math.ceil(until_s / dt))
    x = np.full(n + 1, np.nan)

    def record(s: Scheduled) -> None:  # after each step of the slave, on its plant's clock
        k = int(round(s.start / dt)) + s.steps - 1
        if k <= n:
            x[k] = s.node.core.plant.carriage_position()

    nodes = []
    for node in stack.nodes:
        role = node.role
        if role in schedule.down or role in schedule.stalls or role == "slave":
            node = Scheduled(node, schedule.down.get(role, ()), schedule.stalls.get(role, ()),
                             fresh_slave if role == "slave" else None,
                             record if role == "slave" else None)
        nodes.append(node)
    Lockstep(nodes, dt).run(n)
    stack.bus.close()
    return Reference(dt, x)
