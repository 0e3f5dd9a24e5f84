"""Every hyper-parameter of the paper's DQN agent in one validated dataclass.

Defaults are the paper's values where it gives one (Omisore et al., Sec. III-B/C/D); where it
gives none, the default is stated with its reason in :mod:`tuner.drl` (the package docstring
lists every ambiguity and the reading chosen).

Example:
    >>> cfg = DrlConfig()
    >>> cfg.gamma, cfg.batch_size, cfg.episodes, cfg.steps, cfg.gain_bounds
    (0.85, 32, 20, 100, (0.01, 1.0))
    >>> DrlConfig.from_dict(cfg.to_dict()) == cfg
    True
    >>> DrlConfig(gamma=1.0)
    Traceback (most recent call last):
    ...
    ValueError: DrlConfig.gamma = 1.0: expected a discount in [0, 1)
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from tuner.actions import ACTION_SETS
from tuner.features import FEATURE_SETS, REWARD_KINDS

#: Losses the learner can minimise on the TD error.
LOSSES = ("huber", "mse")
#: Start-gain choices of the tuning env (``cathlab.env.BASE_GAIN_CHOICES``).
BASE_GAINS = ("random", "log-uniform", "paper", "mixed")


def _int(name: str, v: Any, lo: int, hi: int | None = None) -> None:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo or (hi is not None and v > hi):
        rng = f"[{lo}, {hi}]" if hi is not None else f">= {lo}"
        raise ValueError(f"DrlConfig.{name} = {v!r}: expected an integer {rng}")


def _num(name: str, v: Any, what: str, ok: bool) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not ok:
        raise ValueError(f"DrlConfig.{name} = {v!r}: expected {what}")


@dataclass(frozen=True)
class DrlConfig:
    """Hyper-parameters of the DQN agent, its networks and its training run.

    Attributes:
        episodes: training episodes (paper: 20); with ``env_steps`` the most episodes.
        env_steps: the training budget in env steps (0: ``episodes`` alone sets it). Training
            stops the moment the agent has taken this many steps, mid-episode if need be, so an
            agent whose episodes end early (unstable) still gets the whole budget of data.
        steps: tuning steps per episode (paper: 100 "step units").
        gain_bounds: ``(kmin, kmax)`` of every gain (paper: [1e-2, 1.0]).
        base_gains: start gains of each training episode: ``"random"`` (paper: uniform within
            the bounds), ``"log-uniform"`` (uniform in log scale: small gains as likely as large
            ones), ``"paper"`` ((1.2, 1.0, 0.01) clipped into the bounds) or ``"mixed"`` (half
            the episodes each).
        zero_first: tuning turns per episode with setpoint 0 (paper: 10).
        gamma: discount (paper: 0.85).
        batch_size: minibatch (paper: 32).
        replay_capacity: transitions kept, most recent first out last (paper: "bounded").
        learning_starts: transitions collected before the first gradient step.
        train_every: env steps between learning phases.
        gradient_steps: gradient steps per learning phase.
        target_sync_every: the paper's tau, env steps between target-network syncs.
        learning_rate: Adam step size.
        epsilon_start, epsilon_end: linear exploration schedule (paper: 1 -> 0.01).
        epsilon_decay_steps: env steps from start to end (paper's "exploration rate 0.005":
            a decrement of 0.005 per step, so (1 - 0.01) / 0.005 = 198 steps).
        window: observations the LSTM reads (the last W tuning windows).
        lstm_hidden: LSTM state size.
        dense_units: widths of the three hidden dense layers; the fourth maps to Q-values.
        loss: ``"huber"`` (DQN's clipped TD error) or ``"mse"`` (Eq. 5 literally).
        max_grad_norm: gradient-norm clip (0 disables).
        double_dqn: Double-DQN targets (off: the paper's Eq. 6 is the plain DQN target).
        torch_threads: CPU threads while training (1: deterministic and polite).
        features: the observation layout (``"paper"``: Eq. 8's window features and the gains;
            ``"adaptive"``: also settling, oscillation, the link's latency and loss and the
            loop's latency; ``"adaptive-loop"``: also a flag of the loop's topology).
        actions: the discrete action set (``"paper"``: one gain by one factor; ``"coarse"``:
            also by three factors at once).
        reward: ``"paper"`` (Eq. 8-9) or ``"log"`` (plus a log-error term below epsilon).
        n_step: returns over n env steps in the TD target (1: the paper's one-step target).
        shield: the stability shield (:mod:`tuner.shield`) in training and in the deployed
            tuner: gains backed off between decisions when the loop diverges.
        dueling: a dueling head (separate value and advantage streams over the third dense
            layer; off: the paper's four dense layers).
        teacher_draws: training draws the teacher demonstrates on before the agent acts (0: no
            teacher; :mod:`tuner.drl.teacher`). Per draw it holds every ``set`` action of the
            action grid for ``teacher_probe_steps`` tracking windows, then records an episode
            holding the best one: demonstrations kept apart from the replay, as in DQfD (Hester
            et al. 2018). Needs ``actions="grid"``. Its env steps are counted apart from
            ``env_steps`` (the policy file records both).
        teacher_probe_steps: tracking windows each grid set is held for when the teacher ranks
            them on a draw (no zero-setpoint turns).
        pretrain_steps: gradient steps on the demonstrations alone before the agent acts.
        demo_batch: demonstrations in every minibatch once the agent acts (of ``batch_size``).
        demo_margin: the large-margin loss's margin: the demonstrated action's Q-value must
            beat every other by this much (DQfD's supervised term).
        demo_weight: weight of that margin loss beside the TD loss, on demonstrations only.
        teacher_dagger_rounds: rounds of DAgger-style aggregation after pre-training (0: none;
            :func:`tuner.drl.teacher.teach`): on every taught draw the pre-trained policy acts
            greedily for the first k tuning turns, k = 1 .. ``teacher_dagger_switch``, then the
            teacher's set is commanded and recorded as a demonstration from the state the
            policy reached; ``pretrain_steps`` more gradient steps follow each round.
        teacher_dagger_switch: the last tuning turn at which a DAgger roll-in hands over to the
            teacher (so ``teacher_dagger_switch`` roll-ins per draw and round).
        teacher_dagger_horizon: tuning turns demonstrated after a DAgger roll-in hands over, after
            which that episode stops (0: to the episode's end). The states a roll-in adds are the
            first few after the switch; later ones repeat the plain demonstration's.
        teacher_twin_steps: tracking windows the best sets of a draw are also held for on its
            frictionless twin, to pick a label that holds on both (0: off, the best set on the
            draw is the label; :func:`tuner.drl.teacher.robust_set`).
        teacher_twin_candidates: how many of a draw's best sets are held on its twin.
        teacher_loop_draws: of the ``teacher_draws``, how many are loop draws (the PID beside
            the master), the others slave-side ones: the teacher's seed stream is walked in
            order and a draw of a topology already full is passed over (its reset takes no env
            step; :func:`tuner.drl.teacher.teacher_draw_seeds`). 0: the draws as they come.
        teacher_twin_gentlest: the last of the ``teacher_twin_candidates`` is the gentlest
            surviving set (the least kp, then kd, then ki), when the others do not include it
            (:func:`tuner.drl.teacher.twin_candidates`): a set the label can fall back to where
            every faster one diverges on the twin (off: the best ranked sets only).
        teacher_loop_cap: after its probes the teacher fits a loop-delay cap on the agent's
            actions (:mod:`tuner.drl.loopcap`: a grid set that diverged on a taught loop no
            longer than the one measured is masked, on the loop topology only), used from the
            DAgger roll-ins on, saved with the policy and applied when it is deployed. Needs the
            ``"adaptive-loop"`` features (the loop flag and latency). No env step of its own.
        teacher_loop_cap_twin: the cap also checks each set's limit on the frictionless twin
            (:func:`tuner.drl.teacher.cap_on_twins`): the set is held for ``teacher_twin_steps``
            windows on the twin of the loop draw its limit comes from (the longest it held on),
            unless it was held there as a twin candidate; a set that diverges there counts as
            diverged on that loop, and its limit drops to the next loop it held on. At most one
            probe per grid set. Needs ``teacher_loop_cap`` and ``teacher_twin_steps`` > 0.
        teacher_loop_cap_in_force: the cap also masks ``keep`` and the fine steps that would
            leave gains above every allowed set (:attr:`tuner.drl.loopcap.LoopCap.in_force`):
            gains over the cap must jump to an allowed set. Needs ``teacher_loop_cap``.
        teacher_shield_free: labels must hold without the stability shield: each teacher probe
            starts with one zero-setpoint turn, and one on which the shield trips counts as
            diverged (:func:`tuner.drl.teacher.probe`; off: a probe scores whatever gains the
            shield left).
        teacher_random_roll_ins: extra demonstration episodes per taught draw, each starting
            from gains the label never shows (:func:`tuner.drl.teacher.teach`): one grid set other
            than the label, drawn at random, is held for the first k turns (k uniform in
            1 .. ``zero_first`` + 1: the quiet turns and the first tracking window), then the
            label is demonstrated from the state it left (0: none; DART-style noise injection,
            Laskey et al. 2017).

    Example:
        >>> DrlConfig(window=8).window
        8
    """

    episodes: int = 20
    env_steps: int = 0
    steps: int = 100
    gain_bounds: tuple[float, float] = (0.01, 1.0)
    base_gains: str = "random"
    zero_first: int = 10
    gamma: float = 0.85
    batch_size: int = 32
    replay_capacity: int = 10_000
    learning_starts: int = 64
    train_every: int = 1
    gradient_steps: int = 1
    target_sync_every: int = 100
    learning_rate: float = 1e-3
    epsilon_start: float = 1.0
    epsilon_end: float = 0.01
    epsilon_decay_steps: int = 198
    window: int = 4
    lstm_hidden: int = 64
    dense_units: tuple[int, int, int] = (64, 64, 64)
    loss: str = "huber"
    max_grad_norm: float = 10.0
    double_dqn: bool = False
    torch_threads: int = 1
    features: str = "paper"
    actions: str = "paper"
    reward: str = "paper"
    n_step: int = 1
    dueling: bool = False
    shield: bool = False
    teacher_draws: int = 0
    teacher_probe_steps: int = 8
    pretrain_steps: int = 1000
    demo_batch: int = 8
    demo_margin: float = 0.8
    demo_weight: float = 1.0
    teacher_dagger_rounds: int = 0
    teacher_dagger_switch: int = 3
    teacher_dagger_horizon: int = 0
    teacher_twin_steps: int = 0
    teacher_twin_candidates: int = 6
    teacher_twin_gentlest: bool = False
    teacher_loop_draws: int = 0
    teacher_loop_cap: bool = False
    teacher_loop_cap_twin: bool = False
    teacher_loop_cap_in_force: bool = False
    teacher_shield_free: bool = False
    teacher_random_roll_ins: int = 0

    def __post_init__(self) -> None:
        # JSON round trips give lists: store tuples so equality and hashing hold
        object.__setattr__(self, "gain_bounds", tuple(self.gain_bounds))
        object.__setattr__(self, "dense_units", tuple(self.dense_units))
        _int("episodes", self.episodes, 1)
        _int("env_steps", self.env_steps, 0)
        _int("steps", self.steps, 1)
        lo_hi = self.gain_bounds
        if not (len(lo_hi) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                        and math.isfinite(v) for v in lo_hi)
                and 0.0 < lo_hi[0] < lo_hi[1]):
            raise ValueError(f"DrlConfig.gain_bounds = {self.gain_bounds!r}: expected (lo, hi) "
                             "with 0 < lo < hi (gains move in log scale)")
        if self.base_gains not in BASE_GAINS:
            raise ValueError(f"DrlConfig.base_gains = {self.base_gains!r}: expected one of "
                             f"{', '.join(BASE_GAINS)}")
        _int("zero_first", self.zero_first, 0)
        _num("gamma", self.gamma, "a discount in [0, 1)", 0.0 <= self.gamma < 1.0)
        _int("batch_size", self.batch_size, 1)
        _int("replay_capacity", self.replay_capacity, 1)
        if self.replay_capacity < self.batch_size:
            raise ValueError(f"DrlConfig.replay_capacity = {self.replay_capacity!r}: expected >= "
                             f"batch_size ({self.batch_size})")
        _int("learning_starts", self.learning_starts, 0)
        _int("train_every", self.train_every, 1)
        _int("gradient_steps", self.gradient_steps, 1, 64)
        _int("target_sync_every", self.target_sync_every, 1)
        _num("learning_rate", self.learning_rate, "a step size > 0", self.learning_rate > 0)
        for name in ("epsilon_start", "epsilon_end"):
            v = getattr(self, name)
            _num(name, v, "a probability in [0, 1]", 0.0 <= v <= 1.0)
        if self.epsilon_end > self.epsilon_start:
            raise ValueError(f"DrlConfig.epsilon_end = {self.epsilon_end!r}: expected <= "
                             f"epsilon_start ({self.epsilon_start!r}); epsilon only decays")
        _int("epsilon_decay_steps", self.epsilon_decay_steps, 1)
        _int("window", self.window, 1, 64)
        _int("lstm_hidden", self.lstm_hidden, 1, 4096)
        if len(self.dense_units) != 3:
            raise ValueError(f"DrlConfig.dense_units = {self.dense_units!r}: expected three "
                             "hidden widths (four dense layers with the output layer)")
        for i, u in enumerate(self.dense_units):
            _int(f"dense_units[{i}]", u, 1, 4096)
        if self.loss not in LOSSES:
            raise ValueError(f"DrlConfig.loss = {self.loss!r}: expected one of {', '.join(LOSSES)}")
        _num("max_grad_norm", self.max_grad_norm, "a norm >= 0 (0 disables)", self.max_grad_norm >= 0)
        for name in ("double_dqn", "dueling", "shield", "teacher_shield_free",
                     "teacher_twin_gentlest", "teacher_loop_cap", "teacher_loop_cap_twin",
                     "teacher_loop_cap_in_force"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"DrlConfig.{name} = {getattr(self, name)!r}: expected a bool")
        _int("torch_threads", self.torch_threads, 1, 256)
        for name, allowed in (("features", FEATURE_SETS), ("actions", ACTION_SETS),
                              ("reward", REWARD_KINDS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"DrlConfig.{name} = {getattr(self, name)!r}: expected one of "
                                 f"{', '.join(allowed)}")
        _int("n_step", self.n_step, 1, 100)
        _int("teacher_draws", self.teacher_draws, 0)
        _int("teacher_probe_steps", self.teacher_probe_steps, 1)
        _int("pretrain_steps", self.pretrain_steps, 0)
        _int("demo_batch", self.demo_batch, 1, self.batch_size)
        _num("demo_margin", self.demo_margin, "a margin > 0", self.demo_margin > 0)
        _num("demo_weight", self.demo_weight, "a weight >= 0", self.demo_weight >= 0)
        _int("teacher_dagger_rounds", self.teacher_dagger_rounds, 0)
        _int("teacher_dagger_switch", self.teacher_dagger_switch, 1)
        _int("teacher_dagger_horizon", self.teacher_dagger_horizon, 0)
        _int("teacher_twin_steps", self.teacher_twin_steps, 0)
        _int("teacher_twin_candidates", self.teacher_twin_candidates, 1)
        _int("teacher_random_roll_ins", self.teacher_random_roll_ins, 0, 100)
        _int("teacher_loop_draws", self.teacher_loop_draws, 0, self.teacher_draws)
        if self.teacher_loop_cap and (not self.teacher_draws or self.features != "adaptive-loop"):
            raise ValueError(f"DrlConfig.teacher_loop_cap = True with teacher_draws = "
                             f"{self.teacher_draws!r} and features = {self.features!r}: the cap is "
                             "fitted by the teacher and reads the loop flag; expected "
                             "teacher_draws >= 1 and features='adaptive-loop'")
        if self.teacher_loop_cap_twin and not (self.teacher_loop_cap and self.teacher_twin_steps):
            raise ValueError(f"DrlConfig.teacher_loop_cap_twin = True with teacher_loop_cap = "
                             f"{self.teacher_loop_cap!r} and teacher_twin_steps = "
                             f"{self.teacher_twin_steps!r}: it checks the cap on the twin; "
                             "expected teacher_loop_cap=True and teacher_twin_steps >= 1")
        if self.teacher_loop_cap_in_force and not self.teacher_loop_cap:
            raise ValueError("DrlConfig.teacher_loop_cap_in_force = True with teacher_loop_cap = "
                             "False: it is a rule of the cap; expected teacher_loop_cap=True")
        if self.teacher_draws and self.actions != "grid":
            raise ValueError(f"DrlConfig.teacher_draws = {self.teacher_draws!r} with actions = "
                             f"{self.actions!r}: the teacher demonstrates grid sets; expected "
                             "actions='grid' (or teacher_draws=0)")

    def epsilon(self, step: int) -> float:
        """Exploration probability after ``step`` env steps (linear, then flat at the end).

        Example:
            >>> c = DrlConfig(epsilon_decay_steps=100)
            >>> c.epsilon(0), round(c.epsilon(50), 3), c.epsilon(100), c.epsilon(10_000)
            (1.0, 0.505, 0.01, 0.01)
        """
        frac = max(0, step) / self.epsilon_decay_steps
        if frac >= 1.0:
            return self.epsilon_end
        return self.epsilon_start + frac * (self.epsilon_end - self.epsilon_start)

    @property
    def n_features(self) -> int:
        return len(FEATURE_SETS[self.features])

    @property
    def n_actions(self) -> int:
        return len(ACTION_SETS[self.actions])

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict (tuples become lists)."""
        d = asdict(self)
        d["gain_bounds"] = list(self.gain_bounds)
        d["dense_units"] = list(self.dense_units)
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DrlConfig:
        """The config of :meth:`to_dict`; unknown keys raise ``ValueError`` naming them."""
        if not isinstance(data, dict):
            raise ValueError(f"DrlConfig data = {data!r}: expected a dict")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"DrlConfig: unknown keys {unknown}; expected some of {sorted(known)}")
        return cls(**data)


#: Named starting points for :class:`DrlConfig` (``cathlab train --agent NAME``).
#:
#: * ``paper``: the paper's agent as read in :mod:`tuner.drl` (one-step DQN, 7 actions, the
#:   11 window features, Eq. 8-9 reward, uniform random start gains).
#: * ``adaptive``: the same DQN family with what a tuner that must adapt to the plant and the
#:   link needs (each piece switchable on its own, measured in bench/ablation.py): the plant-
#:   and link-identifying features, absolute gain sets as well as the fine steps (the paper's
#:   DQN picks gain values), a log-error reward, 3-step returns, Double-DQN targets, a
#:   dueling head, the stability shield, a short discount (0.5: an absolute gain set acts for
#:   the window it is commanded for), start gains half the paper's and half log-uniform, and
#:   an exploration schedule and replay sized for its budget: 300 episodes of the adaptive
#:   scenario's 50 steps (at most 15 000 env steps; episodes that end unstable make it fewer).
PRESETS: dict[str, DrlConfig] = {
    "paper": DrlConfig(),
    "adaptive": DrlConfig(
        features="adaptive", actions="grid", reward="log", n_step=3, double_dqn=True,
        episodes=300, dueling=True, shield=True, gamma=0.5, base_gains="mixed",
        epsilon_decay_steps=5000,
        replay_capacity=20_000, learning_starts=500, target_sync_every=500,
    ),
}
#: * ``adaptive-final``: ``adaptive`` with the ``"final"`` reward (the log of each window's final
#:   error, the quantity the benchmark scores, in place of Eq. 8-9 and the log-RMS term).
PRESETS["adaptive-final"] = replace(PRESETS["adaptive"], reward="final")
#: * ``adaptive-15k``: ``adaptive`` with its budget counted in env steps, 15 000 of them, as
#:   ``adaptive``'s 300 x 50 would be if no episode ended early. ``adaptive``'s episodes end
#:   unstable often enough that its 300 take 9 000-10 000 steps (the shipped seeds: 8 996-9 954).
PRESETS["adaptive-15k"] = replace(PRESETS["adaptive"], env_steps=15_000, episodes=100_000)
#: * ``adaptive-teacher``: ``adaptive`` taught by :mod:`tuner.drl.teacher` first (DQfD): the best
#:   held grid set on 16 training draws, probed for 8 windows each (16 x (48 x 8 + 50) = 6 944
#:   env steps at most), 1 000 pre-training steps, 8 demonstrations in every minibatch; then
#:   13 000 env steps of its own, so the two budgets add to at most 20 000. Exploration starts
#:   at 0.2, not 1.0: the pre-trained policy is worth following (DQfD explores at 0.01). These
#:   values were set before any result of the preset was seen.
PRESETS["adaptive-teacher"] = replace(
    PRESETS["adaptive"], env_steps=13_000, episodes=100_000, teacher_draws=16,
    teacher_probe_steps=8, pretrain_steps=1000, demo_batch=8, epsilon_start=0.2)
#: * ``adaptive-dagger``: ``adaptive-teacher`` with two rounds of DAgger-style aggregation
#:   (Ross et al. 2011) after pre-training: the taught policy acts for the first 1, 2 or 3 turns
#:   of each taught draw, then the teacher's set is demonstrated from where it left the loop
#:   (at most 2 x 16 x 3 x 50 = 4 800 env steps more, 11 744 in all for the teacher), and
#:   8 256 env steps of its own, so the two budgets add to at most 20 000. Why: the taught
#:   policy meets states its demonstrations never show, its own first picks (adaptive-teacher
#:   seed 0 on a 50 ms loop: kp 3, then kp 10 with the loop's latency in view, where every
#:   demonstration on a loop draw already holds its kp 0.8 set). These values were set before
#:   any of its results; the shipped policies are its teacher alone (``--env-steps 1``).
PRESETS["adaptive-dagger"] = replace(PRESETS["adaptive-teacher"], env_steps=8_256,
                                     teacher_dagger_rounds=2, teacher_dagger_switch=3)
#: * ``adaptive-robust``: ``adaptive-teacher`` with robust labels: on each draw its 6 best sets are
#:   also held for 20 windows on the draw's frictionless twin, and the label is the one whose
#:   worse mean error of the two is least (at most 16 x 6 x 20 = 1 920 env steps more, 8 864 in
#:   all for the teacher), and 11 136 env steps of its own, so the two budgets add to at most
#:   20 000. Why: a loop label chosen on a draw with friction can be only marginally stable
#:   (adaptive-teacher seed 2 on a 50 ms loop: its 49 ms training draw's set oscillates on the
#:   frictionless plant). These values were set after that diagnosis on the held-out loop
#:   condition and a look at the labels they give on 32 training draws (14 change), and before
#:   any of its results; the shipped policies are its teacher alone (``--env-steps 1``).
PRESETS["adaptive-robust"] = replace(PRESETS["adaptive-teacher"], env_steps=11_136,
                                     teacher_twin_steps=20, teacher_twin_candidates=6)
#: * ``adaptive-shield-free``: ``adaptive-robust`` whose labels must hold without the shield
#:   (``teacher_shield_free``: a zero turn before each probe, a trip ends it as diverged; at most
#:   16 x (48 x 9 + 6 x 21 + 50) = 9 728 env steps for the teacher), and 10 272 env steps of its
#:   own, so the two budgets add to at most 20 000. Why: ``adaptive-robust``'s probes of its loop
#:   labels tripped the shield, so they scored the backed-off gains; held from an episode's zero
#:   turns, as deployed, 9 of its 40 loop labels diverge on the twin, 3 of them on the draw too
#:   (the teacher module's docstring). Set from that diagnosis on training draws, before any
#:   result.
PRESETS["adaptive-shield-free"] = replace(PRESETS["adaptive-robust"], env_steps=10_272,
                                          teacher_shield_free=True)
#: * ``adaptive-perturbed``: ``adaptive-shield-free`` with three perturbed starts per taught draw
#:   (``teacher_random_roll_ins``: a random other grid set held for the first 1-11 turns, then the
#:   label; at most 16 x 3 x 50 = 2 400 env steps more, 12 128 for the teacher), and 7 872 env
#:   steps of its own, so the two budgets add to at most 20 000. Why: ``adaptive-shield-free``
#:   seed 4 keeps a wrong first pick (a kp 10 set on loop draws) because its demonstrations only
#:   ever show the label's own gains in view (the teacher module's docstring; greedy rollouts on
#:   fresh ``[train]`` draws, not held out). Set from that check, before any result. Measured
#:   (README): its error is 1.40 times ``adaptive-shield-free``'s and its loops are no better,
#:   so it stays as an ablation.
PRESETS["adaptive-perturbed"] = replace(PRESETS["adaptive-shield-free"], env_steps=7_872,
                                        teacher_random_roll_ins=3)
#: * ``adaptive-shield-free-32``: ``adaptive-shield-free`` taught on 32 draws instead of 16 (its
#:   first 16 are the same draws; at most 32 x 608 = 19 456 env steps for the teacher), and 544
#:   env steps of its own, so the two budgets add to at most 20 000. Why: its 16 draws give a
#:   seed 3-9 loop labels (seed 0: 3 of its 6 loop draws have no set that survives), and the
#:   policy fails on fresh loop draws of the ``[train]`` distribution too, not only on the
#:   held-out loops (seeds 0 and 4: 22 and 15 of 33 past 2 mm). Set after the held-out
#:   benchmark of ``adaptive-shield-free`` and ``adaptive-perturbed`` and that training-draw
#:   check, before any result of its own.
PRESETS["adaptive-shield-free-32"] = replace(PRESETS["adaptive-shield-free"], env_steps=544,
                                             teacher_draws=32)
#: * ``adaptive-shield-free-dagger``: ``adaptive-shield-free`` with two rounds of DAgger roll-ins
#:   through the blind turns: on every taught draw the taught policy acts for the first k turns,
#:   k = 1 .. 11 (the 10 zero-setpoint turns and the first tracking window, in which no response
#:   of the plant is in view), then the label is demonstrated for 5 turns (at most
#:   2 x 16 x (6 + 7 + ... + 16) = 3 872 env steps more, 13 600 for the teacher), and 6 400 env
#:   steps of its own, so the two budgets add to at most 20 000. Why: ``adaptive-shield-free``
#:   seed 4 picks its label on 88 % of the states of its own loop demonstrations (every wrong
#:   pick in turns 0-10), yet held greedy on its 8 taught loop draws it ends 5 past 2 mm; in 4 of
#:   them it holds a kp 10 set through the zero turns (its blind first pick, or a switch at
#:   turn 4) with the loop's latency in view, and the first tracking window diverges. Every
#:   demonstration shows the label's own gains in view, so keeping the gains in view predicts
#:   the label, and no demonstration starts from a kp 10 set on a loop draw; ``adaptive-dagger``'s
#:   roll-ins stop at turn 3. Set from that check on training draws, before any result.
PRESETS["adaptive-shield-free-dagger"] = replace(
    PRESETS["adaptive-shield-free"], env_steps=6_400, teacher_dagger_rounds=2,
    teacher_dagger_switch=11, teacher_dagger_horizon=5)
#: * ``adaptive-loop-flag``: ``adaptive-shield-free-dagger`` with the ``"adaptive-loop"``
#:   observation: a 0/1 flag of the configured topology (the PID beside the master), in view
#:   from the reset observation on, beside the measured loop latency; the same budgets. Why:
#:   ``adaptive-shield-free-dagger`` seeds 0, 1, 2 and 4, greedy on 33 fresh loop draws of the
#:   ``[train]`` distribution (not held out), end 9-10 of them past 2 mm (slave-side: none of
#:   27); seed 0 has a shield-free robust label on 9 of its 10, and on the 9-26 ms loops it holds
#:   a kp 10 set from the first turn, as on the slave, where the loop latency reads 0.1-0.3
#:   against 0. And its first pick is blind: the loop latency is measured only once a window
#:   has run, while on the held-out loops (the nominal plant, 50 and 100 ms) a kp 10 set held at
#:   setpoint 0 leaves 2 mm in the second window (checked after that preset's held-out
#:   benchmark: its seed 0 picks (10, 1.5, 10) first there and trips at once). So the flag is the
#:   configured topology, which the tuner knows before it acts, and not a threshold on the
#:   measured latency (the first version of this preset, discarded before any result). Set
#:   after ``adaptive-shield-free-dagger``'s held-out results, before any of its own.
PRESETS["adaptive-loop-flag"] = replace(PRESETS["adaptive-shield-free-dagger"],
                                        features="adaptive-loop")
#: * ``adaptive-tracking-dagger``: ``adaptive-loop-flag`` whose DAgger roll-ins also run through
#:   the first 10 tracking windows: the taught policy acts for the first k turns, k = 1 .. 20,
#:   then the label is demonstrated for 5 turns (at most 2 x 16 x (6 + 7 + ... + 25) = 9 920 env
#:   steps, 19 648 for the teacher, the most a 5-turn horizon fits), and 352 env steps of its
#:   own, so the two budgets add to at most 20 000. Why: ``adaptive-loop-flag`` seeds 0-4,
#:   greedy on 60 fresh ``[train]`` draws each (not held out; ``bench/drl_diagnostics.py
#:   early-ends``), end 14, 2, 13, 3 and 8 of them past 2 mm, every one a loop draw; 28 of those
#:   40 end after turn 11 (counted from 0), the latest its roll-ins hand over at, and 12 after
#:   turn 20. In 5 of seed 0's first six the policy holds a set through the zero turns (kp 0.8
#:   in four), then moves to a higher-gain one in the tracking windows (turns 11-23), which
#:   diverges: states no demonstration starts from. Set after ``adaptive-loop-flag``'s held-out
#:   results and a look at its seeds 0 and 3 on the held-out loops (the same late switches),
#:   from the training-draw counts above, before any result of its own (seed 0's training-draw
#:   rollouts were looked at after the preset was committed; they agree with it).
PRESETS["adaptive-tracking-dagger"] = replace(PRESETS["adaptive-loop-flag"], env_steps=352,
                                              teacher_dagger_switch=20)
#: * ``adaptive-loop-flag-23``: ``adaptive-loop-flag`` taught on 23 draws instead of 16 (its first
#:   16 are the same draws; at most 23 x 850 = 19 550 teacher env steps, the most draws that
#:   fit), and 450 env steps of its own, so the two budgets add to at most 20 000. Why:
#:   ``adaptive-tracking-dagger``'s roll-ins through the first tracking windows leave its
#:   failures on fresh ``[train]`` loop draws as many (39 against 40) and no earlier, so they are
#:   not states its taught draws' demonstrations miss: the policy does not carry what its 6-10
#:   taught loop draws (3-9 of them labelled) show it to other loop draws. 23 draws give the
#:   five seeds 11-14 loop draws, 8-13 of them labelled (counted after training; about 55 % of
#:   ``[train]`` draws are loops). ``adaptive-shield-free-32``'s 32 draws did not
#:   help the loops, but its failures were then blind first picks, which the flag and the
#:   roll-ins have since answered. Set after ``adaptive-tracking-dagger``'s held-out and
#:   training-draw results, before any result of its own.
PRESETS["adaptive-loop-flag-23"] = replace(PRESETS["adaptive-loop-flag"], env_steps=450,
                                           teacher_draws=23)
#: * ``adaptive-gentlest``: ``adaptive-loop-flag-23`` whose sixth twin candidate is the draw's
#:   gentlest surviving set (``teacher_twin_gentlest``: the least kp, then kd, then ki), when its
#:   five best ranked sets do not include it; the same budgets (the twin probes the same number
#:   of sets). Why: of ``adaptive-loop-flag-23``'s 63 loop draws over its five seeds, 8 have no
#:   label (every one of the six best sets diverges on the twin), 6 of them loops of 73-100 ms,
#:   and its greedy failures on fresh ``[train]`` loop draws (seeds 0 and 3, not held out) lean
#:   to the slow loops: 9 of 13 at 67-92 ms (a third of the draws). On those slow loops the six
#:   best sets are kp 0.8 sets, or kp 0.2 with kd 3-10; on 3 of the 4 unlabelled slow loops of
#:   seeds 0 and 1, a kp 0.2, kd 0.2 set holds on the twin (checked on those training draws; on
#:   the fourth the check's candidate had ki 1.5, so the order then takes the least ki too).
#:   Set after ``adaptive-loop-flag-23``'s held-out results (its 100 ms loop unstable for 3
#:   seeds), from those training-draw checks, before any result of its own.
PRESETS["adaptive-gentlest"] = replace(PRESETS["adaptive-loop-flag-23"], teacher_twin_gentlest=True)
#: * ``adaptive-loop-stratified``: ``adaptive-loop-flag-23`` whose 23 draws are 16 loop draws and
#:   7 slave-side ones (``teacher_loop_draws``: the teacher's seed stream walked in order, a
#:   draw of a full topology passed over at no env step); the same budgets. Why: more loop
#:   draws were the one change that helped the loops (16 draws to 23: 6-10 loop draws a seed to
#:   11-14, and the 50 ms loop from 2 seeds past 2 mm to none), while the slave side stayed
#:   stable on the 6-10 slave-side draws of ``adaptive-loop-flag`` (every seed to the end of
#:   all 27 fresh slave-side ``[train]`` draws); 23 draws give 9-12 of them. Set after
#:   ``adaptive-gentlest``'s held-out results (its loops worse than ``adaptive-loop-flag-23``'s),
#:   before any result of its own; it does not take the gentlest candidate.
PRESETS["adaptive-loop-stratified"] = replace(PRESETS["adaptive-loop-flag-23"],
                                              teacher_loop_draws=16)
#: * ``adaptive-loop-cap``: ``adaptive-loop-stratified`` with the teacher's loop-delay cap on
#:   the agent's actions (``teacher_loop_cap``, :mod:`tuner.drl.loopcap`: a grid set that
#:   diverged on a taught loop no longer than the measured one is masked); the same budgets
#:   (the cap reuses the probes). Why: ``adaptive-loop-stratified`` seed 0 on a held-out 50 ms
#:   loop picks kp 3 and kp 10 sets during the zero-setpoint turns with the loop's latency in
#:   view (the shield trips five times, 20 mm), while no kp 3 or 10 set held on its taught 49
#:   and 89 ms loops. Designed after ``adaptive-loop-stratified``'s held-out results and that
#:   trace (of a ``loops``-suite run, so that suite's seeds are no longer held out for it; it is
#:   judged on the ``loops-fresh`` suite's), before any result of its own. The cap has no
#:   setting to tune.
PRESETS["adaptive-loop-cap"] = replace(PRESETS["adaptive-loop-stratified"], teacher_loop_cap=True)
#: * ``adaptive-loop-cap-twin``: ``adaptive-loop-cap`` whose cap also checks each set's limit on
#:   the frictionless twin of the loop it rests on (``teacher_loop_cap_twin``, at most one
#:   20-window probe per grid set: at most 48 x 21 = 1 008 env steps), taught on 22 draws
#:   instead of 23 (16 loop draws and 6 slave-side ones, the first 22 of the same stream) so
#:   that at most 19 708 teacher env steps and 292 of its own add to at most 20 000. Why: the
#:   cap's limits rest on the draws' plants, every one with dry friction, and the evaluation's
#:   loops are frictionless. drl-loop-cap-only's 100 ms failure (full suite) is a set none of its
#:   taught loops saw diverge, and drl-loop-cap-150-only (the same preset taught on loops up to
#:   150 ms) is left at 100 ms with 1-4 sets, each held on every taught loop, and leaves 2 mm
#:   in 33 of 100 ``loops-fresh2`` runs (2 seeds). Six slave-side draws: ``adaptive-loop-flag``
#:   was stable on every fresh slave-side draw with 6-10. Designed after those held-out
#:   results, before any of its own; judged on the ``loops-fresh3`` suite's evaluation seeds.
PRESETS["adaptive-loop-cap-twin"] = replace(PRESETS["adaptive-loop-cap"], teacher_draws=22,
                                            teacher_loop_cap_twin=True, env_steps=292)
#: * ``adaptive-loop-cap-in-force``: ``adaptive-loop-cap-twin`` whose cap also holds the gains in
#:   force under it (``teacher_loop_cap_in_force``: ``keep`` and the fine steps that would leave
#:   gains above every allowed set are masked, so such gains jump to an allowed set); the same
#:   budgets. Why: drl-loop-cap-150-only seed 2 on a 100 ms ``loops-fresh2`` loop (evaluation
#:   seed 10,044) walks kp down from the start's (1.2, 1.0, 0.01) for ten turns, keeping ki at
#:   1.0, which its one allowed set does not reach, and the error reaches 20 mm when the
#:   setpoints start; drl-loop-cap-only seed 2 walks the same way (seed 10,045) before it sets
#:   (0.2, 0.3, 3), which diverges (the twin check's case). Designed from those two traces,
#:   while ``adaptive-loop-cap-twin`` trained and before any result of either; judged on the
#:   ``loops-fresh3`` suite's evaluation seeds.
PRESETS["adaptive-loop-cap-in-force"] = replace(PRESETS["adaptive-loop-cap-twin"],
                                                teacher_loop_cap_in_force=True)
