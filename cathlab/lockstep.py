"""The lockstep runner: a run's nodes in one process on a virtual clock.

:class:`Lockstep` steps :class:`net.node.Node` objects - the same ones the real-time processes
run - over a :class:`net.LocalBus`, at virtual time ``t = k * dt``: every node at the ticks that
are multiples of its period (the slave and device every tick, the tuner every 5 ms, the master
every publishing period), in the stack's order (device, master, tuner, slave). As fast as the
CPU allows and deterministic for a seed: the same scenario and seed give bit-identical
trajectories.

:func:`run_lockstep` runs a scenario's stack (:func:`cathlab.stack.build_stack`) to the end and
returns its metrics, taken by the stack's probe from the slave's State stream exactly as the
master process takes them (the operator's error: the setpoint the master wants at a state's
sample time minus the true carriage position then), plus the per-tick trace (setpoint, carriage,
tip, motor force, gains) for plots and tests.

Example:
    >>> from cathlab.scenario import load_scenario_text
    >>> s = load_scenario_text('[setpoints]\\nkind = "constant"\\nvalue_mm = 0.1\\nduration_s = 1.0\\n')
    >>> r = run_lockstep(s)
    >>> r.summary()["n_setpoints"]
    1
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from cathlab.scenario import Scenario
from cathlab.stack import Stack, build_stack, settle_ticks, ticks_for
from master import RunMetrics
from net.node import Node
from net.telemetry import Telemetry
from tuner import Tuner


class Lockstep:
    """Steps nodes on a virtual clock of period ``dt`` (see the module docstring).

    Example:
        >>> class Counter:
        ...     role, n = "tuner", 0
        ...     def __init__(self, period): self.period = period
        ...     def step(self, now): self.n += 1
        ...     def summary(self): return {}
        >>> fast, slow = Counter(0.001), Counter(0.005)
        >>> r = Lockstep([fast, slow], dt=0.001)
        >>> r.run(20); fast.n, slow.n, round(r.now, 3)
        (20, 4, 0.02)
    """

    def __init__(self, nodes: Sequence[Node], dt: float) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt = {dt!r}: expected a finite control period > 0 s")
        self.dt = dt
        self.nodes = list(nodes)
        # a period that is not a whole number of ticks is stepped more often (the contract
        # allows it: a node schedules its own work on absolute times)
        strides = [max(1, int(math.floor(n.period / dt + 1e-6))) for n in self.nodes]
        # the schedule repeats every lcm(strides) ticks: one list of due steps per phase
        cycle = math.lcm(*strides) if strides else 1
        if cycle > 100_000:  # unrelated periods: check every node every tick instead
            self._phases = None
            self._schedule = [(n.step, s) for n, s in zip(self.nodes, strides, strict=True)]
        else:
            self._phases = [[n.step for n, s in zip(self.nodes, strides, strict=True) if k % s == 0]
                            for k in range(cycle)]
        self.ticks = 0

    @property
    def now(self) -> float:
        """The virtual time of the next tick [s]."""
        return self.ticks * self.dt

    def run(self, n: int, after_tick: Callable[[int], None] | None = None) -> None:
        """Run ``n`` ticks; ``after_tick(k)`` (if given) is called after every node of tick k."""
        dt, k0 = self.dt, self.ticks
        phases = self._phases
        if phases is None:
            sched = self._schedule
            for k in range(k0, k0 + n):
                now = k * dt
                for step, stride in sched:
                    if k % stride == 0:
                        step(now)
                if after_tick is not None:
                    after_tick(k)
        else:
            cycle = len(phases)
            for k in range(k0, k0 + n):
                now = k * dt
                for step in phases[k % cycle]:
                    step(now)
                if after_tick is not None:
                    after_tick(k)
        self.ticks = k0 + n

    def run_until(self, t: float, after_tick: Callable[[int], None] | None = None) -> None:
        """Run every tick that starts before ``t`` (within half a tick)."""
        n = int(round(t / self.dt)) - self.ticks
        if n > 0:
            self.run(n, after_tick)


@dataclass
class RunResult:
    """A finished run: per-tick trajectory (SI), its metrics (mm) and link figures."""

    scenario: Scenario
    tuner: str
    seed: int
    t: np.ndarray = field(repr=False)
    setpoint: np.ndarray = field(repr=False)
    carriage: np.ndarray = field(repr=False)
    tip: np.ndarray | None = field(repr=False)
    force: np.ndarray = field(repr=False)
    metrics: RunMetrics = field(repr=False)
    tip_metrics: RunMetrics | None = field(repr=False, default=None)
    gains_log: list = field(default_factory=list, repr=False)
    link: dict = field(default_factory=dict)
    #: the gains in effect at the end, per axis (read from the slave, trace or not)
    final_gains: dict = field(default_factory=dict)
    #: the scenario's run time (s), without the settle ticks
    duration_s: float = 0.0

    def summary(self) -> dict:
        """The JSON summary of ``cathlab run --json``."""
        out = {
            "scenario": self.scenario.name,
            "tuner": self.tuner,
            "seed": self.seed,
            "plant": self.scenario.plant.variant,
            "duration_s": float(self.duration_s),
            **self.metrics.summary(),
        }
        if self.tip_metrics is not None:
            tm = self.tip_metrics.summary()
            out["tip"] = {k: tm[k] for k in ("final_error_mm", "rms_error_mm", "max_error_mm")}
        out["final_gains"] = {
            axis: dict(zip(("kp", "ki", "kd"), g.as_tuple(), strict=True))
            for axis, g in self.final_gains.items()
        }
        out["topology"] = self.scenario.network.topology
        out["link"] = self.link
        return out


class Trace:
    """The per-tick record of a run (setpoint the master sent, carriage, tip, axial force) and
    every gain change, read from the stack's objects after each tick."""

    def __init__(self, stack: Stack, n: int) -> None:
        dt = stack.dt
        self.t = (np.arange(n) + 1) * dt
        self.setpoint = np.empty(n)
        self.carriage = np.empty(n)
        self.force = np.empty(n)
        plant = stack.plant
        self.tip = np.empty(n) if plant.tip_position() is not None else None
        self.gains_log: list = []
        self._master, self._core = stack.master, stack.slave.core
        self._pid = self._core.pid_axial
        self._carriage, self._tip_of = plant.carriage_position, plant.tip_position
        # writes through memoryviews of the arrays: the same float64s, cheaper than ndarray's
        # item assignment at one write per array per tick
        self._rows = (memoryview(self.setpoint), memoryview(self.carriage),
                      memoryview(self.force), None if self.tip is None else memoryview(self.tip))
        self._changes = -1

    def __call__(self, k: int) -> None:
        pid = self._pid
        setpoint, carriage, force, tip = self._rows
        setpoint[k] = self._master.current[0]
        carriage[k] = self._carriage()
        force[k] = pid.output
        if tip is not None:
            tip[k] = self._tip_of()
        c = pid.gain_changes
        if c != self._changes:
            self._changes = c
            self.gains_log.append((float(self.t[k]), self._core.gains()))


def run_lockstep(scenario: Scenario, *, tuner: Tuner | None = None, seed: int | None = None,
                 telemetry: Telemetry | None = None, trace: bool = True) -> RunResult:
    """Run ``scenario`` to the end on a virtual clock and return trajectory and metrics.

    With ``telemetry`` every node logs to it on the virtual ``sim_time`` (the caller closes it).
    ``trace=False`` skips the per-tick record (the arrays are then empty): the metrics, which
    come from the probe, are the same.
    """
    seed = scenario.seed if seed is None else seed
    if tuner is None:
        from cathlab.tuners import build_tuner

        tuner = build_tuner(scenario.tuner.name, scenario)
    stack = build_stack(scenario, tuner=tuner, seed=seed, telemetry=telemetry)
    n = ticks_for(scenario.duration(stack.source), stack.dt)
    runner = Lockstep(stack.nodes, stack.dt)
    rec = Trace(stack, n if trace else 0)
    runner.run(n, rec if trace else None)
    runner.run(settle_ticks(scenario))  # the last samples in flight reach the probe
    stack.bus.close()
    return result_of(stack, rec, tuner, duration=n * stack.dt)


def result_of(stack: Stack, rec: Trace, tuner: Tuner, *, duration: float) -> RunResult:
    """The :class:`RunResult` of a finished stack: probe metrics, trace and link figures."""
    probe, source = stack.probe, stack.source
    metrics = probe.metrics(source, duration=duration)
    tip_metrics = (probe.metrics(source, duration=duration, tip=True)
                   if stack.plant.tip_position() is not None else None)
    slave = stack.slave
    lat = np.array(slave.latencies) if slave.latencies else np.zeros(1)
    link = {
        **slave.stats,
        "setpoint_latency_ms_p50": float(np.percentile(lat, 50) * 1e3),
        "setpoint_latency_ms_p99": float(np.percentile(lat, 99) * 1e3),
        "setpoints_sent": stack.master.sent,
        "gains_sent": stack.tuner.published,
        "states_measured": probe.n,
        "shield_trips": stack.tuner.shield.trips if stack.tuner.shield is not None else 0,
    }
    return RunResult(scenario=stack.scenario, tuner=getattr(tuner, "name", type(tuner).__name__),
                     seed=stack.seed, t=rec.t, setpoint=rec.setpoint, carriage=rec.carriage,
                     tip=rec.tip, force=rec.force, metrics=metrics, tip_metrics=tip_metrics,
                     gains_log=rec.gains_log, link=link, final_gains=slave.core.gains(),
                     duration_s=float(duration))
