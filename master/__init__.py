"""The operator side: setpoint sources and the tracking metrics reported in mm."""

from master.metrics import RunMetrics, WindowMetrics, run_metrics
from master.setpoints import KINDS, SetpointError, SetpointSource, make_source

__all__ = [
    "KINDS",
    "RunMetrics",
    "SetpointError",
    "SetpointSource",
    "WindowMetrics",
    "make_source",
    "run_metrics",
]
