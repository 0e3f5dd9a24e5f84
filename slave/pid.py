"""The PID of the paper's Eq. 2-3, one instance per axis, with the safety a real drive needs.

    e  = s * (setpoint - y)                       (Eq. 2, s converts SI to controller units)
    u  = kp e + I + d_scale * kd * D              (Eq. 3, D-term scaled by 0.1 as in the paper)
    I += ki e dt                                  (stored already multiplied by ki)
    D  = first-order filtered  -s dy/dt           (derivative on measurement: no setpoint kick)

* **Bumpless gain changes.** The integral is kept already multiplied by ki, so a new ki never
  rescales past error; and at a gain change the integral absorbs the jump of the proportional
  and derivative terms, so the output is continuous.
* **Anti-windup** by conditional integration: while the output is saturated, error that would
  drive it further into saturation is not integrated, and the integral itself is clamped to the
  output range.
* **Gain validation.** Non-finite gains and gains outside the bounds raise :class:`GainError`
  naming the value and the bounds; the controller keeps its last good gains. Gains are swapped
  as one tuple, so a reader on another thread never sees a half-updated set.
* **Non-finite inputs** (setpoint or measurement) are rejected: the controller holds its last
  output and counts the reject instead of propagating NaN to the actuator.

Example:
    >>> pid = Pid(Gains(1.2, 1.0, 0.01), dt=1e-3, u_limit=5.0, error_scale=1000.0,
    ...           bounds=GainBounds(0.01, 10.0))
    >>> round(pid.update(setpoint=1e-4, measurement=0.0), 4)   # 0.1 mm error, kp = 1.2 N/mm
    0.1201
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

#: The paper's D-term scale ("further scaled with a factor of 0.1 to increase stability").
D_SCALE = 0.1


class GainError(ValueError):
    """A gain set that the controller refuses (non-finite or outside its bounds)."""


@dataclass(frozen=True)
class GainBounds:
    """Inclusive bounds [lo, hi] that every gain of a set must lie in (paper: [1e-2, 1.0])."""

    lo: float = field(default=1e-2, metadata={"doc": "the lowest gain (kp, ki, kd) allowed"})
    hi: float = field(default=1.0, metadata={"doc": "the highest gain (kp, ki, kd) allowed"})

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lo) and math.isfinite(self.hi) and 0.0 <= self.lo < self.hi):
            raise ValueError(
                f"gain bounds [{self.lo!r}, {self.hi!r}]: expected finite 0 <= lo < hi"
            )

    def check(self, gains: Gains) -> Gains:
        """Return ``gains`` if every gain is finite and inside the bounds, else raise."""
        for name in ("kp", "ki", "kd"):
            v = getattr(gains, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and self.lo <= v <= self.hi):
                raise GainError(
                    f"{name} = {v!r}: expected a finite gain in [{self.lo:g}, {self.hi:g}]"
                )
        return gains

    def clip(self, gains: Gains) -> Gains:
        """The nearest gain set inside the bounds."""
        c = lambda v: min(max(v, self.lo), self.hi)  # noqa: E731
        return Gains(c(gains.kp), c(gains.ki), c(gains.kd))


@dataclass(frozen=True)
class Gains:
    """One PID gain set in controller units (axial: kp N/mm, ki N/(mm s), kd N s/mm)."""

    kp: float = field(metadata={"unit": "N/mm", "doc": "proportional gain"})
    ki: float = field(metadata={"unit": "N/(mm s)", "doc": "integral gain"})
    kd: float = field(metadata={"unit": "N s/mm", "doc": "derivative gain (applied times d_scale)"})

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.kp, self.ki, self.kd)


#: The paper's base gains (kp, ki, kd) = (1.2, 1.0, 0.01).
BASE_GAINS = Gains(1.2, 1.0, 0.01)


class Pid:
    """Discrete PID for one axis; ``update`` is called once per control period."""

    __slots__ = (
        "dt", "u_limit", "error_scale", "bounds", "d_scale", "d_alpha",
        "_g", "_i", "_d", "_y_prev", "_e", "_u", "rejected_inputs", "gain_changes",
    )

    def __init__(
        self,
        gains: Gains,
        *,
        dt: float,
        u_limit: float,
        error_scale: float = 1.0,
        bounds: GainBounds | None = None,
        d_scale: float = D_SCALE,
        d_filter_tau: float = 5e-3,
    ) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt = {dt!r}: expected a finite period > 0 s")
        if not (math.isfinite(u_limit) and u_limit > 0):
            raise ValueError(f"u_limit = {u_limit!r}: expected a finite output limit > 0")
        if not (math.isfinite(error_scale) and error_scale > 0):
            raise ValueError(f"error_scale = {error_scale!r}: expected a finite scale > 0")
        if not (math.isfinite(d_scale) and d_scale >= 0):
            raise ValueError(f"d_scale = {d_scale!r}: expected a finite scale >= 0")
        if not (math.isfinite(d_filter_tau) and d_filter_tau >= 0):
            raise ValueError(f"d_filter_tau = {d_filter_tau!r}: expected a finite time >= 0 s")
        self.dt = dt
        self.u_limit = u_limit
        self.error_scale = error_scale
        self.bounds = bounds or GainBounds()
        self.d_scale = d_scale
        self.d_alpha = dt / (d_filter_tau + dt)
        self._g = self.bounds.check(gains).as_tuple()
        self.rejected_inputs = 0
        #: Gain sets swapped in since construction (cheap to poll for a change).
        self.gain_changes = 0
        self.reset()

    # -- state -----------------------------------------------------------------------------
    def reset(self) -> None:
        """Clear integral, derivative filter and output (gains are kept)."""
        self._i = 0.0
        self._d = 0.0
        self._y_prev: float | None = None
        self._e = 0.0
        self._u = 0.0

    @property
    def gains(self) -> Gains:
        return Gains(*self._g)

    @property
    def integral(self) -> float:
        """The integral term (already multiplied by ki), in output units."""
        return self._i

    @property
    def output(self) -> float:
        """The last output."""
        return self._u

    @property
    def error(self) -> float:
        """The last error, in controller units (mm or degrees)."""
        return self._e

    def set_gains(self, gains: Gains) -> None:
        """Swap in a new gain set without a bump in the output.

        Raises :class:`GainError` (and keeps the current gains) if any gain is non-finite or
        outside the bounds.
        """
        kp, ki, kd = self.bounds.check(gains).as_tuple()
        okp, _oki, okd = self._g
        # Bumpless transfer: the integral absorbs the change of the P and D terms.
        i = self._i + (okp - kp) * self._e + self.d_scale * (okd - kd) * self._d
        lim = self.u_limit
        self._i = lim if i > lim else (-lim if i < -lim else i)
        self._g = (kp, ki, kd)
        self.gain_changes += 1

    # -- the control law -------------------------------------------------------------------
    def update(self, setpoint: float, measurement: float) -> float:
        """One control period: return the saturated output for this setpoint and measurement."""
        if not (math.isfinite(setpoint) and math.isfinite(measurement)):
            self.rejected_inputs += 1
            return self._u
        kp, ki, kd = self._g
        s = self.error_scale
        e = s * (setpoint - measurement)
        y_prev = self._y_prev
        if y_prev is None:
            d = 0.0
        else:
            d = self._d + self.d_alpha * (-s * (measurement - y_prev) / self.dt - self._d)
        self._y_prev = measurement
        lim = self.u_limit
        i = self._i
        pd = kp * e + self.d_scale * kd * d
        u = pd + i
        # Conditional integration: integrate unless saturated in the direction of the error.
        if not ((u >= lim and e > 0.0) or (u <= -lim and e < 0.0)):
            i += ki * e * self.dt
            i = lim if i > lim else (-lim if i < -lim else i)
            u = pd + i
        u = lim if u > lim else (-lim if u < -lim else u)
        self._i = i
        self._d = d
        self._e = e
        self._u = u
        return u
