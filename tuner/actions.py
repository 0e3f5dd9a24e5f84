"""The tuning MDP's gain-update rule, written once: what an action does to the PID gains.

Used by the Gymnasium env (:mod:`cathlab.env`), by the DQN agent's bounding actor
(:mod:`tuner.drl.bounding`) and by the live DRL tuner, so a policy commands exactly the gains
it was trained on.

* **Discrete** (:data:`DISCRETE_ACTIONS`, ``Discrete(7)``): 0 keeps the gains; 1/2 kp up/down,
  3/4 ki up/down, 5/6 kd up/down by ``discrete_factor`` (a step of ``ln factor`` in log scale).
* **Continuous** (``Box(-1, 1, (3,))``): ``ln g_j += a_j * max_log_step``.

Either way the log-gains are then clipped to ``[ln lo, ln hi]`` (a hard tanh: the paper's
"stopping growth of the action in a direction that is reaching the boundary"), mapped back with
``exp`` and clipped once more in linear scale (``exp(ln lo)`` can miss ``lo`` in the last bit).
:meth:`GainRule.mask` tells which discrete actions would push a gain already on a bound further.

Example:
    >>> from slave import GainBounds, Gains
    >>> b = GainRule(GainBounds(0.01, 1.0), discrete_factor=1.25)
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

#: Discrete actions: (gain index, steps of ``ln discrete_factor``); 0 keeps the gains.
DISCRETE_ACTIONS: tuple[tuple[int, int], ...] = ((0, 0), (0, 1), (0, -1), (1, 1), (1, -1),
                                                 (2, 1), (2, -1))
#: The discrete action sets: the paper's (one gain by one step), and one that can also move a
#: gain by three steps at once (1.25^3 ~ x2), so a plant far from the start is reached in a
#: third of the turns while the fine step stays for the last approach.
#: ``grid`` adds absolute gain sets (the paper's DQN picks gain *values*): action ``(SET, i)``
#: commands ``GRID[i]`` (clipped into the bounds), from which the fine steps refine.
SET = 3
GRID_KP_KD = (0.2, 0.8, 3.0, 10.0)
GRID_KI = (0.05, 0.3, 1.5)
GRID: tuple[tuple[float, float, float], ...] = tuple(
    (kp, ki, kd) for kp in GRID_KP_KD for ki in GRID_KI for kd in GRID_KP_KD)
ACTION_SETS: dict[str, tuple[tuple[int, int], ...]] = {
    "paper": DISCRETE_ACTIONS,
    "coarse": (*DISCRETE_ACTIONS, (0, 3), (0, -3), (1, 3), (1, -3), (2, 3), (2, -3)),
    "grid": (*DISCRETE_ACTIONS, *((SET, i) for i in range(len(GRID)))),
}


def action_names(actions: tuple[tuple[int, int], ...]) -> tuple[str, ...]:
    """One name per action: ``keep``, ``kp+``, ``kd---`` (one sign per step), ``set(1,0.3,3)``."""
    def name(j: int, d: int) -> str:
        if j == SET:
            return "set({:g},{:g},{:g})".format(*GRID[d])
        return "keep" if d == 0 else f"{('kp', 'ki', 'kd')[j]}{('+' if d > 0 else '-') * abs(d)}"
    return tuple(name(j, d) for j, d in actions)


#: One name per discrete action of the paper's set, in the env's order.
ACTION_NAMES: tuple[str, ...] = action_names(DISCRETE_ACTIONS)
N_ACTIONS = len(DISCRETE_ACTIONS)
#: Log-scale distance to a bound below which a gain counts as sitting on it.
_ON_BOUND = 1e-9


class GainRule:
    """The gain-update rule of the module docstring for one set of bounds.

    Example:
        >>> from slave import GainBounds, Gains
        >>> b = GainRule(GainBounds(0.01, 1.0))
        >>> lg = b.start(Gains(0.5, 0.5, 0.5))
        >>> b.mask(lg).all()
        np.True_
    """

    def __init__(self, bounds: GainBounds, discrete_factor: float = 1.25,
                 max_log_step: float = math.log(2.0), actions: str = "paper") -> None:
        if not isinstance(bounds, GainBounds) or not bounds.lo > 0.0:
            raise ValueError(f"bounds = {bounds!r}: expected GainBounds with lo > 0 (log scale)")
        if not (isinstance(discrete_factor, (int, float)) and math.isfinite(discrete_factor)
                and discrete_factor > 1.0):
            raise ValueError(f"discrete_factor = {discrete_factor!r}: expected a finite factor > 1")
        if not (isinstance(max_log_step, (int, float)) and math.isfinite(max_log_step)
                and max_log_step > 0):
            raise ValueError(f"max_log_step = {max_log_step!r}: expected a finite step > 0")
        if actions not in ACTION_SETS:
            raise ValueError(f"actions = {actions!r}: expected one of {', '.join(ACTION_SETS)}")
        self.actions = actions
        self.table = ACTION_SETS[actions]
        self.n_actions = len(self.table)
        self.bounds = bounds
        self.discrete_factor = float(discrete_factor)
        self.max_log_step = float(max_log_step)
        self.log_step = math.log(discrete_factor)
        self.log_lo = math.log(bounds.lo)
        self.log_hi = math.log(bounds.hi)

    def start(self, gains: Gains) -> np.ndarray:
        """Log-gains of ``gains`` clipped into the bounds (a new float64 array)."""
        return np.log(np.array(self.bounds.clip(gains).as_tuple(), dtype=np.float64))

    def mask(self, log_gains: np.ndarray) -> np.ndarray:
        """Allowed actions (bool, one per action): growth towards a reached bound is stopped."""
        out = np.ones(self.n_actions, dtype=bool)
        for a, (j, d) in enumerate(self.table):
            if j == SET:
                continue
            if d > 0 and log_gains[j] >= self.log_hi - _ON_BOUND:
                out[a] = False
            elif d < 0 and log_gains[j] <= self.log_lo + _ON_BOUND:
                out[a] = False
        return out

    def apply(self, log_gains: np.ndarray, action: int) -> np.ndarray:
        """New log-gains after ``action`` (hard tanh into the bounds); the input is not changed."""
        a = int(action)
        if not 0 <= a < self.n_actions:
            raise ValueError(f"action = {action!r}: expected an integer in [0, {self.n_actions - 1}]")
        lg = np.array(log_gains, dtype=np.float64)
        j, d = self.table[a]
        if j == SET:
            lg = np.log(np.array(GRID[d], dtype=np.float64))
        elif d:
            lg[j] += d * self.log_step
        np.clip(lg, self.log_lo, self.log_hi, out=lg)
        return lg

    def apply_continuous(self, log_gains: np.ndarray, action: np.ndarray) -> np.ndarray:
        """New log-gains after a continuous action (3 values, clipped to [-1, 1]); the input is
        not changed."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action = {action!r}: expected 3 finite values in [-1, 1]")
        lg = np.array(log_gains, dtype=np.float64)
        lg += np.clip(a, -1.0, 1.0) * self.max_log_step
        np.clip(lg, self.log_lo, self.log_hi, out=lg)
        return lg

    def gains(self, log_gains: np.ndarray) -> Gains:
        """The gains of ``log_gains`` (clipped in linear scale too: exp(ln lo) may miss lo)."""
        lo, hi = self.bounds.lo, self.bounds.hi
        return Gains(*(min(max(math.exp(v), lo), hi) for v in log_gains))


