"""The slave node's receive timing: messages go out on the control tick nearest their release."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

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


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["m", "m2", "m3"]), st.integers(1, 40)), max_size=60))
def test_setpoint_loss_kept_running_is_the_loss_of_the_seq_spans(received) -> None:
    """The running sums give what summing the seq span of every sender gives, whatever the
    order, the duplicates and the number of senders of the setpoints received."""
    bus, keys = LocalBus(), Keys("node")
    node = SlaveNode(SlaveCore.build(PlantParams()), bus, keys)
    for k, (sender, seq) in enumerate(received):
        bus.publish(keys.setpoint, Setpoint(x=0.0, theta=0.0, seq=seq, sender=sender,
                                            t=k * 1e-3).encode())
        node.step(k * 1e-3)
    spans = {}
    for sender, seq in received:
        lo, hi = spans.get(sender, (seq, seq))
        spans[sender] = (min(lo, seq), max(hi, seq))
    sent = sum(hi - lo + 1 for lo, hi in spans.values())
    assert node.setpoint_loss() == (1.0 - len(received) / sent if sent else 0.0)


def test_every_state_carries_the_gains_in_force_when_it_was_sent() -> None:
    """The State's gains pair is reused until a PID's gains change: each State must still
    report exactly the gains the PIDs hold at its tick (here the gains change every 7 ms, the
    State goes out every 10 ms)."""
    from net import Gains as GainsMsg
    from net import State, decode
    from slave.safety import SafetyConfig

    bus, keys = LocalBus(), Keys("node")
    node = SlaveNode(SlaveCore.build(PlantParams()), bus, keys,
                     safety=SafetyConfig(max_gain_rate=1e9))
    states = bus.subscribe(keys.state)
    checked = 0
    for k in range(200):
        if k % 7 == 0:
            kp = 0.5 + 0.01 * k
            bus.publish(keys.gains, GainsMsg(axial=[kp, 0.5, 0.01], rotation=[1.0, kp, 0.02],
                                             source="t", seq=k + 1, sender="t", t=k * 1e-3).encode())
        node.step(k * 1e-3)
        for p in states.drain(k * 1e-3):
            st_ = decode(p, State)
            held = node.core.gains()
            assert st_.gains_axial.as_list() == list(held["axial"].as_tuple()), k
            assert st_.gains_rotation.as_list() == list(held["rotation"].as_tuple()), k
            checked += 1
    assert node.stats["gains_applied"] > 20 and checked == 20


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


# -- the stale-setpoint guard, per sender ----------------------------------------------------
def _setpoint_node() -> tuple[SlaveNode, LocalBus, Keys]:
    bus, keys = LocalBus(), Keys("guard")
    return SlaveNode(SlaveCore.build(PlantParams()), bus, keys), bus, keys


def _send(bus: LocalBus, keys: Keys, sender: str, seq: int, x_mm: float = 0.1) -> None:
    bus.publish(keys.setpoint, Setpoint(x=x_mm * 1e-3, theta=0.0, seq=seq, sender=sender,
                                        t=0.0).encode())


def test_an_older_setpoint_is_dropped_even_after_another_sender_spoke() -> None:
    """master seq 5, another sender seq 10**9, then master seq 4 (a reordered old one): the
    last is stale for the master and must not be applied."""
    node, bus, keys = _setpoint_node()
    for k, (sender, seq) in enumerate((("master", 5), ("other", 10**9), ("master", 4))):
        _send(bus, keys, sender, seq, x_mm=0.1 * (k + 1))
        node.step(k * 1e-3)
    assert node.stats["setpoints_applied"] == 2
    assert node.stats["stale_drops"] == 1
    assert node.core.sp_axial == pytest.approx(0.2e-3)  # the other sender's, not the stale one


def test_a_sender_back_after_a_restart_is_accepted_with_a_new_sequence() -> None:
    from slave.node import RESTART_SILENCE_S

    node, bus, keys = _setpoint_node()
    _send(bus, keys, "master", 500)
    node.step(0.0)
    _send(bus, keys, "master", 1)  # within the silence window: a stale duplicate
    node.step(0.001)
    assert node.stats["stale_drops"] == 1
    t = 0.001 + RESTART_SILENCE_S + 0.01
    _send(bus, keys, "master", 1, x_mm=0.3)  # the same id after a restart: seq starts over
    node.step(t)
    assert node.stats["setpoints_applied"] == 2 and node.core.sp_axial == pytest.approx(0.3e-3)


def test_the_guard_remembers_a_bounded_number_of_senders() -> None:
    from slave.node import MAX_SENDERS, SequenceGuard

    g = SequenceGuard()
    for i in range(3 * MAX_SENDERS):
        assert g.accept(f"s{i}", 10, now=0.0)
    assert len(g) == MAX_SENDERS
    assert not g.accept(f"s{3 * MAX_SENDERS - 1}", 9, now=0.0)  # a recent one is still known


@given(st.lists(st.tuples(st.sampled_from(["a", "b", "c"]), st.integers(0, 40),
                          st.integers(0, 3)), max_size=120))
@settings(max_examples=200, deadline=None)
def test_per_sender_seq_never_goes_back_within_a_session(events) -> None:
    """Interleaved senders, any reordering, silences: while a sender keeps talking (gaps below
    the restart silence), every setpoint applied from it has a larger seq than the last one
    applied from it, and everything else is dropped as stale."""
    from slave.node import RESTART_SILENCE_S, SequenceGuard

    g = SequenceGuard()
    last: dict[str, int] = {}
    heard: dict[str, float] = {}
    now = 0.0
    for sender, seq, gap in events:
        now += gap * 0.4 * RESTART_SILENCE_S  # gaps of 0 .. 1.2 silences
        restarted = sender in heard and now - heard[sender] >= RESTART_SILENCE_S
        expect = sender not in last or seq > last[sender] or restarted
        assert g.accept(sender, seq, now) == expect
        if expect:
            last[sender] = seq
        heard[sender] = now
