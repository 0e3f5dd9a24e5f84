"""The slave: the PID of Eq. 2-3 and the control loop around the plant."""

from slave.core import AXES, ControllerConfig, SlaveCore
from slave.pid import BASE_GAINS, D_SCALE, GainBounds, GainError, Gains, Pid

__all__ = [
    "AXES",
    "BASE_GAINS",
    "D_SCALE",
    "ControllerConfig",
    "GainBounds",
    "GainError",
    "Gains",
    "Pid",
    "SlaveCore",
]
