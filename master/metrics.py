"""Tracking metrics every later issue reports, computed from a recorded trajectory, in mm.

Per evaluation window (one held setpoint): the final error (|setpoint - actual| at the end of the
hold, the paper's figure), the RMS error over the hold, the overshoot (% of the step into the
window) and the 2 % settling time. Per run: mean and std of the final error, RMS and IAE over
the whole run, and the largest error.

Example:
    >>> import numpy as np
    >>> t = np.arange(1, 1001) * 1e-3
    >>> m = run_metrics(t, np.full(1000, 1e-4), np.full(1000, 0.9e-4), [(0.0, 1.0)])
    >>> round(m.summary()["final_error_mm"]["mean"], 6)
    0.01
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MM = 1e-3


@dataclass(frozen=True)
class WindowMetrics:
    """Metrics of one held setpoint (mm, %, s); NaN where undefined (e.g. no step)."""

    t_start: float
    t_end: float
    setpoint_mm: float
    final_error_mm: float
    rms_error_mm: float
    overshoot_pct: float
    settling_time_s: float


@dataclass(frozen=True)
class RunMetrics:
    """All windows of one run plus the run-level figures."""

    windows: list[WindowMetrics]
    rms_error_mm: float
    iae_mm_s: float
    max_error_mm: float

    def final_errors_mm(self) -> np.ndarray:
        return np.array([w.final_error_mm for w in self.windows])

    def summary(self) -> dict:
        """The JSON-able summary printed by ``cathlab run --json``."""
        fe = self.final_errors_mm()
        st = np.array([w.settling_time_s for w in self.windows])
        ov = np.array([w.overshoot_pct for w in self.windows])
        return {
            "n_setpoints": len(self.windows),
            "final_error_mm": {
                "mean": float(fe.mean()),
                "std": float(fe.std()),
                "max": float(fe.max()),
            },
            "rms_error_mm": self.rms_error_mm,
            "iae_mm_s": self.iae_mm_s,
            "max_error_mm": self.max_error_mm,
            "overshoot_pct_mean": _nanmean(ov),
            "settling_time_s_mean": _nanmean(st),
            "settled_fraction": float(np.mean(np.isfinite(st))) if len(st) else 0.0,
        }


def _nanmean(a: np.ndarray) -> float | None:
    a = a[np.isfinite(a)]
    return float(a.mean()) if len(a) else None


def run_metrics(
    t: np.ndarray,
    setpoint: np.ndarray,
    actual: np.ndarray,
    windows: list[tuple[float, float]],
    *,
    min_step: float = 5e-6,
) -> RunMetrics:
    """Metrics of a trajectory sampled at times ``t`` (s; the state *after* each control tick).

    ``setpoint`` and ``actual`` are in metres. A window's overshoot and settling time are only
    defined when the step into it is larger than ``min_step`` (m, default 5 encoder counts).
    """
    t = np.asarray(t, dtype=float)
    sp = np.asarray(setpoint, dtype=float)
    y = np.asarray(actual, dtype=float)
    if not (len(t) == len(sp) == len(y)) or len(t) == 0:
        raise ValueError(f"trajectory arrays must be non-empty and equal length: "
                         f"{len(t)}, {len(sp)}, {len(y)}")
    err = sp - y
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    out: list[WindowMetrics] = []
    for t0, t1 in windows:
        i0 = int(np.searchsorted(t, t0 + 1e-9, side="left"))
        i1 = int(np.searchsorted(t, t1 + 1e-9, side="left"))
        if i1 <= i0:
            continue
        e = err[i0:i1]
        target = sp[i1 - 1]
        y0 = y[i0 - 1] if i0 > 0 else 0.0
        step = target - y0
        final = abs(e[-1]) / MM
        rms = math.sqrt(float(np.mean(e * e))) / MM
        if abs(step) > min_step:
            excursion = (y[i0:i1] - target) * math.copysign(1.0, step)
            overshoot = max(0.0, float(excursion.max())) / abs(step) * 100.0
            outside = np.nonzero(np.abs(e) > 0.02 * abs(step))[0]
            if len(outside) == 0:
                settle = 0.0
            elif outside[-1] == len(e) - 1:
                settle = math.nan  # never settled within the hold
            else:
                settle = float(t[i0 + outside[-1] + 1] - t0)
        else:
            overshoot = settle = math.nan
        out.append(WindowMetrics(t0, t1, target / MM, final, rms, overshoot, settle))
    if not out:
        raise ValueError("no evaluation window overlaps the trajectory")
    ae = np.abs(err)
    return RunMetrics(
        windows=out,
        rms_error_mm=math.sqrt(float(np.mean(err * err))) / MM,
        iae_mm_s=float(ae.sum() * dt) / MM,
        max_error_mm=float(ae.max()) / MM,
    )
