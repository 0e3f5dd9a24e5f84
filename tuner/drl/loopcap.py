"""A loop-delay cap on the agent's actions: gain sets the teacher saw diverge on a loop no longer
than the one measured are masked (a safe-RL shield that acts before a pick, not after a trip).

With the PID beside the master, the loop's feedback delay costs gain margin: a set that holds
on a 20 ms loop diverges on an 80 ms one. The stability shield (:mod:`tuner.shield`) reacts
after the error has grown; a policy that picks such a set during the blind zero-setpoint turns
(nothing tells it the set is wrong until a step excites the loop) leaves 2 mm before the shield
has cut the gains to its floor. The teacher (:mod:`tuner.drl.teacher`) already holds every grid
set on each of its loop draws, so it knows, per set, on which loop delays the set diverged.

**Fit** (:func:`fit_loop_cap`). Per grid set, from the teacher's loop draws ``(delay, the sets
that held)``: the set's *limit* is the longest delay on which it held that is shorter than the
shortest delay on which it diverged (``None``: it never diverged, no limit; ``-1``: it diverged
on the shortest loop it was held on, so it is never allowed on a loop). Delays are the draws' one-way loop
delays in s, which the ``loop_latency`` feature measures (the age of a state's measurement when
it was sent). One light plant that diverges at 40 ms caps the set for every plant: the cap is
conservative in the plant. It knows only what the teacher's draws showed: a set that never
diverged on them has no limit, also past the longest taught loop and on plants without the
draws' friction (the failure left on the 100 ms loop: README, "A loop-delay cap").

**Mask** (:meth:`LoopCap.mask`). Only with the loop flag on (the PID beside the master); the
latency is the longest ``loop_latency`` of the windows in the agent's stack, or, before any
window has run, :attr:`LoopCap.unknown_s` (the longest loop the teacher was taught on: the first
pick cannot see the delay). A ``set`` action is allowed when its set's limit is at least the
latency. A fine step that raises a gain is allowed when the raised gains are, gain by gain, at
most those of some allowed set; a step down and ``keep`` always are (so a mask is never empty).

**In force, optional** (:attr:`LoopCap.in_force`). While some set is allowed, ``keep`` and every
fine step, down too, must leave gains that are, gain by gain, at most some allowed set's: gains
above the cap must jump to an allowed set (or step under one) rather than stay. With no set
allowed, the rule above. Why: without it the policy can keep, or walk down one gain at a time,
gains the cap would not let it set. drl-loop-cap-150-only seed 2 on a 100 ms loop
(``loops-fresh2``, evaluation seed 10,044) steps kp down from the start's (1.2, 1.0, 0.01) for
ten turns with ki left at 1.0, which its one allowed set, (0.2, 0.05, 3), does not reach; the
setpoints start with (0.13, 0.8, 0.01) in force and the error reaches 20 mm.

Example:
    >>> cap = fit_loop_cap([(0.02, {0, 1}), (0.06, {0}), (0.09, set())], sets=3)
    >>> cap.limits_s, cap.unknown_s
    ((0.06, 0.02, -1.0), 0.09)
    >>> cap.allowed_sets(0.05).tolist(), cap.allowed_sets(0.07).tolist()
    ([True, False, False], [False, False, False])
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from slave import Gains
from tuner.actions import GRID, SET, GainRule

#: Log-gain tolerance when comparing a raised gain with an allowed set's.
_TOL = 1e-9


def _is_delay(v: Any) -> bool:
    """A finite number of seconds (not a bool, which Python counts as an int)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True)
class LoopCap:
    """Per grid set (:data:`tuner.actions.GRID`, in order) the longest loop delay (s) it is
    allowed on (``None``: any; negative: none), and the delay assumed before one is measured."""

    limits_s: tuple[float | None, ...]
    unknown_s: float
    #: the gains left in force must be under the cap too (module docstring, "In force")
    in_force: bool = False

    def __post_init__(self) -> None:
        if not (_is_delay(self.unknown_s) and self.unknown_s >= 0):
            raise ValueError(f"LoopCap.unknown_s = {self.unknown_s!r}: expected a finite delay >= 0 s")
        for i, v in enumerate(self.limits_s):
            if v is not None and not _is_delay(v):
                raise ValueError(f"LoopCap.limits_s[{i}] = {v!r}: expected a finite delay or None")
        if not isinstance(self.in_force, bool):
            raise ValueError(f"LoopCap.in_force = {self.in_force!r}: expected a bool")

    def allowed_sets(self, latency_s: float) -> np.ndarray:
        """Which grid sets are allowed on a loop of ``latency_s`` (bool, one per set)."""
        return np.array([v is None or latency_s <= v + 1e-12 for v in self.limits_s], dtype=bool)

    def mask(self, rule: GainRule, log_gains: np.ndarray, latency_s: float) -> np.ndarray:
        """Allowed actions of ``rule``'s action set at ``log_gains`` on a loop of ``latency_s``
        (the module docstring's rule; not combined with ``rule.mask``)."""
        ok = self.allowed_sets(latency_s)
        tops = np.log(np.array([rule.bounds.clip(Gains(*GRID[i])).as_tuple()
                                for i in np.flatnonzero(ok)], dtype=np.float64).reshape(-1, 3))
        out = np.ones(rule.n_actions, dtype=bool)
        for a, (j, d) in enumerate(rule.table):
            if j == SET:
                out[a] = bool(ok[d])
            elif d > 0 or (self.in_force and tops.size):
                left = rule.apply(log_gains, a)
                out[a] = bool(tops.size) and bool(np.any(np.all(left <= tops + _TOL, axis=1)))
        return out

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"limits_s": list(self.limits_s), "unknown_s": self.unknown_s}
        if self.in_force:  # written only when on: a cap without it is saved as before
            out["in_force"] = True
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LoopCap:
        """The cap :meth:`to_dict` wrote (a policy file's ``loop_cap``)."""
        try:
            limits, unknown = data["limits_s"], data["unknown_s"]
        except (KeyError, TypeError):
            raise ValueError(f"loop_cap = {data!r}: expected limits_s and unknown_s") from None
        if not isinstance(limits, list) or len(limits) != len(GRID):
            got = len(limits) if isinstance(limits, list) else repr(limits)
            raise ValueError(f"loop_cap.limits_s has {got} entries: expected one per grid set "
                             f"({len(GRID)})")
        return cls(tuple(limits), unknown, data.get("in_force", False))


def fit_loop_cap(draws: Iterable[tuple[float, set[int]]], *, sets: int = len(GRID)) -> LoopCap:
    """The cap of the module docstring from loop draws ``(one-way loop delay in s, indices of
    the grid sets that held)``; every set was held on every draw."""
    rows = sorted((float(d), frozenset(alive)) for d, alive in draws)
    if not rows:
        raise ValueError("fit_loop_cap needs at least one loop draw")
    limits: list[float | None] = []
    for i in range(sets):
        failed = [d for d, alive in rows if i not in alive]
        first_fail = min(failed) if failed else math.inf
        held = [d for d, alive in rows if i in alive and d < first_fail]
        limits.append(None if not failed else (max(held) if held else -1.0))
    return LoopCap(tuple(limits), rows[-1][0])


__all__ = ["LoopCap", "fit_loop_cap"]
