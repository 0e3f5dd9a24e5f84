"""A teacher for the DQN tuner: the best held grid set per training draw, demonstrated (DQfD).

Why: the adaptive agent ranks its actions nearly the same on every draw (its Q-values follow
the draw, its choice does not), while holding one grid set through a draw shows that the best
set depends on it: kp 10 where the PID is on the slave, kp 0.8 where the loop crosses the
network (``bench/drl_diagnostics.py panel``). The simulator can rank the sets on a draw; the
deployed tuner cannot. So the ranking is a teacher's privileged information, used only in
training, as in Deep Q-learning from Demonstrations (Hester et al., AAAI 2018):

1. **Probe.** For each of ``config.teacher_draws`` training draws (the env's own ``[train]``
   distribution, drawn from seeds of the agent's seed, disjoint from the training episodes'
   stream), every ``set`` action of the grid is held for ``teacher_probe_steps`` tracking
   windows on that draw (``reset(options={"draw": d, "zero_first": 0})``: the same plant, link
   and setpoints for every set, no zero-setpoint turns). The best set is the surviving one with
   the least mean final error; a draw on which none survives gives no demonstration.
   ``teacher_loop_draws`` = L > 0 stratifies the draws: L loop draws and the rest slave-side,
   the first of each in the seed stream (:func:`teacher_draw_seeds`).

   **Robust labels, optional** (``teacher_twin_steps`` > 0). The ``teacher_twin_candidates``
   best sets are also held for ``teacher_twin_steps`` windows on the draw's frictionless twin
   (:func:`twin`: the same draw with no dry friction, the default ``[train]`` range's lower
   edge), and the label is the candidate with the least worse-of-the-two mean error; a
   candidate that diverges on the twin scores infinity, and a draw on which every candidate
   does gives no demonstration. Why: a set chosen on a draw with friction can be only
   marginally stable, and the 8-window probe cannot see it (a 49 ms loop draw with 0.047 N of
   friction: its best set, (0.8, 1.5, 3), stays under 0.2 mm for 50 windows there, and bursts
   to 1.3 mm in windows 10-15 on the frictionless plant).

   **Shield-free labels, optional** (``teacher_shield_free``). Every probe starts with one
   zero-setpoint turn and ends as diverged when the stability shield trips (:func:`probe`).
   Why: a trip caps the gains for the rest of the episode, so a probe that trips scores the
   backed-off gains, not the set, while the demonstration and the deployed policy command the
   set itself after the episode's quiet zero turns, where nothing trips until the setpoints
   start. Of the ``adaptive-robust`` labels on the 40 loop draws of its five seeds, 4 trip the
   shield in their own 8-window probe and 18 in their 20-window twin probe; held for a whole
   episode from its zero turns, 9 of the 40 diverge on the twin within windows 9-19 (3 of them
   on the draw too), while held as a probe starts (no zero turns) none diverges in 50 windows.
2. **Demonstrate.** An ordinary training episode on the draw (the env's start gains and zero
   turns) in which the best set is commanded at every step; its n-step transitions go to
   :attr:`DqnAgent.demos`, which the replay never overwrites.

   **Perturbed starts, optional** (``teacher_random_roll_ins`` = R > 0; DART, Laskey et al.,
   CoRL 2017, injects noise into the supervisor for the same reason). R more episodes on the
   draw, each holding a random grid set other than the label for its first k turns (k uniform
   in 1 .. ``zero_first`` + 1, :func:`perturbed_starts`), then demonstrating the label from the
   state that left. Why: a plain demonstration holds the label from the first turn, so after
   that turn the commanded gains in view always equal the label, and the policy can learn to
   keep whatever gains it sees instead of reading the plant and link. Its first turn is blind
   (every draw starts from the same state), and from a wrong first pick it keeps that pick:
   ``adaptive-shield-free`` seed 4, greedy on 33 fresh loop draws of the ``[train]``
   distribution (not held out), ends 15 of them past 2 mm, and 5 of its own 8 taught loop
   draws; in 8 of those 20 it picked a kp 10 set on the first turn and held it into the first
   tracking window, and in 10 more it moved to one later.
3. **Pre-train.** ``pretrain_steps`` gradient steps on the demonstrations alone, TD plus the
   large-margin loss (:func:`tuner.drl.agent.margin_loss`); then the agent trains as usual
   with ``demo_batch`` demonstrations in every minibatch.
4. **Aggregate (DAgger, Ross et al. 2011), optional.** For ``teacher_dagger_rounds`` rounds, on
   every taught draw the pre-trained policy acts greedily for the first k turns (k = 1 ..
   ``teacher_dagger_switch``), then the draw's best set is demonstrated from the state the
   policy reached, and ``pretrain_steps`` more gradient steps follow. Why: the plain
   demonstrations hold the best set from the first turn, so they never show a state the
   policy's own first picks lead to (on a loop draw: kp 10 with the loop's latency in view),
   and there the policy acts as it learned on the other draws. ``teacher_dagger_horizon`` = h
   stops each roll-in episode h turns after the switch (the states it adds are the first few
   after it). Roll-ins through the blind turns (``teacher_dagger_switch`` = ``zero_first`` + 1:
   the zero-setpoint turns and the first tracking window, where no response of the plant is in
   view) answer a failure the plain demonstrations leave: ``adaptive-shield-free`` seed 4 picks
   its label on 88 % of its own loop demonstrations' states (every miss in turns 0-10), yet held
   greedy on its 8 taught loop draws it ends 5 past 2 mm, 4 of them after holding a kp 10 set
   through the zero turns with the loop's latency in view. With roll-ins of 1-11 turns and a
   5-turn horizon (``adaptive-shield-free-dagger``) the same seed reaches the end of all 8.
   Roll-ins through the first tracking windows too (``teacher_dagger_switch`` = 20,
   ``adaptive-tracking-dagger``) aim at the failures left after that: 28 of
   ``adaptive-loop-flag``'s 40 failures on fresh loop draws end after turn 11, and in 5 of its
   seed 0's first six the policy holds a set through the zero turns, then moves to a
   higher-gain one in the tracking windows (turns 11-23), which diverges. They leave as many
   failures (39), no earlier: the failures are not states the taught draws' demonstrations
   miss (README).

5. **A loop-delay cap, optional** (``teacher_loop_cap``). After the probes, the loop draws'
   held sets (those that survived the draw's probe and, among the twin candidates, the twin's)
   fit :class:`tuner.drl.loopcap.LoopCap`: per set, the longest loop it held on short of the
   shortest one it diverged on. The agent's masks apply it from the DAgger roll-ins on, and the
   saved policy carries it. No env step of its own (the probes' results, reused). Why:
   ``adaptive-loop-stratified`` seed 0 on a held-out 50 ms loop (loops suite, eval seed 10006;
   looked at after that suite's results) picks (0.8, 0.3, 0.8) first, then (3, 0.05, 3) and
   (10, 0.3, 10) during the blind zero-setpoint turns with the loop's latency in view; the
   shield trips five times and the error reaches 20 mm. On its 16 taught loop draws no set of
   kp 3 or 10 held on the 49 ms loop, nor on the 89 ms one: the teacher had seen those sets
   diverge, and the policy's net does not carry what its labels say to the loops between.

   **Checked on the twin, optional** (``teacher_loop_cap_twin``, :func:`cap_on_twins`). Each
   set's limit rests on one loop draw (the longest it held on short of its first divergence);
   the set is held there on the draw's frictionless twin too, unless it was a twin candidate
   there, and a divergence counts as one on that loop. At most one probe per grid set. Why:
   the draws' dry friction damps the loop and the evaluation plants have none; the sets
   drl-loop-cap-150-only is left with at 100 ms held on every taught loop and leave 2 mm on
   the frictionless one. **In force, optional** (``teacher_loop_cap_in_force``): the cap also
   holds the gains left in force under it (:attr:`tuner.drl.loopcap.LoopCap.in_force`).

Every env step the teacher takes (probes and demonstrations) is counted in
``agent.teacher["env_steps"]``, apart from the agent's own ``agent.steps``: a sample-efficiency
claim must add both.

The env needs the Gymnasium API, ``last_draw`` and the ``draw`` and ``zero_first`` reset options
of :class:`cathlab.env.PidTuningEnv`.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import replace
from typing import Any

import numpy as np

from tuner.actions import ACTION_SETS, GRID, SET
from tuner.drl.agent import DqnAgent
from tuner.drl.loopcap import fit_loop_cap
from tuner.drl.replay import ReplayBuffer


def grid_set_actions(actions: str) -> list[int]:
    """The indices of the ``set`` actions of an action set.

    Example:
        >>> a = grid_set_actions("grid")
        >>> len(a), a[0] - 7          # after the 7 fine steps, one per grid set
        (48, 0)
        >>> grid_set_actions("paper")
        []
    """
    return [i for i, (j, _) in enumerate(ACTION_SETS[actions]) if j == SET]


def probe(env: Any, draw: Any, action: int, *, seed: int, steps: int,
          shield_free: bool = False) -> tuple[bool, float, int]:
    """Hold ``action`` for ``steps`` tracking windows on ``draw``: ``(survived, mean final error
    in mm, env steps taken)``.

    ``shield_free``: the set must hold without the stability shield. The probe starts with one
    zero-setpoint turn (the set crosses the link before the first step, as after an episode's
    zero turns; counted in the env steps, not in the error), and a trip of the shield ends it as
    diverged: after a trip the shield caps the gains for the rest of the episode, so the error
    that followed would be the backed-off gains', not the set's."""
    quiet = 1 if shield_free else 0
    env.reset(seed=seed, options={"draw": draw, "zero_first": quiet})
    errors: list[float] = []
    for t in range(quiet + steps):
        _, _, terminated, truncated, info = env.step(action)
        if terminated or (shield_free and info["shield_trips"]):
            return False, math.inf, t + 1
        if t >= quiet:
            errors.append(float(info["final_error_mm"]))
        if truncated:
            break
    if not errors:  # the episode ended in the zero turn: nothing was scored
        return False, math.inf, quiet
    return True, float(np.mean(errors)), quiet + len(errors)


def ranked_sets(env: Any, draw: Any, actions: list[int], *, seed: int, steps: int,
                shield_free: bool = False) -> tuple[list[tuple[float, int]], int]:
    """The surviving actions of ``actions`` held on ``draw`` (:func:`probe`) as ``(mean final
    error in mm, action)``, least error first (ties in the order of ``actions``), and the env
    steps the probes took."""
    alive, used = [], 0
    for i, a in enumerate(actions):
        ok, mm, n = probe(env, draw, a, seed=seed, steps=steps, shield_free=shield_free)
        used += n
        if ok:
            alive.append((mm, i, a))
    return [(mm, a) for mm, _, a in sorted(alive)], used


def best_set(env: Any, draw: Any, actions: list[int], *, seed: int, steps: int,
             ) -> tuple[int | None, float, int]:
    """The surviving action of ``actions`` with the least mean final error held on ``draw``
    (``None`` when none survives), its error, and the env steps the probes took."""
    ranked, used = ranked_sets(env, draw, actions, seed=seed, steps=steps)
    return (ranked[0][1], ranked[0][0], used) if ranked else (None, math.inf, used)


def twin(draw: Any) -> Any:
    """The draw's frictionless twin: the same plant, link and setpoints with no dry friction.

    Example:
        >>> from cathlab.scenario.train import Draw
        >>> d = Draw(1, 1, 1, 1, 0.05, "rigid", 0.0, 1, 0.0, 0.0, 0.0, "master", 0.05)
        >>> twin(d).frictionloss_n, twin(d).loop_delay_s, d.frictionloss_n
        (0.0, 0.05, 0.05)
    """
    return replace(draw, frictionloss_n=0.0)


def twin_candidates(ranked: list[tuple[float, int]], count: int, *, gentlest: bool = False,
                    actions: str = "grid") -> list[tuple[float, int]]:
    """The sets of ``ranked`` (:func:`ranked_sets`) that :func:`robust_set` holds on the twin:
    its first ``count``; with ``gentlest``, its first ``count - 1`` and the gentlest set of
    ``ranked`` (of the action set ``actions``): the least kp, of those the least kd, then the
    least ki; unless the first ``count - 1`` include it (then the first ``count``). Why: a loop's
    delay margin shrinks as each gain grows, and on the slowest training loops the best ranked
    sets are all kp 0.8 sets (or kp 0.2 with kd 3-10 or ki 1.5) that diverge on the twin.

    Example:
        >>> from tuner.actions import ACTION_SETS, GRID
        >>> a = {tuple(GRID[j]): i for i, (op, j) in enumerate(ACTION_SETS["grid"]) if op == SET}
        >>> ranked = [(0.1, a[(0.8, 1.5, 3.0)]), (0.2, a[(0.2, 0.3, 10.0)]),
        ...           (0.3, a[(3.0, 0.3, 3.0)]), (0.4, a[(0.2, 1.5, 0.2)]),
        ...           (0.5, a[(0.2, 0.05, 0.8)])]
        >>> [GRID[ACTION_SETS["grid"][i][1]] for _, i in twin_candidates(ranked, 2, gentlest=True)]
        [(0.8, 1.5, 3.0), (0.2, 1.5, 0.2)]
        >>> twin_candidates(ranked, 2) == ranked[:2], twin_candidates(ranked, 5, gentlest=True) == ranked
        (True, True)
    """
    first = ranked[:count]
    if not gentlest or not ranked or count < 1:
        return first
    table = ACTION_SETS[actions]
    gains = [GRID[table[a][1]] for _, a in ranked]
    i = min(range(len(ranked)), key=lambda j: (gains[j][0], gains[j][2], gains[j][1], j))
    return first if i < count - 1 else ranked[:count - 1] + [ranked[i]]


def robust_set(env: Any, draw: Any, ranked: list[tuple[float, int]], *, seed: int, steps: int,
               candidates: int, shield_free: bool = False, failed: list[int] | None = None,
               ) -> tuple[int | None, float, float, int]:
    """Of the first ``candidates`` of ``ranked`` (:func:`ranked_sets` on ``draw``), the one
    whose worse mean error, on the draw or held ``steps`` windows on its :func:`twin`, is least
    (``None`` when every one diverges on the twin; ties to the better ranked): ``(action, its
    error on the draw, on the twin, env steps the twin probes took)``. ``shield_free`` as in
    :func:`probe`; ``failed``, when given, collects the candidates that diverged on the twin."""
    best, best_score, best_mm, best_twin, used = None, math.inf, math.inf, math.inf, 0
    frictionless = twin(draw)
    for mm, a in ranked[:candidates]:
        ok, twin_mm, n = probe(env, frictionless, a, seed=seed, steps=steps,
                                shield_free=shield_free)
        used += n
        if not ok and failed is not None:
            failed.append(a)
        if ok and max(mm, twin_mm) < best_score:
            best, best_score, best_mm, best_twin = a, max(mm, twin_mm), mm, twin_mm
    return best, best_mm, best_twin, used


def demonstrate(agent: DqnAgent, env: Any, action: int, *, seed: int, draw: Any,
                roll_in: int = 0, roll_in_action: int | None = None, horizon: int = 0) -> int:
    """One training episode on ``draw`` commanding ``action`` at every step, stored as
    demonstrations; returns its env steps. With ``roll_in = k`` the agent's greedy policy acts
    for the first ``k`` steps (not stored) and ``action`` is demonstrated from the state it
    reached (DAgger's states, the teacher's action); ``roll_in_action`` is commanded in those
    steps instead of the agent's choice (a perturbed start, the module docstring's 2.). An
    episode that ends during the roll-in stores nothing. ``horizon = h > 0`` stops the episode
    after ``h`` demonstrated steps (its last n-step returns are bootstrapped, as at a
    truncation)."""
    obs, info = env.reset(seed=seed, options={"draw": draw})
    state = agent.new_state()
    state.begin(obs, info["gains"])
    steps = 0
    for t in range(_turns(agent.config.steps, roll_in, horizon)):
        s = state.stack()
        if t >= roll_in:
            a = action
        else:
            a = agent.greedy(s, state.mask()) if roll_in_action is None else roll_in_action
        obs, r, terminated, truncated, _ = env.step(a)
        steps += 1
        state.observe(a, obs)
        if t >= roll_in:
            agent.add_demonstration(s, a, float(r), state.stack(), terminated, state.mask())
        if terminated or truncated:
            break
    agent.end_demonstration()
    return steps


def perturbed_starts(seed: int, config: Any, sets: int) -> Iterator[list[tuple[int, int]]]:
    """Per taught draw, the ``config.teacher_random_roll_ins`` perturbed starts of an agent seeded
    ``seed``: ``(k, j)``, hold the ``j``-th grid set other than the label (of ``sets - 1``) for
    the first ``k`` turns, k uniform in 1 .. ``zero_first`` + 1 (each shorter than an episode).
    A stream of its own (the teacher's draws and the agent's exploration are untouched).

    Example:
        >>> from tuner.drl.config import DrlConfig
        >>> cfg = DrlConfig(actions="grid", steps=50, zero_first=10, teacher_random_roll_ins=3)
        >>> starts = perturbed_starts(0, cfg, 48)
        >>> first = next(starts)
        >>> len(first), all(1 <= k <= 11 and 0 <= j < 47 for k, j in first)
        (3, True)
        >>> next(perturbed_starts(0, cfg, 48)) == first, next(perturbed_starts(1, cfg, 48)) == first
        (True, False)
    """
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(3,)))
    last = max(1, min(config.zero_first + 1, config.steps - 1))
    while True:
        yield [(int(rng.integers(1, last + 1)), int(rng.integers(sets - 1)))
               for _ in range(config.teacher_random_roll_ins)]


def teacher_seeds(seed: int, count: int) -> list[int]:
    """The episode seeds of the teacher's draws for an agent seeded ``seed``.

    Example:
        >>> teacher_seeds(0, 3) == teacher_seeds(0, 3), teacher_seeds(0, 2) == teacher_seeds(0, 3)[:2]
        (True, True)
        >>> len(set(teacher_seeds(0, 4)) & set(teacher_seeds(1, 4)))
        0
    """
    state = np.random.SeedSequence(int(seed), spawn_key=(2,)).generate_state(count, np.uint64)
    return [int(v % (2**31 - 1)) for v in state]


#: draws a stratified teacher looks through per draw it needs before it gives up
DRAWS_LOOKED_AT = 50


def teacher_draw_seeds(env: Any, seed: int, config: Any) -> list[int]:
    """The episode seeds of the teacher's ``config.teacher_draws`` draws: :func:`teacher_seeds`,
    or with ``config.teacher_loop_draws`` = L > 0 the first L of that stream whose draw puts the
    PID beside the master and the first ``teacher_draws - L`` whose draw does not, in stream
    order (so a draw taken unstratified is taken here too while its topology has room).
    ``env.reset(seed=s)`` tells a seed's draw; it takes no env step."""
    n, loops = config.teacher_draws, config.teacher_loop_draws
    if not loops:
        return teacher_seeds(seed, n)
    want = {"master": loops, "slave": n - loops}
    out = []
    looked = teacher_seeds(seed, DRAWS_LOOKED_AT * n)
    for s in looked:
        env.reset(seed=s)
        if env.last_draw is None:
            raise ValueError("the teacher needs an env with a [train] table (env.last_draw is None)")
        topology = env.last_draw.topology
        if want[topology] > 0:
            want[topology] -= 1
            out.append(s)
            if len(out) == n:
                return out
    raise ValueError(f"DrlConfig.teacher_loop_draws = {loops}: the env's [train] table drew "
                     f"{want['master']} too few loop draws and {want['slave']} too few slave-side "
                     f"ones in {len(looked)} draws (train.topologies must hold the ones asked for)")


def roll_ins(config: Any) -> list[int]:
    """The DAgger roll-in lengths of one draw and round: 1 .. ``teacher_dagger_switch`` turns,
    each shorter than an episode."""
    return list(range(1, min(config.teacher_dagger_switch, config.steps - 1) + 1))


def demonstrations_per_draw(config: Any) -> int:
    """The most demonstration episodes :func:`teach` runs on one draw: the plain one, the
    perturbed starts and one per roll-in and DAgger round."""
    return 1 + config.teacher_random_roll_ins + config.teacher_dagger_rounds * len(roll_ins(config))


def _turns(steps: int, roll_in: int, horizon: int) -> int:
    """The most turns of a demonstration episode of ``steps`` with a ``roll_in`` and a
    ``horizon`` (0: to the episode's end)."""
    return min(steps, roll_in + horizon) if horizon else steps


def dagger_turns(config: Any) -> list[int]:
    """The most env steps of each DAgger roll-in episode of one draw and round: the whole episode,
    or with ``teacher_dagger_horizon`` its k roll-in turns and the horizon's.

    Example:
        >>> from tuner.drl.config import DrlConfig
        >>> dagger_turns(DrlConfig(steps=50, teacher_dagger_switch=3))
        [50, 50, 50]
        >>> dagger_turns(DrlConfig(steps=50, teacher_dagger_switch=3, teacher_dagger_horizon=5))
        [6, 7, 8]
    """
    return [_turns(config.steps, k, config.teacher_dagger_horizon) for k in roll_ins(config)]


def max_env_steps(config: Any) -> int:
    """The most env steps :func:`teach` can take for ``config`` (unstable probes and episodes end
    early, so it usually takes fewer): per draw, every grid set probed, the candidates probed on
    the twin, then one demonstration episode plus one per perturbed start, and per DAgger round
    its roll-in episodes (:func:`dagger_turns`).

    Example:
        >>> from tuner.drl.config import DrlConfig
        >>> cfg = DrlConfig(actions="grid", steps=50, teacher_draws=16, teacher_probe_steps=8)
        >>> max_env_steps(cfg), max_env_steps(DrlConfig(**{**cfg.to_dict(), "teacher_dagger_rounds": 2}))
        (6944, 11744)
        >>> max_env_steps(DrlConfig(**{**cfg.to_dict(), "teacher_twin_steps": 20}))  # 6 candidates
        8864
        >>> max_env_steps(DrlConfig(**{**cfg.to_dict(), "teacher_twin_steps": 20,
        ...                            "teacher_shield_free": True}))  # a zero turn per probe
        9728
        >>> max_env_steps(DrlConfig(**{**cfg.to_dict(), "teacher_twin_steps": 20,
        ...                            "teacher_shield_free": True,
        ...                            "teacher_random_roll_ins": 3}))  # 3 more episodes a draw
        12128
    """
    episodes = 1 + config.teacher_random_roll_ins
    sets = len(grid_set_actions(config.actions))
    quiet = 1 if config.teacher_shield_free else 0  # a probe's zero turn (probe's shield_free)
    probes = sets * (config.teacher_probe_steps + quiet)
    if config.teacher_twin_steps:
        probes += min(config.teacher_twin_candidates, sets) * min(config.teacher_twin_steps + quiet,
                                                                  config.steps)
    twin_check = 0  # teacher_loop_cap_twin: at most one twin probe per grid set, once
    if config.teacher_loop_cap_twin:
        twin_check = sets * min(config.teacher_twin_steps + quiet, config.steps)
    return twin_check + config.teacher_draws * (
        probes + episodes * config.steps + config.teacher_dagger_rounds * sum(dagger_turns(config)))


def cap_evidence(draws: list[tuple[int, Any, dict[str, Any], set[int]]],
                 ) -> list[tuple[float, set[int]]]:
    """The loop cap's data (:func:`tuner.drl.loopcap.fit_loop_cap`) from the teacher's loop
    draws as :func:`cap_on_twins` takes them: per draw its delay and the sets that held, less
    those that diverged on its twin in the cap's check (none without the check)."""
    return [(r["loop_delay_s"], set(r["held"]) - set(r.get("cap_twin_failed", ())))
            for _, _, r, _ in draws]


def cap_on_twins(env: Any, draws: list[tuple[int, Any, dict[str, Any], set[int]]],
                 actions: list[int], *, steps: int, shield_free: bool) -> int:
    """Check each grid set's loop-cap limit on the frictionless twin (``teacher_loop_cap_twin``);
    returns the env steps taken.

    ``draws``: per loop draw ``(seed, draw, its teacher row, the sets already held on its twin
    as twin candidates)``; the row's ``held`` are the sets that held on the draw. For each set,
    the draw its limit comes from (:func:`tuner.drl.loopcap.fit_loop_cap`: the longest loop it
    held on short of its first divergence; the longest loop of all when it never diverged) is
    the one its limit rests on. Unless the set was held there on the twin already, it is held
    for ``steps`` windows on that draw's twin (:func:`probe`); when it diverges, it is added to
    the row's ``cap_twin_failed``, and the set counts as diverged on that loop (its limit drops
    to the next loop it held on, unchecked). Every probe is listed in the row's
    ``cap_twin_probed``. Why: the draws' dry friction damps a loop, and the frictionless
    evaluation plant has none: drl-loop-cap-150-only's sets allowed at 100 ms held on every
    taught loop, with friction, and left 2 mm in 33 of 100 runs on the nominal plant
    (README, "Longer taught loops").
    """
    if not draws:
        return 0
    cap = fit_loop_cap(cap_evidence(draws), sets=len(actions))
    used = 0
    for i, limit in enumerate(cap.limits_s):
        if limit is not None and limit < 0:
            continue  # never allowed on a loop: nothing to check
        at = cap.unknown_s if limit is None else limit
        s, draw, row, on_twin = next(x for x in draws
                                     if x[2]["loop_delay_s"] == at and i in x[2]["held"])
        if i in on_twin:
            continue
        ok, _, n = probe(env, twin(draw), actions[i], seed=s, steps=steps, shield_free=shield_free)
        used += n
        row.setdefault("cap_twin_probed", []).append(i)
        if not ok:
            row.setdefault("cap_twin_failed", []).append(i)
    return used


def teach(agent: DqnAgent, env: Any, *, seed: int, progress: Any = None) -> dict[str, Any]:
    """Probe, demonstrate and pre-train (the module docstring) for ``agent.config``; sets and
    returns ``agent.teacher``: per draw its topology, the best set and its error, and the env
    steps and gradient steps the teacher took. ``progress`` (a tqdm bar or ``None``) is advanced
    by env steps."""
    cfg = agent.config
    actions = grid_set_actions(cfg.actions)
    if not actions:
        raise ValueError(f"the teacher needs grid set actions; DrlConfig.actions = {cfg.actions!r}")
    turns = roll_ins(cfg)
    episodes = demonstrations_per_draw(cfg)
    starts = perturbed_starts(agent.seed, cfg, len(actions))
    agent.demos = ReplayBuffer(max(1, cfg.teacher_draws * cfg.steps * episodes), window=cfg.window,
                               n_features=cfg.n_features, n_actions=cfg.n_actions)
    table = ACTION_SETS[cfg.actions]
    rows, taught, env_steps = [], [], 0
    # teacher_loop_cap: per loop draw (seed, draw, row with its delay and held sets, the sets
    # held on its twin as candidates), as cap_on_twins and cap_evidence take them
    loops: list[tuple[int, Any, dict[str, Any], set[int]]] = []
    for s in teacher_draw_seeds(env, agent.seed, cfg):
        env.reset(seed=s)  # draws the episode's plant and link; no step is taken
        draw = env.last_draw
        if draw is None:
            raise ValueError("the teacher needs an env with a [train] table (env.last_draw is None)")
        ranked, used = ranked_sets(env, draw, actions, seed=s, steps=cfg.teacher_probe_steps,
                                   shield_free=cfg.teacher_shield_free)
        a, mm = (ranked[0][1], ranked[0][0]) if ranked else (None, math.inf)
        row = {"seed": s, "topology": draw.topology, "best": None, "best_mm": None,
               "demo_steps": 0}
        failed: list[int] = []  # candidates that diverged on the twin
        if cfg.teacher_twin_steps:  # robust labels (module docstring, 1.)
            row.update(plain_best=list(GRID[table[a][1]]) if ranked else None, twin_mm=None)
            pool = twin_candidates(ranked, cfg.teacher_twin_candidates,
                                   gentlest=cfg.teacher_twin_gentlest, actions=cfg.actions)
            a, mm, twin_mm, n = robust_set(env, draw, pool, seed=s, steps=cfg.teacher_twin_steps,
                                           candidates=len(pool),
                                           shield_free=cfg.teacher_shield_free, failed=failed)
            used += n
            if a is not None:
                row["twin_mm"] = twin_mm
        if cfg.teacher_loop_cap and draw.topology == "master":  # the cap's data (loopcap)
            held = sorted({table[x][1] for _, x in ranked} - {table[x][1] for x in failed})
            row.update(loop_delay_s=draw.loop_delay_s, held=held)
            on_twin = ({table[x][1] for _, x in pool} - {table[x][1] for x in failed}
                       if cfg.teacher_twin_steps else set())  # the twin candidates that held
            loops.append((s, draw, row, on_twin))
        env_steps += used
        n = 0  # no survivor: no demonstration on this draw
        if a is not None:
            n = demonstrate(agent, env, a, seed=s, draw=draw)
            row.update(best=list(GRID[table[a][1]]), best_mm=mm, demo_steps=n)
            if cfg.teacher_random_roll_ins:  # perturbed starts (module docstring, 2.)
                row["perturbed"] = []
                others = [x for x in actions if x != a]
                for k, j in next(starts):
                    other = others[j]
                    m = demonstrate(agent, env, a, seed=s, draw=draw, roll_in=k,
                                    roll_in_action=other)
                    row["perturbed"].append([k, list(GRID[table[other][1]]), m])
                    n += m
            env_steps += n
            taught.append((s, draw, a))
        rows.append(row)
        if progress is not None:
            progress.update(used + n)
    if cfg.teacher_loop_cap:  # before the DAgger roll-ins, which then act under it
        if not loops:
            raise ValueError("DrlConfig.teacher_loop_cap: none of the teacher's "
                             f"{cfg.teacher_draws} draws is a loop draw; the [train] table's "
                             "topologies must include \"master\"")
        if cfg.teacher_loop_cap_twin:
            n = cap_on_twins(env, loops, actions, steps=cfg.teacher_twin_steps,
                             shield_free=cfg.teacher_shield_free)
            env_steps += n
            if progress is not None:
                progress.update(n)
        agent.loop_cap = fit_loop_cap(cap_evidence(loops), sets=len(actions))
        if cfg.teacher_loop_cap_in_force:
            agent.loop_cap = replace(agent.loop_cap, in_force=True)
    losses = agent.pretrain(cfg.pretrain_steps) if len(agent.demos) else []
    dagger = []
    for _ in range(cfg.teacher_dagger_rounds if taught else 0):  # DAgger (module docstring, 4.)
        used = 0
        for s, draw, a in taught:
            for k in turns:
                n = demonstrate(agent, env, a, seed=s, draw=draw, roll_in=k,
                                horizon=cfg.teacher_dagger_horizon)
                used += n
                if progress is not None:
                    progress.update(n)
        env_steps += used
        losses += agent.pretrain(cfg.pretrain_steps)
        dagger.append({"env_steps": used, "demonstrations": len(agent.demos)})
    agent.teacher = {"draws": rows, "env_steps": env_steps, "demonstrations": len(agent.demos),
                     "pretrain_steps": len(losses),
                     "pretrain_loss_last": float(np.mean(losses[-50:])) if losses else None}
    if cfg.teacher_dagger_rounds:
        agent.teacher["dagger"] = dagger
    return agent.teacher
