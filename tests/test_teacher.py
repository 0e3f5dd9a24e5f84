"""The DQN's teacher (tuner/drl/teacher.py, DQfD) and the env's reset options it relies on."""

from __future__ import annotations

import hashlib
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from cathlab.scenario import load_scenario, resolve_scenario
from cathlab.scenario.train import Draw
from cathlab.training import from_scenario, make_env, train
from tuner.actions import ACTION_SETS, GRID
from tuner.drl import DrlConfig
from tuner.drl.agent import DqnAgent, margin_loss
from tuner.drl.config import PRESETS
from tuner.drl.policy import load_policy, save_policy
from tuner.drl.replay import ReplayBuffer
from tuner.drl.spec import EnvSpec
from tuner.drl.teacher import (
    best_set,
    demonstrate,
    grid_set_actions,
    max_env_steps,
    perturbed_starts,
    probe,
    ranked_sets,
    robust_set,
    teach,
    teacher_draw_seeds,
    teacher_seeds,
    twin,
    twin_candidates,
)

#: The adaptive agent's network made small, a 4-step episode with one zero turn, a tiny teacher.
TINY = dict(lstm_hidden=8, dense_units=(8, 8, 8), steps=4, zero_first=1, batch_size=8,
            learning_starts=8, replay_capacity=64, teacher_draws=1, teacher_probe_steps=1,
            pretrain_steps=5, demo_batch=2)


def _adaptive(**kw):
    cfg, env_kw = from_scenario(load_scenario(resolve_scenario("adaptive")), PRESETS["adaptive"])
    return replace(cfg, **kw), env_kw


def _taught(**kw):
    """Teach a tiny agent (seed 4, one draw) with ``TINY`` plus ``kw``; then reset the env to
    that draw. Returns ``(cfg, env, agent, info, row, draw)``."""
    cfg, env_kw = _adaptive(**{**TINY, **kw})
    env = make_env(cfg, env_kw)
    agent = DqnAgent(cfg, EnvSpec.from_env(env), seed=4)
    info = teach(agent, env, seed=4)
    (row,) = info["draws"]
    env.reset(seed=row["seed"])
    return cfg, env, agent, info, row, env.last_draw


def _weights(agent) -> str:
    return hashlib.sha256(b"".join(v.numpy().tobytes()
                                   for v in agent.online.state_dict().values())).hexdigest()


# -- the env's reset options -------------------------------------------------------------------
def test_reset_with_a_draw_option_replays_that_draws_plant_and_link():
    cfg, kw = _adaptive(steps=3, zero_first=1)
    env = make_env(cfg, kw)
    env.reset(seed=11)
    d = env.last_draw
    env.reset(seed=12)
    assert env.last_draw != d  # another seed draws other conditions
    other = (env.stack.scenario.plant, env.stack.scenario.network)
    env.reset(seed=12, options={"draw": d})
    assert env.last_draw == d
    replayed = (env.stack.scenario.plant, env.stack.scenario.network)
    env.reset(seed=11)
    assert replayed == (env.stack.scenario.plant, env.stack.scenario.network) != other


def test_reset_with_zero_first_option_tracks_at_once_in_that_episode_only():
    cfg, kw = _adaptive(steps=3, zero_first=2)
    env = make_env(cfg, kw)
    env.reset(seed=5)
    assert env.step(0)[4]["setpoint_mm"] == 0.0
    env.reset(seed=5, options={"zero_first": 0})
    assert env.step(0)[4]["setpoint_mm"] != 0.0
    env.reset(seed=5)
    assert env.step(0)[4]["setpoint_mm"] == 0.0 and env.zero_first == 2


@pytest.mark.parametrize("options, match", [
    ({"seed": 1}, r"reset options \['seed'\]: expected some of \['draw', 'zero_first'\]"),
    ({"draw": {"mass": 1.0}}, "reset option draw = .*expected a cathlab.scenario.train.Draw"),
    ({"zero_first": -1}, r"zero_first = -1: expected an integer >= 0"),
    ([("draw", 1)], "expected a dict or None"),
])
def test_reset_options_reject_bad_values_in_one_line(options, match):
    """A refused reset changes nothing: the episode under way goes on."""
    cfg, kw = _adaptive(steps=3, zero_first=1)
    env = make_env(cfg, kw)
    env.reset(seed=0)
    first = env.step(0)[4]["setpoint_mm"]
    with pytest.raises(ValueError, match=match):
        env.reset(seed=1, options=options)
    assert first == 0.0 and env.step(0)[4]["setpoint_mm"] != 0.0  # turn 2 of seed 0's episode
    env.reset()  # the next episode is the one it would have been: the RNG was not reseeded
    same = make_env(cfg, kw)
    same.reset(seed=0)
    same.reset()
    assert env.last_draw == same.last_draw


def test_a_draw_option_needs_a_train_table():
    cfg, kw = _adaptive(steps=3, zero_first=1)
    env = make_env(cfg, kw)
    env.reset(seed=0)
    d = env.last_draw
    assert isinstance(d, Draw)
    with pytest.raises(ValueError, match=r"no \[train\] table"):
        make_env(cfg, {**kw, "randomize": False}).reset(seed=0, options={"draw": d})


# -- the margin loss and pre-training ------------------------------------------------------------
def test_margin_loss_is_zero_only_once_the_demonstrated_action_leads_by_the_margin():
    q = torch.tensor([[1.0, 0.0, 0.2], [1.0, 0.5, 0.0]])
    assert float(margin_loss(q, torch.tensor([0, 0]), 0.5)) == 0.0  # leads by >= 0.5 on both
    assert float(margin_loss(q, torch.tensor([0, 0]), 0.8)) == pytest.approx(0.15)  # row 1: 0.3
    assert float(margin_loss(q, torch.tensor([2, 1]), 0.5)) == pytest.approx((1.3 + 1.0) / 2)


def _spec(actions="grid", features="adaptive"):
    return EnvSpec(1.0, (0.05, 10.0), 1.25, 0.1, 0.005, 0.005, 0.05, 0.8, 2.0, -250.0,
                   features=features, actions=actions, reward_kind="log")


@pytest.mark.parametrize("weight, learns", [(1.0, True), (0.0, False)])
def test_pretraining_makes_the_demonstrated_action_greedy_in_each_context(weight, learns):
    """Two contexts (the first feature +1 or -1) demonstrated with different grid sets, every
    reward 0 so TD alone prefers nothing: the margin term makes each context's set greedy, and
    without it (weight 0) the choice does not follow the context."""
    cfg = DrlConfig(features="adaptive", actions="grid", reward="log", gain_bounds=(0.05, 10.0),
                    window=2, lstm_hidden=16, dense_units=(16, 16, 16), batch_size=16,
                    demo_batch=16, demo_weight=weight, learning_rate=3e-3, target_sync_every=50)
    agent = DqnAgent(cfg, _spec(), seed=0)
    agent.demos = ReplayBuffer(64, window=2, n_features=cfg.n_features, n_actions=cfg.n_actions)
    sets = grid_set_actions("grid")
    want = {+1.0: sets[3], -1.0: sets[40]}
    rng = np.random.default_rng(0)
    states = {}
    for sign, action in want.items():
        for _ in range(20):
            s = rng.normal(0, 0.1, (2, cfg.n_features)).astype(np.float32)
            s[:, 0] = sign
            states[sign] = s
            agent.add_demonstration(s, action, 0.0, s, False, np.ones(cfg.n_actions, bool))
    agent.end_demonstration()
    assert len(agent.demos) == 40 and agent.steps == 0
    agent.pretrain(150)
    assert agent.updates == 150 and agent.steps == 0
    mask = np.ones(cfg.n_actions, bool)
    got = {sign: agent.greedy(s, mask) for sign, s in states.items()}
    assert (got == want) is learns, got


def test_pretrain_without_demonstrations_says_so():
    cfg = DrlConfig(features="adaptive", actions="grid", reward="log", gain_bounds=(0.05, 10.0))
    agent = DqnAgent(cfg, _spec(), seed=0)
    with pytest.raises(RuntimeError, match="run the teacher first"):
        agent.pretrain(1)
    with pytest.raises(RuntimeError, match="make a demo buffer"):
        agent.add_demonstration(np.zeros((4, 15)), 0, 0.0, np.zeros((4, 15)), False,
                                np.ones(cfg.n_actions, bool))


# -- the teacher on the real env ----------------------------------------------------------------
def test_the_teacher_demonstrates_the_best_held_set_and_counts_its_env_steps():
    cfg, env, agent, info, row, draw = _taught()
    # the same probes, one by one: the teacher's pick is the least error of the survivors
    assert draw.topology == row["topology"]
    table = ACTION_SETS["grid"]
    probes = {a: probe(env, draw, a, seed=row["seed"], steps=1) for a in grid_set_actions("grid")}
    ok = {a: mm for a, (alive, mm, _) in probes.items() if alive}
    best = min(ok, key=ok.get)
    assert row["best"] == list(GRID[table[best][1]]) and row["best_mm"] == ok[best]
    assert best_set(env, draw, grid_set_actions("grid"), seed=row["seed"], steps=1)[0] == best
    # every demonstration commands that set; the agent itself has taken no step
    n = len(agent.demos)
    assert n == row["demo_steps"] > 0 and set(agent.demos.actions[:n].tolist()) == {best}
    assert info["env_steps"] == sum(p[2] for p in probes.values()) + row["demo_steps"]
    assert agent.steps == 0 and agent.updates == info["pretrain_steps"] == cfg.pretrain_steps


@pytest.mark.parametrize("roll_in", [0, 1, 2])
def test_a_dagger_roll_in_demonstrates_the_teachers_set_from_the_state_the_policy_reached(roll_in):
    """The first ``roll_in`` turns are the policy's own (greedy, not stored); the demonstrations
    start from the state those turns left, and every one commands the teacher's set."""
    cfg, kw = _adaptive(**TINY)
    env = make_env(cfg, kw)
    agent = DqnAgent(cfg, EnvSpec.from_env(env), seed=4)
    agent.demos = ReplayBuffer(cfg.steps, window=cfg.window, n_features=cfg.n_features,
                               n_actions=cfg.n_actions)
    env.reset(seed=21)
    draw = env.last_draw

    def replay(actions):  # the stack after taking ``actions`` from the episode's reset
        obs, info = env.reset(seed=21, options={"draw": draw})
        state = agent.new_state()
        state.begin(obs, info["gains"])
        for a in actions:
            obs = env.step(a)[0]
            state.observe(a, obs)
        return state

    own = []  # the policy's greedy turns
    for _ in range(roll_in):
        st = replay(own)
        own.append(agent.greedy(st.stack(), st.mask()))
    teacher = next(a for a in grid_set_actions("grid") if a not in own[:1])  # not its own pick
    n = demonstrate(agent, env, teacher, seed=21, draw=draw, roll_in=roll_in)
    assert n == cfg.steps and len(agent.demos) == cfg.steps - roll_in  # (no early end here)
    assert set(agent.demos.actions[:len(agent.demos)].tolist()) == {teacher}
    assert np.array_equal(agent.demos.states[0], replay(own).stack())
    if roll_in:  # not the state a demonstration from the first turn would start at
        assert not np.array_equal(agent.demos.states[0], replay([]).stack())


def test_teaching_with_dagger_adds_the_roll_in_demonstrations_and_counts_their_steps():
    cfg, env, agent, info, row, draw = _taught(teacher_dagger_rounds=1, teacher_dagger_switch=2)
    (rnd,) = info["dagger"]
    probes = sum(probe(env, draw, a, seed=row["seed"], steps=1)[2]
                 for a in grid_set_actions("grid"))
    assert info["env_steps"] == probes + row["demo_steps"] + rnd["env_steps"]
    assert rnd["env_steps"] == 2 * cfg.steps  # roll-ins of 1 and 2 turns, whole episodes
    assert len(agent.demos) == rnd["demonstrations"] == row["demo_steps"] + (cfg.steps - 1) + (
        cfg.steps - 2)
    best = grid_set_actions("grid")[[GRID[ACTION_SETS["grid"][a][1]] for a in
                                     grid_set_actions("grid")].index(tuple(row["best"]))]
    assert set(agent.demos.actions[:len(agent.demos)].tolist()) == {best}
    assert agent.steps == 0 and agent.updates == info["pretrain_steps"] == 2 * cfg.pretrain_steps
    plain = DqnAgent(replace(cfg, teacher_dagger_rounds=0), EnvSpec.from_env(env), seed=4)
    assert "dagger" not in teach(plain, env, seed=4)  # the record of the plain teacher is as it was


def test_a_dagger_horizon_ends_each_roll_in_demonstration_that_many_turns_after_the_switch():
    """``horizon = h``: the roll-in's k turns, then h demonstrated turns, and the episode stops;
    those h demonstrations are the first h of the whole-episode one from the same roll-in."""
    cfg, kw = _adaptive(**{**TINY, "steps": 6})
    env = make_env(cfg, kw)
    agent = DqnAgent(cfg, EnvSpec.from_env(env), seed=4)
    env.reset(seed=21)
    draw = env.last_draw
    teacher = grid_set_actions("grid")[5]

    def demos(horizon):
        agent.demos = ReplayBuffer(cfg.steps, window=cfg.window, n_features=cfg.n_features,
                                   n_actions=cfg.n_actions)
        n = demonstrate(agent, env, teacher, seed=21, draw=draw, roll_in=2, horizon=horizon)
        return n, agent.demos.states[:len(agent.demos)].copy(), agent.demos.rewards[:len(agent.demos)].copy()

    n_all, states_all, _ = demos(0)
    n_two, states_two, rewards_two = demos(2)
    assert (n_all, len(states_all)) == (6, 4) and (n_two, len(states_two)) == (4, 2)
    assert np.array_equal(states_two, states_all[:2])
    assert np.all(np.isfinite(rewards_two))
    assert demos(10)[0] == 6  # a horizon past the episode's end: the whole episode


def test_teaching_with_a_dagger_horizon_counts_only_the_turns_it_takes():
    cfg, env, agent, info, row, draw = _taught(steps=6, teacher_dagger_rounds=1,
                                               teacher_dagger_switch=3, teacher_dagger_horizon=2)
    (rnd,) = info["dagger"]
    assert rnd["env_steps"] == (1 + 2) + (2 + 2) + (3 + 2)  # roll-ins of 1, 2 and 3 turns
    assert len(agent.demos) == rnd["demonstrations"] == row["demo_steps"] + 3 * 2
    assert max_env_steps(cfg) - max_env_steps(replace(cfg, teacher_dagger_rounds=0)) == 12


def test_robust_labels_are_the_best_sets_that_also_hold_on_the_frictionless_twin():
    """The label is, of the draw's best candidates, the least worse-of-draw-and-twin error,
    the twin being the draw without friction; the twin probes are counted."""
    cfg, env, agent, info, row, draw = _taught(teacher_twin_steps=3, teacher_twin_candidates=4)
    assert draw.frictionloss_n > 0.01 and twin(draw).frictionloss_n == 0.0
    table = ACTION_SETS["grid"]
    ranked, used = ranked_sets(env, draw, grid_set_actions("grid"), seed=row["seed"], steps=1)
    held = {a: probe(env, replace(draw, frictionloss_n=0.0), a, seed=row["seed"], steps=3)
            for _, a in ranked[:4]}
    on_draw = {a: probe(env, draw, a, seed=row["seed"], steps=3)[1] for a in held}
    assert any(abs(held[a][1] - on_draw[a]) > 1e-6 for a in held)  # friction shows in 3 windows
    score = {a: max(mm, held[a][1]) if held[a][0] else float("inf") for mm, a in ranked[:4]}
    label = min(score, key=score.get)  # (ties: the first; min keeps the first)
    assert row["best"] == list(GRID[table[label][1]]) and row["twin_mm"] == held[label][1]
    assert row["plain_best"] == list(GRID[table[ranked[0][1]][1]])
    assert row["best_mm"] == dict((a, mm) for mm, a in ranked)[label]
    assert robust_set(env, draw, ranked, seed=row["seed"], steps=3, candidates=4)[0] == label
    assert info["env_steps"] == used + sum(h[2] for h in held.values()) + row["demo_steps"]
    plain = teach(DqnAgent(replace(cfg, teacher_twin_steps=0), EnvSpec.from_env(env), seed=4),
                  env, seed=4)
    assert plain["draws"][0]["best"] == row["plain_best"] and "twin_mm" not in plain["draws"][0]


def test_a_label_that_diverges_on_the_twin_is_never_chosen():
    """A candidate ranked first on the draw but unstable on the twin loses to one that holds,
    and a draw whose candidates all diverge on the twin has no label."""
    cfg, kw = _adaptive(**TINY)
    env = make_env(cfg, kw)
    env.reset(seed=21)
    draw = env.last_draw
    acts = grid_set_actions("grid")
    held = {a: probe(env, twin(draw), a, seed=21, steps=8) for a in acts}
    dead = [a for a in acts if not held[a][0]]
    alive = [a for a in acts if held[a][0]]
    assert dead and alive, "this draw needs sets that diverge and sets that hold in 8 windows"
    ranked = [(0.0, dead[0]), (1.0, alive[0])]  # the diverging set ranked first on the draw
    a, mm, twin_mm, used = robust_set(env, draw, ranked, seed=21, steps=8, candidates=2)
    assert (a, mm, twin_mm) == (alive[0], 1.0, held[alive[0]][1])
    assert used == held[dead[0]][2] + held[alive[0]][2]
    assert robust_set(env, draw, ranked[:1], seed=21, steps=8, candidates=2)[0] is None
    failed: list[int] = []  # the candidates that diverged on the twin, when asked for
    robust_set(env, draw, ranked, seed=21, steps=8, candidates=2, failed=failed)
    assert failed == [dead[0]]
    assert robust_set(env, draw, ranked, seed=21, steps=8, candidates=1)[0] is None


def test_a_gentlest_candidate_gives_the_label_a_set_of_the_least_gains_to_fall_back_to():
    """With one twin candidate and ``teacher_twin_gentlest``, the candidate is the gentlest
    surviving set of the draw (the least kp, then kd, then ki), not the best ranked one, and the
    label is it when it holds on the twin; its twin probe is counted."""
    cfg, env, agent, info, row, draw = _taught(teacher_twin_steps=2, teacher_twin_candidates=1,
                                               teacher_twin_gentlest=True)
    table = ACTION_SETS["grid"]
    ranked, used = ranked_sets(env, draw, grid_set_actions("grid"), seed=row["seed"], steps=1)
    gains = {a: GRID[table[a][1]] for _, a in ranked}
    gentlest = min(ranked, key=lambda r: (gains[r[1]][0], gains[r[1]][2], gains[r[1]][1]))
    assert gains[ranked[0][1]] != gains[gentlest[1]]  # the best ranked set is not the gentlest
    assert twin_candidates(ranked, 1, gentlest=True) == [gentlest]
    label, mm, twin_mm, n = robust_set(env, draw, [gentlest], seed=row["seed"], steps=2,
                                       candidates=1)
    assert label == gentlest[1] and row["best"] == list(gains[label])
    assert row["plain_best"] == list(gains[ranked[0][1]]) and row["twin_mm"] == twin_mm
    assert info["env_steps"] == used + n + row["demo_steps"]


def test_stratified_teacher_draws_take_that_many_loops_in_stream_order():
    """``teacher_loop_draws`` = 2 of 3: the first two loop draws and the first slave-side one of
    the teacher's stream, in stream order; the draws taught are those; 0 is the stream as is."""
    cfg, kw = _adaptive(**{**TINY, "teacher_draws": 3, "teacher_loop_draws": 2})
    env = make_env(cfg, kw)
    stream = teacher_seeds(4, 40)
    topology = {}
    for s in stream:
        env.reset(seed=s)
        topology[s] = env.last_draw.topology
    loops = [s for s in stream if topology[s] == "master"][:2]
    slave = [s for s in stream if topology[s] == "slave"][:1]
    expected = [s for s in stream if s in loops + slave]
    assert expected != stream[:3]  # this seed's first three draws are not two loops and one
    assert teacher_draw_seeds(env, 4, cfg) == expected
    info = teach(DqnAgent(cfg, EnvSpec.from_env(env), seed=4), env, seed=4)
    assert [r["seed"] for r in info["draws"]] == expected
    assert [r["topology"] for r in info["draws"]] == [topology[s] for s in expected]
    assert teacher_draw_seeds(env, 4, replace(cfg, teacher_loop_draws=0)) == stream[:3]


def test_stratified_teacher_draws_say_when_the_train_table_cannot_give_them():
    cfg, kw = _adaptive(**{**TINY, "teacher_draws": 2, "teacher_loop_draws": 1})
    scenario = kw["scenario"]
    env = make_env(cfg, {**kw, "scenario": replace(
        scenario, train=replace(scenario.train, topologies=("slave",)))})
    with pytest.raises(ValueError, match=r"teacher_loop_draws = 1: the env's \[train\] table "
                       r"drew 1 too few loop draws and 0 too few slave-side ones in 100 draws"):
        teacher_draw_seeds(env, 4, cfg)


def _held(env, draw, action, *, seed, steps, zero_first):
    """Hold ``action`` by hand: per window ``(final error, shield trips so far)``."""
    env.reset(seed=seed, options={"draw": draw, "zero_first": zero_first})
    out = []
    for _ in range(steps):
        _, _, terminated, _, info = env.step(action)
        out.append((info["final_error_mm"], info["shield_trips"]))
        assert not terminated
    return out


def test_a_shield_free_probe_starts_quiet_and_fails_where_the_shield_trips():
    """On an 80 ms loop draw's twin (a training draw), the set (0.8, 1.5, 3) survives a plain
    probe only because the shield trips and caps it; the shield-free probe calls that diverged.
    A set that holds without a trip is scored on the windows after its zero turn."""
    seed = 219121268  # a teacher draw of adaptive-robust seed 4, probed with its own seed
    cfg, kw = _adaptive(**TINY)
    env = make_env(cfg, kw)
    env.reset(seed=seed)
    draw = twin(env.last_draw)
    assert draw.topology == "master" and draw.loop_delay_s > 0.07
    acts = {tuple(GRID[ACTION_SETS["grid"][a][1]]): a for a in grid_set_actions("grid")}
    hot, calm = acts[(0.8, 1.5, 3.0)], acts[(0.2, 0.3, 0.2)]
    by_hand = _held(env, draw, hot, seed=seed, steps=3, zero_first=0)
    assert by_hand[-1][1] >= 1  # the shield tripped and the loop survived on backed-off gains
    assert probe(env, draw, hot, seed=seed, steps=3) == (True, np.mean([e for e, _ in by_hand]), 3)
    ok, mm, used = probe(env, draw, hot, seed=seed, steps=3, shield_free=True)
    assert (ok, mm) == (False, float("inf")) and 1 <= used <= 4
    quiet = _held(env, draw, calm, seed=seed, steps=4, zero_first=1)
    assert quiet[-1][1] == 0 and quiet[0][0] < 1e-3  # no trip; the zero turn holds still
    assert probe(env, draw, calm, seed=seed, steps=3, shield_free=True) == (
        True, np.mean([e for e, _ in quiet[1:]]), 4)


def test_shield_free_labels_come_from_shield_free_probes_and_count_their_zero_turns():
    cfg, env, agent, info, row, draw = _taught(teacher_shield_free=True, teacher_twin_steps=2,
                                               teacher_twin_candidates=3)
    acts = grid_set_actions("grid")
    ranked, used = ranked_sets(env, draw, acts, seed=row["seed"], steps=1, shield_free=True)
    label, mm, twin_mm, n = robust_set(env, draw, ranked, seed=row["seed"], steps=2, candidates=3,
                                       shield_free=True)
    assert row["best"] == list(GRID[ACTION_SETS["grid"][label][1]]) and row["twin_mm"] == twin_mm
    assert info["env_steps"] == used + n + row["demo_steps"]
    assert len(ranked) == len(acts) and used == 2 * len(acts)  # each probe's zero turn counts
    plain = ranked_sets(env, draw, acts, seed=row["seed"], steps=1)
    assert plain != (ranked, used)


def test_perturbed_starts_demonstrate_the_label_from_gains_it_never_shows():
    """Each perturbed start holds another grid set for its first k turns (not stored), then
    demonstrates the label from the state that left; its steps are counted with the teacher's."""
    cfg, env, agent, info, row, draw = _taught(teacher_random_roll_ins=2)
    table, acts = ACTION_SETS["grid"], grid_set_actions("grid")
    action_of = {tuple(GRID[table[a][1]]): a for a in acts}
    label = action_of[tuple(row["best"])]
    assert [p[0] for p in row["perturbed"]] == [k for k, _ in
                                                 next(perturbed_starts(4, cfg, len(acts)))]
    probes = sum(probe(env, draw, a, seed=row["seed"], steps=1)[2] for a in acts)
    assert info["env_steps"] == probes + row["demo_steps"] + sum(p[2] for p in row["perturbed"])
    n = len(agent.demos)
    assert n == row["demo_steps"] + sum(cfg.steps - k for k, _, _ in row["perturbed"])
    assert set(agent.demos.actions[:n].tolist()) == {label}  # only the label is demonstrated
    start = row["demo_steps"]
    for k, gains, m in row["perturbed"]:
        other = action_of[tuple(gains)]
        assert other != label and 1 <= k <= cfg.zero_first + 1 and m == cfg.steps
        obs, i0 = env.reset(seed=row["seed"], options={"draw": draw})
        state = agent.new_state()
        state.begin(obs, i0["gains"])
        for _ in range(k):
            state.observe(other, env.step(other)[0])
        assert np.array_equal(agent.demos.states[start], state.stack())  # where the set left it
        start += cfg.steps - k
    plain = DqnAgent(replace(cfg, teacher_random_roll_ins=0), EnvSpec.from_env(env), seed=4)
    assert "perturbed" not in teach(plain, env, seed=4)["draws"][0]


def test_training_with_a_teacher_keeps_its_steps_apart_and_records_them(tmp_path):
    """The env-step budget is the agent's own; the teacher's steps are recorded with the policy;
    the same seed gives the same weights; a given agent (fine-tuning) is not taught again."""
    cfg, kw = _adaptive(**TINY, env_steps=6, episodes=100)
    a1, m1 = train(cfg, kw, seed=2, progress=False)
    a2, _ = train(cfg, kw, seed=2, progress=False)
    assert a1.steps == m1[-1]["env_steps"] == 6
    assert a1.teacher["env_steps"] > 6 and len(a1.teacher["draws"]) == 1
    assert _weights(a1) == _weights(a2)
    path = save_policy(a1, tmp_path / "t.pt")
    assert load_policy(path).metadata["teacher"] == a1.teacher
    a3, _ = train(replace(cfg, env_steps=2), kw, seed=2, progress=False,
                  agent=load_policy(path).to_agent(seed=2))
    assert a3.teacher is None and a3.demos is None and a3.steps == cfg.epsilon_decay_steps + 2


def test_training_without_a_teacher_records_none(tmp_path):
    cfg, kw = _adaptive(**{**TINY, "teacher_draws": 0}, env_steps=4, episodes=100)
    agent, _ = train(cfg, kw, seed=2, progress=False)
    assert agent.teacher is None and agent.demos is None
    assert load_policy(save_policy(agent, tmp_path / "n.pt")).metadata["teacher"] is None


@pytest.mark.parametrize("kw, match", [
    ({"teacher_draws": 2}, r"teacher_draws = 2 with actions = 'paper'.*expected actions='grid'"),
    ({"demo_batch": 33}, r"demo_batch = 33: expected an integer \[1, 32\]"),
    ({"demo_margin": 0.0}, r"demo_margin = 0.0: expected a margin > 0"),
    ({"demo_weight": -1.0}, r"demo_weight = -1.0: expected a weight >= 0"),
    ({"teacher_probe_steps": 0}, r"teacher_probe_steps = 0: expected an integer >= 1"),
    ({"teacher_dagger_rounds": -1}, r"teacher_dagger_rounds = -1: expected an integer >= 0"),
    ({"teacher_dagger_switch": 0}, r"teacher_dagger_switch = 0: expected an integer >= 1"),
    ({"teacher_dagger_horizon": -1}, r"teacher_dagger_horizon = -1: expected an integer >= 0"),
    ({"teacher_twin_steps": -1}, r"teacher_twin_steps = -1: expected an integer >= 0"),
    ({"teacher_twin_candidates": 0}, r"teacher_twin_candidates = 0: expected an integer >= 1"),
    ({"teacher_shield_free": 1}, r"teacher_shield_free = 1: expected a bool"),
    ({"teacher_twin_gentlest": 1}, r"teacher_twin_gentlest = 1: expected a bool"),
    ({"teacher_draws": 3, "teacher_loop_draws": 4},
     r"teacher_loop_draws = 4: expected an integer \[0, 3\]"),
    ({"teacher_random_roll_ins": -1}, r"teacher_random_roll_ins = -1: expected an integer \[0, 100\]"),
])
def test_teacher_settings_are_validated(kw, match):
    with pytest.raises(ValueError, match=match):
        DrlConfig(**kw)


@pytest.mark.parametrize("preset", ["adaptive-teacher", "adaptive-dagger", "adaptive-robust",
                                    "adaptive-shield-free", "adaptive-perturbed",
                                    "adaptive-shield-free-32", "adaptive-shield-free-dagger",
                                    "adaptive-loop-flag", "adaptive-tracking-dagger",
                                    "adaptive-loop-flag-23", "adaptive-gentlest",
                                    "adaptive-loop-stratified", "adaptive-loop-cap",
                                    "adaptive-loop-cap-twin", "adaptive-loop-cap-in-force"])
def test_the_teacher_preset_budgets_add_to_at_most_20000_env_steps(preset):
    c, _ = from_scenario(load_scenario(resolve_scenario("adaptive")), PRESETS[preset])
    # per draw, at most: the plain demonstration, the perturbed starts, DAgger's roll-ins (each
    # a whole episode, or its k turns and the horizon's)
    turns = [min(c.steps, k + c.teacher_dagger_horizon) if c.teacher_dagger_horizon else c.steps
             for k in range(1, c.teacher_dagger_switch + 1)]
    episodes = 1 + c.teacher_random_roll_ins
    quiet = int(c.teacher_shield_free)  # each probe's zero turn
    twin_probes = c.teacher_twin_candidates * (c.teacher_twin_steps + quiet) * bool(c.teacher_twin_steps)
    teacher_max = c.teacher_draws * (len(grid_set_actions(c.actions)) * (c.teacher_probe_steps + quiet)
                                     + twin_probes + episodes * c.steps
                                     + c.teacher_dagger_rounds * sum(turns))
    # the cap's twin check: at most one probe per grid set, once (not per draw)
    teacher_max += c.teacher_loop_cap_twin * len(grid_set_actions(c.actions)) * (
        c.teacher_twin_steps + quiet)
    assert c.env_steps + teacher_max <= 20_000 and teacher_max == max_env_steps(c)


def test_teacher_bench_quick_prints_its_ratio():
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, str(root / "bench" / "teacher.py"), "--quick"],
                         check=True, capture_output=True, text=True, cwd=root, timeout=600).stdout
    m = re.search(r"ratio teacher / env steps: ([0-9.]+)", out)
    assert m and float(m.group(1)) > 0, out
    assert re.search(r"1 draw\(s\), \d+ env steps, 20 pre-training steps x 1 \(0 DAgger", out), out
    bad = subprocess.run([sys.executable, str(root / "bench" / "teacher.py"), "--draws", "0"],
                         capture_output=True, text=True, cwd=root, timeout=60)
    assert bad.returncode == 2 and "--draws 0: expected an integer >= 1" in bad.stderr
    assert "Traceback" not in bad.stderr
    bad = subprocess.run([sys.executable, str(root / "bench" / "teacher.py"), "--dagger-rounds", "-1"],
                         capture_output=True, text=True, cwd=root, timeout=60)
    assert bad.returncode == 2 and "--dagger-rounds -1: expected an integer >= 0" in bad.stderr
    bad = subprocess.run([sys.executable, str(root / "bench" / "teacher.py"), "--twin-steps", "-2"],
                         capture_output=True, text=True, cwd=root, timeout=60)
    assert bad.returncode == 2 and "--twin-steps -2: expected an integer >= 0" in bad.stderr
