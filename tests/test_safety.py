"""Slave safety on a virtual clock: watchdog, controlled stop, e-stop, limits, gain guards."""

from __future__ import annotations

import math

import pytest

from net import Command, Gains, Keys, LocalBus, Setpoint, State, decode
from sim import PlantParams
from slave import ControllerConfig, SlaveCore
from slave import Gains as PidGains
from slave.node import SlaveNode
from slave.safety import SafetyConfig, Supervisor

DT = 1e-3


class Rig:
    def __init__(self, **safety):
        self.bus, self.keys = LocalBus(), Keys("safety")
        core = SlaveCore.build(PlantParams(), ControllerConfig())
        self.node = SlaveNode(core, self.bus, self.keys, safety=SafetyConfig(**safety),
                              state_hz=1000)
        self.states = self.bus.subscribe(self.keys.state)
        self.t = 0.0
        self.seq = 0

    def setpoint(self, x_m: float) -> None:
        self.seq += 1
        self.bus.publish(self.keys.setpoint,
                         Setpoint(x=x_m, theta=0.0, seq=self.seq, sender="m", t=self.t).encode())

    def command(self, c: str) -> None:
        self.seq += 1
        self.bus.publish(self.keys.command("master"),
                         Command(command=c, seq=self.seq, sender="m", t=self.t).encode())

    def gains(self, g) -> None:
        self.seq += 1
        self.bus.publish(self.keys.gains, Gains(axial=g, source="test", seq=self.seq,
                                                sender="t", t=self.t).encode())

    def run(self, seconds: float, sp: float | None = None) -> list[State]:
        for _ in range(int(round(seconds / DT))):
            if sp is not None and int(round(self.t / DT)) % 10 == 0:
                self.setpoint(sp)
            self.node.step(self.t)
            self.t += DT
        return [decode(p, State) for p in self.states.drain(self.t)]


def test_watchdog_holds_then_stops_then_resumes():
    r = Rig(watchdog_s=0.2, stop_after_s=0.5, stop_ramp_s=0.1)
    assert r.run(0.1)[-1].mode == "waiting"
    st = r.run(2.0, sp=1e-4)
    assert st[-1].mode == "running" and st[-1].x == pytest.approx(1e-4, abs=3e-5)
    st = r.run(0.3)  # master silent: hold where it is
    assert "hold" in {s.mode for s in st}
    held = next(s for s in st if s.mode == "hold")
    assert abs(held.ex + held.x - st[-1].x) < 2e-5
    st = r.run(0.6)
    assert st[-1].mode == "stopped" and st[-1].ux == 0.0 and st[-1].utheta == 0.0
    assert abs(r.node.core.plant.motor_forces()[0]) < 0.05  # the motor is ramped off
    st = r.run(1.5, sp=0.5e-4)  # a (restarted) master sends again: tracking resumes
    assert st[-1].mode == "running" and st[-1].x == pytest.approx(0.5e-4, abs=3e-5)


def test_estop_is_immediate_and_latched_until_reset():
    r = Rig()
    r.run(1.0, sp=1e-4)
    r.command("estop")
    st = r.run(0.5, sp=1e-4)
    assert all(s.mode == "estop" for s in st[1:])
    assert all(s.ux == 0.0 for s in st[1:])
    r.command("reset")
    st = r.run(1.0, sp=2e-4)
    assert st[-1].mode == "running"
    assert r.node.stats["commands"] == 2


def test_position_limit_stops_and_latches():
    r = Rig(position_limit_m=1e-4, velocity_limit_m_s=1.0)
    st = r.run(1.5, sp=0.5e-3)  # asks for 0.5 mm: clamped to the 0.1 mm soft limit
    assert max(s.ex + s.x for s in st if s.mode == "running") <= 1e-4 + 1e-12
    # the base gains overshoot the clamped target; past 105 % of the limit the motors go off
    assert st[-1].mode == "stopped"
    assert any(e.startswith("limit") for _, e in r.node.supervisor.events)
    assert max(s.x for s in st) < 2e-4  # and the excursion stays bounded
    st = r.run(1.0, sp=0.5e-4)  # a limit fault is latched: fresh setpoints do not resume
    assert st[-1].mode == "stopped"
    r.command("reset")
    assert r.run(1.0, sp=0.5e-4)[-1].mode == "running"


def test_velocity_limit_trips_a_stop():
    r = Rig(velocity_limit_m_s=1e-4, position_limit_m=0.1)
    st = r.run(1.0, sp=2e-3)  # a 2 mm jump drives the carriage faster than 0.1 mm/s
    assert st[-1].mode == "stopped"
    assert any("limit" in e for _, e in r.node.supervisor.events)


def test_gains_changing_too_fast_are_refused_and_last_good_kept():
    r = Rig(max_gain_rate=0.2)
    r.gains([0.9, 0.8, 0.01])  # the tuner's first set is its starting point
    r.run(0.1, sp=1e-4)
    r.gains([0.9, 0.8, 0.05])  # kd +0.04 in 0.1 s: 0.4 per s, faster than 0.2 per s
    r.run(0.01, sp=1e-4)
    assert r.node.core.pid_axial.gains == PidGains(0.9, 0.8, 0.01)
    assert r.node.stats["gains_rejected"] == 1
    r.run(2.0, sp=1e-4)
    r.gains([1.1, 0.9, 0.015])  # +0.2 in 2.1 s: slow enough
    r.run(0.01, sp=1e-4)
    assert r.node.core.pid_axial.gains == PidGains(1.1, 0.9, 0.015)


def test_out_of_bounds_gains_keep_the_last_good_set():
    r = Rig()
    r.run(0.05, sp=1e-4)
    r.gains([50.0, 1.0, 0.01])
    r.run(0.01, sp=1e-4)
    assert r.node.core.pid_axial.gains.kp == 1.2 and r.node.stats["gains_rejected"] == 1


def test_silent_tuner_falls_back_to_safe_gains():
    safe = PidGains(0.5, 0.1, 0.5)
    r = Rig(tuner_timeout_s=0.5, safe_gains=safe)
    r.gains([1.0, 0.9, 0.01])
    r.run(0.2, sp=1e-4)
    assert r.node.core.pid_axial.gains == PidGains(1.0, 0.9, 0.01)
    r.run(1.0, sp=1e-4)  # no gains for 1 s > 0.5 s
    assert r.node.core.pid_axial.gains == safe and r.node.gains_source == "fallback"
    r.gains([1.0, 0.9, 0.01])  # the tuner is back
    r.run(0.2, sp=1e-4)
    assert r.node.gains_source == "test"


def test_no_nan_reaches_the_actuator():
    r = Rig()
    r.run(0.2, sp=1e-4)
    core = r.node.core
    core.pid_axial.update(math.nan, 0.0)  # a non-finite input is refused by the PID
    r.run(0.1, sp=1e-4)
    assert all(math.isfinite(v) for v in core.plant.data.ctrl)


@pytest.mark.parametrize("kw", [{"watchdog_s": 0}, {"position_limit_m": -1.0},
                                {"max_gain_rate": float("nan")}, {"tuner_timeout_s": "3"}])
def test_bad_safety_config_named(kw):
    with pytest.raises(ValueError, match=f"safety.{next(iter(kw))}"):
        SafetyConfig(**kw)


def test_supervisor_doc_example():
    sup = Supervisor(SafetyConfig(watchdog_s=0.5))
    sup.on_setpoint(0.0)
    assert sup.update(0.3, x=0.0, v=0.0).mode == "running"
    assert sup.update(0.6, x=0.0, v=0.0).mode == "hold"
