"""``DrlTuner`` (registered as ``"drl"``): a trained DQN policy tuning the axial PID live.

Every tuning period it turns the :class:`~tuner.base.TuningObservation` it is handed into the
observation the agent was trained on (:func:`tuner.features.features_from_observation` with the
policy's :class:`~tuner.drl.spec.EnvSpec`), appends it to the window of the last W
observations, picks the greedy allowed action and applies the env's gain update rule
(:class:`~tuner.drl.bounding.BoundingActor`), so the gains it returns are always inside the
policy's bounds.

Timing follows the env exactly: the env picks its first action from the reset observation
(an all-zero window at the start gains) before the first window is run, so :meth:`reset` does
the same and returns the gains after that first action; each :meth:`update` then sees the window
just run. Fed the env's windows (``env.last_window()``), the tuner commands the env's gains step
for step (tested). Its ``period_s`` is the policy's training period.

``online=True`` keeps learning: each window gives a transition whose reward is the env's
(:meth:`EnvSpec.reward`), stored in a replay ring and learnt from with the training rules;
``epsilon`` (default 0: no random gains on a live drive unless asked) explores;
``checkpoint_every=N`` saves the live policy atomically to ``checkpoint_path`` every N windows.

``model=`` (a :class:`tuner.loopmodel.LoopModel`, the live loop identified by a relay
experiment) restricts the actions, while the loop crosses the network (the node's ``loop``
flag), to those whose gains the model certifies stable, whenever it certifies one; with none
certified, or the PID on the slave, the policy's own mask (and loop-delay cap) applies.

``rank=K`` (with ``model``, a policy with the ``grid`` action set) lets the model choose among
the policy's candidates, on either side of the network: at reset it takes the K absolute gain
sets (``set`` actions) with the largest Q-values among the allowed ones, commands the one whose
step the model tracks best (:meth:`LoopModel.step_errors` over one tuning period, a held
setpoint in the paper's protocol; with ``rank_periods`` P, the RMS of its errors at the ends of
P periods, as if the setpoint stepped every period) and holds it for the run; the policy no
longer acts. If the
model holds none of them stable, the policy acts as without ``rank``. Why at reset: the slave's
PID changes gains bumplessly, its integral absorbing the jump of the P and D terms, so a change
while a step is tracked leaves an offset that decays at ki / kp, seconds to minutes here; at
rest, before the first setpoint, a change costs nothing. Not with ``online``.

A missing, corrupt or incompatible policy raises :class:`~tuner.drl.errors.PolicyError` at
construction. :meth:`DrlTuner.or_fallback` logs that error and returns a fixed-gain tuner
instead, so a bad file never reaches the drive as garbage gains.

Torch is imported only when a policy is loaded, so registering this tuner costs nothing.

Example:
    >>> import logging
    >>> from slave import Gains
    >>> t = DrlTuner.or_fallback("no/such/policy.pt", Gains(0.5, 0.5, 0.1),
    ...                          logging.getLogger("doc"))
    >>> t.reset({"axial": Gains(1.0, 1.0, 0.01)})["axial"]
    Gains(kp=0.5, ki=0.5, kd=0.1)
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from slave import Gains
from tuner.actions import SET
from tuner.base import FixedTuner, Tuner, TuningObservation
from tuner.drl.errors import PolicyError
from tuner.shield import Shield, ShieldConfig

if TYPE_CHECKING:
    from tuner.drl.agent import DqnAgent
    from tuner.drl.policy import Policy
    from tuner.loopmodel import LoopModel

log = logging.getLogger("cathlab.tuner.drl")


class FallbackTuner(FixedTuner):
    """Fixed gains standing in for an unusable policy: the given axial gains, the other axes
    as the scenario has them.

    Example:
        >>> from slave import Gains
        >>> fb = FallbackTuner(Gains(0.3, 0.2, 0.1))
        >>> g = fb.reset({"axial": Gains(1, 1, 1), "rotation": Gains(1, 1, 1)})
        >>> g["axial"].kp, g["rotation"].kp
        (0.3, 1)
    """

    name = "fixed"

    def __init__(self, gains: Gains | dict[str, Gains]) -> None:
        super().__init__(gains if isinstance(gains, dict) else {"axial": gains})

    def reset(self, gains: dict[str, Gains], *, seed: int | None = None) -> dict[str, Gains]:
        return {**gains, **(self._gains or {})}


class DrlTuner(Tuner):
    """The DQN policy as a live tuner (see the module docstring)."""

    name = "drl"

    def __init__(
        self,
        policy: str | Path | Policy,
        *,
        online: bool = False,
        epsilon: float = 0.0,
        checkpoint_every: int | None = None,
        checkpoint_path: str | Path | None = None,
        seed: int | None = None,
        model: LoopModel | None = None,
        rank: int | None = None,
        rank_periods: int = 1,
    ) -> None:
        from tuner.drl.policy import Policy, load_policy
        from tuner.loopmodel import LoopModel

        if isinstance(policy, Policy):
            self.policy = policy
        elif isinstance(policy, (str, Path)):
            self.policy = load_policy(policy)  # PolicyError (PolicyNotFoundError if missing)
        else:
            raise TypeError(f"policy = {policy!r}: expected a path or a loaded Policy")
        if not (isinstance(epsilon, (int, float)) and 0.0 <= epsilon <= 1.0):
            raise ValueError(f"epsilon = {epsilon!r}: expected a probability in [0, 1]")
        if checkpoint_every is not None:
            if isinstance(checkpoint_every, bool) or not isinstance(checkpoint_every, int) \
                    or checkpoint_every < 1:
                raise ValueError(f"checkpoint_every = {checkpoint_every!r}: expected an integer >= 1")
            if checkpoint_path is None:
                raise ValueError("checkpoint_every needs checkpoint_path (the policy file is never "
                                 "overwritten implicitly)")
            if not online:
                raise ValueError("checkpoint_every only applies with online=True (nothing changes "
                                 "otherwise)")
        if model is not None and not isinstance(model, LoopModel):
            raise TypeError(f"model = {model!r}: expected a tuner.loopmodel.LoopModel or None")
        if rank is not None:
            if isinstance(rank, bool) or not isinstance(rank, int) or rank < 1:
                raise ValueError(f"rank = {rank!r}: expected an integer >= 1 or None")
            if model is None:
                raise ValueError("rank needs model (the identified loop ranks the candidates)")
            if online:
                raise ValueError("rank does not apply with online=True (it holds its pick)")
            if isinstance(rank_periods, bool) or not isinstance(rank_periods, int) \
                    or not 1 <= rank_periods <= 1000:
                raise ValueError(f"rank_periods = {rank_periods!r}: expected an integer in "
                                 "[1, 1000]")
            if not any(j == SET for j, _ in self.policy.bounding.table):
                raise ValueError(f"rank = {rank}: needs a policy with the 'grid' action set "
                                 f"(absolute gain sets); this one has {self.policy.spec.actions!r}")
        #: The identified loop (module docstring), used while :attr:`loop` is on.
        self.model = model
        #: How many of the policy's candidates the model ranks (module docstring), or ``None``.
        self.rank = rank
        #: The tuning periods the model's step error sums over (:meth:`LoopModel.step_errors`).
        self.rank_periods = rank_periods
        #: This run's ranked candidates ``[(action, gains, model step error), ...]`` (best Q
        #: first) and the action held, ``None`` when the policy acts.
        self.ranked: list[tuple[int, Gains, float]] = []
        self.held: int | None = None
        self.spec = self.policy.spec
        self.period_s = self.spec.period_s
        self.online = bool(online)
        self.epsilon = float(epsilon)
        self.checkpoint_every = checkpoint_every
        self.checkpoint_path = None if checkpoint_path is None else Path(checkpoint_path)
        self.agent: DqnAgent | None = self.policy.to_agent(seed=seed or 0) if self.online else None
        self.state = self.policy.new_state()
        self.windows = 0
        self.skipped = 0
        self.checkpoints = 0
        self.last_action: int | None = None
        self._prev: tuple[np.ndarray, int] | None = None
        #: The stability shield the policy was trained with (:mod:`tuner.shield`), run by the
        #: tuner node between decisions.
        self.shield = (Shield(ShieldConfig(), self.policy.bounding.bounds)
                       if self.policy.config.shield else None)

    @classmethod
    def or_fallback(cls, policy: str | Path | Policy, fallback_gains: Gains | dict[str, Gains],
                    log: logging.Logger | None = None, **kwargs) -> Tuner:
        """A ``DrlTuner``, or - if the policy is unusable - a :class:`FallbackTuner` with
        ``fallback_gains`` after logging why (an error, naming the file and the fault)."""
        try:
            return cls(policy, **kwargs)
        except PolicyError as exc:
            (log or globals()["log"]).error("DRL policy unusable, tuning with fixed gains %s "
                                            "instead: %s", fallback_gains, exc)
            return FallbackTuner(fallback_gains)

    # -- Tuner interface -----------------------------------------------------------------------
    def reset(self, gains: dict[str, Gains], *, seed: int | None = None) -> dict[str, Gains]:
        """Start from ``gains["axial"]`` clipped into the policy's bounds; returns the gains
        after the first action (chosen from the reset observation, as the env does)."""
        try:
            start = self.policy.bounding.bounds.clip(gains["axial"])
        except KeyError:
            raise ValueError(f"reset gains have axes {sorted(gains)}: expected 'axial'") from None
        if seed is not None and self.agent is not None:
            self.agent.rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1,)))
        # self.loop (Tuner.loop, set by the tuner node): the "adaptive-loop" set's flag
        self.state.begin(self.spec.start_observation(start, loop=self.loop), start)
        self.state.model = self.model if self.loop else None
        self._prev = None
        self.ranked, self.held = [], None
        new = self._rank_and_hold() if self.rank is not None else None
        if new is None:
            new = self._choose_and_command()
        return {**gains, "axial": new}

    def update(self, obs: TuningObservation) -> dict[str, Gains] | None:
        """The window just run -> the next axial gains (``None`` if they stay the same)."""
        errors = np.asarray(obs.errors_mm, dtype=np.float64)
        if errors.ndim != 1 or errors.size < 2:
            self.skipped += 1  # too few samples for the window features: keep the gains
            return None
        feats = self.spec.observe(obs)
        self.windows += 1
        before = self.state.gains
        self.state.push(feats)
        if self.held is not None:  # the model's pick: held for the run
            return None
        # one stack and mask per window: the transition's next state is the one acted on (the
        # mask is the costly part with an identified loop)
        stack, mask = self.state.stack(), self.state.mask()
        if self.agent is not None and self._prev is not None:
            reward, unstable = self.spec.reward(errors)
            self.agent.observe(self._prev[0], self._prev[1], reward, stack, unstable, mask)
            if self.checkpoint_every and self.windows % self.checkpoint_every == 0:
                self.save_checkpoint()
        new = self._choose_and_command(stack, mask)
        return None if new == before else {"axial": new}

    def shielded(self, gains: Gains) -> None:
        """The shield backed the gains off to ``gains``: the next action steps from them."""
        self.state.log_gains = self.state.bounding.start(gains)

    # -- helpers -------------------------------------------------------------------------------
    def _rank_and_hold(self) -> Gains | None:
        """The model's pick among the policy's best ``rank`` sets (module docstring), commanded,
        or ``None`` if the model holds none of them stable."""
        stack, mask = self.state.stack(), self.state.mask()
        q = self.policy.q_values(stack)
        table = self.policy.bounding.table
        sets = [int(a) for a in np.argsort(-q, kind="stable") if mask[a] and table[a][0] == SET]
        sets = sets[:self.rank]
        if not sets:
            return None
        gains = [self.state.gains_after(a) for a in sets]
        err = self.model.step_errors([g.as_tuple() for g in gains], hold_s=self.period_s,
                                     periods=self.rank_periods)
        self.ranked = [(a, g, float(e)) for a, g, e in zip(sets, gains, err, strict=True)]
        best = int(np.argmin(err))  # the first (best Q) of equals
        if not np.isfinite(err[best]):
            return None
        self.held = sets[best]
        self.last_action = self.held
        return self.state.command(self.held)

    def _choose_and_command(self, stack: np.ndarray | None = None,
                            mask: np.ndarray | None = None) -> Gains:
        if stack is None or mask is None:
            stack, mask = self.state.stack(), self.state.mask()
        if self.agent is not None:
            a = self.agent.act(stack, mask, epsilon=self.epsilon)
        else:
            a = self.policy.greedy(stack, mask)
        self._prev = (stack, a)
        self.last_action = a
        return self.state.command(a)

    def save_checkpoint(self) -> Path:
        """Save the live (online-learnt) policy atomically to ``checkpoint_path``."""
        from tuner.drl.policy import save_policy

        if self.agent is None or self.checkpoint_path is None:
            raise RuntimeError("save_checkpoint() needs online=True and a checkpoint_path")
        meta = {"online": {"windows": self.windows, "updates": self.agent.updates,
                           "source_policy": str(self.policy.path) if self.policy.path else None},
                "metrics": self.policy.metadata.get("metrics")}
        path = save_policy(self.agent, self.checkpoint_path, meta)
        self.checkpoints += 1
        return path
