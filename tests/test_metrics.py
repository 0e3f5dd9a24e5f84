"""Tracking metrics in mm, on trajectories whose answers are known."""

from __future__ import annotations

import math

import numpy as np
import pytest

from master import run_metrics


def test_first_order_step_metrics():
    dt = 1e-3
    t = (np.arange(2000) + 1) * dt
    sp = np.where(t <= 1.0, 1e-3, 0.0)
    tau = 0.1
    y = np.where(t <= 1.0, 1e-3 * (1 - np.exp(-t / tau)), 1e-3 * math.exp(-1 / tau) * 0)
    m = run_metrics(t, sp, y, [(0.0, 1.0)])
    w = m.windows[0]
    assert w.final_error_mm == pytest.approx(1.0 * math.exp(-10), rel=1e-6)
    assert w.overshoot_pct == 0.0
    assert w.settling_time_s == pytest.approx(-tau * math.log(0.02), abs=2 * dt)
    assert w.setpoint_mm == pytest.approx(1.0)


def test_overshoot_and_unsettled_window():
    t = (np.arange(1000) + 1) * 1e-3
    sp = np.full(1000, 1e-4)
    y = 1e-4 * (1 + 0.5 * np.sin(2.5 * np.pi * t))  # oscillates +-50 %: never settles
    m = run_metrics(t, sp, y, [(0.0, 1.0)])
    assert m.windows[0].overshoot_pct == pytest.approx(50.0, rel=1e-3)
    assert math.isnan(m.windows[0].settling_time_s)
    s = m.summary()
    assert s["settled_fraction"] == 0.0 and s["settling_time_s_mean"] is None


def test_run_level_figures():
    t = (np.arange(4) + 1) * 0.5
    sp = np.array([1e-3, 1e-3, 2e-3, 2e-3])
    y = np.array([0.0, 0.9e-3, 1.0e-3, 2.1e-3])
    m = run_metrics(t, sp, y, [(0.0, 1.0), (1.0, 2.0)])
    assert [round(w.final_error_mm, 9) for w in m.windows] == [0.1, 0.1]
    s = m.summary()
    assert s["final_error_mm"]["mean"] == pytest.approx(0.1)
    assert s["final_error_mm"]["std"] == pytest.approx(0.0, abs=1e-12)
    assert s["max_error_mm"] == pytest.approx(1.0)
    assert s["rms_error_mm"] == pytest.approx(math.sqrt((1 + 0.01 + 1 + 0.01) / 4))
    assert s["iae_mm_s"] == pytest.approx((1 + 0.1 + 1 + 0.1) * 0.5)
    assert s["n_setpoints"] == 2


def test_bad_inputs():
    with pytest.raises(ValueError, match="equal length"):
        run_metrics(np.arange(3), np.zeros(2), np.zeros(3), [(0, 1)])
    with pytest.raises(ValueError, match="no evaluation window"):
        run_metrics(np.arange(1, 4) * 1.0, np.zeros(3), np.zeros(3), [(10, 11)])


def _probe_with_states(times, x=0.9e-4):
    from master.metrics import Probe
    from net import AxisGains, Keys, LocalBus, State

    bus, keys = LocalBus(), Keys("t")
    probe = Probe(bus, keys)
    g = AxisGains(kp=1.0, ki=0.0, kd=0.0)
    for k, t in enumerate(times, 1):
        bus.publish(keys.state, State(
            x=x, xdot=0.0, theta=0.0, thetadot=0.0, ex=0.0, etheta=0.0, ux=0.0, utheta=0.0,
            gains_axial=g, gains_rotation=g, sp_seq=k, stale_drops=0, rejects=0, sim_t=t, seq=k,
            sender="s", t=float(t)).encode())
    return probe


def test_a_state_gap_at_the_run_s_end_keeps_the_window_the_run_covered():
    """States at 100 Hz with the two around the duration (5.0 s) lost or late, as a stalled
    host delivers them; the run went on to 5.3 s, so the window (0, 5) was covered and is
    measured from its last sample (4.98 s), not dropped (CI: 'no evaluation window')."""
    from master.setpoints import make_source

    times = [k / 100 for k in range(1, 531) if k not in (499, 500)]
    probe = _probe_with_states(times)
    src = make_source({"kind": "constant", "value_mm": 0.1, "duration_s": 5.0})
    s = probe.metrics(src, duration=5.0).summary()
    assert s["n_setpoints"] == 1
    assert s["final_error_mm"]["mean"] == pytest.approx(0.01)


def test_a_run_cut_short_measures_only_the_windows_it_completed():
    from master.setpoints import make_source

    src = make_source({"kind": "step", "levels_mm": [0.1, 0.2], "hold_s": 1.0})
    probe = _probe_with_states([k / 100 for k in range(1, 151)])  # ends at 1.5 s
    assert probe.metrics(src, duration=2.0).summary()["n_setpoints"] == 1
    with pytest.raises(ValueError, match="no evaluation window"):
        _probe_with_states([k / 100 for k in range(1, 51)]).metrics(src, duration=2.0)
