"""The DQN agent: source (online) and target Q-networks, bounded replay, epsilon-greedy acting.

* **Acting**: epsilon-greedy over the actions the :class:`~tuner.drl.bounding.BoundingActor`
  allows (exploration draws uniformly among them; the greedy choice is the masked argmax).
* **Learning** (Eq. 5-6): a minibatch from the replay ring, TD target
  ``r + gamma (1 - done) max_{a' allowed} Q_target(s', a')`` (Double-DQN optional), Huber or
  squared loss, Adam, gradient-norm clip. One gradient step every ``train_every`` env steps once
  ``learning_starts`` transitions are stored; the target network is a hard copy of the online
  one every ``target_sync_every`` (tau) env steps.
* **Seeds**: the networks are initialised under ``torch.manual_seed(seed)`` inside
  ``torch.random.fork_rng`` (the caller's global torch RNG is left alone); exploration and
  replay sampling use a ``numpy.random.Generator`` derived from the same seed. Nothing else
  draws random numbers, so a seed fixes the whole run on CPU.

Example:
    >>> import numpy as np
    >>> from tuner.drl.config import DrlConfig
    >>> from tuner.drl.spec import EnvSpec
    >>> spec = EnvSpec(1.0, (0.01, 1.0), 1.25, 0.1, 0.005, 0.005, 0.05, 0.8, 2.0, -500.0)
    >>> agent = DqnAgent(DrlConfig(window=2, lstm_hidden=8, dense_units=(8, 8, 8)), spec, seed=0)
    >>> s = np.zeros((2, 11), np.float32)
    >>> agent.act(s, np.ones(7, bool), epsilon=0.0) == agent.greedy(s, np.ones(7, bool))
    True
    >>> agent.act(s, np.eye(7, dtype=bool)[3], epsilon=1.0)   # the only allowed action
    3
"""

from __future__ import annotations

import copy
from collections import deque
from typing import Any

import numpy as np
import torch
from torch import nn

from tuner.drl.bounding import BoundingActor, PolicyState
from tuner.drl.config import DrlConfig
from tuner.drl.loopcap import LoopCap
from tuner.drl.networks import QNetwork, masked_argmax, masked_max
from tuner.drl.replay import Batch, ReplayBuffer
from tuner.drl.spec import EnvSpec
from tuner.features import FEATURE_SETS


def build_network(config: DrlConfig, *, seed: int = 0) -> QNetwork:
    """A Q-network for ``config`` initialised from ``seed`` (the global torch RNG is untouched).

    Example:
        >>> import torch
        >>> a, b = build_network(DrlConfig(), seed=3), build_network(DrlConfig(), seed=3)
        >>> all(torch.equal(p, q) for p, q in zip(a.parameters(), b.parameters()))
        True
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return QNetwork(config.n_features, config.n_actions, hidden=config.lstm_hidden,
                        dense_units=config.dense_units, dueling=config.dueling)


def greedy_action(net: nn.Module, stack: np.ndarray, mask: np.ndarray) -> int:
    """The allowed action with the largest Q-value for one window ``(W, F)``.

    Example:
        >>> import numpy as np, torch
        >>> torch.manual_seed(0) and None
        >>> net = QNetwork(11, 7, hidden=4, dense_units=(4, 4, 4))
        >>> greedy_action(net, np.zeros((3, 11), np.float32), np.eye(7, dtype=bool)[6])
        6
    """
    with torch.no_grad():
        q = net(torch.from_numpy(np.ascontiguousarray(stack, dtype=np.float32))[None])
        return int(masked_argmax(q, torch.from_numpy(np.asarray(mask, dtype=bool))[None])[0])


def margin_loss(q: torch.Tensor, demo_actions: torch.Tensor, margin: float) -> torch.Tensor:
    """DQfD's supervised large-margin loss (Hester et al. 2018), averaged over rows:
    ``max_a [Q(s, a) + margin * (a != a_E)] - Q(s, a_E)``.

    Example:
        >>> import torch
        >>> q = torch.tensor([[1.0, 0.0, 0.5], [0.0, 2.0, 0.0]])
        >>> round(float(margin_loss(q, torch.tensor([0, 1]), 0.8)), 6)  # (0.5 + 0.8 - 1 + 0) / 2
        0.15
    """
    m = torch.full_like(q, float(margin))
    m.scatter_(1, demo_actions[:, None], 0.0)
    return ((q + m).max(dim=1).values - q.gather(1, demo_actions[:, None])[:, 0]).mean()


class DqnAgent:
    """The paper's DQN: online ("source") and target networks, replay, epsilon schedule.

    Attributes:
        steps: env steps observed (drives epsilon and the target sync).
        updates: gradient steps taken.
        env_kwargs: JSON-able description of the training env (set by the trainer, saved with
            the policy).
    """

    def __init__(self, config: DrlConfig, spec: EnvSpec, *, seed: int) -> None:
        if not isinstance(config, DrlConfig):
            raise TypeError(f"config = {config!r}: expected a DrlConfig")
        if not isinstance(spec, EnvSpec):
            raise TypeError(f"spec = {spec!r}: expected an EnvSpec")
        if spec.gain_bounds != tuple(float(v) for v in config.gain_bounds):
            raise ValueError(f"env gain bounds {spec.gain_bounds} differ from DrlConfig.gain_bounds "
                             f"{config.gain_bounds}: build the env with the config's bounds")
        for name, env_name in (("features", "features"), ("actions", "actions"),
                               ("reward", "reward_kind")):
            if getattr(config, name) != getattr(spec, env_name):
                raise ValueError(f"env {env_name} {getattr(spec, env_name)!r} differs from "
                                 f"DrlConfig.{name} {getattr(config, name)!r}: build the env from "
                                 "the config (cathlab.training.make_env)")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed = {seed!r}: expected an integer >= 0")
        self.config = config
        self.spec = spec
        self.seed = int(seed)
        self.bounding = BoundingActor(spec.bounds, spec.discrete_factor, actions=spec.actions)
        self.online = build_network(config, seed=self.seed)
        self.target = copy.deepcopy(self.online)
        self.target.requires_grad_(False)
        self.optimizer = torch.optim.Adam(self.online.parameters(), lr=config.learning_rate)
        self.replay = ReplayBuffer(config.replay_capacity, window=config.window,
                                   n_features=config.n_features, n_actions=config.n_actions)
        self._nstep: deque[tuple[np.ndarray, int, float, np.ndarray, bool, np.ndarray]] = deque()
        self.rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(1,)))
        self.steps = 0
        self.updates = 0
        self.env_kwargs: dict[str, Any] = {}
        #: Demonstrations (DQfD, :mod:`tuner.drl.teacher`): kept apart from the replay, never
        #: overwritten, part of every minibatch once set; ``None``: no teacher.
        self.demos: ReplayBuffer | None = None
        self._demo_nstep: deque[tuple[np.ndarray, int, float, np.ndarray, bool, np.ndarray]] = deque()
        #: What the teacher did (set by :func:`tuner.drl.teacher.teach`; saved with the policy).
        self.teacher: dict[str, Any] | None = None
        #: The loop-delay cap on its actions (:mod:`tuner.drl.loopcap`; set by the teacher with
        #: ``teacher_loop_cap``, saved as the policy file's ``loop_cap``), ``None``: no cap.
        self.loop_cap: LoopCap | None = None

    @classmethod
    def from_weights(cls, config: DrlConfig, spec: EnvSpec, state_dict: dict, *,
                     seed: int = 0) -> DqnAgent:
        """An agent whose online and target networks start from ``state_dict`` (fresh Adam,
        empty replay, epsilon schedule finished: it continues from a trained policy).

        Example:
            >>> from tuner.drl.config import DrlConfig
            >>> from tuner.drl.spec import EnvSpec
            >>> spec = EnvSpec(1.0, (0.01, 1.0), 1.25, 0.1, 0.005, 0.005, 0.05, 0.8, 2.0, -500.0)
            >>> a = DqnAgent(DrlConfig(lstm_hidden=8), spec, seed=1)
            >>> b = DqnAgent.from_weights(a.config, spec, a.online.state_dict())
            >>> all(torch.equal(p, q) for p, q in zip(a.online.parameters(), b.target.parameters()))
            True
        """
        agent = cls(config, spec, seed=seed)
        agent.online.load_state_dict(state_dict)
        agent.target.load_state_dict(state_dict)
        agent.steps = config.epsilon_decay_steps
        return agent

    # -- acting --------------------------------------------------------------------------------
    def new_state(self) -> PolicyState:
        """An empty per-run state (window, commanded gains) for this agent's bounds (and
        its :attr:`loop_cap`)."""
        return PolicyState(self.bounding, window=self.config.window,
                           n_features=self.config.n_features, cap=self.loop_cap,
                           features=FEATURE_SETS[self.config.features])

    @property
    def epsilon(self) -> float:
        """The exploration probability at the current step."""
        return self.config.epsilon(self.steps)

    def greedy(self, stack: np.ndarray, mask: np.ndarray) -> int:
        """The masked argmax of the online network's Q-values."""
        return greedy_action(self.online, stack, mask)

    def act(self, stack: np.ndarray, mask: np.ndarray, *, epsilon: float) -> int:
        """Epsilon-greedy among the allowed actions."""
        if epsilon > 0.0 and self.rng.random() < epsilon:
            return int(self.rng.choice(np.flatnonzero(mask)))
        return self.greedy(stack, mask)

    # -- learning ------------------------------------------------------------------------------
    def observe(self, state: np.ndarray, action: int, reward: float, next_state: np.ndarray,
                done: bool, next_mask: np.ndarray) -> float | None:
        """Store a transition, count the step, learn and sync when due; the loss if it learnt.

        With ``n_step > 1`` the replay receives n-step transitions: the discounted sum of the
        next n rewards, bootstrapped from the state n steps on (fewer at an episode's end:
        call :meth:`end_episode` when one is truncated)."""
        self._pend(self._nstep, self.replay, (state, action, reward, next_state, done, next_mask))
        self.steps += 1
        cfg = self.config
        loss = None
        if len(self.replay) >= max(cfg.learning_starts, cfg.batch_size) and self.steps % cfg.train_every == 0:
            loss = float(np.mean([self.learn() for _ in range(cfg.gradient_steps)]))
        if self.steps % cfg.target_sync_every == 0:
            self.sync_target()
        return loss

    def end_episode(self) -> None:
        """Store the n-step transitions still pending at a truncated episode's end."""
        self._flush(len(self._nstep), self._nstep, self.replay)

    def add_demonstration(self, state: np.ndarray, action: int, reward: float,
                          next_state: np.ndarray, done: bool, next_mask: np.ndarray) -> None:
        """Store a teacher's transition in :attr:`demos` (n-step, as :meth:`observe` does);
        the agent's step count, schedule and networks are untouched. Call
        :meth:`end_demonstration` when the teacher's episode is truncated."""
        if self.demos is None:
            raise RuntimeError("add_demonstration() before agent.demos is set: make a demo buffer")
        self._pend(self._demo_nstep, self.demos,
                   (state, action, reward, next_state, done, next_mask))

    def end_demonstration(self) -> None:
        """Store the demonstration's n-step transitions still pending at its episode's end."""
        if self.demos is not None:
            self._flush(len(self._demo_nstep), self._demo_nstep, self.demos)

    def _pend(self, pending: deque, buffer: ReplayBuffer, item: tuple) -> None:
        pending.append(item)
        if item[4]:  # done
            self._flush(len(pending), pending, buffer)
        elif len(pending) >= self.config.n_step:
            self._flush(1, pending, buffer)

    def _flush(self, count: int, pending: deque, buffer: ReplayBuffer) -> None:
        """Store the ``count`` oldest ``pending`` transitions in ``buffer`` as n-step ones (each
        summing the rewards from it to the newest pending one)."""
        gamma = self.config.gamma
        for _ in range(count):
            items = list(pending)
            ret, disc = 0.0, 1.0
            for _s, _a, r, _s2, _d, _m in items:
                ret += disc * r
                disc *= gamma
            s0, a0 = items[0][0], items[0][1]
            _, _, _, s_last, done, m_last = items[-1]
            buffer.add(s0, a0, ret, s_last, done, m_last, discount=disc)
            pending.popleft()

    def _batch(self, demo_only: bool) -> tuple[Batch, int]:
        """A minibatch and how many of its rows (the last ones) are demonstrations."""
        cfg = self.config
        k = 0
        if self.demos is not None and len(self.demos):
            k = cfg.batch_size if demo_only else cfg.demo_batch
        if k == 0:
            return self.replay.sample(cfg.batch_size, self.rng), 0
        parts = [self.demos.sample(k, self.rng)]
        if k < cfg.batch_size:
            parts.insert(0, self.replay.sample(cfg.batch_size - k, self.rng))
        return Batch(*(np.concatenate(cols) for cols in zip(*parts, strict=True))), k

    def learn(self, *, demo_only: bool = False) -> float:
        """One gradient step on a replayed minibatch; returns the loss.

        With demonstrations (:attr:`demos`), ``demo_batch`` of the minibatch's rows are drawn
        from them (all of it with ``demo_only``: pre-training), and the loss adds DQfD's
        large-margin term on those rows, ``demo_weight * mean(max_a [Q(s, a) + margin * (a !=
        a_E)] - Q(s, a_E))``: zero once the demonstrated action ``a_E`` beats every other by
        ``demo_margin``. Without them the step is the plain (Double) DQN one."""
        cfg = self.config
        b, k = self._batch(demo_only)
        s = torch.from_numpy(b.states)
        a = torch.from_numpy(b.actions)
        r = torch.from_numpy(b.rewards)
        s2 = torch.from_numpy(b.next_states)
        done = torch.from_numpy(b.dones)
        m2 = torch.from_numpy(b.next_masks)
        disc = torch.from_numpy(b.discounts)
        with torch.no_grad():
            q_next = self.target(s2)
            if cfg.double_dqn:
                a2 = masked_argmax(self.online(s2), m2)
                v_next = q_next.gather(1, a2[:, None])[:, 0]
            else:
                v_next = masked_max(q_next, m2)
            y = r + disc * (1.0 - done) * v_next
        q_all = self.online(s)
        q = q_all.gather(1, a[:, None])[:, 0]
        if cfg.loss == "huber":
            loss = nn.functional.smooth_l1_loss(q, y)
        else:
            loss = nn.functional.mse_loss(q, y)
        if k:
            loss = loss + cfg.demo_weight * margin_loss(q_all[-k:], a[-k:], cfg.demo_margin)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.max_grad_norm > 0:
            nn.utils.clip_grad_norm_(self.online.parameters(), cfg.max_grad_norm)
        self.optimizer.step()
        self.updates += 1
        return float(loss.detach())

    def pretrain(self, steps: int) -> list[float]:
        """``steps`` gradient steps on the demonstrations alone (the target network synced every
        ``target_sync_every`` of them and at the end); the agent's env-step count is untouched.
        Returns the losses."""
        if self.demos is None or not len(self.demos):
            raise RuntimeError("pretrain() without demonstrations: run the teacher first")
        losses = []
        for i in range(steps):
            losses.append(self.learn(demo_only=True))
            if (i + 1) % self.config.target_sync_every == 0:
                self.sync_target()
        self.sync_target()
        return losses

    def sync_target(self) -> None:
        """Copy the online network into the target network (the paper's every-tau transfer)."""
        self.target.load_state_dict(self.online.state_dict())
