"""A stability shield for a learning tuner: cut the gains the moment the loop diverges.

A tuner that explores gain sets - or one that picked a set that suits one plant on a plant
with a delayed loop - can make the loop unstable. Waiting for the end of the tuning window to
react lets the oscillation grow for a whole window (1 s at the paper's period: enough to reach
millimetres with the loop closed across 100 ms of network). The shield watches every state the
tuner node receives, between decisions, and trips when the loop is diverging.

**Trip rule.** A stable loop's error oscillates with shrinking peaks: after a setpoint step the
error starts at the step and each overshoot is smaller than the swing before it. So the shield
follows the peaks of the error's half-cycles (between sign changes) and trips when a half-cycle
peaks above ``growth`` times the one before plus ``floor_mm``. A setpoint step adds its size to
what the next peak may reach. On a trip it commands ``backoff`` times the current gains (all
three, clipped into the bounds; lowering the loop gain is what restores the phase margin of a
delayed loop), takes the tripping peak as the one to beat (another trip needs the oscillation to
grow again) and stays quiet for ``holdoff_s`` while the new gains cross the link.

**Ceiling.** A trip also caps every later command of the run at ``ceiling`` times the gains
that tripped (each gain on its own; :meth:`Shield.limit`; by default the backed-off gains
themselves, since half-way is still unstable in a loop whose delay costs a gain margin of a
few): a tuner that chose a diverging set once - a learning one that keeps preferring it, say -
cannot go back to it.

The tuner then sees the backed-off gains as the gains in effect (the slave reports them); a
tuner that tracks its own commanded gains is told through its ``shielded(gains)`` method. The
shield is part of a tuner (:attr:`Tuner.shield`), stepped by :class:`tuner.node.TunerNode` in
the env, the lockstep runner and the tuner process alike, so training sees what deployment does.

Example:
    >>> from slave import GainBounds, Gains
    >>> s = Shield(ShieldConfig(), GainBounds(0.01, 10.0))
    >>> g = Gains(3, 1, 3)
    >>> [s.check(t=0.1 * i, error_mm=e, setpoint_mm=0.1, gains=g) for i, e in
    ...  enumerate([0.1, 0.05, -0.04, -0.01, 0.02, 0.0])]  # a step, decaying: no trip
    [None, None, None, None, None, None]
    >>> [s.check(t=1 + 0.1 * i, error_mm=e, setpoint_mm=0.1, gains=g) for i, e in
    ...  enumerate([0.1, -0.15])]  # the swing beyond the last peak (0.1) by 1.25 x + 0.05
    [None, None]
    >>> g2 = s.check(t=1.2, error_mm=-0.25, setpoint_mm=0.1, gains=g)  # grown: trip
    >>> [round(v, 6) for v in g2.as_tuple()], s.trips
    ([0.9, 0.3, 0.9], 1)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from slave import GainBounds, Gains


@dataclass(frozen=True)
class ShieldConfig:
    """The trip rule's parameters (mm, s); validated at construction.

    Attributes:
        growth: trip when a half-cycle of the error peaks above ``growth`` times the last one
            (> 1: a stable loop's peaks shrink).
        floor_mm: added to the threshold, so that a step of nothing does not trip on noise.
        backoff: factor on all three gains at a trip, in (0, 1).
        holdoff_s: no second trip within this long of one (the new gains' trip across the
            link: the errors arriving meanwhile are still the old gains').
        quiet_before_s: no trip this close before the next decision (which changes the gains
            anyway) or after a decision that changed them: two changes so close together
            would meet the slave's ``safety.max_gain_rate`` (100 per s refuses a change of 10
            within 0.1 s).
        ceiling: after a trip, later commands are capped at this times the gains that tripped,
            in (0, 1].
    """

    growth: float = 1.25
    floor_mm: float = 0.05
    backoff: float = 0.3
    holdoff_s: float = 0.3
    quiet_before_s: float = 0.12
    ceiling: float = 0.3

    def __post_init__(self) -> None:
        checks = (("growth", self.growth, 1.0, math.inf, "> 1"),
                  ("floor_mm", self.floor_mm, 0.0, math.inf, "> 0 mm"),
                  ("backoff", self.backoff, 0.0, 1.0, "in (0, 1)"),
                  ("holdoff_s", self.holdoff_s, -1e-300, math.inf, ">= 0 s"),
                  ("quiet_before_s", self.quiet_before_s, -1e-300, math.inf, ">= 0 s"),
                  ("ceiling", self.ceiling, 0.0, 1.0 + 1e-12, "in (0, 1]"))
        for name, v, lo, hi, what in checks:
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                    and lo < v < hi):
                raise ValueError(f"ShieldConfig.{name} = {v!r}: expected a finite value {what}")


class Shield:
    """The trip rule over one run (see the module docstring); :meth:`reset` starts a run."""

    def __init__(self, config: ShieldConfig, bounds: GainBounds) -> None:
        self.config = config
        self.bounds = bounds
        self.reset()

    def reset(self) -> None:
        self.trips = 0
        self._setpoint: float | None = None
        self._peak = 0.0       # |error| peak of the current half-cycle
        self._prev_peak = 0.0  # the peak to beat: the last half-cycle's (plus any step since)
        self._sign = 0
        self._carry = 0.0      # a step's allowance, held over the half-cycle it falls in
        self._quiet_until = -math.inf
        #: The cap on commands after a trip (``None`` before the first).
        self.ceiling: Gains | None = None

    def hold(self, t: float) -> None:
        """A decision changed the gains at ``t``: no trip for ``quiet_before_s`` (the slave's
        gain-rate limit would refuse a second change so soon)."""
        self._quiet_until = max(self._quiet_until, t + self.config.quiet_before_s)

    def check(self, *, t: float, error_mm: float, setpoint_mm: float, gains: Gains,
              until_decision: float = math.inf) -> Gains | None:
        """One state received at ``t`` (s), ``until_decision`` s before the tuner's next
        decision: the backed-off gains if the loop is diverging, else ``None``."""
        c = self.config
        e = error_mm if math.isfinite(error_mm) else math.copysign(math.inf, error_mm or 1.0)
        a = abs(e)
        if self._setpoint is None or setpoint_mm != self._setpoint:
            # a step adds its size to what the error may reach; the first state starts the run
            step = a if self._setpoint is None else abs(setpoint_mm - self._setpoint)
            self._setpoint = setpoint_mm
            self._prev_peak = self._carry = max(self._prev_peak, self._peak) + step
            self._peak, self._sign = a, (e > 0) - (e < 0)
        else:
            sign = (e > 0) - (e < 0)
            if sign and sign != self._sign and a > 0.5 * c.floor_mm:  # a new half-cycle
                # the part-swing since a step is not a whole half-cycle: the step's allowance
                # holds until one has passed
                self._prev_peak = max(self._peak, self._carry)
                self._carry, self._peak, self._sign = 0.0, a, sign
            else:
                self._peak = max(self._peak, a)
        if (t < self._quiet_until or until_decision < c.quiet_before_s
                or self._peak <= c.growth * self._prev_peak + c.floor_mm):
            return None
        self.trips += 1
        self._prev_peak = self._peak if math.isfinite(self._peak) else self._prev_peak
        self._quiet_until = t + c.holdoff_s
        cap = Gains(gains.kp * c.ceiling, gains.ki * c.ceiling, gains.kd * c.ceiling)
        self.ceiling = cap if self.ceiling is None else self.limit(cap)
        b = c.backoff
        return self.bounds.clip(Gains(gains.kp * b, gains.ki * b, gains.kd * b))

    def limit(self, gains: Gains) -> Gains:
        """``gains`` under the ceiling left by the trips so far (each gain on its own,
        clipped into the bounds); unchanged before the first trip."""
        c = self.ceiling
        if c is None:
            return gains
        return self.bounds.clip(Gains(min(gains.kp, c.kp), min(gains.ki, c.ki), min(gains.kd, c.kd)))


__all__ = ["Shield", "ShieldConfig"]
