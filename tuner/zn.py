"""Ziegler-Nichols gains from a relay (Astrom-Hagglund) autotune run on the simulated plant.

The relay experiment replaces the PID by an on/off law on the error, in controller units
(mm on the axial axis, degrees on the rotation axis)::

    u = +d  if e > +h,      u = -d  if e < -h,      else u keeps its sign     (e = sp - y)

with the same control period and the same one-sample computation delay as
:class:`slave.SlaveCore` (the force computed from the sample of tick k is applied at tick k+1).
The loop then settles into a limit cycle whose amplitude ``a`` and period ``Pu`` give, by the
describing function of the relay, the ultimate gain and period::

    Ku = 4 d / (pi a)       (N/mm on the axial axis; a is half the peak-to-peak of y)

and the classic Ziegler-Nichols PID table::

    kp = 0.6 Ku,   Ti = Pu / 2,   Td = Pu / 8,   ki = kp / Ti,   kd = kp Td / d_scale

(``d_scale`` because our PID computes ``d_scale * kd * D``: the derivative action is kp Td.)

On the rigid plant the relay gives Ku ~ 2.34 N/mm and Pu ~ 0.647 s, within 4 % of the gain
margin (2.42 N/mm) and phase-crossover period (0.632 s) of the linear model with its sample
delay (tested against python-control). The gap is the describing function's approximation, not
the simulator's: the same relay on the exact discrete linear model gives 2.30 N/mm and 0.651 s.
Hence ZN gains of about (1.40, 4.34, 1.14). Those lie outside the paper's tuning bounds
[1e-2, 1.0] but inside the controller's safety limits (``controller.gain_max``, default 10):
running them needs a controller whose bounds admit them, which is the caller's business (a
``GainError`` from ``SlaveCore.set_gains`` names the offending gain otherwise). A hysteresis
band ``h`` moves the oscillation below the phase crossover (longer Pu); keep it small next to
the amplitude (the default is 0: the encoder noise is far below the limit-cycle amplitude).

Every failure - bad input, a relay too weak to move the carriage across the setpoint, no stable
limit cycle within ``max_time_s`` of simulated time - raises :class:`AutotuneError` (a
``ValueError``) with a message saying what was tried and why it failed. The run is bounded by
``max_time_s``; it never hangs.

Example:
    >>> from sim import PlantParams
    >>> r = relay_autotune(PlantParams.for_variant("rigid"))
    >>> round(r.ku, 2), round(r.pu, 3)
    (2.34, 0.647)
    >>> [round(g, 2) for g in r.gains.as_tuple()]
    [1.4, 4.34, 1.14]
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass, field

from sim import Plant, PlantParams, substeps
from slave import D_SCALE, Gains
from tuner.base import Tuner

#: Controller units per SI unit, per axis (the PID's error scales).
_SCALE = {"axial": 1000.0, "rotation": 180.0 / math.pi}
_UNIT = {"axial": "mm", "rotation": "deg"}
_FORCE_UNIT = {"axial": "N", "rotation": "N m"}


class AutotuneError(ValueError):
    """The relay autotune could not produce Ku and Pu (bad input or no stable limit cycle)."""


@dataclass(frozen=True)
class AutotuneResult:
    """Outcome of a relay autotune: ultimate gain and period, the ZN gains, the cycles used.

    ``ku`` is in output units per controller unit (N/mm on the axial axis), ``pu`` in seconds,
    ``amplitude`` in controller units (mm or degrees). ``periods`` and ``amplitudes`` are the
    full cycles whose agreement declared the limit cycle stable; ``ku``/``pu`` are their means.
    """

    axis: str
    ku: float
    pu: float
    amplitude: float
    relay_amplitude: float
    hysteresis: float
    gains: Gains
    periods: tuple[float, ...] = field(repr=False)
    amplitudes: tuple[float, ...] = field(repr=False)
    cycles_seen: int = 0
    sim_time_s: float = 0.0

    @property
    def cycles_used(self) -> int:
        return len(self.periods)


def zn_gains(ku: float, pu: float, *, d_scale: float = D_SCALE) -> Gains:
    """The classic Ziegler-Nichols PID gains for ultimate gain ``ku`` and period ``pu``.

    Example:
        >>> g = zn_gains(2.0, 0.8)
        >>> round(g.kp, 6), round(g.ki, 6), round(g.kd, 6)     # 1.2, 1.2 / 0.4, 1.2 * 0.1 / 0.1
        (1.2, 3.0, 1.2)
    """
    _check("ku", ku, 0.0, math.inf, "", lo_open=True)
    _check("pu", pu, 0.0, math.inf, "s", lo_open=True)
    _check("d_scale", d_scale, 0.0, math.inf, "", lo_open=True)
    kp = 0.6 * ku
    ti = pu / 2.0
    td = pu / 8.0
    return Gains(kp, kp / ti, kp * td / d_scale)


def _check(name: str, value: object, lo: float, hi: float, unit: str, *,
           lo_open: bool = False, integer: bool = False) -> float:
    ok_type = isinstance(value, int) if integer else isinstance(value, (int, float))
    ok = (
        ok_type
        and not isinstance(value, bool)
        and math.isfinite(value)  # type: ignore[arg-type]
        and (value > lo if lo_open else value >= lo)  # type: ignore[operator]
        and value <= hi  # type: ignore[operator]
    )
    if not ok:
        b = "(" if lo_open else "["
        kind = "an integer" if integer else "a finite number"
        raise AutotuneError(
            f"{name} = {value!r}: expected {kind} in {b}{lo:g}, {hi:g}]{' ' + unit if unit else ''}"
        )
    return value  # type: ignore[return-value]


def _validate(plant_params: PlantParams, *, control_dt: float, axis: str, setpoint: float,
              relay_fraction: float, relay_amplitude: float | None, hysteresis: float,
              sensor: str, delay_ticks: int, skip_cycles: int, cycles: int, rel_tol: float,
              max_time_s: float, d_scale: float, seed: int) -> float:
    """Check every option of :func:`relay_autotune`; return the relay amplitude ``d``."""
    if not isinstance(plant_params, PlantParams):
        raise AutotuneError(
            f"plant_params = {plant_params!r}: expected a sim.PlantParams"
        )
    if axis not in _SCALE:
        raise AutotuneError(f"axis = {axis!r}: expected one of {', '.join(_SCALE)}")
    if sensor not in ("measured", "true"):
        raise AutotuneError(f"sensor = {sensor!r}: expected 'measured' or 'true'")
    if delay_ticks not in (0, 1) or isinstance(delay_ticks, bool):
        raise AutotuneError(f"delay_ticks = {delay_ticks!r}: expected 0 or 1")
    _check("control_dt", control_dt, 0.0, 1.0, "s", lo_open=True)
    _check("setpoint", setpoint, -100.0, 100.0, _UNIT[axis])
    _check("hysteresis", hysteresis, 0.0, 100.0, _UNIT[axis])
    _check("skip_cycles", skip_cycles, 0, 1000, "", integer=True)
    _check("cycles", cycles, 2, 1000, "", integer=True)
    _check("rel_tol", rel_tol, 0.0, 1.0, "", lo_open=True)
    _check("max_time_s", max_time_s, 0.0, 3600.0, "s", lo_open=True)
    _check("d_scale", d_scale, 0.0, math.inf, "", lo_open=True)
    limit = plant_params.axial.force_limit if axis == "axial" else plant_params.rotation_axis.force_limit
    fu = _FORCE_UNIT[axis]
    if relay_amplitude is None:
        _check("relay_fraction", relay_fraction, 0.0, 1.0, "of the force limit", lo_open=True)
        d = relay_fraction * limit
    else:
        d = _check("relay_amplitude", relay_amplitude, 0.0, limit, f"{fu} (the {axis} force limit)",
                   lo_open=True)
    _check("seed", seed, 0, 2**32 - 1, "", integer=True)
    try:
        substeps(control_dt, plant_params.timestep)
    except ValueError as exc:
        raise AutotuneError(str(exc)) from None
    return d


class Relay:
    """The relay law and its limit-cycle detector, one sample at a time (controller units).

    :meth:`step` takes the measured position ``y`` (mm or degrees), returns the relay's output
    (``+-d``) for it and, once ``cycles`` consecutive full cycles agree within ``rel_tol``,
    sets :attr:`result`. The same object runs :func:`relay_autotune`'s bare-plant experiment
    and the relay in the slave's loop on the node stack (:mod:`cathlab.autotune`: through the
    network when the loop crosses it). :meth:`failure` says why no result came.

    Example:
        >>> r = Relay(d=1.0, setpoint=0.0, dt=0.1, skip_cycles=0, cycles=2, rel_tol=0.01)
        >>> for k in range(60):               # a clean square wave of period 2 s, amplitude 1
        ...     _ = r.step(1.0 if (k // 10) % 2 == 0 else -1.0)
        >>> round(r.result.pu, 3), round(r.result.amplitude, 3)
        (2.0, 1.0)
    """

    def __init__(self, *, d: float, setpoint: float, dt: float, hysteresis: float = 0.0,
                 skip_cycles: int = 2, cycles: int = 4, rel_tol: float = 0.01,
                 d_scale: float = D_SCALE, axis: str = "axial") -> None:
        self.d, self.setpoint, self.dt, self.h = d, setpoint, dt, hysteresis
        self.skip_cycles, self.cycles, self.rel_tol = skip_cycles, cycles, rel_tol
        self.d_scale, self.axis = d_scale, axis
        self.u = 0.0
        self.k = 0
        self.result: AutotuneResult | None = None
        self._switches: list[float] = []  # interpolated switch times; a cycle spans two
        self._extremes: list[tuple[float, float]] = []  # (min, max) between switches
        self._lo, self._hi = math.inf, -math.inf
        self.y_min, self.y_max = math.inf, -math.inf
        self.periods: list[float] = []
        self.amps: list[float] = []
        self._e_prev: float | None = None

    def step(self, y: float) -> float:
        """The relay's output for measurement ``y`` (and the cycle bookkeeping)."""
        k, u, h, d = self.k, self.u, self.h, self.d
        e = self.setpoint - y
        self.y_min, self.y_max = min(self.y_min, y), max(self.y_max, y)
        self._lo, self._hi = min(self._lo, y), max(self._hi, y)
        new_u = u
        if u == 0.0:
            new_u = d if e >= 0.0 else -d
        elif u > 0.0 and e < -h:
            new_u = -d
        elif u < 0.0 and e > h:
            new_u = d
        if new_u != u and u != 0.0:
            # The crossing of the threshold happened between the previous sample and this one.
            thr = -h if u > 0.0 else h
            frac = 1.0
            e_prev = self._e_prev
            if e_prev is not None and e != e_prev:
                frac = min(1.0, max(0.0, (thr - e_prev) / (e - e_prev)))
            self._switches.append((k - 1 + frac) * self.dt)
            self._extremes.append((self._lo, self._hi))
            self._lo = self._hi = y
            if len(self._switches) >= 3 and self.result is None:
                self._cycle(k)
        self.u = new_u
        self._e_prev = e
        self.k = k + 1
        return new_u

    def _cycle(self, k: int) -> None:
        sw, ex = self._switches, self._extremes
        self.periods.append(sw[-1] - sw[-3])
        self.amps.append((max(ex[-1][1], ex[-2][1]) - min(ex[-1][0], ex[-2][0])) / 2.0)
        c = self.cycles
        if len(self.periods[self.skip_cycles:]) < c:
            return
        p_last, a_last = self.periods[-c:], self.amps[-c:]
        tol = 1 + self.rel_tol
        if max(p_last) <= tol * min(p_last) and min(a_last) > 0.0 and max(a_last) <= tol * min(a_last):
            pu, a = math.fsum(p_last) / c, math.fsum(a_last) / c
            ku = 4.0 * self.d / (math.pi * a)
            self.result = AutotuneResult(
                axis=self.axis, ku=ku, pu=pu, amplitude=a, relay_amplitude=self.d,
                hysteresis=self.h, gains=zn_gains(ku, pu, d_scale=self.d_scale),
                periods=tuple(p_last), amplitudes=tuple(a_last), cycles_seen=len(self.periods),
                sim_time_s=(k + 1) * self.dt)

    def failure(self, tried: str) -> AutotuneError:
        """Why no stable limit cycle came after the run described by ``tried``."""
        unit, h, c = _UNIT[self.axis], self.h, self.cycles
        if not self._switches:
            sign = "+" if self.u > 0.0 else "-"  # the relay's one and only direction
            threshold = self.setpoint + h if sign == "+" else self.setpoint - h
            return AutotuneError(
                f"relay autotune failed: {tried}: the relay never switched - the position "
                f"stayed in [{self.y_min:.4g}, {self.y_max:.4g}] {unit} and never crossed the "
                f"switching threshold {threshold:g} {unit} (setpoint {sign} hysteresis); raise "
                f"relay_fraction/relay_amplitude or the force limit, or lower the hysteresis")
        need = self.skip_cycles + c
        if len(self.periods) < need:
            return AutotuneError(
                f"relay autotune failed: {tried}: only {len(self.periods)} full cycle(s) "
                f"({len(self._switches)} switches), {need} needed (skip_cycles="
                f"{self.skip_cycles} + cycles={c}); raise max_time_s")
        p_last, a_last = self.periods[-c:], self.amps[-c:]
        p_spread = max(p_last) / min(p_last) - 1.0
        a_spread = max(a_last) / min(a_last) - 1.0 if min(a_last) > 0 else math.inf
        return AutotuneError(
            f"relay autotune failed: {tried}: no stable limit cycle - the last {c} cycles' "
            f"periods differ by {p_spread:.1%} and amplitudes by {a_spread:.1%} (tolerance "
            f"{self.rel_tol:.1%}); raise max_time_s or rel_tol, or add hysteresis if noise makes "
            f"the relay chatter")


def relay_autotune(
    plant_params: PlantParams,
    *,
    control_dt: float = 1e-3,
    axis: str = "axial",
    setpoint: float = 0.1,
    relay_fraction: float = 0.15,
    relay_amplitude: float | None = None,
    hysteresis: float = 0.0,
    sensor: str = "measured",
    delay_ticks: int = 1,
    skip_cycles: int = 2,
    cycles: int = 4,
    rel_tol: float = 0.01,
    max_time_s: float = 60.0,
    d_scale: float = D_SCALE,
    seed: int = 0,
) -> AutotuneResult:
    """Run a relay experiment on a fresh plant and return Ku, Pu and the ZN gains.

    Args:
        plant_params: the plant to identify (a fresh :class:`sim.Plant` is built from it).
        control_dt: control period (s), the same as the controller's.
        axis: ``"axial"`` or ``"rotation"``; the other axis is held at zero force.
        setpoint: centre of the oscillation in controller units (mm or degrees).
        relay_fraction: relay amplitude as a fraction of the axis' force limit (0, 1].
        relay_amplitude: the relay amplitude ``d`` in N (N m); overrides ``relay_fraction``.
        hysteresis: half-width ``h`` of the relay's dead band in controller units (>= 0).
        sensor: ``"measured"`` (the encoder reading the controller sees) or ``"true"``.
        delay_ticks: 1 (as SlaveCore: u of tick k applied at tick k+1) or 0.
        skip_cycles: full cycles discarded as transient before any is used.
        cycles: consecutive full cycles that must agree (and are averaged).
        rel_tol: agreement of those cycles' periods and amplitudes, relative (max/min - 1).
        max_time_s: simulated-time budget; without a stable limit cycle by then it fails.
        d_scale: the controller's D-term scale, for the ZN ``kd``.
        seed: sensor-noise seed of the fresh plant.

    Raises:
        AutotuneError: bad input, or no stable limit cycle within ``max_time_s``.

    Example:
        >>> from sim import PlantParams
        >>> r = relay_autotune(PlantParams.for_variant("rigid"), sensor="true")
        >>> 2.2 < r.ku < 2.6 and 0.6 < r.pu < 0.66
        True
    """
    d = _validate(plant_params, control_dt=control_dt, axis=axis, setpoint=setpoint,
                  relay_fraction=relay_fraction, relay_amplitude=relay_amplitude,
                  hysteresis=hysteresis, sensor=sensor, delay_ticks=delay_ticks,
                  skip_cycles=skip_cycles, cycles=cycles, rel_tol=rel_tol,
                  max_time_s=max_time_s, d_scale=d_scale, seed=seed)
    plant = Plant(plant_params, control_dt=control_dt, seed=seed)
    scale = _SCALE[axis]
    if sensor == "true":
        read = plant.carriage_position if axis == "axial" else plant.rotation_angle
        def sample() -> float:
            return read() * scale
    else:
        idx = 0 if axis == "axial" else 1
        measure = plant.measure
        def sample() -> float:
            return measure()[idx] * scale
    relay = Relay(d=d, setpoint=setpoint, dt=control_dt, hysteresis=hysteresis,
                  skip_cycles=skip_cycles, cycles=cycles, rel_tol=rel_tol, d_scale=d_scale,
                  axis=axis)
    apply, step, axial = plant.apply, plant.step, axis == "axial"
    pending = 0.0
    for _ in range(int(math.ceil(max_time_s / control_dt))):
        u = relay.step(sample())
        if relay.result is not None:
            return relay.result
        if delay_ticks:
            out, pending = pending, u
        else:
            out = u
        if axial:
            apply(out, 0.0)
        else:
            apply(0.0, out)
        step()
    raise relay.failure(
        f"relay +-{d:.4g} {_FORCE_UNIT[axis]} around {setpoint:g} {_UNIT[axis]} on the {axis} "
        f"axis (hysteresis {hysteresis:g} {_UNIT[axis]}, {sensor} position) for {max_time_s:g} s")


class ZieglerNicholsTuner(Tuner):
    """Fixed gains from a relay autotune of the plant it is given (classic ZN PID table).

    The autotune runs once, at the first :meth:`reset`, on a fresh plant built from
    ``plant_params`` (never on the run's own plant), and its result is kept for later resets;
    ``update`` never changes the gains. The axial axis always gets its ZN gains. The rotation
    axis keeps the gains it is given (``rotation="keep"``, the default: the paper evaluates the
    axial axis only), or is autotuned the same way (``rotation="zn"``).

    The ZN gains lie outside the paper's tuning bounds [1e-2, 1.0]; the controller's own safety
    bounds must admit them (a scenario's ``controller.gain_max`` defaults to 10, which does).

    Args:
        plant_params: the plant to autotune.
        control_dt: the controller's period (s).
        d_scale: the controller's D-term scale (for ``kd``).
        rotation: ``"keep"`` or ``"zn"``.
        **autotune: further keyword arguments of :func:`relay_autotune` (``relay_fraction``,
            ``hysteresis``, ``sensor``, ``max_time_s``, ...).

    Example:
        >>> from sim import PlantParams
        >>> from slave import BASE_GAINS
        >>> t = ZieglerNicholsTuner(PlantParams.for_variant("rigid"))
        >>> g = t.reset({"axial": BASE_GAINS, "rotation": BASE_GAINS})
        >>> round(g["axial"].kp, 2), g["rotation"] == BASE_GAINS
        (1.4, True)
    """

    name = "zn"

    def __init__(self, plant_params: PlantParams, control_dt: float = 1e-3, *,
                 d_scale: float = D_SCALE, rotation: str = "keep", **autotune) -> None:
        if not isinstance(plant_params, PlantParams):
            raise AutotuneError(f"plant_params = {plant_params!r}: expected a sim.PlantParams")
        if rotation not in ("keep", "zn"):
            raise AutotuneError(f"rotation = {rotation!r}: expected 'keep' or 'zn'")
        own = {"axis", "plant_params", "control_dt", "d_scale"}
        allowed = set(inspect.signature(relay_autotune).parameters) - own
        for key in sorted(autotune):
            if key not in allowed:
                raise TypeError(
                    f"ZieglerNicholsTuner got an unexpected keyword {key!r}: expected one of "
                    f"{', '.join(sorted(allowed))}"
                )
        for axis in ("axial", "rotation") if rotation == "zn" else ("axial",):
            bound = inspect.signature(relay_autotune).bind(
                plant_params, control_dt=control_dt, axis=axis, d_scale=d_scale, **autotune)
            bound.apply_defaults()
            _validate(*bound.args, **bound.kwargs)  # fail at construction, not at reset
        self.plant_params = plant_params
        self.control_dt = control_dt
        self.d_scale = d_scale
        self.rotation = rotation
        self._autotune = dict(autotune)
        self.results: dict[str, AutotuneResult] = {}

    def autotune(self, axis: str) -> AutotuneResult:
        """The relay autotune of one axis (run once, then cached on this tuner)."""
        if axis not in self.results:
            self.results[axis] = relay_autotune(
                self.plant_params, control_dt=self.control_dt, axis=axis,
                d_scale=self.d_scale, **self._autotune,
            )
        return self.results[axis]

    def reset(self, gains: dict[str, Gains], *, seed: int | None = None) -> dict[str, Gains]:
        """The ZN gains for the axial axis (and rotation if asked), else the given gains.

        ``seed`` does not re-run the autotune: the ZN gains are a property of the plant.
        """
        out = dict(gains)
        out["axial"] = self.autotune("axial").gains
        if self.rotation == "zn":
            out["rotation"] = self.autotune("rotation").gains
        return out
