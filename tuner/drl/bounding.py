"""The bounding actor and the agent's view of a tuning run (observation window, gains, mask).

The paper's second actor "bounds the PID gains into [kmin, kmax]" by "stopping growth of the
action in a direction that is reaching the boundary", with tanh "for value limiting", and has
no optimiser of its own. Here it is a fixed (untrained) map with two jobs:

* **Bound** (:meth:`BoundingActor.apply`): the discrete action set of
  ``cathlab/PidTuningDiscrete-v0`` (:data:`tuner.env.DISCRETE_ACTIONS`: keep, kp+/-, ki+/-,
  kd+/-) moves one log-gain by ``+/- ln(discrete_factor)``, and the result goes through a
  hard tanh (``Hardtanh(ln kmin, ln kmax)``, the piecewise-linear tanh: a clip) in log scale,
  then ``exp`` and a last clip in linear scale. That is exactly the env's update rule, to the
  bit (tested), so a live tuner commands the gains the agent was trained on. A smooth ``tanh``
  would squash every in-range step too (the step factor would depend on the distance to the
  bound and the gains would differ from the env's), so the piecewise-linear tanh is used.
* **Stop growth** (:meth:`BoundingActor.mask`): an action that would move a gain that already
  sits on a bound further out is masked: never explored, never chosen greedily, and excluded
  from the max of the TD target. "keep" is always allowed, so a mask is never empty. A step that
  would cross a bound lands on it (the clip), so the agent can reach kmin/kmax exactly and
  never proposes an out-of-bounds gain.

Example:
    >>> from slave import GainBounds, Gains
    >>> b = BoundingActor(GainBounds(0.01, 1.0), discrete_factor=1.25)
    >>> lg = b.start(Gains(1.2, 1.0, 0.01))      # kp 1.2 is clipped to the bound 1.0
    >>> [round(g, 12) for g in b.gains(lg).as_tuple()]
    [1.0, 1.0, 0.01]
    >>> b.mask(lg).tolist()                       # kp+, ki+ and kd- are stopped
    [True, False, True, False, True, True, False]
    >>> round(b.gains(b.apply(lg, 5)).kd, 12)      # kd up by 25 %
    0.0125
"""

from __future__ import annotations

import math

import numpy as np

from slave import GainBounds, Gains
from tuner.env import DISCRETE_ACTIONS

#: One name per discrete action, in the env's order.
ACTION_NAMES: tuple[str, ...] = tuple(
    "keep" if d == 0 else f"{('kp', 'ki', 'kd')[j]}{'+' if d > 0 else '-'}" for j, d in DISCRETE_ACTIONS
)
N_ACTIONS = len(DISCRETE_ACTIONS)
#: Log-scale distance to a bound below which a gain counts as sitting on it.
_ON_BOUND = 1e-9


class BoundingActor:
    """Keeps gains in ``bounds`` under the discrete increment actions (see module docstring).

    Example:
        >>> from slave import GainBounds, Gains
        >>> b = BoundingActor(GainBounds(0.01, 1.0))
        >>> lg = b.start(Gains(0.5, 0.5, 0.5))
        >>> b.mask(lg).all()
        np.True_
    """

    def __init__(self, bounds: GainBounds, discrete_factor: float = 1.25) -> None:
        if not isinstance(bounds, GainBounds) or not bounds.lo > 0.0:
            raise ValueError(f"bounds = {bounds!r}: expected GainBounds with lo > 0 (log scale)")
        if not (isinstance(discrete_factor, (int, float)) and math.isfinite(discrete_factor)
                and discrete_factor > 1.0):
            raise ValueError(f"discrete_factor = {discrete_factor!r}: expected a finite factor > 1")
        self.bounds = bounds
        self.discrete_factor = float(discrete_factor)
        # the same expressions as tuner.env.PidTuningEnv, so the results agree to the bit
        self.log_step = math.log(discrete_factor)
        self.log_lo = math.log(bounds.lo)
        self.log_hi = math.log(bounds.hi)

    def start(self, gains: Gains) -> np.ndarray:
        """Log-gains of ``gains`` clipped into the bounds (a new float64 array)."""
        return np.log(np.array(self.bounds.clip(gains).as_tuple(), dtype=np.float64))

    def mask(self, log_gains: np.ndarray) -> np.ndarray:
        """Allowed actions (bool, one per action): growth towards a reached bound is stopped."""
        out = np.ones(N_ACTIONS, dtype=bool)
        for a, (j, d) in enumerate(DISCRETE_ACTIONS):
            if d > 0 and log_gains[j] >= self.log_hi - _ON_BOUND:
                out[a] = False
            elif d < 0 and log_gains[j] <= self.log_lo + _ON_BOUND:
                out[a] = False
        return out

    def apply(self, log_gains: np.ndarray, action: int) -> np.ndarray:
        """New log-gains after ``action`` (hard tanh into the bounds); the input is not changed."""
        a = int(action)
        if not 0 <= a < N_ACTIONS:
            raise ValueError(f"action = {action!r}: expected an integer in [0, {N_ACTIONS - 1}]")
        lg = np.array(log_gains, dtype=np.float64)
        j, d = DISCRETE_ACTIONS[a]
        if d:
            lg[j] += d * self.log_step
        np.clip(lg, self.log_lo, self.log_hi, out=lg)
        return lg

    def gains(self, log_gains: np.ndarray) -> Gains:
        """The gains of ``log_gains`` (clipped in linear scale too: exp(ln lo) may miss lo)."""
        lo, hi = self.bounds.lo, self.bounds.hi
        return Gains(*(min(max(math.exp(v), lo), hi) for v in log_gains))


class PolicyState:
    """What the agent conditions on during one run: the last ``window`` observations, the
    gains it last commanded (log scale) and the resulting action mask.

    Example:
        >>> import numpy as np
        >>> from slave import GainBounds, Gains
        >>> s = PolicyState(BoundingActor(GainBounds()), window=3, n_features=2)
        >>> s.begin(np.array([1.0, 2.0]), Gains(0.1, 0.1, 0.1))
        >>> s.observe(1, np.array([3.0, 4.0]))
        >>> s.stack().tolist(), round(s.gains.kp, 4)
        ([[1.0, 2.0], [1.0, 2.0], [3.0, 4.0]], 0.125)
    """

    def __init__(self, bounding: BoundingActor, *, window: int, n_features: int) -> None:
        self.bounding = bounding
        self.window = int(window)
        self.n_features = int(n_features)
        self._stack = np.zeros((self.window, self.n_features), dtype=np.float32)
        self.log_gains = np.zeros(3)

    def _check(self, obs: np.ndarray) -> np.ndarray:
        o = np.asarray(obs, dtype=np.float32)
        if o.shape != (self.n_features,):
            raise ValueError(f"observation has shape {o.shape}: expected ({self.n_features},)")
        return o

    def begin(self, obs: np.ndarray, gains: Gains) -> None:
        """Start of a run: the window is ``obs`` repeated (nothing happened before)."""
        self._stack[:] = self._check(obs)
        self.log_gains = self.bounding.start(gains)

    def command(self, action: int) -> Gains:
        """Apply ``action`` to the commanded gains and return them."""
        self.log_gains = self.bounding.apply(self.log_gains, action)
        return self.gains

    def push(self, obs: np.ndarray) -> None:
        """Append the observation of the window just run (the oldest one drops out)."""
        o = self._check(obs)
        self._stack[:-1] = self._stack[1:]
        self._stack[-1] = o

    def observe(self, action: int, obs: np.ndarray) -> None:
        """``command(action)`` then ``push(obs)``: one env step as the agent sees it."""
        self.command(action)
        self.push(obs)

    def stack(self) -> np.ndarray:
        """The window, oldest first, shape ``(window, n_features)`` (a copy)."""
        return self._stack.copy()

    def mask(self) -> np.ndarray:
        """Allowed actions at the commanded gains."""
        return self.bounding.mask(self.log_gains)

    @property
    def gains(self) -> Gains:
        """The gains last commanded."""
        return self.bounding.gains(self.log_gains)

