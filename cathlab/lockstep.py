"""The lockstep runner: master, slave and tuner nodes in one process on a virtual clock.

The same node objects as the real-time processes, talking over a :class:`net.LocalBus`, with
the scenario's network impairments applied by per-direction :class:`net.Channel` models on the
virtual clock. As fast as the CPU allows and deterministic for a seed: the same scenario and
seed give bit-identical trajectories.

Each control tick at virtual time t = k dt: the master steps (publishes a setpoint when due),
the tuner steps (tunes at the end of each period), then the slave steps (drains its inboxes,
ticks the control core, publishes state when due). The recorded error is the operator's:
the setpoint the master wants at t minus the true carriage position after the tick, so network
delay counts against the loop, as it would for a person watching.

Example:
    >>> from cathlab.scenario import load_scenario_text
    >>> s = load_scenario_text('[setpoints]\\nkind = "constant"\\nvalue_mm = 0.1\\nduration_s = 1.0\\n')
    >>> r = run_lockstep(s)
    >>> r.summary()["n_setpoints"]
    1
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cathlab.scenario import DIRECTIONS, Scenario
from master import RunMetrics, run_metrics
from master.node import MasterNode
from net import Channel, Keys, LocalBus
from net.telemetry import Telemetry
from slave import SlaveCore
from slave.node import SlaveNode
from tuner import Tuner
from tuner.node import TunerNode


@dataclass
class RunResult:
    """A finished run: per-tick trajectory (SI) and its metrics (mm)."""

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

    def summary(self) -> dict:
        """The JSON summary of ``cathlab run --json``."""
        out = {
            "scenario": self.scenario.name,
            "tuner": self.tuner,
            "seed": self.seed,
            "plant": self.scenario.plant.variant,
            "duration_s": float(self.t[-1]),
            **self.metrics.summary(),
        }
        if self.tip_metrics is not None:
            tm = self.tip_metrics.summary()
            out["tip"] = {k: tm[k] for k in ("final_error_mm", "rms_error_mm", "max_error_mm")}
        out["final_gains"] = {
            axis: dict(zip(("kp", "ki", "kd"), g.as_tuple(), strict=True))
            for axis, g in (self.gains_log[-1][1].items() if self.gains_log else [])
        }
        out["link"] = self.link
        return out


def channels(scenario: Scenario, seed: int) -> dict[str, Channel | None]:
    """One seeded channel per direction (``None`` where the direction is unimpaired)."""
    out: dict[str, Channel | None] = {}
    for i, d in enumerate(DIRECTIONS):
        imp = scenario.network.impairments(d)
        out[d] = None if imp.is_none else Channel(imp, seed=seed * 4 + i + 1)
    return out


def run_lockstep(scenario: Scenario, *, tuner: Tuner | None = None, seed: int | None = None,
                 telemetry: Telemetry | None = None) -> RunResult:
    """Run ``scenario`` to the end on a virtual clock and return trajectory and metrics.

    With ``telemetry`` every node logs to it on the virtual ``sim_time`` (the caller closes it).
    """
    seed = scenario.seed if seed is None else seed
    source = scenario.source(seed)
    ctl = scenario.controller
    dt = ctl.dt
    n = int(round(scenario.duration(source) / dt))
    if n < 1:
        raise ValueError(f"duration {scenario.duration(source)!r} s is shorter than one tick")
    if tuner is None:
        from cathlab.tuners import build_tuner

        tuner = build_tuner(scenario.tuner.name, scenario)
    ch = channels(scenario, seed)
    keys = Keys(scenario.network.domain)
    bus = LocalBus()
    core = SlaveCore.build(scenario.plant, ctl, seed=seed)
    if scenario.network.topology == "master":
        # The PID runs where the operator is: the master<->slave links sit inside the loop and
        # the setpoints (local to the PID) cross no network.
        core.set_loop_channels(feedback=ch["slave_to_master"], command=ch["master_to_slave"])
        ch["master_to_slave"] = ch["slave_to_master"] = None
    slave = SlaveNode(core, bus, keys, state_hz=scenario.network.state_hz, safety=scenario.safety,
                      setpoint_channel=ch["master_to_slave"], gains_channel=ch["tuner_to_slave"],
                      telemetry=telemetry)
    tuner_node = TunerNode(tuner, bus, keys, initial={"axial": ctl.axial, "rotation": ctl.rotation},
                           period_s=scenario.tuner.period_s, state_channel=ch["slave_to_tuner"],
                           seed=seed, telemetry=telemetry)
    master = MasterNode(source, bus, keys, publish_hz=scenario.master.publish_hz,
                        state_channel=ch["slave_to_master"], telemetry=telemetry)

    t = (np.arange(n) + 1) * dt
    sp = np.empty(n)
    xs = np.empty(n)
    fs = np.empty(n)
    plant = core.plant
    has_tip = plant.tip_position() is not None
    tips = np.empty(n) if has_tip else None
    carriage = plant.carriage_position
    tip_pos = plant.tip_position
    pid = core.pid_axial
    gains_log = []
    last_gains = None
    m_step, t_step, s_step = master.step, tuner_node.step, slave.step
    for k in range(n):
        now = k * dt
        m_step(now)
        t_step(now)
        s_step(now)
        sp[k] = master.current[0]
        xs[k] = carriage()
        fs[k] = pid._u
        if tips is not None:
            tips[k] = tip_pos()
        g = pid._g
        if g is not last_gains:
            last_gains = g
            gains_log.append((float(t[k]), {a: core.pid(a).gains for a in ("axial", "rotation")}))
    bus.close()
    windows = source.windows()
    metrics = run_metrics(t, sp, xs, windows)
    tip_metrics = run_metrics(t, sp, tips, windows) if tips is not None else None
    lat = np.array(slave.latencies) if slave.latencies else np.zeros(1)
    link = {
        **slave.stats,
        "setpoint_latency_ms_p50": float(np.percentile(lat, 50) * 1e3),
        "setpoint_latency_ms_p99": float(np.percentile(lat, 99) * 1e3),
        "setpoints_sent": master._seq,
        "gains_sent": tuner_node.published,
    }
    return RunResult(scenario=scenario, tuner=getattr(tuner, "name", type(tuner).__name__),
                     seed=seed, t=t, setpoint=sp, carriage=xs, tip=tips, force=fs,
                     metrics=metrics, tip_metrics=tip_metrics, gains_log=gains_log, link=link)
