"""Statistics shared by the reproduction, the sweep and the report: paired tests and CIs.

Everything here is deterministic for a given ``seed`` (bootstrap resampling uses its own
``numpy`` generator; no global RNG), so a report recomputed from the same CSVs prints the same
numbers.

* :func:`t_ci` - the mean and its two-sided Student-t confidence interval.
* :func:`bootstrap_mean_ci` - a percentile bootstrap CI of a mean; with ``groups`` it resamples
  whole groups (a *cluster* bootstrap: setpoints of one trial share a trajectory, so they are
  not independent; resampling trials keeps that dependence).
* :func:`paired_comparison` - method A vs method B on paired errors: mean difference A - B,
  its bootstrap CI, the Wilcoxon signed-rank test on the paired differences, and how many
  groups (trials / seeds) A won.
* :func:`verdict` - "confirmed" / "refuted" / "inconclusive" for a claim "A < B".
* :func:`convergence` - the episode from which a training curve stays settled.

Example:
    >>> import numpy as np
    >>> a = np.array([0.001, 0.002, 0.001, 0.003, 0.002, 0.001, 0.002, 0.001])
    >>> b = a + 0.01
    >>> r = paired_comparison(a, b, groups=[0, 0, 1, 1, 2, 2, 3, 3])
    >>> round(r.mean_diff, 6), r.n, r.groups_won, r.n_groups, verdict(r)
    (-0.01, 8, 4, 4, 'confirmed')
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats as sps

#: Significance level of every test in the report (two-sided).
ALPHA = 0.05
#: Confidence level of every interval in the report.
CONFIDENCE = 0.95
#: Bootstrap resamples (percentile method).
N_RESAMPLES = 4000
#: Below this many independent groups (trials, seeds) a bootstrap CI is not worth its width:
#: one group gives a zero-width interval, a handful an interval that is too narrow. The report
#: and the plots say so next to such intervals.
MIN_CI_GROUPS = 5
#: A run whose largest tracking error exceeds this (mm) is "unstable" (the env's error limit).
UNSTABLE_MM = 2.0

CONFIRMED, REFUTED, INCONCLUSIVE = "confirmed", "refuted", "inconclusive"


def t_ci(x: Sequence[float], confidence: float = CONFIDENCE) -> tuple[float, float, float]:
    """Mean of ``x`` and its Student-t CI ``(mean, lo, hi)``; a single value gives a zero-width CI.

    Example:
        >>> m, lo, hi = t_ci([1.0, 2.0, 3.0])
        >>> m, round(lo, 3), round(hi, 3)
        (2.0, -0.484, 4.484)
    """
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        raise ValueError("t_ci: expected at least one value, got none")
    m = float(a.mean())
    if a.size < 2:
        return m, m, m
    half = float(sps.t.ppf(0.5 + confidence / 2, a.size - 1) * a.std(ddof=1) / math.sqrt(a.size))
    return m, m - half, m + half


def bootstrap_mean_ci(x: Sequence[float], groups: Sequence | None = None, *,
                      confidence: float = CONFIDENCE, n_resamples: int = N_RESAMPLES,
                      seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap CI ``(lo, hi)`` of the mean of ``x``.

    With ``groups`` (one label per value) whole groups are resampled with replacement and the
    mean is taken over all values of the drawn groups. One group (or one value) gives a
    zero-width interval at the mean.

    Example:
        >>> lo, hi = bootstrap_mean_ci([1.0, 2.0, 3.0, 4.0], seed=1)
        >>> 1.0 <= lo < 2.5 < hi <= 4.0
        True
    """
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        raise ValueError("bootstrap_mean_ci: expected at least one value, got none")
    if groups is None:
        sums, counts = a, np.ones_like(a)
    else:
        labels = np.asarray(list(groups))
        if labels.shape[0] != a.size:
            raise ValueError(f"bootstrap_mean_ci: {a.size} values but {labels.shape[0]} group labels")
        _, inv = np.unique(labels, return_inverse=True)
        sums = np.bincount(inv, weights=a)
        counts = np.bincount(inv).astype(float)
    m = float(a.mean())
    if sums.size < 2:
        return m, m
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, sums.size, size=(n_resamples, sums.size))
    means = sums[idx].sum(axis=1) / counts[idx].sum(axis=1)
    q = (1 - confidence) / 2
    lo, hi = np.quantile(means, [q, 1 - q])
    return float(lo), float(hi)


def wilcoxon_p(diffs: Sequence[float]) -> float:
    """Two-sided Wilcoxon signed-rank p-value of paired differences (NaN below 2 pairs; 1.0
    when every difference is zero: no evidence of any difference)."""
    d = np.asarray(diffs, dtype=float)
    if d.size < 2:
        return math.nan
    if not np.any(d != 0):
        return 1.0
    return float(sps.wilcoxon(d, zero_method="wilcox", alternative="two-sided").pvalue)


@dataclass(frozen=True)
class PairedResult:
    """Method A vs method B on paired errors (mm): differences are A - B."""

    n: int
    mean_a: float
    mean_b: float
    mean_diff: float
    ci_lo: float
    ci_hi: float
    p_value: float
    n_groups: int
    groups_won: int

    @property
    def significant(self) -> bool:
        return math.isfinite(self.p_value) and self.p_value < ALPHA


def paired_comparison(a: Sequence[float], b: Sequence[float], groups: Sequence | None = None,
                      *, seed: int = 0) -> PairedResult:
    """Compare paired errors ``a`` and ``b`` (same setpoints, same seeds).

    ``groups`` labels each pair with its trial / seed: the bootstrap resamples groups, and
    ``groups_won`` counts the groups whose mean error is lower for A. Without ``groups`` every
    pair is its own group.
    """
    xa = np.asarray(a, dtype=float)
    xb = np.asarray(b, dtype=float)
    if xa.shape != xb.shape or xa.ndim != 1 or xa.size == 0:
        raise ValueError(f"paired_comparison: expected two equal-length non-empty 1-D arrays, "
                         f"got shapes {xa.shape} and {xb.shape}")
    d = xa - xb
    labels = np.arange(d.size) if groups is None else np.asarray(list(groups))
    lo, hi = bootstrap_mean_ci(d, labels, seed=seed)
    won = 0
    uniq = np.unique(labels)
    for g in uniq:
        sel = labels == g
        won += int(xa[sel].mean() < xb[sel].mean())
    return PairedResult(n=int(d.size), mean_a=float(xa.mean()), mean_b=float(xb.mean()),
                        mean_diff=float(d.mean()), ci_lo=lo, ci_hi=hi, p_value=wilcoxon_p(d),
                        n_groups=int(uniq.size), groups_won=won)


def verdict(r: PairedResult) -> str:
    """The claim "A has the lower error" against the evidence of ``r``.

    confirmed: Wilcoxon p < ALPHA and the whole CI of A - B below 0; refuted: p < ALPHA and the
    whole CI above 0 (B is better); inconclusive otherwise.
    """
    if r.significant and r.ci_hi < 0:
        return CONFIRMED
    if r.significant and r.ci_lo > 0:
        return REFUTED
    return INCONCLUSIVE


def combine(verdicts: Sequence[str]) -> str:
    """One verdict for a claim made of parts: refuted if any part is, confirmed if all are."""
    if not verdicts:
        return INCONCLUSIVE
    if REFUTED in verdicts:
        return REFUTED
    if all(v == CONFIRMED for v in verdicts):
        return CONFIRMED
    return INCONCLUSIVE


#: Convergence: a rolling median over this many episodes ...
CONV_WINDOW = 5
#: ... must stay within this factor of the final level (the median of the last window).
CONV_FACTOR = 2.0


@dataclass(frozen=True)
class Convergence:
    """Where a per-episode error curve settles (``episode`` is 1-based; ``None``: never)."""

    episodes: int
    final_level: float
    episode: int | None
    unstable_after: int
    first_level: float


def convergence(errors: Sequence[float], terminated: Sequence[bool] | None = None, *,
                window: int = CONV_WINDOW, factor: float = CONV_FACTOR) -> Convergence:
    """The first episode from which the rolling median (``window`` episodes, trailing) of
    ``errors`` stays at or below ``factor`` x the final level (the median of the last
    ``window`` episodes), and how many episodes from there on ended unstable.

    Example:
        >>> c = convergence([0.03, 0.02, 0.01, 0.003, 0.003, 0.003, 0.003, 0.003, 0.003], window=3)
        >>> c.episode, c.final_level, c.unstable_after
        (5, 0.003, 0)
    """
    y = np.asarray(errors, dtype=float)
    if y.size == 0:
        raise ValueError("convergence: expected a non-empty curve")
    w = max(1, min(window, y.size))
    term = np.zeros(y.size, bool) if terminated is None else np.asarray(terminated, bool)
    level = float(np.median(y[-w:]))
    roll = np.array([np.median(y[max(0, i - w + 1):i + 1]) for i in range(y.size)])
    ok = roll <= factor * level
    first = None
    for i in range(y.size):
        if ok[i:].all():
            first = i
            break
    unstable = int(term[first:].sum()) if first is not None else int(term.sum())
    return Convergence(episodes=int(y.size), final_level=level,
                       episode=None if first is None else first + 1, unstable_after=unstable,
                       first_level=float(y[0]))
