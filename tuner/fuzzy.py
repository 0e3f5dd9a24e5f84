"""The paper's fuzzy baseline: a 49-rule Mamdani fuzzy system that self-tunes PID gains.

This module owns the inference (the rule tables are in :mod:`tuner.fuzzy_rules`) that turns a
normalised (e, de) pair into three gain corrections, and a small tuner that adds them to base
gains. Only numpy and the standard library are used; scikit-fuzzy is the independent check in
the tests.

Inference, exactly as scikit-fuzzy's ``skfuzzy.control`` computes it:

* Inputs ``e`` and ``de`` are multiplied by ``ke`` / ``kde`` and **clipped** to the universe
  [-3, 3]. Seven triangular sets NB..PB sit at -3..3, each with half-width 1. The outer sets
  peak at the universe edge; because the input is clipped, they behave as saturating
  (shoulder) sets: any e <= -3 is fully NB.
* Rule firing is ``min(mu_e, mu_de)`` (AND = min); each output term is cut at the largest
  firing of the rules that name it (min implication, max accumulation); the seven cut
  triangles on the output universe [-3, 3] are merged with max.
* Centroid defuzzification. With ``output_points = n`` the result equals scikit-fuzzy's
  centroid on ``np.linspace(-3, 3, n)``: skfuzzy adds to that grid the points where each term
  crosses its own cut level and integrates the piecewise-linear interpolant exactly. The
  aggregated membership is piecewise linear, and on each unit interval between two output
  peaks it has at most one kink that is neither a grid point nor such a crossing (where the
  lower cut meets the neighbouring edge, or the V at the half point). Away from that kink
  the interpolant *is* the membership, so this module integrates the membership in closed
  form and adds the one chord-over-kink triangle per interval. Equality is exact up to
  float rounding, at a cost independent of ``n``. ``output_points=None`` gives the exact
  continuous centroid (no discretisation at all).

Example:
    >>> rb = FuzzyRuleBase()
    >>> rb.evaluate_scalar(0.0, 0.0)              # ZO x ZO -> ΔKp, ΔKi ZO; ΔKd NS
    (0.0, 0.0, -1.0)
    >>> tuner = FuzzyPidTuner((0.5, 0.1, 0.05), rb)
    >>> [round(k, 4) for k in tuner.update(-3.0, -3.0)]   # NB x NB: ΔKp PB, ΔKi NB, ΔKd PS
    [0.7667, 0.0467, 1.0]
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from tuner.base import Tuner
from tuner.fuzzy_rules import (  # the tables' names are the fuzzy module's too
    DKD_RULES,
    DKI_RULES,
    DKP_RULES,
    RULE_TABLES,
    TERMS,
    UNIVERSE,
    parse_rule_table,
)

#: Default output scales: ΔK at the universe edge ±3 (ΔKp ±0.3, ΔKi ±0.06, ΔKd ±3).
DEFAULT_SCALES: tuple[float, float, float] = (0.3, 0.06, 3.0)


def _positive_finite(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} = {value!r}: expected a finite value > 0")
    return v


class FuzzyRuleBase:
    """Mamdani inference over the 49-rule tables (see the module docstring for the maths).

    Args:
        ke, kde: input normalisation, ``e_norm = ke * e`` and ``de_norm = kde * de``.
        scales: ΔKp, ΔKi, ΔKd at the universe edge: ``delta = out / 3 * scale``.
        output_points: size of the discretised output universe ``linspace(-3, 3, n)`` whose
            centroid is reproduced; ``n - 1`` must be a multiple of 6 so that the term peaks
            are grid points. ``None`` gives the exact continuous centroid.
        tables: the three rule tables (defaults to the standard ones).
    """

    def __init__(
        self,
        ke: float = 1.0,
        kde: float = 1.0,
        scales: Sequence[float] = DEFAULT_SCALES,
        output_points: int | None = 601,
        tables: Sequence[np.ndarray] = RULE_TABLES,
    ) -> None:
        self.ke = _positive_finite("ke", ke)
        self.kde = _positive_finite("kde", kde)
        if len(scales) != 3:
            raise ValueError(f"scales = {scales!r}: expected 3 values (ΔKp, ΔKi, ΔKd)")
        self.scales: tuple[float, float, float] = tuple(  # type: ignore[assignment]
            _positive_finite(f"scales[{i}]", s) for i, s in enumerate(scales)
        )
        if output_points is not None:
            n = output_points
            if not (isinstance(n, int) and n >= 7 and (n - 1) % 6 == 0):
                raise ValueError(
                    f"output_points = {n!r}: expected an int >= 7 with (n - 1) % 6 == 0 "
                    "(e.g. 601 or 1201) so the term peaks lie on the grid, or None for the "
                    "exact continuous centroid"
                )
            # grid points per unit of the universe
            self._m: float = float((n - 1) // 6)
        else:
            self._m = 0.0
        self.output_points = output_points
        tabs = [np.asarray(t) for t in tables]
        if len(tabs) != 3 or any(t.shape != (7, 7) for t in tabs):
            raise ValueError("tables: expected three 7x7 integer arrays (ΔKp, ΔKi, ΔKd)")
        if any(not np.all((t >= -3) & (t <= 3) & (t == np.round(t))) for t in tabs):
            raise ValueError("tables: expected integer terms in -3..3")
        self.tables: tuple[np.ndarray, ...] = tuple(t.astype(np.int64) for t in tabs)

        # Scalar path: for each pair of active cells (lower set index i of e, j of de), the
        # output term index (0..6) of the four firing rules, per output.
        self._cell_terms: list[list[tuple[tuple[int, int, int, int], ...]]] = [
            [
                tuple(
                    (
                        int(t[i, j]) + 3,
                        int(t[i, j + 1]) + 3,
                        int(t[i + 1, j]) + 3,
                        int(t[i + 1, j + 1]) + 3,
                    )
                    for t in self.tables
                )
                for j in range(6)
            ]
            for i in range(6)
        ]

    # ------------------------------------------------------------------ vectorised path

    def evaluate(
        self, e_norm: np.ndarray | float, de_norm: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Defuzzified ΔKp, ΔKi, ΔKd in universe units [-3, 3], for inputs of any shape.

        Inputs are already normalised (no ``ke``/``kde``), broadcast together and clipped
        to [-3, 3]. Non-finite inputs raise ``ValueError``.
        """
        e, de = np.broadcast_arrays(
            np.asarray(e_norm, dtype=np.float64), np.asarray(de_norm, dtype=np.float64)
        )
        if not (np.all(np.isfinite(e)) and np.all(np.isfinite(de))):
            raise ValueError("evaluate: expected finite e_norm and de_norm, got NaN or inf")
        shape = e.shape
        e = np.clip(e.reshape(-1), -UNIVERSE, UNIVERSE)
        de = np.clip(de.reshape(-1), -UNIVERSE, UNIVERSE)
        # Only the two sets around each input are non-zero, so at most 4 rules fire: the
        # cells (i, j), (i, j+1), (i+1, j), (i+1, j+1) with i, j the lower active sets.
        i = np.minimum((e + 3.0).astype(np.int64), 5)
        j = np.minimum((de + 3.0).astype(np.int64), 5)
        fe = e - (i - 3)
        fd = de - (j - 3)
        ge = 1.0 - fe
        gd = 1.0 - fd
        fire = (np.minimum(ge, gd), np.minimum(ge, fd), np.minimum(fe, gd), np.minimum(fe, fd))
        cells = (7 * i + j, 7 * i + j + 1, 7 * i + j + 7, 7 * i + j + 8)
        rows = np.arange(e.size)
        outs = []
        for table in self.tables:
            flat = table.reshape(49) + 3
            cuts = np.zeros((e.size, 7))
            for cell, w in zip(cells, fire, strict=True):
                term = flat[cell]
                cuts[rows, term] = np.maximum(cuts[rows, term], w)
            outs.append(self._centroid_array(cuts).reshape(shape))
        return outs[0], outs[1], outs[2]

    def _centroid_array(self, cuts: np.ndarray) -> np.ndarray:
        """Centroid of max_k min(cuts[:, k], tri_k) for each row (see :func:`_interval`)."""
        a, b = cuts[:, :-1], cuts[:, 1:]  # left / right cut of each unit interval (S, 6)
        swap = b < a
        lo = np.where(swap, b, a)
        hi = np.where(swap, a, b)
        low = lo <= 0.5
        one_lo = 1.0 - lo
        area = np.where(low, 0.5 * lo * lo, lo - 0.5 * lo * lo - 0.25) + hi - 0.5 * hi * hi
        mom = (
            np.where(low, lo * lo * lo / 6.0, 1.0 / 24.0 - one_lo * one_lo * one_lo / 6.0)
            + 0.5 * hi
            - hi * hi * hi / 6.0
        )
        if self._m:
            m = self._m
            ts = np.where(low, lo, 0.5)
            p_l = np.floor(ts * m) / m
            p_r = np.minimum(p_l + 1.0 / m, hi)
            p_l = np.where(low, p_l, np.maximum(p_l, one_lo))
            p_r = np.where(low, np.minimum(p_r, one_lo), p_r)
            err = np.where(low, 0.5, 1.0) * (ts - p_l) * (p_r - ts)
            area = area + err
            mom = mom + err * (p_l + ts + p_r) / 3.0
        mom = np.where(swap, area - mom, mom)
        origin = np.arange(-3.0, 3.0)  # left end of each unit interval
        return np.sum(mom + origin * area, axis=1) / np.sum(area, axis=1)

    # ------------------------------------------------------------------ scalar path

    def evaluate_scalar(self, e_norm: float, de_norm: float) -> tuple[float, float, float]:
        """Same as :meth:`evaluate` for one (e, de) pair, in pure Python (what a controller
        calls every tuning period). Only the four rules that can fire are visited."""
        e = float(e_norm)
        de = float(de_norm)
        if not (math.isfinite(e) and math.isfinite(de)):
            raise ValueError(f"evaluate_scalar: expected finite inputs, got e={e!r}, de={de!r}")
        e = -UNIVERSE if e < -UNIVERSE else (UNIVERSE if e > UNIVERSE else e)
        de = -UNIVERSE if de < -UNIVERSE else (UNIVERSE if de > UNIVERSE else de)
        i = int(e + 3.0)
        if i > 5:
            i = 5
        j = int(de + 3.0)
        if j > 5:
            j = 5
        fe = e - (i - 3)
        fd = de - (j - 3)
        ge = 1.0 - fe
        gd = 1.0 - fd
        # firing of rules (i, j), (i, j+1), (i+1, j), (i+1, j+1)
        w = (
            ge if ge < gd else gd,
            ge if ge < fd else fd,
            fe if fe < gd else gd,
            fe if fe < fd else fd,
        )
        m = self._m
        out = []
        for terms in self._cell_terms[i][j]:
            cuts = [0.0] * 7
            for t, wk in zip(terms, w, strict=True):
                if wk > cuts[t]:
                    cuts[t] = wk
            out.append(_centroid_scalar(cuts, m))
        return out[0], out[1], out[2]

    # ------------------------------------------------------------------ scaled deltas

    def deltas(self, e: float, de: float) -> tuple[float, float, float]:
        """ΔKp, ΔKi, ΔKd for a raw (un-normalised) error and error rate (fast scalar path)."""
        u = self.evaluate_scalar(self.ke * e, self.kde * de)
        s = self.scales
        return u[0] / UNIVERSE * s[0], u[1] / UNIVERSE * s[1], u[2] / UNIVERSE * s[2]

    def deltas_array(
        self, e: np.ndarray | float, de: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised :meth:`deltas` over arrays of raw errors and error rates."""
        u = self.evaluate(self.ke * np.asarray(e, dtype=np.float64),
                          self.kde * np.asarray(de, dtype=np.float64))
        s = self.scales
        return u[0] / UNIVERSE * s[0], u[1] / UNIVERSE * s[1], u[2] / UNIVERSE * s[2]


def _interval(a: float, b: float, m: float) -> tuple[float, float]:
    """Area and first moment (about its left end) of the output membership on one unit
    interval between two adjacent peaks whose terms are cut at ``a`` (left) and ``b``.

    On the interval, in local t in [0, 1], the membership is ``max(min(a, 1-t), min(b, t))``.
    Mirror so that the left cut is the smaller (lo <= hi); then it is

    * lo <= 1/2: ``lo`` on [0, lo], ``t`` on [lo, hi], ``hi`` on [hi, 1];
    * lo >  1/2: ``lo`` on [0, 1-lo], ``1-t`` on [1-lo, 1/2], ``t`` on [1/2, hi], ``hi`` after,

    whose integrals are the closed forms below. Its kinks are 1-lo and hi (where the terms
    cross their own cut: skfuzzy adds these points to the grid) and ts = lo or 1/2. If ts is
    not a grid point, skfuzzy's linear interpolant replaces the kink by the chord between the
    union points p_l <= ts <= p_r around it, which adds a triangle of area
    ``|slope jump| / 2 * (ts - p_l) * (p_r - ts)`` (slope jump 1, resp. 2) centred at
    ``(p_l + ts + p_r) / 3``. ``m`` is the number of grid points per unit (0: continuous).
    This function is the reference for the vectorised twin in ``_centroid_array``.
    """
    swap = b < a
    if swap:
        lo, hi = b, a
    else:
        lo, hi = a, b
    one_lo = 1.0 - lo
    if lo <= 0.5:
        area = 0.5 * lo * lo + hi - 0.5 * hi * hi
        mom = lo * lo * lo / 6.0 + 0.5 * hi - hi * hi * hi / 6.0
        if m:
            p_l = int(lo * m) / m  # floor, lo >= 0
            p_r = p_l + 1.0 / m
            if hi < p_r:
                p_r = hi
            if one_lo < p_r:
                p_r = one_lo
            err = 0.5 * (lo - p_l) * (p_r - lo)
            area += err
            mom += err * (p_l + lo + p_r) / 3.0
    else:
        area = lo - 0.5 * lo * lo - 0.25 + hi - 0.5 * hi * hi
        mom = 1.0 / 24.0 - one_lo * one_lo * one_lo / 6.0 + 0.5 * hi - hi * hi * hi / 6.0
        if m:
            p_l = int(0.5 * m) / m
            p_r = p_l + 1.0 / m
            if one_lo > p_l:
                p_l = one_lo
            if hi < p_r:
                p_r = hi
            err = (0.5 - p_l) * (p_r - 0.5)
            area += err
            mom += err * (p_l + 0.5 + p_r) / 3.0
    if swap:
        mom = area - mom
    return area, mom


def _centroid_scalar(cuts: list[float], m: float) -> float:
    """Centroid of max_k min(cuts[k], tri_k) on [-3, 3], visiting non-empty intervals only."""
    area_sum = 0.0
    mom_sum = 0.0
    a = cuts[0]
    for k in range(6):
        b = cuts[k + 1]
        if a != 0.0 or b != 0.0:
            area, mom = _interval(a, b, m)
            area_sum += area
            mom_sum += mom + (k - 3) * area
        a = b
    return mom_sum / area_sum


class FuzzyPidTuner:
    """Self-tuning fuzzy PID: gains corrected every tuning period from (e, de).

    The classical scheme (e.g. the paper's fuzzy baseline) computes, each period,

        K = clip(K0 + ΔK(e, de), kmin, kmax)      for K in (kp, ki, kd)

    where ΔK comes from :class:`FuzzyRuleBase` (scaled per gain). By default the correction is
    **recomputed from the base gains K0 every time, not accumulated**: the fuzzy system maps
    the current error state to an offset around K0, so the gains return to K0 when e and de
    vanish and cannot drift. With ``accumulate=True`` the previous (clipped) gains are used
    instead of K0 (``K <- clip(K + ΔK)``), the incremental variant some implementations use;
    its gains integrate the corrections and typically run to the bounds.

    Args:
        base_gains: K0 = (kp0, ki0, kd0), finite.
        rule_base: the inference (holds ``ke``, ``kde`` and the output scales).
        kmin, kmax: gain bounds, one value for all three gains or one per gain
            (paper: [1e-2, 1.0]).
        accumulate: see above.

    Example:
        >>> tuner = FuzzyPidTuner((0.5, 0.1, 0.05))
        >>> tuner.update(0.0, 0.0)            # ZO x ZO: ΔKd = NS = -1 -> kd clipped to kmin
        (0.5, 0.1, 0.01)
    """

    def __init__(
        self,
        base_gains: Sequence[float],
        rule_base: FuzzyRuleBase | None = None,
        kmin: float | Sequence[float] = 1e-2,
        kmax: float | Sequence[float] = 1.0,
        accumulate: bool = False,
    ) -> None:
        base = tuple(float(k) for k in base_gains)
        if len(base) != 3 or not all(math.isfinite(k) for k in base):
            raise ValueError(f"base_gains = {base_gains!r}: expected 3 finite gains (kp, ki, kd)")
        lo = _three("kmin", kmin)
        hi = _three("kmax", kmax)
        for name, a, b in zip(("kp", "ki", "kd"), lo, hi, strict=True):
            if not a < b:
                raise ValueError(f"{name} bounds [{a!r}, {b!r}]: expected kmin < kmax")
        self.rule_base = rule_base if rule_base is not None else FuzzyRuleBase()
        self.base_gains: tuple[float, float, float] = base  # type: ignore[assignment]
        self.kmin = lo
        self.kmax = hi
        self.accumulate = bool(accumulate)
        self._gains = self._clip(base)

    @property
    def gains(self) -> tuple[float, float, float]:
        """Current (kp, ki, kd)."""
        return self._gains

    def reset(self) -> None:
        """Return to the (clipped) base gains."""
        self._gains = self._clip(self.base_gains)

    def update(self, e: float, de: float) -> tuple[float, float, float]:
        """Correct the gains from a raw error ``e`` and error rate ``de``; return (kp, ki, kd)."""
        d = self.rule_base.deltas(e, de)
        ref = self._gains if self.accumulate else self.base_gains
        self._gains = self._clip((ref[0] + d[0], ref[1] + d[1], ref[2] + d[2]))
        return self._gains

    def _clip(self, k: Sequence[float]) -> tuple[float, float, float]:
        lo, hi = self.kmin, self.kmax
        return (
            min(max(k[0], lo[0]), hi[0]),
            min(max(k[1], lo[1]), hi[1]),
            min(max(k[2], lo[2]), hi[2]),
        )


def _three(name: str, value: float | Sequence[float]) -> tuple[float, float, float]:
    vals = (float(value),) * 3 if isinstance(value, (int, float)) else tuple(map(float, value))
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{name} = {value!r}: expected one finite value or three (kp, ki, kd)")
    return vals  # type: ignore[return-value]


class FuzzyTuner(Tuner):
    """The paper's fuzzy baseline as a :class:`tuner.base.Tuner`: every tuning period (default
    10 ms, fast enough to track a 1 s setpoint hold) the 49-rule system maps the axial error and
    its rate to gain corrections around the base gains.

    Normalisation (documented choices): e_norm = 3 e / e_scale with e_scale = 0.1 mm (the
    paper's mean setpoint), de_norm = 3 de / de_scale with de_scale = 1 mm/s; output scales
    (dKp, dKi, dKd) = (0.3, 0.06, 0.3) at the universe edge: the first two as in the public
    script the rule table comes from, dKd reduced from 3 so kd is not pinned to a bound of the
    paper's [1e-2, 1.0]. The base gains are the scenario's, clipped into the tuning bounds.
    The rotation axis keeps its gains.

    Example:
        >>> from slave import BASE_GAINS
        >>> t = FuzzyTuner()
        >>> t.reset({"axial": BASE_GAINS, "rotation": BASE_GAINS})["axial"].kp   # clipped to 1.0
        1.0
    """

    name = "fuzzy"

    def __init__(self, *, bounds: tuple[float, float] = (1e-2, 1.0), period_s: float = 0.01,
                 e_scale_mm: float = 0.1, de_scale_mm_s: float = 1.0,
                 scales: tuple[float, float, float] = (0.3, 0.06, 0.3)) -> None:
        for name, v in (("period_s", period_s), ("e_scale_mm", e_scale_mm),
                        ("de_scale_mm_s", de_scale_mm_s)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"fuzzy.{name} = {v!r}: expected a finite value > 0")
        self.period_s = period_s
        self.bounds = bounds
        self.rule_base = FuzzyRuleBase(ke=3.0 / e_scale_mm, kde=3.0 / de_scale_mm_s,
                                       scales=scales)
        self._pid: FuzzyPidTuner | None = None
        self._rotation = None

    def reset(self, gains: dict, *, seed: int | None = None) -> dict:
        from slave import Gains

        base = gains["axial"]
        self._pid = FuzzyPidTuner(base.as_tuple(), rule_base=self.rule_base,
                                  kmin=self.bounds[0], kmax=self.bounds[1])
        self._rotation = gains.get("rotation")
        out = {"axial": Gains(*self._pid.gains)}
        if self._rotation is not None:
            out["rotation"] = self._rotation
        return out

    def update(self, obs) -> dict | None:
        from slave import Gains

        if self._pid is None:
            raise RuntimeError("FuzzyTuner.update before reset")
        errs = obs.errors_mm
        if len(errs) == 0:
            return None
        e = float(errs[-1])
        de = (float(errs[-1]) - float(errs[0])) / self.period_s if len(errs) > 1 else 0.0
        return {"axial": Gains(*self._pid.update(e, de))}


__all__ = ["DEFAULT_SCALES", "DKD_RULES", "DKI_RULES", "DKP_RULES", "RULE_TABLES", "TERMS", "UNIVERSE",
           "FuzzyPidTuner", "FuzzyRuleBase", "FuzzyTuner", "parse_rule_table"]
