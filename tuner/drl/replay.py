"""Bounded experience replay: a ring of the most recent transitions (the oldest is overwritten).

A transition is the paper's ``(s_t, k_t, r_t, s_t+1)`` plus whether ``s_t+1`` is terminal and the
action mask at ``s_t+1`` (so the TD target's max only ranges over actions the bounding actor
allows there). States are whole observation windows ``(W, F)``. Storage is preallocated; sampling
is uniform with replacement from a given ``numpy.random.Generator``.

Example:
    >>> import numpy as np
    >>> buf = ReplayBuffer(3, window=2, n_features=1, n_actions=2)
    >>> for i in range(5):
    ...     buf.add(np.full((2, 1), i), 0, float(i), np.full((2, 1), i + 1), False, np.ones(2, bool))
    >>> len(buf), sorted(buf.rewards[:len(buf)].tolist())   # only the 3 most recent remain
    (3, [2.0, 3.0, 4.0])
    >>> batch = buf.sample(2, np.random.default_rng(0))
    >>> batch.states.shape, batch.next_masks.shape
    ((2, 2, 1), (2, 2))
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Batch(NamedTuple):
    """A sampled minibatch (numpy arrays, first axis = batch)."""

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_states: np.ndarray
    dones: np.ndarray
    next_masks: np.ndarray
    discounts: np.ndarray


class ReplayBuffer:
    """A ring buffer of at most ``capacity`` transitions."""

    def __init__(self, capacity: int, *, window: int, n_features: int, n_actions: int) -> None:
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
            raise ValueError(f"capacity = {capacity!r}: expected an integer >= 1")
        self.capacity = capacity
        self.states = np.zeros((capacity, window, n_features), dtype=np.float32)
        self.next_states = np.zeros_like(self.states)
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.dones = np.zeros(capacity, dtype=np.float32)
        self.next_masks = np.zeros((capacity, n_actions), dtype=bool)
        #: gamma^k of each transition's bootstrap (k env steps ahead: n-step returns)
        self.discounts = np.zeros(capacity, dtype=np.float32)
        self._next = 0
        self._size = 0
        self.added = 0

    def __len__(self) -> int:
        return self._size

    def add(self, state: np.ndarray, action: int, reward: float, next_state: np.ndarray,
            done: bool, next_mask: np.ndarray, discount: float = 1.0) -> None:
        """Store one transition (``discount``: the bootstrap's gamma^k), overwriting the oldest
        when full."""
        i = self._next
        self.states[i] = state
        self.actions[i] = action
        self.rewards[i] = reward
        self.next_states[i] = next_state
        self.dones[i] = float(done)
        self.next_masks[i] = next_mask
        self.discounts[i] = discount
        self._next = (i + 1) % self.capacity
        self._size = min(self._size + 1, self.capacity)
        self.added += 1

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        """``batch_size`` transitions drawn uniformly (with replacement)."""
        if self._size == 0:
            raise ValueError("sample() from an empty replay buffer: add transitions first")
        idx = rng.integers(0, self._size, batch_size)
        return Batch(self.states[idx], self.actions[idx], self.rewards[idx],
                     self.next_states[idx], self.dones[idx], self.next_masks[idx],
                     self.discounts[idx])
