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
    K z^-n times the nominal plant, in state space."""
    kp, ki, kd = gains
    dt = model.dt
    a = dt / (model.d_filter_tau + dt)
    z = ct.tf([1.0, 0.0], [1.0], dt)
    pid = kp + ki * dt * z / (z - 1) + model.d_scale * kd * (a / dt) * (z - 1) / (z - (1 - a))
    num, den = _plant_z(model.nominal, dt)
    plant = ct.tf(list(num), list(den), dt)
    return model.gain * ct.ss(pid) * ct.ss(plant) * delay_ss(model.dead_samples, dt)


def python_control_unstable(model: LoopModel, gains: tuple[float, float, float]) -> int:
    closed = ct.feedback(loop_ss(model, gains), 1)
    return int(np.sum(np.abs(np.linalg.eigvals(closed.A)) >= 1.0))
