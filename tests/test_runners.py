"""One node contract, one lockstep runner: the env, `cathlab run`, the sweep and the tuning
objective all run the same stack, so the same gains and seed give the same trajectory."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cathlab.env import PidTuningEnv
from cathlab.lockstep import Lockstep, run_lockstep
from cathlab.objective import PidObjective
from cathlab.scenario import load_scenario
from cathlab.stack import build_stack
from conftest import SCENARIOS
from experiments.reproduce import MethodSpec, RunTask, run_task
from net import Impairments
from net.node import Node
from tuner import FixedTuner
from tuner.actions import GainRule

PAPER = SCENARIOS / "paper.toml"
GAINS = (0.5, 0.25, 0.5)


def _scenario(**network):
    s = load_scenario(PAPER, overrides=["setpoints.count=4"])
    for direction, imp in network.items():
        s = s.with_impairments(direction, imp)
    return s


def _round_trip_gains(bounds):
    """Gains the env's log-scale rule gives back exactly (so 'keep' re-sends the same set)."""
    from slave import Gains

    g = Gains(*GAINS)
    rule = GainRule(bounds)
    assert rule.gains(rule.start(g)) == g  # precondition of the bit-for-bit comparison
    return g


def test_every_node_satisfies_the_node_contract():
    s = load_scenario(PAPER, overrides=["network.topology=master"])
    st = build_stack(s, tuner=FixedTuner(), seed=0)
    for node in st.nodes:
        assert isinstance(node, Node), node
        assert node.period > 0 and isinstance(node.summary(), dict)
    assert [n.role for n in st.nodes] == ["device", "master", "tuner", "slave", "probe"]


def test_lockstep_steps_each_node_at_its_own_period():
    s = load_scenario(PAPER, overrides=["setpoints.count=1"])
    st = build_stack(s, tuner=FixedTuner(), seed=0)
    calls = {n.role: 0 for n in st.nodes}
    for n in st.nodes:
        step = n.step

        def counted(now, step=step, role=n.role):
            calls[role] += 1
            step(now)

        n.step = counted
    Lockstep(st.nodes, st.dt).run(1000)
    assert calls == {"master": 100, "tuner": 100, "slave": 1000, "probe": 100}


@pytest.mark.parametrize("network", [
    {},
    {"master_to_slave": Impairments(delay_s=0.05, jitter_s=0.01, loss=0.05),
     "tuner_to_slave": Impairments(delay_s=0.1), "slave_to_tuner": Impairments(delay_s=0.1)},
])
def test_env_run_and_a_sweep_cell_give_bit_identical_trajectories(network, tmp_path):
    s = _scenario(**network)
    g = _round_trip_gains(s.tuner.bounds)
    seed = 3
    env = PidTuningEnv(s, base_gains=g, discrete=True, zero_first=0, trace=True)
    env.reset(seed=seed)
    for _ in range(env.episode_steps):
        env.step(0)  # keep the gains
    fixed = s.edit(controller=replace(s.controller, axial=g))
    run = run_lockstep(fixed, seed=seed)
    assert np.array_equal(env.trajectory(), run.carriage)
    t_env, x_env, _ = env.stack.probe.samples()
    assert np.array_equal(x_env, run.carriage[np.round(t_env / 1e-3).astype(int)])
    # a one-cell sweep: the scenario file with the same impairments, the gains deployed fixed
    path = tmp_path / "cell.toml"
    path.write_text(s.to_toml())
    cell = run_task(RunTask(str(path), (), MethodSpec("zn", gains=GAINS), seed,
                            keep_trajectory=True, keep_every=1))
    assert cell["trajectory"]["actual_mm"] == (run.carriage * 1e3).tolist()
    assert cell["final_errors"] == run.metrics.final_errors_mm().tolist()


def test_the_objective_scores_what_cathlab_run_reports():
    s = _scenario(master_to_slave=Impairments(delay_s=0.05))
    obj = PidObjective.from_scenario(s)
    g = _round_trip_gains(s.tuner.bounds)
    run = run_lockstep(s.edit(controller=replace(s.controller, axial=g)))
    assert obj.evaluate(g) == run.metrics.iae_mm_s
    assert np.array_equal(obj.trajectory(g), run.carriage)


def test_the_env_sees_a_delayed_state_feed():
    """100 ms +- 10 ms on slave_to_tuner: at each decision the newest state the tuner has is
    90-110 ms old (plus at most one state period), and what it observes is not the fresh window."""
    late = _scenario(slave_to_tuner=Impairments(delay_s=0.1, jitter_s=0.01))
    fresh = _scenario()
    ages = []
    obs = {}
    for name, s in (("late", late), ("fresh", fresh)):
        env = PidTuningEnv(s, base_gains="paper", discrete=True, zero_first=0)
        env.reset(seed=1)
        obs[name] = []
        for k in range(env.episode_steps):
            o, *_ = env.step(0)
            obs[name].append(o)
            if name == "late":
                st = env.stack.tuner.last_state
                ages.append((k + 1) * env.period_s - st.t)
    assert all(0.09 - 1e-9 <= a <= 0.11 + 0.01 + 1e-9 for a in ages), ages
    assert not any(np.array_equal(a, b) for a, b in zip(obs["late"], obs["fresh"], strict=True))


def test_the_env_runs_the_master_side_topology_and_lossy_gains():
    s = _scenario(master_to_slave=Impairments(delay_s=0.02),
                  slave_to_master=Impairments(delay_s=0.02),
                  tuner_to_slave=Impairments(loss=0.5))
    s = s.edit(network=replace(s.network, topology="master"))
    env = PidTuningEnv(s, base_gains="paper", discrete=True, zero_first=0)
    env.reset(seed=0)
    assert env.stack.device is not None
    for _ in range(env.episode_steps):
        _, r, term, trunc, info = env.step(1)  # kp up every period
        assert np.isfinite(r)
    assert env.stack.tuner.published >= env.episode_steps
    assert env.stack.slave.stats["gains_applied"] < env.stack.tuner.published  # half were lost


@pytest.mark.parametrize("trace", [True, False])
def test_the_summary_reports_the_gains_in_effect_with_or_without_a_trace(trace):
    """A tuner's gains are the run's final gains whether the per-tick trace was kept or not (the
    benchmark runs without it; its CSV used to show the base gains for every method)."""
    from slave import Gains

    s = _scenario()
    tuned = Gains(*GAINS)
    r = run_lockstep(s, tuner=FixedTuner({"axial": tuned, "rotation": s.controller.rotation}),
                     trace=trace)
    assert tuned != s.controller.axial
    assert r.summary()["final_gains"]["axial"] == dict(zip(("kp", "ki", "kd"), GAINS, strict=True))
