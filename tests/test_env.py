"""The Gymnasium env of the DRL-PID: API contract, Eq. 8-9 reward, determinism, delays, speed."""

from __future__ import annotations

import importlib
import math
import time
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import cathlab
from cathlab.env import PidTuningEnv
from slave import BASE_GAINS, GainBounds, Gains
from tuner.features import (
    CLIP,
    FEATURE_NAMES,
    FEATURE_SETS,
    RewardParams,
    fast_converged,
    features_from_observation,
    reward_kernel,
    window_features,
)

ENV_IDS = ("cathlab/PidTuning-v0", "cathlab/PidTuningDiscrete-v0")
FAST = dict(period_s=0.2, episode_steps=6, zero_first=1)
BOUNDS = GainBounds(0.01, 1.0)


def rollout(env: PidTuningEnv, seed: int, actions: list) -> list[tuple]:
    obs, _ = env.reset(seed=seed)
    out = [(obs, 0.0, False, False, None)]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append((obs, r, term, trunc, info["gains"]))
        if term or trunc:
            break
    return out


# -- the API contract --------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_check_env_passes_without_warnings(env_id):
    env = gym.make(env_id, **FAST)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sb3_check_env_passes_without_warnings(env_id):
    env = gym.make(env_id, **FAST)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(env.unwrapped, warn=True)
    assert [str(w.message) for w in caught] == []


def test_spaces_and_registration():
    cont = gym.make(ENV_IDS[0], **FAST)
    disc = gym.make(ENV_IDS[1], **FAST)
    assert cont.action_space == gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    assert disc.action_space == gym.spaces.Discrete(7)
    assert cont.observation_space.shape == (len(FEATURE_NAMES),) == (11,)
    assert cont.observation_space.dtype == np.float32
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        importlib.reload(cathlab)  # registering again must neither warn nor fail


def test_unknown_keyword_and_bad_values_are_rejected():
    with pytest.raises(TypeError):
        PidTuningEnv(periode_s=1.0)
    with pytest.raises(ValueError, match="integer number"):
        PidTuningEnv(period_s=0.0105)
    with pytest.raises(ValueError, match="not inside the PID's gain limits"):
        PidTuningEnv(bounds=GainBounds(0.01, 20.0))
    with pytest.raises(ValueError, match="base_gains"):
        PidTuningEnv(base_gains="zn")
    with pytest.raises(ValueError, match="kp"):
        PidTuningEnv(base_gains=BASE_GAINS)  # kp = 1.2 is outside the tuning bounds
    with pytest.raises(ValueError, match="episode_steps"):
        PidTuningEnv(episode_steps=0)
    env = PidTuningEnv(**FAST)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(3, np.float32))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="3 finite values"):
        env.step(np.array([np.nan, 0.0, 0.0]))


# -- reward: Eq. 9's kernel and Eq. 8's Gaussian -------------------------------------------------
@pytest.mark.parametrize(
    ("error", "fast", "expected"),
    [
        (0.001, True, 5.0),     # case 1: inside eps and converged fast
        (-0.001, True, 5.0),    # the sign is ignored
        (0.001, False, 1.0),    # case 2: inside eps
        (0.0049, False, 1.0),
        (0.005, False, -1.0),   # eps itself is not "< eps": the else case
        (0.0075, False, -1.0),  # 1.5 eps is not "> 1.5 eps"
        (0.0076, False, -1.5),  # case 4
        (0.05, False, -1.5),    # 10 eps is not "> 10 eps"
        (0.0501, False, -5.0),  # case 3
        (0.0501, True, -5.0),   # fastConv only pays inside the band
        (-1.0, False, -5.0),
        (math.nan, False, -5.0),
    ],
)
def test_reward_kernel_cases(error, fast, expected):
    assert reward_kernel(error, epsilon_mm=0.005, fast_conv=fast) == expected


def test_reward_is_kernel_plus_unit_gaussian_and_non_increasing():
    p = RewardParams(epsilon_mm=0.005, sigma_mm=0.05)
    r, k, fc = p.reward(np.zeros(50))
    assert (r, k, fc) == (6.0, 5.0, True)
    e = np.full(50, 0.02)
    r, k, fc = p.reward(e)
    assert k == -1.5 and not fc and r == pytest.approx(-1.5 + math.exp(-0.02**2 / (2 * 0.05**2)))
    rewards = [p.reward(np.full(10, x))[0] for x in np.linspace(0.0, 0.5, 501)]
    assert all(a >= b for a, b in zip(rewards, rewards[1:], strict=False))


def test_fast_conv_means_in_band_from_80_percent_on():
    e = np.full(100, 0.1)
    e[80:] = 0.001
    assert fast_converged(e, epsilon_mm=0.005)
    e[80] = 0.1
    assert not fast_converged(e, epsilon_mm=0.005)
    assert RewardParams().reward(e)[1] == 1.0  # final error in band, but converged too late


# -- features -----------------------------------------------------------------------------------
def test_window_features_layout():
    e = np.r_[np.full(50, 0.1), np.linspace(0.1, -0.05, 50)]
    f = window_features(e, 0.2, Gains(0.01, 0.1, 1.0), BOUNDS)
    got = dict(zip(FEATURE_NAMES, f.tolist(), strict=True))
    assert got["final"] == pytest.approx(-0.5, abs=1e-6)
    assert got["mean"] == pytest.approx(float(e.mean()) / 0.1, rel=1e-6)
    assert got["rms"] == pytest.approx(math.sqrt(float(np.mean(e**2))) / 0.1, rel=1e-6)
    assert got["max_abs"] == pytest.approx(1.0, rel=1e-6)
    assert got["mid"] == pytest.approx(e[50] / 0.1, rel=1e-6)
    slope = -0.15 / 49  # mm per sample on the ramp; the tail is the last 20 samples
    assert got["tail_drift"] == pytest.approx(slope * 20 / 0.1, rel=1e-5)
    assert got["overshoot"] == pytest.approx(0.5, rel=1e-5)  # 0.05 past zero after a 0.1 step
    assert got["setpoint"] == pytest.approx(2.0)
    assert (got["kp"], got["ki"], got["kd"]) == pytest.approx((-1.0, 0.0, 1.0), abs=1e-6)
    assert f.dtype == np.float32


def test_window_features_stay_finite_and_clipped():
    e = np.array([0.0, 5.0, np.nan, -np.inf])
    f = window_features(e, 0.1, Gains(0.1, 0.1, 0.1), BOUNDS)
    assert np.all(np.isfinite(f)) and np.all(np.abs(f) <= CLIP)


def test_the_loop_flag_extends_the_adaptive_set_with_the_configured_topology():
    e = np.linspace(0.1, 0.0, 100)
    base = window_features(e, 0.1, Gains(0.1, 0.1, 0.1), BOUNDS, features="adaptive",
                           loop_latency_s=0.013)
    flags = [window_features(e, 0.1, Gains(0.1, 0.1, 0.1), BOUNDS, features="adaptive-loop",
                             loop_latency_s=0.013, loop=loop) for loop in (False, True)]
    assert FEATURE_SETS["adaptive-loop"] == (*FEATURE_SETS["adaptive"], "loop")
    assert [float(f[-1]) for f in flags] == [0.0, 1.0]
    np.testing.assert_array_equal(flags[1][:-1], base)  # the first 16 are the adaptive set's


def test_the_loop_flag_is_one_exactly_where_the_pid_sits_beside_the_master_from_the_reset_on():
    """In the env and in the deployed tuner alike: the reset observation (the first pick's)
    already carries it, where the measured loop latency still reads 0."""
    from cathlab.scenario import load_scenario, resolve_scenario
    from cathlab.scenario.train import apply_draw
    from cathlab.stack import build_stack
    from cathlab.training import from_scenario, make_env
    from tuner import make_tuner
    from tuner.drl.config import PRESETS

    cfg, kw = from_scenario(load_scenario(resolve_scenario("adaptive")), PRESETS["adaptive-loop-flag"])
    env = make_env(cfg, {**kw, "randomize": True}, steps=3)
    seen = set()
    for seed in range(40):
        first, _ = env.reset(seed=seed)
        draw = env.last_draw
        obs = env.step(0)[0]  # one zero-setpoint turn
        want = float(draw.topology == "master")
        assert first.shape == obs.shape == (17,)
        assert first[-1] == obs[-1] == want and first[15] == 0.0, draw
        tuner = make_tuner("fixed")
        tuner.loop = None  # whatever it held, the node tells the tuner (Tuner.loop) its topology
        node = build_stack(apply_draw(env.scenario, draw), tuner=tuner).tuner
        assert node.loop is tuner.loop is bool(want)
        seen.add(draw.topology)
        if seen == {"master", "slave"} and seed >= 3:
            break
    assert seen == {"master", "slave"}


# -- determinism and seeding --------------------------------------------------------------------
def test_same_seed_same_trajectory_and_different_seed_differs():
    rng = np.random.default_rng(0)
    actions = [rng.uniform(-1, 1, 3).astype(np.float32) for _ in range(FAST["episode_steps"])]
    env = PidTuningEnv(**FAST)
    a = rollout(env, 7, actions)
    b = rollout(env, 7, actions)
    c = rollout(PidTuningEnv(**FAST), 7, actions)  # a fresh instance too
    for x, y, z in zip(a, b, c, strict=True):
        np.testing.assert_array_equal(x[0], y[0])
        np.testing.assert_array_equal(x[0], z[0])
        assert x[1:] == y[1:] == z[1:]
    d = rollout(env, 8, actions)
    assert not np.array_equal(a[0][0], d[0][0])  # random base gains differ
    env.reset(seed=7)
    sp_a = [env.step(np.zeros(3, np.float32))[4]["setpoint_mm"] for _ in range(3)]
    env.reset()  # no seed: the stream continues, a new episode
    sp_b = [env.step(np.zeros(3, np.float32))[4]["setpoint_mm"] for _ in range(3)]
    assert sp_a[0] == sp_b[0] == 0.0 and sp_a[1:] != sp_b[1:]


def test_observations_do_not_share_memory():
    env = PidTuningEnv(**FAST)
    o0, _ = env.reset(seed=0)
    o1 = env.step(np.zeros(3, np.float32))[0]
    o2 = env.step(np.zeros(3, np.float32))[0]
    assert not np.shares_memory(o1, o2) and not np.shares_memory(o0, o1)


# -- the MDP ------------------------------------------------------------------------------------
@pytest.mark.parametrize("discrete", [False, True])
def test_random_actions_keep_gains_within_bounds(discrete):
    env = PidTuningEnv(discrete=discrete, period_s=0.05, episode_steps=60, zero_first=0)
    env.reset(seed=1)
    env.action_space.seed(1)
    extremes = [np.full(3, 5.0, np.float32), np.full(3, -5.0, np.float32)]  # clipped to [-1, 1]
    for k in range(60):
        a = env.action_space.sample() if discrete or k % 3 else extremes[k % 2]
        _obs, _r, term, trunc, info = env.step(a)
        for g in (info["gains"], info["commanded_gains"]):
            BOUNDS.check(g)
        assert env.core.pid("axial").gains == info["gains"]
        assert not term
    assert trunc


def test_continuous_action_is_a_log_step_and_discrete_a_factor():
    start = Gains(0.1, 0.1, 0.1)
    env = PidTuningEnv(base_gains=start, **FAST)
    env.reset(seed=0)
    g = env.step(np.array([1.0, -0.5, 0.0], np.float32))[4]["gains"]
    assert g.as_tuple() == pytest.approx((0.2, 0.1 / math.sqrt(2), 0.1))
    env = PidTuningEnv(base_gains=start, discrete=True, **FAST)
    env.reset(seed=0)
    gains = [env.step(a)[4]["gains"] for a in (0, 1, 4, 5)]
    np.testing.assert_allclose([x.as_tuple() for x in gains],
                               [(0.1, 0.1, 0.1), (0.125, 0.1, 0.1), (0.125, 0.08, 0.1),
                                (0.125, 0.08, 0.125)], rtol=1e-12)


def test_base_gains_options():
    env = PidTuningEnv(base_gains="paper", **FAST)
    _, info = env.reset(seed=0)
    assert info["gains"] == Gains(1.0, 1.0, 0.01)  # kp = 1.2 clipped into [1e-2, 1.0]
    env = PidTuningEnv(**FAST)
    draws = {env.reset(seed=s)[1]["gains"] for s in range(20)}
    assert len(draws) == 20 and all(BOUNDS.check(g) for g in draws)


def test_observation_is_window_features_of_the_last_window():
    env = PidTuningEnv(**FAST)
    env.reset(seed=3)
    for a in ([0.5, 0.5, 0.5], [-1.0, 0.2, 1.0], [0.0, 0.0, 0.0]):
        obs, _r, _t, _tr, info = env.step(np.array(a, np.float32))
        w = env.last_window()
        assert w.errors_mm.shape == (env.samples_per_step,)
        np.testing.assert_array_equal(obs, window_features(w.errors_mm, w.setpoint_mm,
                                                           info["gains"], env.bounds))
        np.testing.assert_array_equal(obs, features_from_observation(w, env.bounds))
        assert info["final_error_mm"] == abs(float(w.errors_mm[-1]))
        assert w.setpoint_mm == info["setpoint_mm"]


def test_zero_setpoints_first():
    env = PidTuningEnv(period_s=0.05, episode_steps=14, zero_first=10)
    env.reset(seed=0)
    sps = [env.step(np.zeros(3, np.float32))[4]["setpoint_mm"] for _ in range(14)]
    assert sps[:10] == [0.0] * 10 and all(s != 0.0 for s in sps[10:])


def test_good_fixed_action_beats_bad_fixed_action():
    def final_errors(action):
        env = PidTuningEnv(base_gains=Gains(0.1, 0.1, 0.1), period_s=0.5, episode_steps=10,
                           zero_first=0)
        env.reset(seed=0)
        a = np.array(action, np.float32)
        return [env.step(a)[4]["final_error_mm"] for _ in range(10)]

    good = final_errors([1.0, 0.5, 1.0])   # towards large kp and kd: ~(1, 1, 1)
    bad = final_errors([-1.0, 1.0, -1.0])  # integral-only: (0.01, 1, 0.01)
    assert np.mean(good[-5:]) < 0.2 * np.mean(bad[-5:])


def test_instability_terminates_with_large_negative_reward():
    env = PidTuningEnv(bounds=GainBounds(0.01, 10.0), base_gains=Gains(10.0, 10.0, 0.01),
                       period_s=0.5, episode_steps=20, zero_first=0)
    env.reset(seed=0)
    for _ in range(20):
        _obs, r, term, trunc, info = env.step(np.zeros(3, np.float32))
        if term:
            break
    assert term and not trunc and r == -5.0 * 20 and info["unstable"]
    assert env.observation_space.contains(_obs)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(3, np.float32))


# -- impairments --------------------------------------------------------------------------------
def test_action_delay_applies_gains_k_periods_late():
    rng = np.random.default_rng(2)
    actions = [rng.uniform(-1, 1, 3).astype(np.float32) for _ in range(6)]
    env = PidTuningEnv(action_delay_steps=2, **FAST)
    _, info0 = env.reset(seed=0)
    infos = [env.step(a)[4] for a in actions]
    assert infos[0]["gains"] == infos[1]["gains"] == info0["gains"]
    for t in range(2, 6):
        assert infos[t]["gains"] == infos[t - 2]["commanded_gains"]


def test_obs_delay_returns_windows_k_periods_late():
    actions = [np.full(3, 0.3, np.float32)] * 6
    fresh = rollout(PidTuningEnv(**FAST), 4, actions)
    late = rollout(PidTuningEnv(obs_delay_steps=2, **FAST), 4, actions)
    np.testing.assert_array_equal(late[1][0], fresh[0][0])  # the reset observation
    np.testing.assert_array_equal(late[2][0], fresh[0][0])
    for t in range(3, len(fresh)):
        np.testing.assert_array_equal(late[t][0], fresh[t - 2][0])
        assert late[t][1] == fresh[t][1]  # the reward is that of the window just run


# -- scenarios and speed ------------------------------------------------------------------------
def test_from_scenario_reads_plant_bounds_period_and_setpoints():
    from cathlab.scenario import load_scenario_text  # tests may import cathlab; tuner/ may not

    s = load_scenario_text(
        '[plant]\nvariant = "backlash"\n[tuner]\ngain_max = 0.5\nperiod_s = 0.25\n'
        '[setpoints]\nkind = "gaussian"\nmean_mm = 0.2\ncount = 7\n'
    )
    env = PidTuningEnv.from_scenario(s, base_gains="paper")
    assert env.plant_params.variant == "backlash" and env.bounds == GainBounds(0.01, 0.5)
    assert env.ticks_per_step == 250 and env.episode_steps == 7
    assert env.reset(seed=0)[1]["gains"] == Gains(0.5, 0.5, 0.01)
    bad = load_scenario_text('[setpoints]\nkind = "constant"\n')
    with pytest.raises(ValueError, match="gaussian"):
        PidTuningEnv.from_scenario(bad)


def test_steps_per_second():
    """The env (the whole node stack per tick) against the bare control tick, measured in the
    same test on CPU time (a ratio, not an absolute time: a loaded machine slows both)."""
    from sim import PlantParams
    from slave import ControllerConfig, SlaveCore

    core = SlaveCore.build(PlantParams(), ControllerConfig())
    t0 = time.process_time()
    for _ in range(20_000):
        core.tick()
    bare = 20_000 / (time.process_time() - t0)
    env = PidTuningEnv(episode_steps=20)  # the default 1 s period: 1000 ticks a step
    env.reset(seed=0)
    a = np.zeros(3, np.float32)
    t0 = time.process_time()
    for _ in range(20):
        env.step(a)
    rate = 20 / (time.process_time() - t0)
    ratio = rate * env.ticks_per_step / bare
    print(f"\nPidTuningEnv: {rate:.0f} steps/s ({rate * env.ticks_per_step:.0f} ticks/s, "
          f"{ratio:.2f} of the bare control tick's {bare:.0f} ticks/s)")
    assert ratio > 0.2


def test_train_table_base_gains_overrides_the_agents_start_rule():
    """``[train] base_gains`` is not a dead key: it sets where each training episode starts;
    omitted, the agent's own rule stays. The scenario accepts exactly the agent's rules."""
    from cathlab.scenario import load_scenario_text
    from cathlab.scenario.train import BASE_GAINS as SCENARIO_RULES
    from cathlab.training import from_scenario
    from tuner.drl.config import BASE_GAINS, PRESETS

    assert SCENARIO_RULES == BASE_GAINS
    text = '[setpoints]\nkind = "gaussian"\ncount = 5\n[train]\nmass = [1.0, 2.0]\n'
    cfg, _ = from_scenario(load_scenario_text(text), PRESETS["adaptive"])
    assert cfg.base_gains == PRESETS["adaptive"].base_gains == "mixed"
    cfg, _ = from_scenario(load_scenario_text(text + 'base_gains = "paper"\n'), PRESETS["adaptive"])
    assert cfg.base_gains == "paper"
    with pytest.raises(ValueError, match="train.base_gains = 'uniform'"):
        load_scenario_text(text + 'base_gains = "uniform"\n')
