"""The slave node's receive timing: messages go out on the control tick nearest their release."""

from __future__ import annotations

import pytest

from net import Keys, LocalBus, Setpoint
from net.channel import Channel, Impairments
from sim import PlantParams
from slave.core import SlaveCore
from slave.node import SlaveNode


def _node(delay_s: float) -> tuple[SlaveNode, LocalBus, Keys]:
    bus, keys = LocalBus(), Keys("node")
    core = SlaveCore.build(PlantParams())
    node = SlaveNode(core, bus, keys, setpoint_channel=Channel(Impairments(delay_s=delay_s), seed=0))
    return node, bus, keys


def test_setpoint_is_applied_on_the_tick_nearest_its_release_time() -> None:
    """1 kHz ticks; a setpoint offered at t = 0 with a 100.3 ms channel delay is due at
    100.3 ms: the 100 ms tick is nearest (error 0.3 ms), the 101 ms tick would be 0.7 ms late."""
    node, bus, keys = _node(0.1003)
    dt = node.core.plant.control_dt
    bus.publish(keys.setpoint, Setpoint(x=1e-4, theta=0.0, seq=1, sender="m", t=0.0).encode())
    applied_at = None
    for k in range(200):
        now = k * dt
        node.step(now)
        if node.stats["setpoints_applied"] and applied_at is None:
            applied_at = now
    assert applied_at is not None
    assert abs(applied_at - 0.100) < 1e-9
    assert abs(node.latencies[0] - 0.1003) <= dt / 2


def test_a_setpoint_due_later_than_half_a_tick_waits_for_the_next_tick() -> None:
    node, bus, keys = _node(0.1007)
    dt = node.core.plant.control_dt
    bus.publish(keys.setpoint, Setpoint(x=1e-4, theta=0.0, seq=1, sender="m", t=0.0).encode())
    for k in range(101):
        node.step(k * dt)
    assert node.stats["setpoints_applied"] == 0  # not at 100 ms: 0.7 ms early is too early
    node.step(101 * dt)
    assert node.stats["setpoints_applied"] == 1


def test_state_reports_the_setpoint_loss_seen_by_the_slave() -> None:
    bus, keys = LocalBus(), Keys("node")
    node = SlaveNode(SlaveCore.build(PlantParams()), bus, keys)
    states = bus.subscribe(keys.state)
    dt = node.core.plant.control_dt
    for k, seq in enumerate(s for s in range(1, 21) if s not in (5, 6)):  # 2 of 20 never sent
        bus.publish(keys.setpoint, Setpoint(x=1e-4, theta=0.0, seq=seq, sender="m", t=k * dt).encode())
        node.step(k * dt)
    for k in range(18, 40):
        node.step(k * dt)
    from net import State, decode

    last = decode(states.drain(1.0)[-1], State)
    assert last.sp_loss == pytest.approx(0.1)


def test_demo_status_line_shows_latency_and_loss() -> None:
    from cathlab.demo import _status_line
    from net import AxisGains, State

    g = AxisGains(kp=1.0, ki=0.5, kd=0.2)
    st = State(x=1e-4, xdot=0.0, theta=0.0, thetadot=0.0, ex=2e-5, etheta=0.0, ux=0.0, utheta=0.0,
               gains_axial=g, gains_rotation=g, sp_seq=3, stale_drops=4, rejects=0, sim_t=1.5,
               sp_loss=0.02, seq=1, sender="s", t=0.0)
    line = _status_line(st, 0.6)
    assert "state latency=  0.6ms  loss=2.0%  stale=4 rejects=0" in line
    assert "sp= 0.1200mm  x= 0.1000mm" in line
