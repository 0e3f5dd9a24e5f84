"""What a tuner reads from one tuning window: the observation vector and the Eq. 8-9 reward.

Pure functions of a window of axial errors (mm), shared by the Gymnasium env
(:mod:`cathlab.env`) and by live tuners, so that a tuner fed a
:class:`~tuner.base.TuningObservation` computes exactly the observation the agent was trained on
(:func:`features_from_observation`).

Observation layout (``FEATURE_NAMES``; float32, finite, clipped to ``[-CLIP, CLIP]``). Errors
are ``setpoint - carriage`` in mm, divided by ``scale_mm`` (default 0.1 mm, the paper's mean
setpoint):

====  ==================  ======================================================================
idx   name                definition
====  ==================  ======================================================================
0     ``final``           error at the last sample of the window (signed)
1     ``mean``            mean error (signed)
2     ``rms``             RMS error
3     ``max_abs``         largest |error|
4     ``mid``             error at sample ``n // 2`` (signed)
5     ``tail_drift``      least-squares slope of the error over the last 20 % of the window,
                          times the tail's length: how much the fitted line changes across the
                          tail (signed; per window, not per second, so it does not depend on
                          the tuning period)
6     ``overshoot``       overshoot as a fraction of the step into the window: the step is the
                          first error sample, the overshoot the largest excursion of the error
                          past zero against that sign; 0 when the step is below ``min_step_mm``
                          (5 encoder counts, as in :mod:`master.metrics`). Not divided by scale.
7     ``setpoint``        the window's setpoint (the one just tracked, not the next one, which a
                          live tuner cannot know)
8-10  ``kp, ki, kd``      each gain's log-position within the bounds mapped to ``[-1, 1]``:
                          ``2 (ln g - ln lo) / (ln hi - ln lo) - 1``
====  ==================  ======================================================================

A non-finite feature (a diverged window) reads as ``+CLIP``, so the vector stays in its space.

The ``"adaptive"`` feature set (:data:`FEATURE_SETS`) appends what identifies the plant and the
link, for a tuner that must adapt to both (the paper's 11 are the ``"paper"`` set):

====  ==================  ======================================================================
11    ``settle``          fraction of the window before the error enters, and stays in, a band of
                          5 % of the step (at least ``min_step_mm``); 1 if it never settles
12    ``crossings``       sign changes of the error (outside ``min_step_mm``) per sample, x 10:
                          how much the window oscillates
13    ``latency``         mean age of the window's states on arrival at the tuner, in 0.1 s
                          (the paper's network delay)
14    ``loss``            fraction of the states expected in the window that did not arrive
15    ``loop_latency``    mean age of the measurement each state reports when it was sent
                          (``t - x_t``), in 0.1 s: 0 with the PID on the slave; with the PID
                          beside the master, the feedback delay of the networked loop, which
                          the tuner sees from the first window, before any setpoint excites it
====  ==================  ======================================================================

The ``"adaptive-loop"`` set appends one more, the topology as a flag (``loop_latency`` is
0.1-0.3 on a 10-30 ms loop, where kp 10 already diverges, against 0 on the slave, and it is
only measured once a window has run, so a policy's first pick cannot see it):

====  ==================  ======================================================================
16    ``loop``            1 when the PID sits beside the master (the configured topology,
                          :attr:`TuningObservation.loop`: known in the reset observation,
                          before the first pick), else 0
====  ==================  ======================================================================

Reward (the paper's Eq. 8 with Eq. 9's kernel, ``e`` = |final error| in mm):

    r = kappa(e, fastConv) + exp(-e^2 / (2 sigma^2))

with Eq. 9's cases tested in this order (the printed order is ambiguous because the cases
overlap; this is the order in which they are all reachable):

    1. e < eps and fastConv  -> +5.0
    2. e < eps               -> +1.0
    3. e > 10 eps            -> -5.0
    4. e > 1.5 eps           -> -1.5
    5. else (eps <= e <= 1.5 eps) -> -1.0

Choices where the paper is ambiguous, and why:

* **Eq. 8 + Eq. 9.** Eq. 8 as printed uses Eq. 9's value as the Gaussian's width Sigma; read
  literally it is undefined for the negative cases and pays +5 *less* than +1 (a wider Gaussian
  has a lower peak). We read Eq. 9 as the reward's *kernel* (the paper: "the kernel space is
  determined with Eq. 9") and Eq. 8 as a unit-peak Gaussian shaping term of the final error with
  a fixed width ``sigma`` (the paper's hyperparameter sigma^2 that "defines the shape"). The two
  are *added*: multiplying would make the penalties vanish for large errors (a -5 times a
  near-zero Gaussian), so a worse error would be punished less. The sum is non-increasing in
  ``e`` and fastConv is always worth +4 inside the band. The 1/(2 pi Sigma) normalisation is
  dropped: with a fixed width it only rescales the shaping term.
* **Sign.** Eq. 9 compares the signed ``x_req - x_t`` with positive thresholds, which would pay
  +1 for any negative error; we use ``|e|``.
* **fastConv** ("proxy on 80 % of time allocated"): the error entered the ``eps`` band within the
  first ``fast_conv_fraction`` (0.8) of the window and stayed in it, i.e. every sample from index
  ``floor(0.8 n)`` to the end has ``|e| < eps``.
* **Defaults.** ``eps`` = 0.005 mm (between the paper's reported max 0.004 and RMS 0.007 mm);
  ``sigma`` = 0.05 mm = 10 eps: flat (> 0.99) inside the eps band, where Eq. 9 already decides,
  and still sloped across the -5 band (errors up to ~0.15 mm), which is where a bad initial gain
  set starts.

Example:
    >>> import numpy as np
    >>> from slave import GainBounds, Gains
    >>> f = window_features(np.full(100, 0.01), 0.1, Gains(0.1, 0.1, 0.1), GainBounds(0.01, 1.0))
    >>> f.shape, round(float(f[0]), 6), float(f[7]), float(f[8])
    ((11,), 0.1, 1.0, 0.0)
    >>> reward_kernel(0.001, epsilon_mm=0.005, fast_conv=True)
    5.0
    >>> r, kernel, fast = RewardParams().reward(np.full(100, 0.001))
    >>> round(r, 4), kernel, fast
    (5.9998, 5.0, True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from slave import GainBounds, Gains
from tuner.base import TuningObservation

#: Names of the observation entries, in order.
FEATURE_NAMES = (
    "final", "mean", "rms", "max_abs", "mid", "tail_drift", "overshoot", "setpoint",
    "kp", "ki", "kd",
)
N_FEATURES = len(FEATURE_NAMES)
#: The observation layouts: the paper's, and the one a plant- and link-adaptive tuner reads.
FEATURE_SETS: dict[str, tuple[str, ...]] = {
    "paper": FEATURE_NAMES,
    "adaptive": (*FEATURE_NAMES, "settle", "crossings", "latency", "loss", "loop_latency"),
}
FEATURE_SETS["adaptive-loop"] = (*FEATURE_SETS["adaptive"], "loop")
#: The latency feature's unit (s): the paper's network delay.
LATENCY_UNIT_S = 0.1
#: Every feature is clipped to [-CLIP, CLIP].
CLIP = 10.0
#: Default error normalisation (mm): the paper's mean setpoint.
SCALE_MM = 0.1
#: Fraction of the window at its end over which ``tail_drift`` is fitted.
TAIL_FRACTION = 0.2
#: Smallest step into a window for which an overshoot is defined (mm; 5 encoder counts).
MIN_STEP_MM = 0.005


def gain_positions(gains: Gains, bounds: GainBounds) -> tuple[float, float, float]:
    """Each gain's log-position within ``bounds``, mapped to ``[-1, 1]`` (lo -> -1, hi -> +1)."""
    if not bounds.lo > 0.0:
        raise ValueError(f"gain bounds [{bounds.lo!r}, {bounds.hi!r}]: expected lo > 0 for a "
                         "log-scale position")
    llo = math.log(bounds.lo)
    span = math.log(bounds.hi) - llo
    return tuple(  # type: ignore[return-value]
        2.0 * (math.log(g) - llo) / span - 1.0 if g > 0.0 else -CLIP for g in gains.as_tuple()
    )


def window_features(
    errors_mm: np.ndarray,
    setpoint_mm: float,
    gains: Gains,
    bounds: GainBounds,
    *,
    scale_mm: float = SCALE_MM,
    min_step_mm: float = MIN_STEP_MM,
    features: str = "paper",
    latency_s: float = 0.0,
    loss: float = 0.0,
    loop_latency_s: float = 0.0,
    loop: bool = False,
) -> np.ndarray:
    """The observation of one window (layout in the module docstring), a new float32 array;
    ``features="adaptive"`` appends settling, oscillation, the link's ``latency_s`` and
    ``loss`` and the loop's ``loop_latency_s``; ``"adaptive-loop"`` also the ``loop`` flag (the
    PID sits beside the master).

    Example:
        >>> import numpy as np
        >>> from slave import GainBounds, Gains
        >>> e = np.linspace(0.1, 0.0, 1000)           # a 0.1 mm step decaying to zero
        >>> f = window_features(e, 0.1, Gains(1.0, 0.01, 1.0), GainBounds(0.01, 1.0))
        >>> [round(float(v), 3) for v in f[[0, 3, 6, 8, 9]]]
        [0.0, 1.0, 0.0, 1.0, -1.0]
    """
    e = np.asarray(errors_mm, dtype=np.float64)
    n = e.shape[0] if e.ndim == 1 else 0
    if n < 2:
        raise ValueError(f"errors_mm has shape {e.shape}: expected a 1-D window of >= 2 samples")
    if not (math.isfinite(scale_mm) and scale_mm > 0.0):
        raise ValueError(f"scale_mm = {scale_mm!r}: expected a finite scale > 0 mm")
    if features not in FEATURE_SETS:
        raise ValueError(f"features = {features!r}: expected one of {', '.join(FEATURE_SETS)}")
    with np.errstate(all="ignore"):
        m = max(2, math.ceil(TAIL_FRACTION * n))
        tail = e[n - m:]
        u = np.arange(m, dtype=np.float64)
        u -= u.mean()
        # least-squares slope (mm per sample) times the tail's length: change across the tail
        drift = float(np.dot(u, tail - tail.mean()) / np.dot(u, u)) * m
        step = float(e[0])
        if math.isfinite(step) and abs(step) > min_step_mm:
            overshoot = max(0.0, float(np.max(-e * math.copysign(1.0, step)))) / abs(step)
        elif math.isfinite(step):
            overshoot = 0.0
        else:
            overshoot = math.nan
        absmax = float(np.max(np.abs(e)))
        rms = math.sqrt(float(np.dot(e, e)) / n) if math.isfinite(absmax) else math.nan
        s = 1.0 / scale_mm
        values = [e[-1] * s, float(np.mean(e)) * s, rms * s, absmax * s, e[n // 2] * s,
                  drift * s, overshoot, setpoint_mm * s, *gain_positions(gains, bounds)]
        if features != "paper":
            values += [*_settle_and_crossings(e, step, min_step_mm),
                       latency_s / LATENCY_UNIT_S, loss, loop_latency_s / LATENCY_UNIT_S]
        if features == "adaptive-loop":
            values.append(1.0 if loop else 0.0)
        out = np.array(values, dtype=np.float64)
    np.nan_to_num(out, copy=False, nan=CLIP, posinf=CLIP, neginf=-CLIP)
    np.clip(out, -CLIP, CLIP, out=out)
    return out.astype(np.float32)


def _settle_and_crossings(e: np.ndarray, step: float, min_step_mm: float) -> tuple[float, float]:
    """(settling fraction, sign changes per sample x 10) of a window of errors."""
    n = e.shape[0]
    band = max(0.05 * abs(step), min_step_mm) if math.isfinite(step) else min_step_mm
    outside = np.flatnonzero(~(np.abs(e) < band))
    settle = 0.0 if outside.size == 0 else (1.0 if outside[-1] == n - 1 else (outside[-1] + 1) / n)
    sig = np.sign(e[np.abs(e) > min_step_mm])
    crossings = float(np.count_nonzero(sig[1:] != sig[:-1])) / n * 10.0 if sig.size > 1 else 0.0
    return settle, crossings


def features_from_observation(
    obs: TuningObservation,
    bounds: GainBounds,
    *,
    axis: str = "axial",
    scale_mm: float = SCALE_MM,
    min_step_mm: float = MIN_STEP_MM,
    features: str = "paper",
) -> np.ndarray:
    """:func:`window_features` of a live tuner's observation (the gains of ``axis``; the link
    figures the tuner node measured, for the ``"adaptive"`` set).

    Example:
        >>> import numpy as np
        >>> from slave import GainBounds, Gains
        >>> o = TuningObservation(t=1.0, setpoint_mm=0.1, errors_mm=np.zeros(10),
        ...                       gains={"axial": Gains(0.1, 0.1, 0.1)})
        >>> features_from_observation(o, GainBounds(0.01, 1.0)).shape
        (11,)
    """
    try:
        gains = obs.gains[axis]
    except KeyError:
        raise ValueError(f"observation has gains for {sorted(obs.gains)}: expected {axis!r}") from None
    return window_features(obs.errors_mm, obs.setpoint_mm, gains, bounds, scale_mm=scale_mm,
                           min_step_mm=min_step_mm, features=features,
                           latency_s=obs.latency_s, loss=obs.state_loss,
                           loop_latency_s=obs.loop_latency_s, loop=obs.loop)


# -- reward (Eq. 8-9) ----------------------------------------------------------------------------
def reward_kernel(final_error_mm: float, *, epsilon_mm: float, fast_conv: bool) -> float:
    """Eq. 9's kernel value for a final error (its sign is ignored), cases in the stated order.

    Example:
        >>> [reward_kernel(e, epsilon_mm=0.005, fast_conv=False) for e in (0.001, 0.006, 0.01, 0.1)]
        [1.0, -1.0, -1.5, -5.0]
    """
    e = abs(final_error_mm)
    if not math.isfinite(e):
        return -5.0
    if e < epsilon_mm and fast_conv:
        return 5.0
    if e < epsilon_mm:
        return 1.0
    if e > 10.0 * epsilon_mm:
        return -5.0
    if e > 1.5 * epsilon_mm:
        return -1.5
    return -1.0


def fast_converged(errors_mm: np.ndarray, *, epsilon_mm: float, fraction: float = 0.8) -> bool:
    """True if ``|error| < epsilon`` on every sample from ``floor(fraction * n)`` to the end.

    Example:
        >>> import numpy as np
        >>> e = np.r_[np.full(70, 1.0), np.zeros(30)]
        >>> fast_converged(e, epsilon_mm=0.005), fast_converged(e, epsilon_mm=0.005, fraction=0.6)
        (True, False)
    """
    e = np.asarray(errors_mm)
    tail = e[int(math.floor(fraction * e.shape[0])):]
    return bool(tail.size > 0 and np.all(np.abs(tail) < epsilon_mm))


#: Reward kinds: the paper's Eq. 8-9, Eq. 8-9 plus a log-error term (``"log"``), and the log of
#: the window's final error alone (``"final"``).
REWARD_KINDS = ("paper", "log", "final")
#: The ``"final"`` reward's floor: a final error below this (mm; a tenth of a micrometre, a
#: tenth of an encoder count) pays no more.
FINAL_FLOOR_MM = 1e-4
#: The ``"final"`` reward's clip (both signs).
FINAL_CLIP = 5.0
#: The log term's floors: a window's start error below STEP_FLOOR_MM (mm) counts as that much,
#: and a relative RMS error below REL_FLOOR pays no more.
STEP_FLOOR_MM = 0.01
REL_FLOOR = 1e-3
#: The relative RMS error the log term scores 0 at: a window whose RMS error is a tenth of the
#: error it started from (a step response settling in about 20 ms of a 1 s window).
REL_REF = 0.1


@dataclass(frozen=True)
class RewardParams:
    """Parameters of the Eq. 8-9 reward (mm); validated at construction.

    ``kind="log"`` adds ``2 log10(REL_REF / max(rel, REL_FLOOR))`` clipped to [-3, 3], with
    ``rel`` the window's RMS error over the error it started from (at least
    ``STEP_FLOOR_MM``), i.e. over the setpoint step the window opened with. Eq. 9 pays the same
    for every final error inside ``epsilon``, so it cannot tell a good tuning from the best
    one, and it never sees what happened before the window's last sample (a gain set that
    blows up and recovers within a window scores like a good one). The log term pays for each
    halving of the window's RMS error and charges for each doubling; relative to the step, so
    that a large setpoint step (random, not the agent's doing) does not read as a bad tuning.

    ``kind="final"`` replaces Eq. 8-9 by ``2 log10(epsilon / max(|final error|,
    FINAL_FLOOR_MM))`` clipped to [-5, 5]: decreasing in the window's final error, the quantity
    the benchmark scores (0 at ``epsilon``, +2 at a tenth of it), between the floor and the
    clip. Measured on fixed gain sets, Eq. 9's thresholds and the log term's relative RMS can
    rank two sets against their final errors (on the friction plant, (3, 1.5, 0.8) earned more
    per window than (10, 1.5, 10) with twice its final error); this kind ranks single windows
    as their final errors do (over an episode a mean of logs can still differ from the log of
    a mean: bench/drl_diagnostics.py alignment).
    """

    epsilon_mm: float = 0.005
    sigma_mm: float = 0.05
    fast_conv_fraction: float = 0.8
    kind: str = "paper"

    def __post_init__(self) -> None:
        if self.kind not in REWARD_KINDS:
            raise ValueError(f"reward kind = {self.kind!r}: expected one of {', '.join(REWARD_KINDS)}")
        for name, lo in (("epsilon_mm", 0.0), ("sigma_mm", 0.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > lo):
                raise ValueError(f"{name} = {v!r}: expected a finite width > 0 mm")
        f = self.fast_conv_fraction
        if not (isinstance(f, (int, float)) and 0.0 <= f < 1.0):
            raise ValueError(f"fast_conv_fraction = {f!r}: expected a fraction in [0, 1)")

    def gaussian(self, final_error_mm: float) -> float:
        """Eq. 8's shaping term: a unit-peak Gaussian of the final error."""
        e = final_error_mm
        if not math.isfinite(e):
            return 0.0
        return math.exp(-(e * e) / (2.0 * self.sigma_mm * self.sigma_mm))

    def reward(self, errors_mm: np.ndarray) -> tuple[float, float, bool]:
        """``(reward, kernel, fast_conv)`` of one window of errors (mm).

        Example:
            >>> import numpy as np
            >>> r, k, fc = RewardParams().reward(np.full(10, 0.1))
            >>> round(r, 4), k, fc
            (-4.8647, -5.0, False)
            >>> [round(RewardParams(kind="final").reward(np.array([1.0, e]))[0], 3)
            ...  for e in (0.0, 0.0005, 0.005, 0.05, 1.0)]
            [3.398, 2.0, 0.0, -2.0, -4.602]
        """
        e = float(abs(errors_mm[-1]))
        fc = fast_converged(errors_mm, epsilon_mm=self.epsilon_mm,
                            fraction=self.fast_conv_fraction)
        k = reward_kernel(e, epsilon_mm=self.epsilon_mm, fast_conv=fc)
        if self.kind == "final":
            r = (min(FINAL_CLIP, max(-FINAL_CLIP, 2.0 * math.log10(
                self.epsilon_mm / max(e, FINAL_FLOOR_MM)))) if math.isfinite(e) else -FINAL_CLIP)
            return r, k, fc
        r = k + self.gaussian(e)
        if self.kind == "log":
            a = np.asarray(errors_mm, dtype=np.float64)
            rms = math.sqrt(float(np.dot(a, a)) / a.size) if a.size else math.inf
            rel = rms / max(abs(float(a[0])), STEP_FLOOR_MM) if a.size else math.inf
            r += (min(3.0, max(-3.0, 2.0 * math.log10(REL_REF / max(rel, REL_FLOOR))))
                  if math.isfinite(rel) else -3.0)
        return r, k, fc
