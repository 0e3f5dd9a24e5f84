"""The live loop identified by a relay experiment: which PID gains it can hold, before they run.

A learning tuner knows the loop only through the plants it was trained on. On a loop closed
across the network (the PID beside the master) the delay costs gain margin, and a gain set that
held on every training draw near that delay can still diverge on the plant at hand (README, "Two
fixes for those two runs"). The relay experiment that Ziegler-Nichols runs on the live loop
(:func:`cathlab.autotune.autotune_zn`: through the link where the loop crosses it) measures one
point of the loop's frequency response: at the period ``Pu`` its phase is -180 deg and its gain
``1 / Ku``. :class:`LoopModel` turns that point into a model of the whole loop and asks, for any
gain set, whether the closed loop is stable - an exact question on the model, not an
extrapolation from training draws.

**Model.** The loop in one control period ``dt`` (z-domain): the nominal axial plant
``1000 / ((tau s + 1)(m s^2 + c s + k))`` mm per N (the scenario's design model, ZOH at
``dt``), the one-sample computation delay of :class:`slave.SlaveCore`, ``n`` further samples of
dead time and a gain ``K``; the PID is :class:`slave.Pid`'s discrete law (integral updated before
the output, the derivative on the measurement through its first-order filter, the paper's
``d_scale``). ``n`` and ``K`` are fitted so that the model has the relay's point exactly: ``n``
makes the phase -180 deg at ``2 pi / Pu``, ``K`` makes the gain ``1 / Ku`` there. They absorb
the network's delay and the plant's departure from the nominal at the one frequency the relay
saw; the shape elsewhere is the nominal's. (Where the nominal alone already lags more than
-180 deg there, ``n`` is 0 and only the gain is matched.)

**Shape** (:meth:`LoopModel.fit_shape`, ``identify_loop(shape=True)``). One point cannot tell a
heavier carriage from dead time: on mass x2 the plain fit reads 47 ms of dead time, whose
phase lag grows with frequency where the mass's stays bounded, so it refuses the high-gain,
high-kd sets that hold best there. A second relay, with hysteresis h, oscillates where the
loop's phase is -180 deg + asin(h / a) (its amplitude a), at a lower frequency: four numbers for
four unknowns, the plant's mass and motor lag scales (:attr:`mass_scale`, :attr:`tau_scale`),
``n`` and ``K``. A grid search over the two scales, ``n`` and ``K`` from the first point as
above, keeps the pair that meets the second point best. At the benchmark's tuning seed it reads
mass x2 as mass x2.0 (no dead time), mass x0.5 as x0.57, motor lag x2 as x1.74 (mass x1.15),
and 50 / 100 ms each way across the network as 101 / 183 ms of dead time.

**Certificate** (:meth:`LoopModel.certified`). A gain set is certified when the closed loop of
the model is stable with the loop gain x1 and x ``gain_margin`` (default 1.25, about 2 dB, for
the relay's describing-function error, a few per cent in Ku, and the unmodelled). Stability is
counted by the argument principle: the characteristic polynomial
``z^n A(z) + g K N_C(z) N_P(z)`` has all its roots inside the unit circle when its phase winds
once per root around the circle - evaluated on a grid dense near z = 1, where the slow poles
of the plant and the integrator sit, and fine enough for the ``z^n`` term. It is vectorised over
gain sets: 48 sets on a 205-sample loop take ~25 ms a gain factor, against ~2.7 s for
python-control's eigenvalues of the same loops (``bench/loopmodel.py``).

The model is linear: Coulomb friction, backlash and the flexible catheter enter only through
the relay's point. It is a model of the loop, not a proof about the plant: the benchmark
measures how often its certificates hold (README).

Example:
    >>> from sim import AxisParams
    >>> m = LoopModel.fit(2.3492, 0.6459, nominal=AxisParams())   # the rigid plant, no link
    >>> m.dead_samples, round(m.gain, 2)
    (2, 0.99)
    >>> m.certified([(1.2, 1.0, 0.01), (3.0, 0.05, 0.2), (3.0, 0.05, 3.0)]).tolist()
    [True, False, True]
    >>> far = LoopModel.fit(0.4545, 1.6165, nominal=AxisParams())  # 100 ms each way, master side
    >>> far.dead_samples, far.certified([(1.2, 1.0, 0.01), (0.2, 0.3, 0.8)]).tolist()
    (205, [False, True])
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from sim import AxisParams
from slave import D_SCALE

#: The mass and motor-lag scales :meth:`LoopModel.fit_shape` tries (each): 41 factors from 1/4
#: to 4, evenly spaced in log (a step of 7 %), 1 among them.
SHAPE_SCALES: tuple[float, ...] = tuple(float(v) for v in np.exp(np.linspace(math.log(0.25),
                                                                              math.log(4.0), 41)))

#: The longest dead time a model may have (s): beyond it the relay's point is not a delay of the
#: loops this project studies, and the certificate's grid would grow without bound.
MAX_DEAD_S = 5.0


def _finite_positive(name: str, v: object, unit: str = "") -> float:
    if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
        raise ValueError(f"LoopModel {name} = {v!r}: expected a finite value > 0{unit}")
    return float(v)


def _plant_z(axis: AxisParams, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator (descending powers of z) of the nominal plant, mm per N, ZOH
    at ``dt``, times the one-sample computation delay."""
    from scipy.signal import cont2discrete

    den = np.polymul([axis.motor_tau, 1.0], [axis.mass, axis.damping, axis.stiffness])
    num, dd, _ = cont2discrete(([1000.0], den), dt, method="zoh")
    num = np.trim_zeros(np.atleast_1d(np.squeeze(num)), "f")
    return num, np.polymul(np.atleast_1d(dd), [1.0, 0.0])


def _angular(name: str, period: float, dt: float) -> float:
    """The angular frequency of a relay's ``period`` (s), refused (one line) at or above the
    Nyquist rate of ``dt``."""
    w = 2.0 * math.pi / period
    if w * dt >= math.pi:
        raise ValueError(f"LoopModel {name} = {period!r}: expected a period longer than two "
                         f"control periods ({2 * dt:g} s)")
    return w


def _through_point(num: np.ndarray, den: np.ndarray, w: float, dt: float,
                   ku: float) -> tuple[float, float]:
    """The dead time (in samples, unrounded) that makes the plant ``num / den``'s phase
    -180 deg at ``w``, and the gain that makes its magnitude ``1 / ku`` there: the relay's
    point, met by the rest of the loop."""
    z = np.exp(1j * w * dt)
    g = np.polyval(num, z) / np.polyval(den, z)
    phase = float(np.angle(g))
    phase = phase - 2.0 * math.pi if phase > 0 else phase
    return (math.pi + phase) / (w * dt), 1.0 / (ku * abs(g))


@dataclass(frozen=True)
class LoopModel:
    """The identified loop (module docstring): the nominal plant at ``dt`` with ``dead_samples``
    more samples of dead time and the gain ``gain`` on it; build it with :meth:`fit`."""

    nominal: AxisParams
    dead_samples: int
    gain: float
    dt: float = 1e-3
    d_scale: float = D_SCALE
    d_filter_tau: float = 5e-3
    gain_margin: float = 1.25
    #: The plant's mass and motor lag as multiples of the nominal's (:meth:`fit_shape`; 1 and 1
    #: from :meth:`fit`, which keeps the nominal's shape).
    mass_scale: float = 1.0
    tau_scale: float = 1.0
    _grid: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _finite_positive("gain", self.gain)
        _finite_positive("mass_scale", self.mass_scale)
        _finite_positive("tau_scale", self.tau_scale)
        _finite_positive("dt", self.dt, " s")
        _finite_positive("d_scale", self.d_scale)
        if not (isinstance(self.d_filter_tau, (int, float)) and not isinstance(self.d_filter_tau, bool)
                and math.isfinite(self.d_filter_tau) and self.d_filter_tau >= 0):
            raise ValueError(f"LoopModel d_filter_tau = {self.d_filter_tau!r}: expected a finite "
                             "time >= 0 s")
        if not (isinstance(self.gain_margin, (int, float)) and not isinstance(self.gain_margin, bool)
                and math.isfinite(self.gain_margin) and self.gain_margin >= 1):
            raise ValueError(f"LoopModel gain_margin = {self.gain_margin!r}: expected a finite "
                             "factor >= 1")
        most = int(MAX_DEAD_S / self.dt)
        if (isinstance(self.dead_samples, bool) or not isinstance(self.dead_samples, int)
                or not 0 <= self.dead_samples <= most):
            raise ValueError(f"LoopModel dead_samples = {self.dead_samples!r}: expected an integer "
                             f"in [0, {most}] ({MAX_DEAD_S:g} s at dt = {self.dt:g} s)")
        object.__setattr__(self, "_grid", self._precompute())

    @property
    def plant(self) -> AxisParams:
        """The model's plant: the nominal with :attr:`mass_scale` and :attr:`tau_scale` applied."""
        if self.mass_scale == 1.0 and self.tau_scale == 1.0:
            return self.nominal
        return replace(self.nominal, mass=self.nominal.mass * self.mass_scale,
                       motor_tau=self.nominal.motor_tau * self.tau_scale)

    @classmethod
    def fit(cls, ku: float, pu: float, *, nominal: AxisParams, dt: float = 1e-3,
            d_scale: float = D_SCALE, d_filter_tau: float = 5e-3,
            gain_margin: float = 1.25) -> LoopModel:
        """The model through the relay's point: ultimate gain ``ku`` (N/mm) and period ``pu``
        (s) of the live loop (:class:`tuner.zn.AutotuneResult`). Raises ``ValueError`` (one
        line) for a point no dead time of at most :data:`MAX_DEAD_S` can explain."""
        ku = _finite_positive("ku", ku, " N/mm")
        pu = _finite_positive("pu", pu, " s")
        dt = _finite_positive("dt", dt, " s")
        w = _angular("pu", pu, dt)
        # the dead time supplies the rest of the -180 deg at w (none when the nominal lags more)
        extra, gain = _through_point(*_plant_z(nominal, dt), w, dt, ku)
        n = max(0, int(round(extra)))
        if n * dt > MAX_DEAD_S:
            raise ValueError(f"LoopModel pu = {pu!r} s: the relay's point needs {n * dt:.3g} s of "
                             f"dead time, expected at most {MAX_DEAD_S:g} s")
        return cls(nominal, n, float(gain), dt, d_scale, d_filter_tau, gain_margin)

    @classmethod
    def fit_shape(cls, ku: float, pu: float, ku_h: float, pu_h: float, hysteresis_ratio: float,
                  *, nominal: AxisParams, dt: float = 1e-3, d_scale: float = D_SCALE,
                  d_filter_tau: float = 5e-3, gain_margin: float = 1.25,
                  scales: Sequence[float] | None = None) -> LoopModel:
        """The model through two relay points, its plant's shape fitted too (module docstring,
        "Shape"): ``ku``, ``pu`` from the plain relay (phase -180 deg) and ``ku_h``, ``pu_h``
        from a relay with hysteresis ``hysteresis_ratio`` = h / a of its own oscillation's
        amplitude (phase -180 deg + asin(h / a), gain ``1 / ku_h``). For every mass and motor
        lag scale in ``scales`` x ``scales`` (default :data:`SHAPE_SCALES`) the dead time and
        gain are fitted on the first point as :meth:`fit` does; the pair whose model misses the
        second point least (complex log error, plus the first point's phase left by rounding
        the dead time, plus 1e-4 x the squared log scales, so equals go to the nominal) is
        kept. Raises ``ValueError`` (one line) for a point out of range."""
        ku = _finite_positive("ku", ku, " N/mm")
        pu = _finite_positive("pu", pu, " s")
        ku_h = _finite_positive("ku_h", ku_h, " N/mm")
        pu_h = _finite_positive("pu_h", pu_h, " s")
        dt = _finite_positive("dt", dt, " s")
        r = hysteresis_ratio
        if not (isinstance(r, (int, float)) and not isinstance(r, bool) and 0.0 < r < 1.0):
            raise ValueError(f"LoopModel hysteresis_ratio = {r!r}: expected h / a in (0, 1)")
        w1, w2 = _angular("pu", pu, dt), _angular("pu_h", pu_h, dt)
        grid = SHAPE_SCALES if scales is None else tuple(float(s) for s in scales)
        if not grid or not all(math.isfinite(s) and s > 0 for s in grid):
            raise ValueError(f"LoopModel scales = {scales!r}: expected finite factors > 0")
        z2 = np.exp(1j * w2 * dt)
        target = math.log(1.0 / ku_h) + 1j * (math.asin(r) - math.pi)
        most = int(MAX_DEAD_S / dt)
        best: tuple[float, float, float, int, float] | None = None
        for sm in grid:
            for st in grid:
                axis = replace(nominal, mass=nominal.mass * sm, motor_tau=nominal.motor_tau * st)
                num, den = _plant_z(axis, dt)
                extra, k = _through_point(num, den, w1, dt, ku)
                n = min(most, max(0, int(round(extra))))
                left = (extra - n) * w1 * dt  # the -180 deg the dead time does not make
                g2 = k * np.polyval(num, z2) / np.polyval(den, z2) * z2 ** (-n)
                miss = complex(np.log(g2)) - target
                miss = complex(miss.real, (miss.imag + math.pi) % (2.0 * math.pi) - math.pi)
                cost = (abs(miss) ** 2 + left ** 2
                        + 1e-4 * (math.log(sm) ** 2 + math.log(st) ** 2))
                if best is None or cost < best[0]:
                    best = (cost, sm, st, n, k)
        assert best is not None
        _, sm, st, n, k = best
        if n >= most:
            raise ValueError(f"LoopModel pu = {pu!r} s: the relay's point needs more than "
                             f"{MAX_DEAD_S:g} s of dead time")
        return cls(nominal, n, float(k), dt, d_scale, d_filter_tau, gain_margin,
                   mass_scale=float(sm), tau_scale=float(st))

    # -- the certificate -----------------------------------------------------------------------
    def _precompute(self) -> tuple:
        num, den = _plant_z(self.plant, self.dt)
        n = self.dead_samples
        alpha = self.dt / (self.d_filter_tau + self.dt)
        beta = 1.0 - alpha
        deg = n + 2 + len(den) - 1  # z^n (z - 1)(z - beta) den(z)
        # theta in [0, pi] (real coefficients: the other half mirrors): log-dense near z = 1 for
        # the slow poles, and >= 8 points per turn of z^n
        theta = np.unique(np.concatenate([[0.0], np.logspace(-9, math.log10(math.pi), 3000),
                                          np.linspace(0.0, math.pi, 8 * deg + 513)]))
        z = np.exp(1j * theta)
        p = np.polyval(num, z)
        base = z ** n * (z - 1.0) * (z - beta) * np.polyval(den, z)
        # the PID's numerator over the common denominator (z - 1)(z - beta), per gain
        per_gain = np.stack([(z - 1.0) * (z - beta) * p,
                             self.dt * z * (z - beta) * p,
                             self.d_scale * alpha / self.dt * (z - 1.0) ** 2 * p])
        return base, per_gain, deg

    def unstable_roots(self, gains: Sequence[Sequence[float]] | np.ndarray,
                       factor: float = 1.0) -> np.ndarray:
        """Closed-loop roots on or outside the unit circle, per gain set ``(kp, ki, kd)`` (rows),
        with the loop gain times ``factor`` (0: stable)."""
        g = np.asarray(gains, dtype=np.float64).reshape(-1, 3)
        base, per_gain, deg = self._grid
        chi = base[None, :] + (factor * self.gain) * (g @ per_gain)
        turns = np.unwrap(np.angle(chi), axis=1)
        inside = np.rint((turns[:, -1] - turns[:, 0]) / math.pi).astype(int)
        return deg - inside

    def certified(self, gains: Sequence[Sequence[float]] | np.ndarray) -> np.ndarray:
        """Which gain sets (rows) the model holds stable with the loop gain x1 and
        x :attr:`gain_margin` (bool per row)."""
        ok = self.unstable_roots(gains) == 0
        if self.gain_margin > 1.0:
            ok &= self.unstable_roots(gains, self.gain_margin) == 0
        return ok

    def step_errors(self, gains: Sequence[Sequence[float]] | np.ndarray,
                    hold_s: float = 1.0, periods: int = 1) -> np.ndarray:
        """The model's tracking error ``|1 - y|`` ``hold_s`` after a unit setpoint step from
        rest, per gain set (rows): how far from a held setpoint each set leaves this loop when
        the next one comes (``inf`` where the closed loop is not stable at x1). With
        ``periods`` P > 1: the root of the sum of the squared errors at ``hold_s``, 2 ``hold_s``,
        ... P ``hold_s``, the RMS error at the end of a hold when the setpoint steps every
        ``hold_s`` by independent amounts of unit RMS (superposition: each earlier step's
        response still settling). Simulated in state space (the certificate's plant,
        :attr:`plant`: ZOH at ``dt``, with its sample delay; the dead time as a shift register),
        all sets at once; the PID is :class:`slave.Pid`'s law unsaturated: the integral updated
        before the output, the filtered derivative on the measurement (no setpoint kick)."""
        from scipy.signal import tf2ss

        g = np.asarray(gains, dtype=np.float64).reshape(-1, 3)
        hold = _finite_positive("hold_s", hold_s, " s")
        if isinstance(periods, bool) or not isinstance(periods, int) or not 1 <= periods <= 1000:
            raise ValueError(f"LoopModel periods = {periods!r}: expected an integer in [1, 1000]")
        k1 = max(1, int(round(hold / self.dt)))
        k = k1 * periods
        # the same plant the certificate counts on (with its sample delay), in state space
        a_d, b_d, c_mm, _ = tf2ss(*_plant_z(self.plant, self.dt))
        kp, ki, kd = g.T
        alpha = self.dt / (self.d_filter_tau + self.dt)
        x = np.zeros((len(a_d), len(g)))
        d = np.zeros(len(g))
        integ = np.zeros(len(g))
        y_prev = np.zeros(len(g))
        # the command reaches the plant (whose sample delay is in a_d) dead_samples later: a ring
        # one longer, written at i and read where i + 1 will be written
        lag = self.dead_samples + 1
        ring = np.zeros((lag, len(g)))
        y = y_prev
        sq = np.zeros(len(g))
        with np.errstate(over="ignore", invalid="ignore"):  # an unstable set's run: inf below
            for i in range(k + 1):
                y = c_mm[0] @ x
                if i and i % k1 == 0:
                    sq += (1.0 - y) ** 2
                if i == k:
                    break
                d = d + alpha * (-(y - y_prev) / self.dt - d)
                y_prev = y
                e = 1.0 - y
                integ = integ + ki * e * self.dt
                ring[i % lag] = kp * e + self.d_scale * kd * d + integ
                x = a_d @ x + b_d * (self.gain * ring[(i + 1) % lag])
            out = np.sqrt(sq)
        out[self.unstable_roots(g) > 0] = math.inf
        return out

    @property
    def order(self) -> int:
        """The closed loop's order (the characteristic polynomial's degree)."""
        return self._grid[2]

    def describe(self) -> str:
        """One line for a log: the dead time and gain found (and the shape, if fitted)."""
        on = ("the nominal plant" if self.mass_scale == 1.0 and self.tau_scale == 1.0 else
              f"the nominal plant with mass x{self.mass_scale:.3g} and motor lag "
              f"x{self.tau_scale:.3g}")
        return (f"identified loop: {self.dead_samples * self.dt * 1000:.0f} ms of dead time beyond "
                f"the sample delay, gain x{self.gain:.3g} on {on}")


__all__ = ["MAX_DEAD_S", "SHAPE_SCALES", "LoopModel"]
