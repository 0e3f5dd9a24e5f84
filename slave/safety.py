"""Slave safety: what the control stack does when the operator, the tuner or the link fails.

A :class:`Supervisor` sits between the slave node's inputs and the control core. Every tick it
decides the **mode**:

``waiting``  no setpoint yet: hold the start position.
``running``  tracking the newest valid setpoint.
``hold``     the setpoint watchdog fired (no valid setpoint for ``watchdog_s``): hold the
             position measured at that moment instead of chasing a stale target.
``stopped``  still nothing ``stop_after_s`` later, or a position / velocity limit was crossed:
             a controlled stop, the motor command ramps to zero over ``stop_ramp_s`` and stays
             off. Fresh setpoints resume tracking (a restarted master is picked up) unless a
             limit fault is latched.
``estop``    an e-stop command: motors off at once, latched until a ``reset`` command.

Setpoints are clamped to the soft position limit before they reach the PID. Gains are guarded
too: a gain set that changes any gain faster than ``max_gain_rate`` (gain units per second,
since that tuner's last accepted change) is refused, and when the tuner is gone (its liveliness
token disappeared, or no gains message for ``tuner_timeout_s``: it republishes every second) the
slave falls back to ``safe_gains`` if configured, else keeps its last good gains.

Example:
    >>> sup = Supervisor(SafetyConfig(watchdog_s=0.5))
    >>> sup.on_setpoint(0.0)
    >>> sup.update(0.3, x=0.0, v=0.0).mode, sup.update(0.6, x=0.0, v=0.0).mode
    ('running', 'hold')
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sim.params import check_fields, spec
from slave.pid import Gains


@dataclass(frozen=True)
class SafetyConfig:
    """Safety limits and timeouts of the slave (validated; see the module docstring). Each
    field's range, unit and reason is declared once, here (the scenario's ``[safety]`` table
    reads them)."""

    PREFIX = "safety"
    watchdog_s: float = spec(0.5, 0.001, 3600, "s", "no valid setpoint this long: hold position")
    stop_after_s: float = spec(2.0, 0.0, 3600, "s", "holding this long: a controlled stop")
    stop_ramp_s: float = spec(0.5, 0.0, 60, "s", "motor command ramp to zero in a stop")
    position_limit_m: float = spec(0.1, 1e-6, 10, "m", "soft position limit (the stroke)")
    velocity_limit_m_s: float = spec(0.05, 1e-6, 100, "m/s", "soft velocity limit")
    max_gain_rate: float = spec(
        100.0, 1e-6, 1e9, "/s", "gain units per second: far above any tuner here, it stops a "
        "tuner slamming gains across the range every tick (0.01 <-> 10 at 1 kHz: 1e4 /s)")
    tuner_timeout_s: float = spec(3.0, 0.01, 3600, "s", "no gains this long: the tuner is lost")
    safe_gains: Gains | None = field(default=None, metadata={
        "doc": "gains the slave falls back to when the tuner is lost (default: keep the last)"})

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class Decision:
    """What the control core must do this tick."""

    mode: str
    #: Target to hold (axial m, rotation rad); ``None`` = track the commanded setpoint.
    hold_at: tuple[float, float] | None
    #: Scale of the motor command: 1 normally, ramping to 0 in a stop, 0 in an e-stop.
    output_scale: float


#: The decision of almost every tick: tracking, full output (shared: decisions are immutable).
_RUNNING = Decision("running", None, 1.0)


class Supervisor:
    """The slave's safety state machine (one per slave; clock-agnostic: times are given)."""

    def __init__(self, config: SafetyConfig | None = None) -> None:
        self.config = config or SafetyConfig()
        self.mode = "waiting"
        self.reason = ""
        self._last_setpoint: float | None = None
        self._hold_at: tuple[float, float] = (0.0, 0.0)
        self._hold_since = 0.0
        self._stop_since = 0.0
        self._fault = False
        self._last_gains_t: float | None = None
        self._last_gain_change: dict[str, float] = {}
        self.tuner_alive = True
        self.events: list[tuple[float, str]] = []

    # -- inputs ----------------------------------------------------------------------------
    def on_setpoint(self, now: float) -> None:
        self._last_setpoint = now

    def clamp(self, x: float) -> float:
        lim = self.config.position_limit_m
        return lim if x > lim else (-lim if x < -lim else x)

    def on_command(self, command: str, now: float, reason: str = "",
                   position: tuple[float, float] = (0.0, 0.0)) -> None:
        if command == "estop":
            if self.mode != "estop":
                self._event(now, f"estop ({reason or 'command'})")
                self._hold_at = position
            self.mode = "estop"
        elif command == "reset" and self.mode in ("estop", "stopped"):
            self._fault = False
            self._event(now, "reset")
            # Hold where it is (the hold target was frozen on entry); fresh setpoints resume.
            self.mode = "waiting" if self._last_setpoint is None else "hold"
            self._hold_since = now

    def gains_ok(self, old: Gains, new: Gains, now: float, sender: str = "") -> str | None:
        """``None`` if ``new`` may replace ``old`` now, else why not (rate limit).

        A tuner's first gain set is its starting point and is only bounds-checked; after that
        its changes are rate limited."""
        self._last_gains_t = now
        last = self._last_gain_change.get(sender)
        if last is not None:
            dt = max(now - last, 1e-3)
            rate = self.config.max_gain_rate
            for name in ("kp", "ki", "kd"):
                a, b = getattr(old, name), getattr(new, name)
                if abs(b - a) / dt > rate:
                    return (f"{name} {a:.4g} -> {b:.4g} in {dt:.3g} s changes faster than "
                            f"safety.max_gain_rate = {rate:g} per s")
        self._last_gain_change[sender] = now
        return None

    def first_gains(self, key: str, now: float) -> None:
        """Remember when ``key`` (sender/axis) was first seen, so its later changes are rated."""
        self._last_gain_change.setdefault(key, now)

    def on_gains_seen(self, now: float) -> None:
        self._last_gains_t = now

    def tuner_lost(self, now: float) -> bool:
        """Whether the tuner counts as dead now (token gone, or silent too long)."""
        t = self._last_gains_t
        silent = t is not None and now - t > self.config.tuner_timeout_s
        return (not self.tuner_alive) or silent

    # -- the decision ----------------------------------------------------------------------
    def _event(self, now: float, what: str) -> None:
        self.events.append((now, what))
        self.reason = what

    def update(self, now: float, *, x: float, v: float, theta: float = 0.0) -> Decision:
        c = self.config
        if self.mode == "estop":
            return Decision("estop", self._hold_at, 0.0)
        if abs(x) > c.position_limit_m * 1.05 or abs(v) > c.velocity_limit_m_s:
            if not self._fault:
                self._fault = True
                self._event(now, f"limit: x = {x * 1e3:.3f} mm, v = {v * 1e3:.3f} mm/s")
                self.mode = "stopped"
                self._stop_since = now
                self._hold_at = (self.clamp(x), theta)
        last = self._last_setpoint
        fresh = last is not None and now - last <= c.watchdog_s
        if self.mode == "waiting":
            if fresh:
                self.mode = "running"
            else:
                return Decision("waiting", self._hold_at, 1.0)
        if self.mode == "stopped":
            if fresh and not self._fault and last is not None and last > self._stop_since:
                self._event(now, "setpoints resumed")
                self.mode = "running"
            else:
                ramp = c.stop_ramp_s
                scale = 0.0 if ramp <= 0 else max(0.0, 1.0 - (now - self._stop_since) / ramp)
                return Decision("stopped", self._hold_at, scale)
        if self.mode == "running":
            if fresh:
                return _RUNNING
            self.mode = "hold"
            self._hold_at = (x, theta)
            self._hold_since = now
            self._event(now, f"watchdog: no setpoint for {c.watchdog_s:g} s, holding")
        # hold
        if fresh:
            self._event(now, "setpoints resumed")
            self.mode = "running"
            return _RUNNING
        if now - self._hold_since >= c.stop_after_s:
            self.mode = "stopped"
            self._stop_since = now
            self._event(now, "controlled stop")
            return Decision("stopped", self._hold_at, 1.0)
        return Decision("hold", self._hold_at, 1.0)
