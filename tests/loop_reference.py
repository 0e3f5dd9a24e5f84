"""The identified loop's model written out independently with python-control: the reference
that tests/test_loopmodel.py and bench/loopmodel.py check :class:`tuner.loopmodel.LoopModel`
against (its closed-loop poles, by eigenvalues of the state-space loop)."""

from __future__ import annotations

import control as ct
import numpy as np

from tuner.loopmodel import LoopModel, _plant_z


def delay_ss(n: int, dt: float) -> ct.StateSpace:
    """z^-n as a shift register (well conditioned, unlike the polynomial z^n)."""
    if n == 0:
        return ct.ss([], [], [], [[1.0]], dt)
    a = np.eye(n, k=-1)
    b = np.zeros((n, 1))
    b[0, 0] = 1.0
    c = np.zeros((1, n))
    c[0, -1] = 1.0
    return ct.ss(a, b, c, [[0.0]], dt)


def loop_ss(model: LoopModel, gains: tuple[float, float, float]) -> ct.StateSpace:
    """The model's open loop, written out independently with python-control: Slave's discrete
    PID (integral updated before the output, the filtered derivative on the measurement) times
    K z^-n times the model's plant (the nominal, its shape scaled), in state space."""
    kp, ki, kd = gains
    dt = model.dt
    a = dt / (model.d_filter_tau + dt)
    z = ct.tf([1.0, 0.0], [1.0], dt)
    pid = kp + ki * dt * z / (z - 1) + model.d_scale * kd * (a / dt) * (z - 1) / (z - (1 - a))
    num, den = _plant_z(model.plant, dt)
    plant = ct.tf(list(num), list(den), dt)
    return model.gain * ct.ss(pid) * ct.ss(plant) * delay_ss(model.dead_samples, dt)


def python_control_unstable(model: LoopModel, gains: tuple[float, float, float]) -> int:
    closed = ct.feedback(loop_ss(model, gains), 1)
    return int(np.sum(np.abs(np.linalg.eigvals(closed.A)) >= 1.0))


def python_control_step_error(model: LoopModel, gains: tuple[float, float, float],
                              hold_s: float, periods: int = 1) -> float:
    """``|1 - y|`` ``hold_s`` after a unit setpoint step, by python-control's simulation of the
    state-space loop, the derivative on the measurement: y / r = P C_pi / (1 + P (C_pi + C_d));
    with ``periods`` P, the root of the sum of its squares at hold_s, 2 hold_s, ... P hold_s."""
    kp, ki, kd = gains
    dt = model.dt
    a = dt / (model.d_filter_tau + dt)
    z = ct.tf([1.0, 0.0], [1.0], dt)
    c_pi = ct.ss(kp + ki * dt * z / (z - 1))
    c_d = ct.ss(model.d_scale * kd * (a / dt) * (z - 1) / (z - (1 - a)))
    num, den = _plant_z(model.plant, dt)
    plant = model.gain * ct.ss(ct.tf(list(num), list(den), dt)) * delay_ss(model.dead_samples, dt)
    closed = ct.feedback(plant, c_pi + c_d) * c_pi
    k = max(1, int(round(hold_s / dt)))
    t = np.arange(k * periods + 1) * dt
    y = np.squeeze(ct.forced_response(closed, t, np.ones(k * periods + 1)).outputs)
    return float(np.sqrt(sum((1.0 - y[k * i]) ** 2 for i in range(1, periods + 1))))
