"""Setpoint sources: what the operator side asks the slave to do, as a function of time.

Every source gives the axial target in metres and the rotation target in radians at any time
``t`` (seconds since the start of the run), and splits the run into evaluation *windows*: one
per held setpoint, over which the metrics of :mod:`master.metrics` are computed. Parameters are
given in the units a person types (mm, degrees) and validated at construction with a message
naming the value and the allowed range.

Sources (all seeded where random):

* ``gaussian`` - the paper's protocol: ``count`` setpoints ~ N(mean, std) mm, each held
  ``hold_s``; optionally the first ``zero_first`` held at 0 (the paper's first 10 tuning turns).
* ``constant`` - one value (the paper's 1 mm hardware trial).
* ``step`` - a list of levels, each held ``hold_s``.
* ``ramp`` - from ``start_mm`` at ``rate_mm_s`` up to ``end_mm``, then held.
* ``sine`` - ``offset_mm + amplitude_mm sin(2 pi f t)``.
* ``file`` - a CSV of ``time_s, position_mm[, rotation_deg]`` rows, held between rows.

Example:
    >>> src = make_source({"kind": "gaussian", "count": 3, "hold_s": 0.5}, seed=1)
    >>> len(src.windows()), src.duration
    (3, 1.5)
"""

from __future__ import annotations

import bisect
import csv
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

MM = 1e-3
DEG = math.pi / 180.0

#: Largest |position| a source may ask for (m): the carriage stroke.
MAX_POSITION_M = 0.15
MAX_ROTATION_RAD = 4 * math.pi


class SetpointError(ValueError):
    """A setpoint source configured with a bad value."""


def _num(name: str, value: Any, lo: float, hi: float, unit: str, *, lo_open: bool = False,
         integer: bool = False) -> float:
    ok_type = isinstance(value, int) if integer else isinstance(value, (int, float))
    ok = (
        ok_type
        and not isinstance(value, bool)
        and math.isfinite(value)
        and (value > lo if lo_open else value >= lo)
        and value <= hi
    )
    if not ok:
        kind = "an integer" if integer else "a finite number"
        b = "(" if lo_open else "["
        want = f"expected {kind} in {b}{lo:g}, {hi:g}] {unit}".rstrip()
        raise SetpointError(f"setpoints.{name} = {value!r}: {want}")
    return value


class SetpointSource:
    """Base class: piecewise-held values with evaluation windows."""

    kind = "base"

    def __init__(self, times: np.ndarray, axial_m: np.ndarray, rotation_rad: np.ndarray,
                 duration: float, windows: list[tuple[float, float]] | None = None) -> None:
        self._times = [float(t) for t in times]
        self._axial = [float(v) for v in axial_m]
        self._rot = [float(v) for v in rotation_rad]
        self.duration = float(duration)
        self._windows = windows
        for v in self._axial:
            if abs(v) > MAX_POSITION_M:
                raise SetpointError(
                    f"setpoint {v / MM:.6g} mm is outside the carriage stroke "
                    f"[-{MAX_POSITION_M / MM:g}, {MAX_POSITION_M / MM:g}] mm"
                )

    def value(self, t: float) -> tuple[float, float]:
        """(axial m, rotation rad) at time ``t`` (held before the first and after the last)."""
        i = bisect.bisect_right(self._times, t + 1e-12) - 1
        if i < 0:
            i = 0
        return self._axial[i], self._rot[i]

    def axial_at(self, t: np.ndarray) -> np.ndarray:
        """The axial value (m) at each time of ``t`` (vectorised :meth:`value`)."""
        i = np.searchsorted(np.asarray(self._times), np.asarray(t, dtype=float) + 1e-12,
                            side="right") - 1
        return np.asarray(self._axial)[np.clip(i, 0, None)]

    def windows(self) -> list[tuple[float, float]]:
        """Evaluation windows ``(t_start, t_end)``: by default one per held value."""
        if self._windows is not None:
            return list(self._windows)
        ts = self._times + [self.duration]
        return [(ts[i], ts[i + 1]) for i in range(len(self._times)) if ts[i + 1] > ts[i]]

    @property
    def change_times(self) -> list[float]:
        return list(self._times)


class Held(SetpointSource):
    """A list of values each held for the same time (gaussian, constant and step are these)."""

    def __init__(self, kind: str, axial_m: np.ndarray, hold_s: float,
                 rotation_rad: np.ndarray | None = None) -> None:
        self.kind = kind
        n = len(axial_m)
        times = np.arange(n) * hold_s
        rot = np.zeros(n) if rotation_rad is None else rotation_rad
        super().__init__(times, axial_m, rot, n * hold_s)
        self.hold_s = hold_s


class Function(SetpointSource):
    """A continuous setpoint sampled at the control rate, evaluated in fixed windows."""

    def __init__(self, kind: str, fn, duration: float, window_s: float, dt: float = 1e-3) -> None:
        self.kind = kind
        n = max(1, int(round(duration / dt)))
        times = np.arange(n) * dt
        axial = np.array([fn(t) for t in times])
        w = int(round(duration / window_s))
        wins = [(i * window_s, min((i + 1) * window_s, duration)) for i in range(max(w, 1))]
        super().__init__(times, axial, np.zeros(n), duration, windows=wins)


def _rotation(cfg: Mapping[str, Any], n: int) -> np.ndarray:
    deg = _num("rotation_deg", cfg.get("rotation_deg", 0.0), -720, 720, "deg")
    return np.full(n, deg * DEG)


_ALLOWED = {
    "gaussian": {"kind", "mean_mm", "std_mm", "count", "hold_s", "zero_first", "rotation_deg",
                 "clip_mm"},
    "constant": {"kind", "value_mm", "duration_s", "hold_s", "rotation_deg"},
    "step": {"kind", "levels_mm", "hold_s", "rotation_deg"},
    "ramp": {"kind", "start_mm", "end_mm", "rate_mm_s", "duration_s", "window_s"},
    "sine": {"kind", "offset_mm", "amplitude_mm", "freq_hz", "duration_s", "window_s"},
    "file": {"kind", "path", "window_s"},
}

KINDS = tuple(_ALLOWED)


def setpoint_keys(kind: str) -> set[str]:
    """The keys a ``[setpoints]`` table of ``kind`` may have (empty for an unknown kind).

    Example:
        >>> sorted(setpoint_keys("file"))
        ['kind', 'path', 'window_s']
    """
    return set(_ALLOWED.get(kind, ()))


def make_source(cfg: Mapping[str, Any], *, seed: int = 0, base_dir: Path | None = None,
                dt: float = 1e-3) -> SetpointSource:
    """Build a source from a mapping (a scenario's ``[setpoints]`` table)."""
    kind = cfg.get("kind", "gaussian")
    if kind not in _ALLOWED:
        raise SetpointError(f"setpoints.kind = {kind!r}: expected one of {', '.join(KINDS)}")
    unknown = sorted(set(cfg) - _ALLOWED[kind])
    if unknown:
        raise SetpointError(
            f"setpoints.{unknown[0]}: unknown key for kind {kind!r}; "
            f"allowed: {', '.join(sorted(_ALLOWED[kind]))}"
        )
    g = cfg.get
    if kind == "gaussian":
        mean = _num("mean_mm", g("mean_mm", 0.1), -150, 150, "mm")
        std = _num("std_mm", g("std_mm", 0.05), 0, 150, "mm")
        count = int(_num("count", g("count", 100), 1, 1_000_000, "", integer=True))
        hold = _num("hold_s", g("hold_s", 1.0), 0, 3600, "s", lo_open=True)
        zeros = int(_num("zero_first", g("zero_first", 0), 0, count, "", integer=True))
        clip = _num("clip_mm", g("clip_mm", 150.0), 0, 150, "mm", lo_open=True)
        rng = np.random.default_rng(seed)
        vals = np.clip(rng.normal(mean, std, count), -clip, clip)
        vals[:zeros] = 0.0
        return Held(kind, vals * MM, hold, _rotation(cfg, count))
    if kind == "constant":
        value = _num("value_mm", g("value_mm", 1.0), -150, 150, "mm")
        dur = _num("duration_s", g("duration_s", 5.0), 0, 86400, "s", lo_open=True)
        hold = _num("hold_s", g("hold_s", dur), 0, dur, "s", lo_open=True)
        n = max(1, int(round(dur / hold)))
        return Held(kind, np.full(n, value * MM), dur / n, _rotation(cfg, n))
    if kind == "step":
        levels = g("levels_mm", [0.0, 0.1])
        if not isinstance(levels, list) or not levels:
            raise SetpointError(f"setpoints.levels_mm = {levels!r}: expected a non-empty list of mm")
        vals = np.array([_num("levels_mm[]", v, -150, 150, "mm") for v in levels])
        hold = _num("hold_s", g("hold_s", 1.0), 0, 3600, "s", lo_open=True)
        return Held(kind, vals * MM, hold, _rotation(cfg, len(vals)))
    if kind == "ramp":
        start = _num("start_mm", g("start_mm", 0.0), -150, 150, "mm")
        end = _num("end_mm", g("end_mm", 1.0), -150, 150, "mm")
        rate = _num("rate_mm_s", g("rate_mm_s", 0.5), 0, 1000, "mm/s", lo_open=True)
        dur = _num("duration_s", g("duration_s", abs(end - start) / rate + 1.0), 0, 86400, "s",
                   lo_open=True)
        win = _num("window_s", g("window_s", 0.5), 0, dur, "s", lo_open=True)
        sign = 1.0 if end >= start else -1.0

        def ramp(t: float) -> float:
            v = start + sign * rate * t
            return (min(v, end) if sign > 0 else max(v, end)) * MM

        return Function(kind, ramp, dur, win, dt)
    if kind == "sine":
        off = _num("offset_mm", g("offset_mm", 0.0), -150, 150, "mm")
        amp = _num("amplitude_mm", g("amplitude_mm", 0.1), 0, 150, "mm")
        f = _num("freq_hz", g("freq_hz", 0.5), 0, 100, "Hz", lo_open=True)
        dur = _num("duration_s", g("duration_s", 4.0), 0, 86400, "s", lo_open=True)
        win = _num("window_s", g("window_s", 0.5), 0, dur, "s", lo_open=True)
        return Function(kind, lambda t: (off + amp * math.sin(2 * math.pi * f * t)) * MM, dur,
                        win, dt)
    # file
    path = g("path")
    if not isinstance(path, str) or not path:
        raise SetpointError(f"setpoints.path = {path!r}: expected the path of a CSV file")
    p = Path(path)
    if not p.is_absolute() and base_dir is not None:
        p = base_dir / p
    return load_csv(p, window_s=g("window_s"))


def load_csv(path: Path, window_s: float | None = None) -> SetpointSource:
    """Read ``time_s, position_mm[, rotation_deg]`` rows (a header line is allowed)."""
    if not path.is_file():
        raise SetpointError(f"setpoint file not found: {path}")
    times, pos, rot = [], [], []
    header_allowed = True
    with path.open(newline="") as fh:
        for lineno, row in enumerate(csv.reader(fh), start=1):
            if not row or row[0].strip().startswith("#"):
                continue
            try:
                vals = [float(c) for c in row]
            except ValueError:
                if header_allowed:
                    header_allowed = False
                    continue  # the header line
                raise SetpointError(f"{path}:{lineno}: expected numbers, got {row!r}") from None
            header_allowed = False
            if len(vals) not in (2, 3) or not all(math.isfinite(v) for v in vals):
                raise SetpointError(
                    f"{path}:{lineno}: expected finite time_s, position_mm[, rotation_deg]"
                )
            if times and vals[0] <= times[-1]:
                raise SetpointError(f"{path}:{lineno}: time {vals[0]} s is not increasing")
            times.append(vals[0])
            pos.append(vals[1] * MM)
            rot.append((vals[2] if len(vals) == 3 else 0.0) * DEG)
    if not times:
        raise SetpointError(f"{path}: no setpoint rows")
    last_gap = times[-1] - times[-2] if len(times) > 1 else 1.0
    duration = times[-1] + last_gap
    wins = None
    if window_s is not None:
        w = _num("window_s", window_s, 0, duration, "s", lo_open=True)
        n = max(1, int(round(duration / w)))
        wins = [(i * w, min((i + 1) * w, duration)) for i in range(n)]
    src = SetpointSource(np.array(times), np.array(pos), np.array(rot), duration, wins)
    src.kind = "file"
    return src
