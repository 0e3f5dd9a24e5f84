"""Tracking metrics every later issue reports, computed from a recorded trajectory, in mm, and
the :class:`Probe` that records that trajectory from the slave's State stream.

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

import logging
import math
from dataclasses import dataclass

import numpy as np

from master.setpoints import SetpointSource
from net import Bus, Decoder, Keys, State

log = logging.getLogger("cathlab.probe")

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


class Probe:
    """The experimenter's instrument: every State the slave publishes, on its own undelayed
    subscription, and the operator's error computed from it.

    Both runners measure a run with a probe, so their figures agree by construction: the lockstep
    runner owns one, and so does the master process (separate from the master node's own,
    impaired, state feed). A sample is ``(t, x, tip_x)`` with ``t`` = the state's sample time
    (``State.sample_t``) minus ``t0`` (the setpoint source's time zero on that clock) and ``x``
    the true carriage position (m). The operator's error at a sample is
    ``source.value(t) - x``: network delay counts against the loop, as it would for a person
    watching. Samples arrive at the slave's ``network.state_hz``.

    The probe is stepped like a node (role ``probe``, after the slave in each instant, every
    ``period``): each step takes in what has arrived, so the in-process bus's decode memo is
    still warm from the other readers of the same States.

    Example:
        >>> from net import AxisGains, LocalBus
        >>> from master.setpoints import make_source
        >>> bus, keys = LocalBus(), Keys("doc")
        >>> probe = Probe(bus, keys)
        >>> g = AxisGains(kp=1.0, ki=0.0, kd=0.0)
        >>> for k in range(1, 11):
        ...     bus.publish(keys.state, State(x=0.9e-4, xdot=0.0, theta=0.0, thetadot=0.0, ex=0.0,
        ...         etheta=0.0, ux=0.0, utheta=0.0, gains_axial=g, gains_rotation=g, sp_seq=k,
        ...         stale_drops=0, rejects=0, sim_t=k * 0.1, seq=k, sender="s", t=k * 0.1).encode())
        >>> src = make_source({"kind": "constant", "value_mm": 0.1, "duration_s": 1.0})
        >>> round(probe.metrics(src).summary()["final_error_mm"]["mean"], 6)
        0.01
    """

    role = "probe"

    def __init__(self, bus: Bus, keys: Keys, *, t0: float = 0.0, period: float = 0.01) -> None:
        self.period = period
        self._inbox = bus.subscribe(keys.state)
        self._decode = Decoder(State, log)
        self.t0 = t0
        self._t: list[float] = []
        self._x: list[float] = []
        self._tip: list[float] = []
        self._has_tip = False

    def collect(self, now: float = math.inf) -> int:
        """Take in the states received so far; returns how many."""
        states = self._decode(self._inbox.drain(now))
        t0 = self.t0
        for st in states:
            self._t.append(st.sample_t - t0)
            self._x.append(st.x)
            tip = st.tip_x
            if tip is not None:
                self._has_tip = True
            self._tip.append(math.nan if tip is None else tip)
        return len(states)

    def step(self, now: float) -> None:
        self.collect(now)

    def summary(self) -> dict:
        return {"states_measured": len(self._t), "rejects": self._decode.rejects}

    @property
    def n(self) -> int:
        return len(self._t)

    def samples(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """``(t, x, tip_x)`` of every sample so far, in time order (tip ``None`` if no tip)."""
        t = np.asarray(self._t)
        order = np.argsort(t, kind="stable")
        tip = np.asarray(self._tip)[order] if self._has_tip else None
        return t[order], np.asarray(self._x)[order], tip

    def errors_mm(self, source: SetpointSource, t_from: float, t_to: float) -> np.ndarray:
        """The operator's errors (mm) of the samples with ``t_from < t <= t_to``, in order."""
        t, x, _ = self.samples()
        keep = (t > t_from + 1e-9) & (t <= t_to + 1e-9)
        return (source.axial_at(t[keep]) - x[keep]) * 1e3  # as the tuner computes it

    def metrics(self, source: SetpointSource, *, duration: float | None = None,
                windows: list[tuple[float, float]] | None = None, tip: bool = False,
                ) -> RunMetrics:
        """:func:`run_metrics` of the samples up to ``duration`` over ``windows`` (default: the
        source's), keeping only the windows the samples covered: those that ended by the last
        sample, counting the samples after ``duration`` too (a run cut short reports what it
        completed; a window that ends at ``duration`` is kept when States kept coming after it,
        even if the ones right at its end were lost or late, and is measured from its last
        sample). ``tip=True`` measures the catheter tip instead."""
        self.collect()
        t, x, tips = self.samples()
        y = tips if tip else x
        if y is None:
            raise ValueError("no tip position in the states: the plant has no tip")
        keep = t > 0.0
        t, y = t[keep], y[keep]
        if not len(t):
            raise ValueError("no state samples in the run: nothing to measure")
        step = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
        last = t[-1]
        if duration is not None:
            last = min(last, duration)
            keep = t <= duration + 1e-9
            t, y = t[keep], y[keep]
            if not len(t):
                raise ValueError("no state samples in the run: nothing to measure")
        wins = source.windows() if windows is None else list(windows)
        wins = [w for w in wins if w[1] <= last + 1.5 * step + 1e-9]
        return run_metrics(t, source.axial_at(t), y, wins)
