"""The PID of Eq. 2-3: bumpless gains, anti-windup, no derivative kick, input and gain checks."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest

from slave import BASE_GAINS, ControllerConfig, GainBounds, GainError, Gains, Pid, SlaveCore

WIDE = GainBounds(0.01, 10.0)


def make_pid(gains=BASE_GAINS, **kw) -> Pid:
    kw.setdefault("dt", 1e-3)
    kw.setdefault("u_limit", 5.0)
    kw.setdefault("error_scale", 1000.0)
    kw.setdefault("bounds", WIDE)
    return Pid(gains, **kw)


def test_proportional_output_in_paper_units():
    pid = make_pid(Gains(1.0, 0.01, 0.01))
    # 0.1 mm error with kp = 1 N/mm gives 0.1 N (+ one tick of integral).
    assert pid.update(1e-4, 0.0) == pytest.approx(0.1 + 0.01 * 0.1 * 1e-3)


def test_output_is_continuous_when_gains_change_mid_run():
    pid = make_pid()
    y, outputs, kicks = 0.0, [], []
    changes = {1000: Gains(0.5, 0.2, 0.9), 2000: Gains(2.0, 3.0, 0.05)}
    for k in range(3000):
        y += (1e-4 - y) * 1e-3 + 2e-8 * math.sin(k / 40)
        if k in changes:
            kicks.append(abs(changes[k].kp - pid.gains.kp) * abs(pid.error))
            pid.set_gains(changes[k])
        outputs.append(pid.update(1e-4, y))
    steps = np.abs(np.diff(outputs))
    for k, kick in zip(changes, kicks, strict=True):
        jump = steps[k - 1]  # from the last output with the old gains to the first with the new
        neighbours = max(steps[k - 50:k - 1].max(), steps[k:k + 50].max())
        # The step across the change is no bigger than the normal tick-to-tick change ...
        assert jump <= 1.5 * neighbours
        # ... while a plain gain swap would have kicked by (kp_new - kp_old) * e.
        assert kick > 10 * neighbours


def test_integral_bounded_under_saturation_and_recovers_fast():
    pid = make_pid(Gains(1.2, 10.0, 0.01), u_limit=1.0)
    for _ in range(20_000):  # 20 s pushing against a stuck axis, 10 mm away
        pid.update(0.01, 0.0)
    assert abs(pid.integral) <= 1.0
    assert pid.output == 1.0
    # Error reverses: without windup the output leaves saturation at once.
    u = [pid.update(-0.01, 0.0) for _ in range(5)]
    assert u[0] < 1.0 and u[-1] == -1.0


def test_no_derivative_kick_on_setpoint_step():
    pid = make_pid(Gains(1.0, 0.01, 1.0), d_filter_tau=0.0)
    for _ in range(100):
        pid.update(0.0, 0.0)
    u = pid.update(1e-3, 0.0)  # 1 mm step, measurement unchanged
    assert u == pytest.approx(1.0 * 1.0 + 0.01 * 1.0 * 1e-3)  # P + one tick of I, no D


def test_derivative_acts_on_measurement_with_paper_scale():
    pid = make_pid(Gains(0.01, 0.01, 1.0), d_filter_tau=0.0)
    pid.update(0.0, 0.0)
    u = pid.update(0.0, 1e-6)  # measurement moves 1 um in 1 ms: 1 mm/s
    # D = -s dy/dt = -1000 * 1e-6 / 1e-3 = -1 mm/s; times kd = 1 and the paper's 0.1 scale.
    assert u == pytest.approx(-0.1 - 0.01 * 1e-3 - 0.01 * 1e-3 * 1e-3, rel=1e-6)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -1.0, 20.0, 0.001])
def test_bad_gains_rejected_and_last_good_kept(bad):
    pid = make_pid()
    with pytest.raises(GainError, match=r"kp = .*: expected a finite gain in \[0.01, 10\]"):
        pid.set_gains(Gains(bad, 1.0, 0.01))
    assert pid.gains == BASE_GAINS
    with pytest.raises(GainError, match="kd"):
        pid.set_gains(Gains(1.0, 1.0, bad))
    assert pid.gains == BASE_GAINS


def test_default_bounds_are_the_papers():
    assert GainBounds() == GainBounds(1e-2, 1.0)
    with pytest.raises(GainError, match=r"\[0.01, 1\]"):
        Pid(BASE_GAINS, dt=1e-3, u_limit=1.0)  # the paper's base kp = 1.2 is outside its bounds


def test_non_finite_inputs_hold_the_output():
    pid = make_pid()
    u = pid.update(1e-4, 0.0)
    assert pid.update(float("nan"), 0.0) == u
    assert pid.update(1e-4, float("inf")) == u
    assert pid.rejected_inputs == 2


@pytest.mark.parametrize("kw", [{"dt": 0.0}, {"u_limit": -1.0}, {"error_scale": float("nan")},
                                {"d_filter_tau": -1.0}])
def test_bad_construction_named(kw):
    name = next(iter(kw))
    with pytest.raises(ValueError, match=name):
        make_pid(**kw)


def test_closed_loop_pi_matches_python_control(ideal_sensor_params):
    """Our PI + MuJoCo vs the discrete closed loop built by python-control (kd = 0 exactly is
    outside the bounds, so the D-scale is set to 0 instead)."""
    p = ideal_sensor_params
    kp, ki = 0.6, 0.3
    core = SlaveCore.build(p, ControllerConfig(axial=Gains(kp, ki, 0.01), d_scale=0.0))
    sp = 1e-4
    core.set_setpoint(sp, 0.0)
    n = 4000
    y = np.empty(n)
    for k in range(n):
        core.tick()
        y[k] = core.plant.carriage_position()
    dt = 1e-3
    a = p.axial
    s = ct.tf("s")
    plant_mm = 1000 / ((a.motor_tau * s + 1) * (a.mass * s**2 + a.damping * s + a.stiffness))
    z = ct.tf([1, 0], [1], dt)
    pd = ct.c2d(plant_mm, dt, "zoh") / z           # one-sample computation delay
    c = kp + ki * dt * z / (z - 1)                  # backward-Euler integral, as in Pid.update
    closed = ct.feedback(c * pd, 1)
    _, y_ref = ct.forced_response(closed, T=np.arange(n + 1) * dt, U=np.full(n + 1, sp * 1000))
    y_ref = y_ref[1:] / 1000
    assert np.max(np.abs(y - y_ref)) <= 0.02 * sp


def test_base_gains_stable_but_not_optimal(ideal_sensor_params):
    """The paper's base gains settle on the rigid plant, with a large overshoot."""
    core = SlaveCore.build(ideal_sensor_params, ControllerConfig())
    core.set_setpoint(1e-4, 0.0)
    y = []
    for _ in range(15_000):
        core.tick()
        y.append(core.plant.carriage_position())
    y = np.array(y)
    assert abs(y[-1] - 1e-4) < 2e-6          # settles
    assert 0.3 < (y.max() - 1e-4) / 1e-4 < 1.2  # but overshoots 30-120 %
