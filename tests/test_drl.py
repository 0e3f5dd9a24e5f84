"""The DRL-PID agent: config, bounding actor, replay, learning, determinism, policy files, live tuner."""

from __future__ import annotations

import importlib.metadata
import logging
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from cathlab.env import PidTuningEnv
from cathlab.training import evaluate, make_env, train
from slave import BASE_GAINS, GainBounds, Gains
from tuner import known_tuners, make_tuner
from tuner.actions import DISCRETE_ACTIONS
from tuner.base import TuningObservation
from tuner.drl import DrlConfig, DrlTuner, FallbackTuner, PolicyError, PolicyNotFoundError
from tuner.drl import policy as policy_mod
from tuner.drl.agent import DqnAgent
from tuner.drl.bounding import ACTION_NAMES, N_ACTIONS, BoundingActor
from tuner.drl.networks import QNetwork
from tuner.drl.policy import FORMAT_VERSION, Policy, load_policy, save_policy
from tuner.drl.replay import ReplayBuffer
from tuner.drl.spec import EnvSpec
from tuner.drl.train import GreedyChooser, save_curves
from tuner.features import FEATURE_NAMES, N_FEATURES

ROOT = Path(__file__).resolve().parents[1]
BOUNDS = GainBounds(0.01, 1.0)
SMALL = DrlConfig(lstm_hidden=16, dense_units=(16, 16, 16), zero_first=1, batch_size=8,
                  learning_starts=8, replay_capacity=64, epsilon_decay_steps=20)
FAST_ENV = {"period_s": 0.05}

# The CI-sized learning run (see test_training_learns_on_held_out_setpoints).
LEARN_CFG = DrlConfig(zero_first=2, epsilon_decay_steps=400)
LEARN_ENV = {"period_s": 0.2}
LEARN_SEED, LEARN_EPISODES, LEARN_STEPS = 0, 20, 50
HELD_OUT_SEED = 1000


@pytest.fixture(scope="module")
def learnt():
    agent, metrics = train(LEARN_CFG, LEARN_ENV, seed=LEARN_SEED, episodes=LEARN_EPISODES,
                           steps=LEARN_STEPS, progress=False)
    return agent, metrics


@pytest.fixture(scope="module")
def small_policy(tmp_path_factory):
    agent, metrics = train(SMALL, FAST_ENV, seed=1, episodes=3, steps=10, progress=False)
    path = tmp_path_factory.mktemp("pol") / "small.pt"
    save_policy(agent, path, {"metrics": metrics})
    return agent, metrics, path


def _random_windows(n: int, window: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.uniform(-2, 2, (window, N_FEATURES)).astype(np.float32) for _ in range(n)]


# -- config ------------------------------------------------------------------------------------
def test_config_defaults_are_the_papers():
    c = DrlConfig()
    assert (c.episodes, c.steps, c.batch_size, c.gamma) == (20, 100, 32, 0.85)
    assert (c.epsilon_start, c.epsilon_end) == (1.0, 0.01)
    assert c.gain_bounds == (0.01, 1.0) and c.base_gains == "random" and c.zero_first == 10
    assert len(c.dense_units) == 3  # + the output layer = four dense layers


@pytest.mark.parametrize("kw, match", [
    ({"gamma": 1.0}, "gamma"), ({"batch_size": 0}, "batch_size"),
    ({"gain_bounds": (0.0, 1.0)}, "gain_bounds"), ({"base_gains": "zn"}, "base_gains"),
    ({"epsilon_end": 0.5, "epsilon_start": 0.1}, "epsilon_end"), ({"loss": "l1"}, "loss"),
    ({"replay_capacity": 8, "batch_size": 32}, "replay_capacity"), ({"window": 0}, "window"),
    ({"env_steps": -1}, "env_steps"), ({"env_steps": 1.5}, "env_steps"),
])
def test_config_rejects_bad_values(kw, match):
    with pytest.raises(ValueError, match=match):
        DrlConfig(**kw)


def test_config_round_trip_and_unknown_keys():
    c = DrlConfig(window=6, dense_units=(8, 16, 32))
    assert DrlConfig.from_dict(c.to_dict()) == c
    with pytest.raises(ValueError, match="unknown keys"):
        DrlConfig.from_dict({**c.to_dict(), "gama": 0.9})


def test_epsilon_schedule_is_linear_from_one_to_end():
    c = DrlConfig(epsilon_decay_steps=198)
    eps = [c.epsilon(s) for s in range(0, 400)]
    assert eps[0] == 1.0 and eps[198] == eps[399] == 0.01
    assert np.all(np.diff(eps[:199]) < 0) and np.allclose(np.diff(eps[:199]), -0.005)
    assert DrlConfig().epsilon_decay_steps == 198  # the paper's 0.005 per step


def test_agent_epsilon_follows_its_steps(small_policy):
    agent, metrics, _ = small_policy
    assert agent.steps == 30 and agent.epsilon == SMALL.epsilon(30) == SMALL.epsilon_end
    assert [m["epsilon"] for m in metrics] == [SMALL.epsilon(10), SMALL.epsilon(20), SMALL.epsilon(30)]


# -- replay, networks -------------------------------------------------------------------------------
def test_replay_buffer_keeps_only_the_most_recent():
    buf = ReplayBuffer(5, window=2, n_features=3, n_actions=N_ACTIONS)
    for i in range(12):
        buf.add(np.full((2, 3), i), i % N_ACTIONS, float(i), np.full((2, 3), i + 1), False,
                np.ones(N_ACTIONS, bool))
    assert len(buf) == 5 and buf.added == 12
    assert sorted(buf.rewards.tolist()) == [7.0, 8.0, 9.0, 10.0, 11.0]
    b = buf.sample(64, np.random.default_rng(0))
    assert set(b.rewards.tolist()) <= {7.0, 8.0, 9.0, 10.0, 11.0}
    assert np.array_equal(b.states[:, 0, 0], b.rewards)  # rows stay aligned
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(2, window=1, n_features=1, n_actions=2).sample(1, np.random.default_rng(0))


def test_training_replay_is_bounded():
    cfg = replace(SMALL, replay_capacity=16)
    agent, _ = train(cfg, FAST_ENV, seed=0, episodes=3, steps=10, progress=False)
    assert agent.replay.added == 30 and len(agent.replay) == 16


def test_q_network_is_an_lstm_and_four_dense_layers():
    net = QNetwork(N_FEATURES, N_ACTIONS)
    assert isinstance(net.lstm, torch.nn.LSTM)
    assert sum(isinstance(m, torch.nn.Linear) for m in net.modules()) == 4
    assert net(torch.zeros(2, 5, N_FEATURES)).shape == (2, N_ACTIONS)


# -- bounding actor ----------------------------------------------------------------------------------
def test_bounding_actor_reproduces_the_envs_gain_rule_bit_for_bit():
    env = PidTuningEnv(discrete=True, period_s=0.01, episode_steps=400, zero_first=0,
                       error_limit_mm=1e9, state_hz=1000)  # never terminates: walk into every bound
    b = BoundingActor(BOUNDS, 1.25)
    rng = np.random.default_rng(0)
    for seed in range(3):
        _, info = env.reset(seed=seed)
        lg = b.start(info["gains"])
        for _ in range(400):
            a = int(rng.choice([1, 1, 3, 5, 2, 4, 6, 0]) if rng.random() < 0.5 else rng.integers(7))
            _, _, term, trunc, info = env.step(a)
            lg = b.apply(lg, a)
            assert b.gains(lg) == info["commanded_gains"]
            if term or trunc:
                break


def test_action_masking_keeps_gains_in_bounds_and_stops_growth_at_a_bound():
    b = BoundingActor(BOUNDS, 1.25)
    rng = np.random.default_rng(1)
    lg = b.start(BASE_GAINS)  # kp 1.2 -> clipped onto the upper bound
    assert b.mask(lg).tolist() == [True, False, True, False, True, True, False]
    seen_blocked = 0
    for _ in range(2000):
        m = b.mask(lg)
        assert m[0]  # keep is always allowed
        g = b.gains(lg)
        for a, (j, d) in enumerate(DISCRETE_ACTIONS):
            at = g.as_tuple()[j]
            bound = BOUNDS.hi if d > 0 else BOUNDS.lo
            blocked = d != 0 and bool(np.isclose(at, bound, rtol=1e-9, atol=0.0))
            assert m[a] == (not blocked)
            seen_blocked += blocked
        lg = b.apply(lg, int(rng.choice(np.flatnonzero(m))))
        assert all(BOUNDS.lo <= v <= BOUNDS.hi for v in b.gains(lg).as_tuple())
    assert seen_blocked > 50


def test_agent_never_picks_a_masked_action():
    spec = EnvSpec.from_env(make_env(SMALL, FAST_ENV))
    agent = DqnAgent(SMALL, spec, seed=0)
    rng = np.random.default_rng(0)
    for s in _random_windows(50, SMALL.window):
        mask = rng.random(N_ACTIONS) < 0.5
        mask[0] = True
        for eps in (0.0, 1.0):
            assert mask[agent.act(s, mask, epsilon=eps)]


def test_action_names():
    assert ACTION_NAMES == ("keep", "kp+", "kp-", "ki+", "ki-", "kd+", "kd-")


# -- training ------------------------------------------------------------------------------------
def test_training_is_deterministic_for_a_seed():
    runs = [train(SMALL, FAST_ENV, seed=7, episodes=3, steps=12, progress=False) for _ in range(2)]
    (a1, m1), (a2, m2) = runs
    assert m1 == m2
    assert all(torch.equal(a1.online.state_dict()[k], v) for k, v in a2.online.state_dict().items())
    _, m3 = train(SMALL, FAST_ENV, seed=8, episodes=3, steps=12, progress=False)
    assert m3 != m1
    assert torch.get_num_threads() >= 1  # restored


def test_training_metrics_and_callback_stop():
    seen = []
    _, m = train(SMALL, FAST_ENV, seed=0, episodes=5, steps=6, progress=False,
                 callback=lambda ep, row, agent: seen.append(ep) or ep < 1)
    assert seen == [0, 1] and len(m) == 2
    assert set(m[0]) >= {"steps", "total_reward", "final_error_mm", "mean_last10_final_error_mm",
                         "epsilon", "loss", "gains", "env_steps"}
    assert m[1]["env_steps"] == 12 and m[1]["loss"] is not None


def test_an_env_steps_budget_counts_steps_not_episodes():
    """With env_steps the run takes exactly that many steps (the last episode cut), however many
    episodes that needs; a fine-tuning run's budget counts from the agent's own steps."""
    cfg = replace(SMALL, env_steps=14, episodes=100)
    agent, m = train(cfg, FAST_ENV, seed=0, steps=6, progress=False)
    assert [r["steps"] for r in m] == [6, 6, 2] and agent.steps == m[-1]["env_steps"] == 14
    agent, m2 = train(replace(cfg, env_steps=5), FAST_ENV, seed=0, steps=6, progress=False,
                      agent=agent)
    assert [r["steps"] for r in m2] == [5] and agent.steps == 19
    _, m3 = train(replace(cfg, episodes=2), FAST_ENV, seed=0, steps=6, progress=False)
    assert [r["steps"] for r in m3] == [6, 6]  # episodes still cap the run


def test_env_kwargs_that_contradict_the_config_are_rejected():
    with pytest.raises(ValueError, match="set it in DrlConfig"):
        train(SMALL, {**FAST_ENV, "bounds": GainBounds(0.01, 2.0)}, seed=0, episodes=1, steps=2,
              progress=False)


def test_training_learns_on_held_out_setpoints(learnt):
    """A CI-sized run (20 episodes x 50 steps of 0.2 s, ~4 s) beats the paper's base gains and
    the untrained network on held-out setpoints, starting from those base gains.

    Robustness (measured over seeds 0-15 of this exact setting): 14/16 seeds beat the base gains
    by >= 15 %. Against the *untrained* network the margin depends on the seed: an untrained
    network acts as a near-constant policy, and for a few seeds that constant is "kd+", which is
    itself close to the best a policy can do from these base gains in 50 steps.
    """
    agent, metrics = learnt
    assert len(metrics) == LEARN_EPISODES
    kw = dict(seed=HELD_OUT_SEED, episodes=3, steps=LEARN_STEPS)
    trained = evaluate(agent, LEARN_ENV, **kw)
    untrained = evaluate(Policy.from_agent(DqnAgent(agent.config, agent.spec, seed=LEARN_SEED)),
                         LEARN_ENV, **kw)
    base = evaluate(None, LEARN_ENV, config=agent.config, **kw)
    assert trained.unstable_episodes == 0
    assert trained.mean_mm < 0.85 * base.mean_mm, (trained.mean_mm, base.mean_mm)
    assert trained.mean_mm < untrained.mean_mm, (trained.mean_mm, untrained.mean_mm)


def test_save_curves_writes_a_png(small_policy, tmp_path):
    _, metrics, _ = small_policy
    p = save_curves(metrics, tmp_path / "c.png", title="t")
    assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# -- policy files ---------------------------------------------------------------------------------
def test_save_load_round_trip_gives_identical_actions(learnt, tmp_path):
    agent, metrics = learnt
    path = save_policy(agent, tmp_path / "p.pt", {"metrics": metrics})
    pol = load_policy(path)
    rng = np.random.default_rng(3)
    for s in _random_windows(200, agent.config.window):
        mask = rng.random(N_ACTIONS) < 0.7
        mask[0] = True
        assert pol.greedy(s, mask) == agent.greedy(s, mask)
    s = _random_windows(1, agent.config.window)[0]
    with torch.no_grad():  # (with autograd on, the LSTM takes another kernel: last-bit changes)
        q = agent.online(torch.from_numpy(s)[None])[0].numpy()
    assert np.array_equal(pol.q_values(s), q)
    md = pol.metadata
    assert md["format_version"] == FORMAT_VERSION and md["seed"] == LEARN_SEED
    assert md["observation"]["feature_names"] == list(FEATURE_NAMES)
    assert md["actions"]["names"] == list(ACTION_NAMES)
    assert set(md["versions"]) >= {"torch", "numpy", "gymnasium", "cathlab", "mujoco"}
    assert md["versions"]["mujoco"] == importlib.metadata.version("mujoco")
    assert md["metrics"] == metrics and DrlConfig.from_dict(md["config"]) == agent.config
    assert md["env_kwargs"] == {"period_s": 0.2}
    # the greedy rollout of the loaded policy is the trained agent's
    r1 = evaluate(agent, LEARN_ENV, seed=5, episodes=1, steps=20)
    r2 = evaluate(pol, LEARN_ENV, seed=5, episodes=1, steps=20)
    assert np.array_equal(r1.errors_mm, r2.errors_mm)


def test_missing_policy_file_names_the_path(tmp_path):
    p = tmp_path / "nope.pt"
    with pytest.raises(FileNotFoundError, match="nope.pt") as ei:
        load_policy(p)
    assert isinstance(ei.value, PolicyError)


def test_corrupt_policy_file_is_rejected(tmp_path):
    p = tmp_path / "junk.pt"
    p.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(PolicyError, match="unreadable .truncated or corrupt"):
        load_policy(p)


def test_truncated_policy_file_is_rejected(small_policy, tmp_path):
    data = small_policy[2].read_bytes()
    p = tmp_path / "half.pt"
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(PolicyError, match="half.pt is unreadable"):
        load_policy(p)


def _rewrite(src: Path, dst: Path, edit) -> Path:
    payload = torch.load(src, weights_only=True)
    edit(payload)
    torch.save(payload, dst)
    return dst


def _edit_meta(fn):
    import json

    def edit(payload):
        meta = json.loads(payload["metadata_json"])
        fn(meta)
        payload["metadata_json"] = json.dumps(meta)
    return edit


@pytest.mark.parametrize("edit, match", [
    (lambda p: p.update(format_version=99), "format version 99, this cathlab reads version 1"),
    (lambda p: p.update(format="other"), "not a cathlab DRL policy"),
    (_edit_meta(lambda m: m["observation"].update(n_features=12)), "observation size 12"),
    (_edit_meta(lambda m: m["observation"]["feature_names"].__setitem__(0, "last")),
     "feature names differ .0: 'last' != 'final'"),
    (_edit_meta(lambda m: m["actions"]["table"].pop()), "action count 6, this cathlab has 7"),
    (_edit_meta(lambda m: m["config"].update(lstm_hidden=32)), r"network weight shapes differ"),
    (_edit_meta(lambda m: m["config"].update(bogus=1)), "unknown keys"),
    (lambda p: p["state_dict"].pop("head.0.weight"), r"missing \['head.0.weight'\]"),
    (lambda p: p["state_dict"]["head.0.bias"].fill_(float("nan")), "non-finite weights"),
    (lambda p: p.update(metadata_json="{not json"), "metadata is not JSON"),
])
def test_incompatible_policy_files_say_what_differs(small_policy, tmp_path, edit, match):
    p = _rewrite(small_policy[2], tmp_path / "bad.pt", edit)
    with pytest.raises(PolicyError, match=match):
        load_policy(p)


def test_a_policy_file_cannot_carry_code(tmp_path):
    p = tmp_path / "evil.pt"
    torch.save({"format": "cathlab-drl-policy", "obj": Gains(1.0, 1.0, 1.0)}, p)
    with pytest.raises(PolicyError, match="unreadable"):
        load_policy(p)


def test_interrupted_save_leaves_the_old_file_intact(small_policy, tmp_path, monkeypatch):
    agent, _, _ = small_policy
    target = tmp_path / "p.pt"
    save_policy(agent, target, {"which": "old"})
    before = target.read_bytes()

    def failing_write(payload, f):
        f.write(b"partial garbage")
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(policy_mod, "_write_payload", failing_write)
    with pytest.raises(OSError, match="simulated"):
        save_policy(agent, target, {"which": "new"})
    assert target.read_bytes() == before
    assert load_policy(target).metadata["which"] == "old"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["p.pt"]  # no temp file left


def test_save_policy_rejects_reserved_metadata_and_missing_folder(small_policy, tmp_path):
    agent = small_policy[0]
    with pytest.raises(ValueError, match="written by save_policy"):
        save_policy(agent, tmp_path / "x.pt", {"config": {}})
    with pytest.raises(FileNotFoundError, match="does not exist"):
        save_policy(agent, tmp_path / "no" / "x.pt")


# -- the live tuner -------------------------------------------------------------------------------
def test_drl_tuner_is_registered_and_takes_its_period_from_the_policy(small_policy):
    assert "drl" in known_tuners()
    t = make_tuner("drl", policy=small_policy[2])
    assert isinstance(t, DrlTuner) and t.period_s == FAST_ENV["period_s"]


def test_tuner_node_says_when_the_policy_period_overrides_the_configured_one(small_policy, caplog):
    from net import Keys, LocalBus
    from tuner.node import TunerNode

    t = make_tuner("drl", policy=small_policy[2])
    other = t.period_s * 2
    with caplog.at_level("WARNING", logger="cathlab.tuner"):
        node = TunerNode(t, LocalBus(), Keys("p"), initial={"axial": BASE_GAINS, "rotation": BASE_GAINS},
                         period_s=other)
    assert node.tune_period == t.period_s
    assert f"DrlTuner runs every {t.period_s:g} s (its own period); the configured {other:g} s" \
        in caplog.text


@pytest.mark.parametrize("loop", [False, True])
def test_the_deployed_tuner_sees_the_loop_flag_in_its_reset_observation(loop, tmp_path):
    """The tuner node tells a DRL tuner its topology before its first pick, as the env's reset
    observation carries it (``"adaptive-loop"`` features)."""
    from net import Keys, LocalBus
    from tuner.node import TunerNode

    cfg = replace(SMALL, features="adaptive-loop")
    agent, _ = train(cfg, FAST_ENV, seed=1, episodes=1, steps=3, progress=False)
    t = make_tuner("drl", policy=save_policy(agent, tmp_path / "loop.pt"))
    node = TunerNode(t, LocalBus(), Keys("p"), initial={"axial": BASE_GAINS, "rotation": BASE_GAINS},
                     period_s=t.period_s, loop=loop)
    node.step(0.0)  # the tuner's reset and first pick
    first = t.state.stack()[-1]
    assert first.shape == (17,) and first[-1] == float(loop) and first[15] == 0.0


def test_drl_tuner_commands_the_envs_gains_step_for_step(learnt, tmp_path):
    agent, _ = learnt
    path = save_policy(agent, tmp_path / "p.pt")
    tuner = DrlTuner(path)
    env = make_env(agent.config, LEARN_ENV, steps=30, base_gains="paper")
    chooser = GreedyChooser(agent)
    obs, info = env.reset(seed=HELD_OUT_SEED)
    chooser.begin(obs, info)
    gains = tuner.reset({"axial": BASE_GAINS, "rotation": BASE_GAINS})  # kp 1.2 -> clipped
    assert gains["rotation"] == BASE_GAINS
    for _ in range(30):
        a = chooser.act(obs)
        assert tuner.last_action == a
        obs, _, term, trunc, info = env.step(a)
        chooser.after(a, obs)
        assert gains["axial"] == info["commanded_gains"]
        new = tuner.update(env.last_window())
        if new is not None:
            gains = {**gains, **new}
        assert all(BOUNDS.lo <= g <= BOUNDS.hi for g in gains["axial"].as_tuple())
        if term or trunc:
            break


def test_drl_tuner_keeps_the_gains_on_a_too_short_window(small_policy):
    t = DrlTuner(small_policy[2])
    t.reset({"axial": Gains(0.5, 0.5, 0.5)})
    obs = TuningObservation(t=1.0, setpoint_mm=0.1, errors_mm=np.array([0.1]),
                            gains={"axial": Gains(0.5, 0.5, 0.5)})
    assert t.update(obs) is None and t.skipped == 1


@pytest.mark.parametrize("content", [None, b"not a policy", "truncated"])
def test_bad_policy_raises_policy_error_and_or_fallback_uses_fixed_gains(small_policy, tmp_path,
                                                                         content, caplog):
    p = tmp_path / "bad.pt"
    if content == "truncated":
        p.write_bytes(small_policy[2].read_bytes()[:300])
    elif content is not None:
        p.write_bytes(content)
    with pytest.raises(PolicyError):
        DrlTuner(p)
    fallback = Gains(0.5, 0.2, 0.1)
    with caplog.at_level(logging.ERROR):
        t = DrlTuner.or_fallback(p, fallback, logging.getLogger("test.drl"))
    assert isinstance(t, FallbackTuner)
    assert "bad.pt" in caplog.text and "fixed gains" in caplog.text
    g = t.reset({"axial": BASE_GAINS, "rotation": BASE_GAINS})
    assert g == {"axial": fallback, "rotation": BASE_GAINS}
    assert t.update(TuningObservation(1.0, 0.1, np.zeros(10), g)) is None
    if content is None:
        assert isinstance(pytest.raises(PolicyNotFoundError, DrlTuner, p).value, FileNotFoundError)


def test_online_tuner_learns_and_checkpoints_atomically(small_policy, tmp_path):
    agent, _, path = small_policy
    ckpt = tmp_path / "live.pt"
    t = DrlTuner(path, online=True, epsilon=0.5, checkpoint_every=5, checkpoint_path=ckpt, seed=0)
    env = make_env(agent.config, FAST_ENV, steps=40, base_gains="paper")
    env.reset(seed=0)
    t.reset({"axial": BASE_GAINS})
    for _ in range(40):
        a = t.last_action
        env.step(a)
        t.update(env.last_window())
    assert t.agent is not None and len(t.agent.replay) == 40 and t.agent.updates > 0
    assert t.checkpoints == 8 and load_policy(ckpt).metadata["online"]["windows"] == 40
    assert not torch.equal(t.agent.online.state_dict()["head.6.bias"], agent.online.state_dict()["head.6.bias"])
    assert [x.name for x in tmp_path.iterdir()] == ["live.pt"]
    with pytest.raises(ValueError, match="checkpoint_path"):
        DrlTuner(path, online=True, checkpoint_every=5)


def test_drl_tuner_runs_in_a_lockstep_scenario(learnt):
    from cathlab.lockstep import run_lockstep
    from cathlab.scenario import load_scenario_text

    s = load_scenario_text('[setpoints]\nkind = "constant"\nvalue_mm = 0.1\nduration_s = 2.0\n')
    tuner = DrlTuner(Policy.from_agent(learnt[0]))
    r = run_lockstep(s, tuner=tuner)
    assert r.summary()["tuner"] == "drl" and tuner.windows >= 9 and tuner.skipped == 0
    assert r.link["gains_sent"] >= 2  # the trained policy moves the gains
    for _, g in r.gains_log:
        assert all(BOUNDS.lo <= v <= BOUNDS.hi for v in g["axial"].as_tuple())


def test_importing_tuner_does_not_import_torch():
    code = "import sys, tuner; from tuner.drl import DrlTuner; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


# -- the benchmark script --------------------------------------------------------------------------
def test_sample_efficiency_bench_quick_runs_and_prints_its_table(tmp_path):
    out = subprocess.run([sys.executable, str(ROOT / "bench" / "sample_efficiency.py"), "--quick",
                          "--json", str(tmp_path / "se.json")],
                         check=True, capture_output=True, text=True, cwd=ROOT, timeout=600).stdout
    assert "ratio drl/SAC" in out and "ZN-normalised score" in out
    for name in ("drl (ours", "drl (the paper", "SB3 SAC", "SB3 PPO", "RecurrentPPO"):
        assert name in out
    # the quick robust teacher's env steps (48 probes, at most 2 x 2 on the twin, one episode of
    # the scenario's 50 steps, one step of its own) are over the 60-step budget and within the
    # 120-step one
    row = next(x for x in out.splitlines() if x.startswith("drl (ours, robust teacher alone)"))
    m = re.search(r"\)\s+-\s+\d+\.\d+ \[.*\((\d+)-\1 env steps\)$", row)
    assert m and 60 < int(m.group(1)) <= 48 + 4 + 50 + 1, row
    assert "ratio drl-robust/SAC" in out
    import json as json_mod

    rec = json_mod.loads((tmp_path / "se.json").read_text())  # the timing as printed, not a name
    t = re.search(r"random actions (\d+\.\d+) s, training ours (\d+\.\d+) s", out)
    assert [round(rec["timing"][k], 2) for k in ("raw_s", "ours_s")] == [float(v) for v in t.groups()]
    assert rec["table"]["drl-robust"]["60"] is None and len(rec["table"]["drl-robust"]["120"]) == 3


def test_drl_diagnostics_preferences_compares_action_rankings_across_draws(tmp_path):
    """bench/drl_diagnostics.py preferences on a real (1-episode) adaptive policy: one line per
    draw, then the within- and across-topology rank correlations over every pair of draws."""
    import json as json_mod

    pol = tmp_path / "adaptive-s0.pt"
    from cathlab.cli import main as cathlab_main

    assert cathlab_main(["train", "adaptive", "--agent", "adaptive", "--episodes", "1", "--steps",
                         "4", "--eval-episodes", "1", "--out", str(pol), "--quiet"]) == 0
    out = subprocess.run([sys.executable, str(ROOT / "bench" / "drl_diagnostics.py"),
                          "preferences", str(pol), "--seeds", "600-605"], check=True,
                         capture_output=True, text=True, cwd=ROOT, timeout=300).stdout
    lines = out.strip().splitlines()
    draws = [json_mod.loads(x) for x in lines if x.startswith("{")]
    assert [d["seed"] for d in draws] == list(range(600, 606))
    alive = [d for d in draws if "greedy" in d]
    topo = [d["topology"] for d in alive]
    same = sum(a == b for i, a in enumerate(topo) for b in topo[i + 1:])
    cross = len(topo) * (len(topo) - 1) // 2 - same
    assert f"({same} pairs)" in lines[-1] and f"({cross} pairs)" in lines[-1], out
    assert {"master", "slave"} <= set(topo), out  # the draws cover both topologies
    rhos = re.findall(r"(-?\d\.\d{3}) \(", lines[-1])
    assert len(rhos) == 2 and all(-1.0 <= float(r) <= 1.0 for r in rhos), lines[-1]


def test_drl_diagnostics_panel_holds_each_grid_set_on_a_draw():
    """bench/drl_diagnostics.py panel: every set of the grid held on one draw; the best is a
    grid set that survived, and the count of survivors is bounded by the grid."""
    import json as json_mod

    from tuner.actions import GRID

    out = subprocess.run([sys.executable, str(ROOT / "bench" / "drl_diagnostics.py"), "panel",
                          "--seeds", "603", "--steps", "12"], check=True, capture_output=True,
                         text=True, cwd=ROOT, timeout=300).stdout
    row = json_mod.loads(out.splitlines()[0])
    assert row["of"] == len(GRID) and 0 < row["survive"] <= len(GRID), out
    assert tuple(row["best"]) in GRID and row["best_mm"] > 0, out
    assert f"topology {row['topology']}: best held set" in out
