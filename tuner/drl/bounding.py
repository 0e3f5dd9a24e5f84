"""The bounding actor and the agent's view of a tuning run (observation window, gains, mask).

The paper's second actor "bounds the PID gains into [kmin, kmax]" by "stopping growth of the
action in a direction that is reaching the boundary", with tanh "for value limiting", and has
no optimiser of its own. Here it is a fixed (untrained) map with two jobs:

* **Bound** (:meth:`BoundingActor.apply`): the discrete action set of
  ``cathlab/PidTuningDiscrete-v0`` (:data:`tuner.actions.DISCRETE_ACTIONS`: keep, kp+/-, ki+/-,
  kd+/-) moves one log-gain by ``+/- ln(discrete_factor)``, and the result goes through a
  hard tanh (``Hardtanh(ln kmin, ln kmax)``, the piecewise-linear tanh: a clip) in log scale,
  then ``exp`` and a last clip in linear scale. It *is* the env's update rule
  (:class:`tuner.actions.GainRule`: one implementation), so a live tuner commands the gains the
  agent was trained on. A smooth ``tanh``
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

from typing import TYPE_CHECKING

import numpy as np

from slave import Gains
from tuner.actions import ACTION_NAMES, DISCRETE_ACTIONS, N_ACTIONS, GainRule
from tuner.drl.loopcap import LoopCap
from tuner.features import LATENCY_UNIT_S

if TYPE_CHECKING:
    from tuner.loopmodel import LoopModel

__all__ = ["ACTION_NAMES", "DISCRETE_ACTIONS", "N_ACTIONS", "BoundingActor", "PolicyState"]

#: The paper's bounding actor is the tuning MDP's gain rule itself (:mod:`tuner.actions`).
BoundingActor = GainRule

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

    def __init__(self, bounding: BoundingActor, *, window: int, n_features: int,
                 cap: LoopCap | None = None, features: tuple[str, ...] | None = None) -> None:
        self.bounding = bounding
        self.window = int(window)
        self.n_features = int(n_features)
        self._stack = np.zeros((self.window, self.n_features), dtype=np.float32)
        self.log_gains = np.zeros(3)
        self._pushed = 0  # windows pushed since begin (the reset observation is not one)
        #: The loop-delay cap (:mod:`tuner.drl.loopcap`), applied when the loop flag is on.
        self.cap = cap
        #: The identified loop (:mod:`tuner.loopmodel`), set by the live tuner: when it
        #: certifies some allowed action, only certified actions are allowed (before the cap).
        self.model: LoopModel | None = None
        self._cap_at: tuple[int, int] | None = None
        if cap is not None:
            names = tuple(features or ())
            if "loop" not in names or "loop_latency" not in names or len(names) != self.n_features:
                raise ValueError(f"a loop cap needs the loop and loop_latency features; got {names}")
            self._cap_at = (names.index("loop"), names.index("loop_latency"))

    def _check(self, obs: np.ndarray) -> np.ndarray:
        o = np.asarray(obs, dtype=np.float32)
        if o.shape != (self.n_features,):
            raise ValueError(f"observation has shape {o.shape}: expected ({self.n_features},)")
        return o

    def begin(self, obs: np.ndarray, gains: Gains) -> None:
        """Start of a run: the window is ``obs`` repeated (nothing happened before)."""
        self._stack[:] = self._check(obs)
        self.log_gains = self.bounding.start(gains)
        self._pushed = 0

    def command(self, action: int) -> Gains:
        """Apply ``action`` to the commanded gains and return them."""
        self.log_gains = self.bounding.apply(self.log_gains, action)
        return self.gains

    def push(self, obs: np.ndarray) -> None:
        """Append the observation of the window just run (the oldest one drops out)."""
        o = self._check(obs)
        self._stack[:-1] = self._stack[1:]
        self._stack[-1] = o
        self._pushed = min(self._pushed + 1, self.window)

    def observe(self, action: int, obs: np.ndarray) -> None:
        """``command(action)`` then ``push(obs)``: one env step as the agent sees it."""
        self.command(action)
        self.push(obs)

    def stack(self) -> np.ndarray:
        """The window, oldest first, shape ``(window, n_features)`` (a copy)."""
        return self._stack.copy()

    def mask(self) -> np.ndarray:
        """Allowed actions at the commanded gains: with a :attr:`model`, those whose gains it
        certifies, if any; otherwise (and with a :attr:`cap` and the loop flag on) those the cap
        allows on the loop latency measured (:meth:`loop_latency_s`)."""
        m = self.bounding.mask(self.log_gains)
        if self.model is not None:
            ok = m & self.certified_actions()
            if ok.any():
                return ok
        latency = self.loop_latency_s()
        if latency is not None:
            m &= self.cap.mask(self.bounding, self.log_gains, latency)
        return m

    def certified_actions(self) -> np.ndarray:
        """Per action, whether :attr:`model` certifies the gains it would leave."""
        if self.model is None:
            raise ValueError("certified_actions() needs a model")
        left = np.array([self.gains_after(a).as_tuple() for a in range(self.bounding.n_actions)])
        return self.model.certified(left)

    def gains_after(self, action: int) -> Gains:
        """The gains ``action`` would leave from the current ones (nothing is commanded)."""
        return self.bounding.gains(self.bounding.apply(self.log_gains, action))

    def loop_latency_s(self) -> float | None:
        """The loop delay the cap acts on: ``None`` without a cap or with the loop flag off;
        the longest ``loop_latency`` of the windows in the stack; before any window, the cap's
        :attr:`~tuner.drl.loopcap.LoopCap.unknown_s`."""
        if self._cap_at is None or self._stack[-1, self._cap_at[0]] < 0.5:
            return None
        if not self._pushed:
            return self.cap.unknown_s
        return float(self._stack[-self._pushed:, self._cap_at[1]].max()) * LATENCY_UNIT_S

    @property
    def gains(self) -> Gains:
        """The gains last commanded."""
        return self.bounding.gains(self.log_gains)

