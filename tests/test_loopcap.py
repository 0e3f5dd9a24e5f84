"""The loop-delay cap on the DQN's actions (tuner/drl/loopcap.py): its fit, its mask, and that the
teacher fits it, the policy file keeps it and the deployed tuner acts under it."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from test_teacher import TINY, _adaptive

from cathlab.training import make_env
from slave import GainBounds, Gains
from tuner.actions import ACTION_SETS, GRID, SET, GainRule
from tuner.base import TuningObservation
from tuner.drl import DrlConfig, DrlTuner
from tuner.drl.agent import DqnAgent
from tuner.drl.bounding import PolicyState
from tuner.drl.errors import PolicyError
from tuner.drl.loopcap import LoopCap, fit_loop_cap
from tuner.drl.policy import Policy, load_policy, save_policy
from tuner.drl.spec import EnvSpec
from tuner.drl.teacher import grid_set_actions, ranked_sets, robust_set, teach
from tuner.features import FEATURE_SETS

TABLE = ACTION_SETS["grid"]
SET_ACTION = {GRID[d]: a for a, (j, d) in enumerate(TABLE) if j == SET}
NAMES = FEATURE_SETS["adaptive-loop"]
LOOP, LATENCY = NAMES.index("loop"), NAMES.index("loop_latency")
RULE = GainRule(GainBounds(0.01, 10.0), 1.25, actions="grid")


def _cap(allowed: set[tuple[float, float, float]], limit_s: float = 0.05) -> LoopCap:
    """Sets in ``allowed`` up to ``limit_s``, no other set on any loop."""
    return LoopCap(tuple(limit_s if g in allowed else -1.0 for g in GRID), unknown_s=0.1)


def _window(latency_s: float, loop: bool = True) -> np.ndarray:
    o = np.zeros(len(NAMES), np.float32)
    o[LATENCY], o[LOOP] = latency_s / 0.1, float(loop)
    return o


# -- the fit -------------------------------------------------------------------------------------
def test_a_sets_limit_is_its_longest_hold_short_of_its_first_divergence():
    cap = fit_loop_cap([(0.03, {0, 1, 2}), (0.01, {0, 1, 2, 3}), (0.05, {0, 2}), (0.08, {0, 1})],
                       sets=5)
    # set 0 never diverged; 1 diverged at 50 ms (its hold at 80 ms, past that, does not count);
    # 2 held up to 50 ms and diverged at 80; 3 diverged at 30 ms; 4 on the shortest loop
    assert cap.limits_s == (None, 0.03, 0.05, 0.01, -1.0)
    assert cap.unknown_s == 0.08
    assert cap.allowed_sets(0.03).tolist() == [True, True, True, False, False]
    assert cap.allowed_sets(0.2).tolist() == [True, False, False, False, False]


def test_a_fit_needs_a_loop_draw():
    with pytest.raises(ValueError, match="at least one loop draw"):
        fit_loop_cap([])


@pytest.mark.parametrize("data, match", [
    ({"limits_s": [0.1] * 3, "unknown_s": 0.1}, r"has 3 entries: expected one per grid set \(48\)"),
    ({"limits_s": [math.nan] * 48, "unknown_s": 0.1}, r"limits_s\[0\] = nan: expected a finite"),
    ({"limits_s": [None] * 48, "unknown_s": -1}, r"unknown_s = -1: expected a finite delay >= 0"),
    ({"unknown_s": 0.1}, r"expected limits_s and unknown_s"),
    ({"limits_s": [True] + [None] * 47, "unknown_s": 0.1},
     r"limits_s\[0\] = True: expected a finite delay or None"),
    ({"limits_s": [None] * 48, "unknown_s": False}, r"unknown_s = False: expected a finite delay"),
])
def test_a_malformed_cap_is_refused_in_one_line(data, match):
    with pytest.raises(ValueError, match=match):
        LoopCap.from_dict(data)


# -- the mask ------------------------------------------------------------------------------------
def test_the_mask_allows_the_sets_under_the_limit_and_raises_only_under_an_allowed_set():
    cap = _cap({(0.8, 0.3, 0.8), (0.2, 0.05, 0.2)})
    lg = RULE.start(Gains(0.8, 0.3, 0.8))  # on the allowed set: no gain may rise past it
    m = cap.mask(RULE, lg, 0.04)
    sets = {GRID[d] for a, (j, d) in enumerate(TABLE) if j == SET and m[a]}
    assert sets == {(0.8, 0.3, 0.8), (0.2, 0.05, 0.2)}
    names = dict(zip(("keep", "kp+", "kp-", "ki+", "ki-", "kd+", "kd-"), m[:7], strict=True))
    assert names == {"keep": True, "kp+": False, "kp-": True, "ki+": False, "ki-": True,
                     "kd+": False, "kd-": True}
    below = cap.mask(RULE, RULE.start(Gains(0.5, 0.2, 0.5)), 0.04)
    assert below[:7].all()  # each raise stays under (0.8, 0.3, 0.8)
    beyond = cap.mask(RULE, lg, 0.06)  # past every limit: only keep and the steps down
    assert not beyond[7:].any() and beyond[:7].tolist() == [True, False, True, False, True,
                                                          False, True]


def test_in_force_gains_above_the_cap_must_jump_to_an_allowed_set():
    """``LoopCap.in_force``: from the start's (1.2, 1.0, 0.01), with only (0.2, 0.05, 3) allowed,
    neither keep nor any fine step stays (they all leave ki above 0.05); under that set every
    action that stays under it is allowed; with no set allowed, keep and the steps down are."""
    cap = replace(_cap({(0.2, 0.05, 3.0)}, limit_s=0.1), in_force=True)
    start = RULE.start(Gains(1.2, 1.0, 0.01))
    m = cap.mask(RULE, start, 0.1)
    assert not m[:7].any() and {GRID[d] for a, (j, d) in enumerate(TABLE)
                                if j == SET and m[a]} == {(0.2, 0.05, 3.0)}
    old = replace(cap, in_force=False).mask(RULE, start, 0.1)  # without it: keep, steps down
    assert old[:7].tolist() == [True, False, True, False, True, False, True]
    under = cap.mask(RULE, RULE.start(Gains(0.1, 0.02, 1.0)), 0.1)
    names = dict(zip(("keep", "kp+", "kp-", "ki+", "ki-", "kd+", "kd-"), under[:7], strict=True))
    assert names == {"keep": True, "kp+": True, "kp-": True, "ki+": True, "ki-": True,
                     "kd+": True, "kd-": True}  # 0.125, 0.025, 1.25: still under (0.2, 0.05, 3)
    step_under = cap.mask(RULE, RULE.start(Gains(0.25, 0.05, 3.0)), 0.1)  # kp- lands under it
    assert step_under[:7].tolist() == [False, False, True, False, False, False, False]
    none = cap.mask(RULE, start, 0.2)  # past every limit: the rule without in_force
    assert not none[7:].any() and none[:7].tolist() == [True, False, True, False, True, False,
                                                        True]
    assert LoopCap.from_dict(cap.to_dict()) == cap and cap.to_dict()["in_force"] is True
    assert "in_force" not in replace(cap, in_force=False).to_dict()  # older files: unchanged
    with pytest.raises(ValueError, match=r"LoopCap.in_force = 1: expected a bool"):
        LoopCap.from_dict({**cap.to_dict(), "in_force": 1})


def test_policy_state_caps_on_the_loop_latency_in_view_and_only_on_the_loop():
    cap = _cap({(0.2, 0.05, 0.2)}, limit_s=0.05)
    kp10 = SET_ACTION[(10.0, 0.3, 10.0)]
    gentle = SET_ACTION[(0.2, 0.05, 0.2)]
    st = PolicyState(RULE, window=3, n_features=len(NAMES), cap=cap, features=NAMES)
    st.begin(_window(0.0), Gains(1.2, 1.0, 0.01))
    # before any window: the cap's unknown delay (0.1 s), past the gentle set's limit too
    assert st.loop_latency_s() == 0.1 and not st.mask()[gentle] and not st.mask()[kp10]
    st.observe(gentle, _window(0.03))
    assert st.loop_latency_s() == pytest.approx(0.03)
    assert st.mask()[gentle] and not st.mask()[kp10]
    st.observe(0, _window(0.0))  # a window that read no latency does not lower it
    assert st.loop_latency_s() == pytest.approx(0.03)
    slave = PolicyState(RULE, window=3, n_features=len(NAMES), cap=cap, features=NAMES)
    slave.begin(_window(0.0, loop=False), Gains(1.2, 1.0, 0.01))
    assert slave.loop_latency_s() is None and slave.mask()[kp10]
    with pytest.raises(ValueError, match="needs the loop and loop_latency features"):
        PolicyState(RULE, window=3, n_features=len(FEATURE_SETS["adaptive"]), cap=cap,
                    features=FEATURE_SETS["adaptive"])


# -- the agent, its policy file and the deployed tuner -------------------------------------------
def _agent(cap: LoopCap | None) -> DqnAgent:
    cfg = DrlConfig(features="adaptive-loop", actions="grid", lstm_hidden=8,
                    dense_units=(8, 8, 8), gain_bounds=(0.01, 10.0))
    spec = EnvSpec(1.0, (0.01, 10.0), 1.25, 0.1, 0.005, 0.005, 0.05, 0.8, 2.0, -500.0,
                   features="adaptive-loop", actions="grid")
    agent = DqnAgent(cfg, spec, seed=0)
    agent.loop_cap = cap
    return agent


def _prefers(agent: DqnAgent, action: int) -> None:
    """Make ``action`` the net's greedy choice in every state (its output bias)."""
    last = [m for m in agent.online.modules() if hasattr(m, "bias") and m.bias is not None][-1]
    with torch.no_grad():
        last.bias[action] += 1e3


def test_a_saved_policy_keeps_its_cap_and_the_tuner_never_commands_a_capped_set(tmp_path):
    kp10 = SET_ACTION[(10.0, 0.3, 10.0)]
    agent = _agent(_cap({(0.2, 0.05, 0.2), (0.8, 0.3, 0.8)}, limit_s=0.06))
    _prefers(agent, kp10)
    assert agent.greedy(np.zeros((agent.config.window, len(NAMES)), np.float32),
                        np.ones(agent.config.n_actions, bool)) == kp10
    path = save_policy(agent, tmp_path / "capped.pt")
    pol = load_policy(path)
    assert pol.loop_cap == agent.loop_cap and pol.metadata["loop_cap"]["unknown_s"] == 0.1
    assert Policy.from_agent(agent).loop_cap == agent.loop_cap
    assert pol.to_agent().loop_cap == agent.loop_cap
    tuner = DrlTuner(pol)
    tuner.loop = True
    allowed = {(0.2, 0.05, 0.2), (0.8, 0.3, 0.8)}
    g = tuner.reset({"axial": Gains(1.2, 1.0, 0.01)})["axial"]
    seen, actions = [g], [tuner.last_action]
    for k in range(6):  # 50 ms measured: under the limit; the kp 10 set stays masked
        obs = TuningObservation(t=k + 1.0, setpoint_mm=0.1, errors_mm=np.full(100, 0.01),
                                gains={"axial": g}, loop_latency_s=0.05, loop=True)
        g = (tuner.update(obs) or {"axial": g})["axial"]
        seen.append(g)
        actions.append(tuner.last_action)
    assert kp10 not in actions and max(x.kp for x in seen) <= 1.2, seen
    assert all(TABLE[a][0] != SET or GRID[TABLE[a][1]] in allowed for a in actions), actions
    # the slave side is not capped: the same policy takes its kp 10 set there
    free = DrlTuner(pol)
    assert free.reset({"axial": Gains(1.2, 1.0, 0.01)})["axial"] == Gains(10.0, 0.3, 10.0)


def test_a_policy_without_a_cap_loads_as_before_and_a_malformed_one_is_refused(tmp_path):
    plain = load_policy(save_policy(_agent(None), tmp_path / "plain.pt"))
    assert plain.loop_cap is None and plain.metadata["loop_cap"] is None
    payload = torch.load(tmp_path / "plain.pt", weights_only=True)
    meta = json.loads(payload["metadata_json"])
    meta["loop_cap"] = {"limits_s": [0.1], "unknown_s": 0.1}
    payload["metadata_json"] = json.dumps(meta)
    torch.save(payload, tmp_path / "bad.pt")
    with pytest.raises(PolicyError, match=r"bad.pt is incompatible: loop_cap.limits_s has 1 "
                       r"entries"):
        load_policy(tmp_path / "bad.pt")


# -- the teacher fits it ---------------------------------------------------------------------------
def test_the_teacher_fits_the_cap_from_its_loop_draws_probes():
    cfg, kw = _adaptive(**{**TINY, "teacher_draws": 3, "teacher_loop_draws": 2,
                           "features": "adaptive-loop", "teacher_loop_cap": True,
                           "teacher_twin_steps": 4, "teacher_twin_candidates": 48})
    env = make_env(cfg, kw)
    agent = DqnAgent(cfg, EnvSpec.from_env(env), seed=4)
    info = teach(agent, env, seed=4)
    loops = [r for r in info["draws"] if r["topology"] == "master"]
    assert len(loops) == 2 and all("held" in r and "loop_delay_s" in r for r in loops)
    # held: the sets that survived the draw's probe, less those that diverged on its twin
    twin_failed = 0
    for r in loops:
        env.reset(seed=r["seed"])
        ranked, _ = ranked_sets(env, env.last_draw, grid_set_actions("grid"), seed=r["seed"],
                                steps=1)
        failed: list[int] = []
        robust_set(env, env.last_draw, ranked, seed=r["seed"], steps=4, candidates=48,
                   failed=failed)
        assert r["held"] == sorted({TABLE[a][1] for _, a in ranked} - {TABLE[a][1] for a in failed})
        assert r["loop_delay_s"] == env.last_draw.loop_delay_s
        twin_failed += len(failed)
    assert twin_failed, "these draws need a set that holds on the draw and diverges on its twin"
    assert all("held" not in r for r in info["draws"] if r["topology"] == "slave")
    expected = fit_loop_cap([(r["loop_delay_s"], set(r["held"])) for r in loops])
    assert agent.loop_cap == expected
    assert agent.new_state().cap is agent.loop_cap
    # a label is a set that held (on the draw and, as a twin candidate, on its twin)
    for r in loops:
        if r["best"] is not None:
            assert GRID.index(tuple(r["best"])) in r["held"]
    # without the option the same teacher fits nothing and records no held sets
    plain = DqnAgent(replace(cfg, teacher_loop_cap=False), EnvSpec.from_env(env), seed=4)
    rows = teach(plain, env, seed=4)["draws"]
    assert plain.loop_cap is None and all("held" not in r for r in rows)
    assert [r["best"] for r in rows] == [r["best"] for r in info["draws"]]


@pytest.mark.parametrize("kw, match", [
    ({"teacher_loop_cap": 1}, r"teacher_loop_cap = 1: expected a bool"),
    ({"teacher_loop_cap": True, "teacher_draws": 2, "actions": "grid", "features": "adaptive"},
     r"teacher_loop_cap = True with teacher_draws = 2 and features = 'adaptive'.*"
     r"expected teacher_draws >= 1 and features='adaptive-loop'"),
    ({"teacher_loop_cap": True, "features": "adaptive-loop"},
     r"teacher_loop_cap = True with teacher_draws = 0"),
])
def test_the_cap_setting_is_validated(kw, match):
    with pytest.raises(ValueError, match=match):
        DrlConfig(**kw)


def test_a_teacher_with_no_loop_draw_says_it_cannot_fit_the_cap():
    cfg, kw = _adaptive(**{**TINY, "features": "adaptive-loop", "teacher_loop_cap": True})
    scenario = kw["scenario"]
    env = make_env(cfg, {**kw, "scenario": replace(
        scenario, train=replace(scenario.train, topologies=("slave",)))})
    with pytest.raises(ValueError, match=r"teacher_loop_cap: none of the teacher's 1 draws is a "
                       r"loop draw"):
        teach(DqnAgent(cfg, EnvSpec.from_env(env), seed=4), env, seed=4)


def test_a_train_override_of_the_loop_range_sets_the_cap_s_evidence():
    """drl-loop-cap-150-only is trained by the README's command with ``--set
    train.loop_delay_s=[0.0,0.15]``: that override must reach the teacher's loop draws, and
    so the cap's longest taught loop (its ``unknown_s``), or the policy would be the 100 ms
    one under another name."""
    from cathlab.scenario import load_scenario, resolve_scenario
    from cathlab.training import from_scenario
    from tuner.drl.config import PRESETS

    scenario = load_scenario(resolve_scenario("adaptive"),
                             overrides=["train.loop_delay_s=[0.12,0.15]"])
    cfg, kw = from_scenario(scenario, PRESETS["adaptive"])
    cfg = replace(cfg, **{**TINY, "teacher_draws": 2, "teacher_loop_draws": 2,
                          "features": "adaptive-loop", "teacher_loop_cap": True})
    env = make_env(cfg, kw)
    agent = DqnAgent(cfg, EnvSpec.from_env(env), seed=4)
    rows = teach(agent, env, seed=4)["draws"]
    delays = [r["loop_delay_s"] for r in rows]
    assert len(delays) == 2 and all(0.12 <= d <= 0.15 for d in delays), delays
    assert agent.loop_cap.unknown_s == max(delays)


def test_the_twin_check_drops_a_limit_its_frictionless_twin_does_not_hold():
    """``teacher_loop_cap_twin``: each set's limit is checked on the twin of the loop draw it
    rests on (unless the set was held there as a twin candidate); a set that diverges there
    counts as diverged on that loop, so its limit falls below that loop's delay."""
    from tuner.drl.teacher import probe, twin

    base = {**TINY, "teacher_draws": 3, "teacher_loop_draws": 3, "features": "adaptive-loop",
            "teacher_loop_cap": True, "teacher_twin_steps": 6, "teacher_twin_candidates": 1}
    cfg, kw = _adaptive(**base, teacher_loop_cap_twin=True)
    env = make_env(cfg, kw)
    agent = DqnAgent(cfg, EnvSpec.from_env(env), seed=4)
    info = teach(agent, env, seed=4)
    rows = info["draws"]
    plain = DqnAgent(replace(cfg, teacher_loop_cap_twin=False), EnvSpec.from_env(env), seed=4)
    before = teach(plain, env, seed=4)
    assert [r["held"] for r in before["draws"]] == [r["held"] for r in rows]
    old = plain.loop_cap
    probed = [(r, i) for r in rows for i in r.get("cap_twin_probed", [])]
    assert probed, "the check must probe some set"
    steps = 0
    for r, i in probed:  # each probe is the set on the twin of the draw its old limit rests on
        at = old.unknown_s if old.limits_s[i] is None else old.limits_s[i]
        assert r["loop_delay_s"] == at and i in r["held"]
        env.reset(seed=r["seed"])
        ok, _, n = probe(env, twin(env.last_draw), SET_ACTION[GRID[i]], seed=r["seed"], steps=6)
        steps += n
        assert ok == (i not in r.get("cap_twin_failed", [])), (r["loop_delay_s"], GRID[i])
    assert info["env_steps"] == before["env_steps"] + steps
    assert len({i for _, i in probed}) == len(probed)  # at most one probe per set
    failed = [(r["loop_delay_s"], i) for r in rows for i in r.get("cap_twin_failed", [])]
    assert failed, "these draws need a set whose limit's twin diverges"
    for d, i in failed:
        new = agent.loop_cap.limits_s[i]
        assert new is not None and new < d, (GRID[i], d, new)
    assert agent.loop_cap == fit_loop_cap(
        [(r["loop_delay_s"], set(r["held"]) - set(r.get("cap_twin_failed", []))) for r in rows])
    with pytest.raises(ValueError, match=r"teacher_loop_cap_twin = True with teacher_loop_cap = "
                       r"False and teacher_twin_steps = 6"):
        DrlConfig(**{**base, "teacher_loop_cap": False, "teacher_loop_cap_twin": True})
    # in force: the same fit, with the rule on
    forced = DqnAgent(replace(cfg, teacher_loop_cap_in_force=True), EnvSpec.from_env(env), seed=4)
    teach(forced, env, seed=4)
    assert forced.loop_cap == replace(agent.loop_cap, in_force=True)
    with pytest.raises(ValueError, match=r"teacher_loop_cap_in_force = True with teacher_loop_cap "
                       r"= False"):
        DrlConfig(teacher_loop_cap_in_force=True)
