"""Offline-optimal fixed PID: the objective is the lockstep run's IAE, and the search beats ZN."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from cathlab.lockstep import run_lockstep
from cathlab.objective import PidObjective
from cathlab.scenario import load_scenario
from conftest import SCENARIOS
from sim import PlantParams
from slave import BASE_GAINS, ControllerConfig, GainBounds, GainError, Gains
from tuner import FixedTuner, OptimalTuner, make_tuner
from tuner.optimal import OptimizeError, optimize_pid
from tuner.zn import relay_autotune

#: A small version of the paper's protocol: 4 Gaussian setpoints, 1 s each, rigid plant.
SMALL = ["setpoints.count=4", "setpoints.hold_s=1.0"]
BUDGET = dict(maxiter=5, popsize=5, seed=0)


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(SCENARIOS / "paper.toml", SMALL)


@pytest.fixture(scope="module")
def objective(scenario) -> PidObjective:
    return PidObjective(scenario.plant, scenario.controller, scenario.source(),
                        seed=scenario.seed, publish_hz=scenario.master.publish_hz,
                        duration_s=scenario.duration_s)


@pytest.fixture(scope="module")
def optimum(objective):
    return optimize_pid(objective, bounds=GainBounds(0.01, 1.0), **BUDGET)


def test_objective_is_the_lockstep_runs_iae(scenario, objective):
    """Bit-identical to ``cathlab run``'s IAE with the same gains, seed and setpoints."""
    for g in (BASE_GAINS, Gains(0.5, 0.2, 0.8)):
        run = run_lockstep(scenario, tuner=FixedTuner({"axial": g, "rotation": BASE_GAINS}))
        assert objective.evaluate(g) == run.metrics.iae_mm_s
    assert objective(np.array([0.5, 0.2, 0.8])) == objective.evaluate(Gains(0.5, 0.2, 0.8))


def test_optimal_beats_ziegler_nichols_and_the_base_gains(scenario, objective, optimum):
    # ZN gains lie outside [0.01, 1]; the scenario's controller bounds [0.01, 10] admit them.
    assert scenario.controller.gain_bounds == GainBounds(0.01, 10.0)
    zn = relay_autotune(scenario.plant, control_dt=scenario.controller.dt).gains
    iae_zn = objective.evaluate(zn)
    iae_base = objective.evaluate(BASE_GAINS)
    assert optimum.cost == pytest.approx(objective.evaluate(optimum.gains), rel=1e-12)
    assert optimum.cost <= iae_zn and optimum.cost <= iae_base
    assert optimum.cost < 0.8 * iae_zn  # not a tie: clearly better on the scenario it was fit to
    assert all(0.01 <= v <= 1.0 for v in optimum.gains.as_tuple())
    assert optimum.criterion == "iae" and optimum.nfev == 15 * 6 and optimum.nit == 5


def test_search_is_deterministic_for_a_seed(objective, optimum):
    again = optimize_pid(objective, **BUDGET)
    assert again == optimum
    other = optimize_pid(objective, maxiter=1, popsize=2, seed=1)
    assert other.gains != optimum.gains


def test_itae_weights_time_since_each_setpoint_change():
    src = {"kind": "step", "levels_mm": [0.1, 0.05], "hold_s": 0.5}
    ctl = ControllerConfig()
    iae = PidObjective(PlantParams(), ctl, src, criterion="iae")
    itae = PidObjective(PlantParams(), ctl, src, criterion="itae")
    g = Gains(0.8, 0.5, 0.5)
    t, sp_probe, xs = iae.samples(g)  # the cost is taken over the probe's samples (100 Hz)
    assert len(t) == 100 and np.all(np.diff(t) > 0)
    sp = np.where(t <= 0.5 + 1e-9, 0.1e-3, 0.05e-3)
    assert np.array_equal(sp, sp_probe)
    e = np.abs(sp - xs) / 1e-3
    since = np.where(t <= 0.5 + 1e-9, t, t - 0.5)
    dt = 0.01
    assert iae.evaluate(g) == pytest.approx(e.sum() * dt, rel=1e-9)
    assert itae.evaluate(g) == pytest.approx((since * e).sum() * dt, rel=1e-9)


def test_final_criterion_is_the_mean_final_error_after_the_warmup_windows():
    """The benchmark's score: the run's per-window final errors (mm), the first ``warmup``
    left out; none left is an infinite cost, not a NaN."""
    src = {"kind": "step", "levels_mm": [0.1, 0.05, 0.08], "hold_s": 0.5}
    ctl = ControllerConfig()
    g = Gains(0.8, 0.5, 0.5)
    fe = PidObjective(PlantParams(), ctl, src).run(g)[0].metrics.final_errors_mm()
    assert fe.size == 3 and np.all(fe > 0)
    for warmup in (0, 1, 2):
        obj = PidObjective(PlantParams(), ctl, src, criterion="final", warmup=warmup)
        assert obj.evaluate(g) == pytest.approx(float(np.mean(fe[warmup:])), rel=1e-12)
    assert PidObjective(PlantParams(), ctl, src, criterion="final", warmup=3).evaluate(g) \
        == math.inf


def test_tuner_holds_given_gains_and_is_registered():
    t = make_tuner("optimal", gains=Gains(0.9, 0.3, 0.7))
    assert isinstance(t, OptimalTuner) and t.name == "optimal"
    out = t.reset({"axial": BASE_GAINS, "rotation": BASE_GAINS})
    assert out == {"axial": Gains(0.9, 0.3, 0.7), "rotation": BASE_GAINS}


def test_tuner_optimises_once_at_reset(objective, optimum):
    t = OptimalTuner(objective=objective, bounds=GainBounds(0.01, 1.0), **BUDGET)
    assert t.result is None
    assert t.reset({"axial": BASE_GAINS, "rotation": BASE_GAINS})["axial"] == optimum.gains
    first = t.result
    assert t.reset({"axial": BASE_GAINS, "rotation": BASE_GAINS}, seed=7)["axial"] == optimum.gains
    assert t.result is first


def test_objective_pickles_without_its_simulator(objective):
    """What a spawned worker receives: rebuilt on first use, the same numbers."""
    g = Gains(0.6, 0.4, 0.6)
    before = objective.evaluate(g)
    clone = pickle.loads(pickle.dumps(objective))
    assert len(pickle.dumps(objective)) < 20_000  # a description of the run, no simulator
    assert clone.evaluate(g) == before


def test_spawned_workers_give_a_valid_optimum():
    obj = PidObjective(PlantParams(), ControllerConfig(),
                       {"kind": "step", "levels_mm": [0.1], "hold_s": 0.3})
    r = optimize_pid(obj, maxiter=1, popsize=2, seed=0, workers=2)
    assert r.cost == pytest.approx(obj.evaluate(r.gains), rel=1e-12)


def test_candidates_outside_the_controller_bounds_are_refused():
    obj = PidObjective(PlantParams(), ControllerConfig(gain_bounds=GainBounds(0.01, 1.0)),
                       {"kind": "constant", "value_mm": 0.1, "duration_s": 0.1})
    with pytest.raises(GainError, match=r"kp = 1.2: expected a finite gain in \[0.01, 1\]"):
        obj.evaluate(BASE_GAINS)
    with pytest.raises(OptimizeError, match=r"search bounds \[0.01, 2\] exceed the controller's"):
        optimize_pid(obj, bounds=GainBounds(0.01, 2.0))


@pytest.mark.parametrize("kwargs, match", [
    ({"maxiter": 0}, r"maxiter = 0: expected an integer in \[1, 100000\]"),
    ({"popsize": 2.5}, r"popsize = 2.5"),
    ({"workers": 0}, r"workers = 0: expected an integer in \[1, 1024\]"),
    ({"seed": -1}, r"seed = -1"),
    ({"polish": 1}, r"polish = 1: expected True or False"),
    ({"tol": -0.1}, r"tol = -0.1"),
    ({"x0": Gains(2.0, 0.5, 0.5)}, r"x0: kp = 2.0: expected a finite gain in \[0.01, 1\]"),
    ({"bounds": (0.01, 1.0)}, r"bounds = \(0.01, 1.0\): expected a slave.GainBounds"),
])
def test_bad_search_options_are_named(objective, kwargs, match):
    with pytest.raises(OptimizeError, match=match):
        optimize_pid(objective, **kwargs)


def test_unknown_keywords_are_rejected(objective):
    with pytest.raises(TypeError, match="generations"):
        optimize_pid(objective, generations=3)  # type: ignore[call-arg]


@pytest.mark.parametrize("kwargs, match", [
    ({"criterion": "ise"}, r"criterion = 'ise': expected one of iae, itae, final"),
    ({"warmup": -1}, r"warmup = -1: expected an integer in \[0, "),
    ({"warmup": True}, r"warmup = True: expected an integer"),
    ({"publish_hz": 0.0}, r"publish_hz = 0.0"),
    ({"duration_s": 0.0}, r"duration_s = 0.0: expected a finite time > 0 s"),
    ({"seed": 1.5}, r"seed = 1.5"),
])
def test_bad_objective_options_are_named(kwargs, match):
    with pytest.raises(OptimizeError, match=match):
        PidObjective(PlantParams(), ControllerConfig(),
                     {"kind": "constant", "value_mm": 0.1, "duration_s": 0.1}, **kwargs)


def test_setpoint_table_errors_pass_through():
    with pytest.raises(ValueError, match=r"setpoints.count = 0"):
        PidObjective(PlantParams(), ControllerConfig(), {"kind": "gaussian", "count": 0})


def test_tuner_needs_exactly_one_source_of_gains(objective):
    with pytest.raises(OptimizeError, match="exactly one of gains=.*got neither"):
        OptimalTuner()
    with pytest.raises(OptimizeError, match="got both"):
        OptimalTuner(BASE_GAINS, objective=objective)


def test_tuner_validates_search_options_at_construction(objective):
    with pytest.raises(OptimizeError, match="maxiter = 0"):
        OptimalTuner(objective=objective, maxiter=0)
    with pytest.raises(OptimizeError, match=r"search bounds \[0.01, 20\] exceed"):
        OptimalTuner(objective=objective, bounds=GainBounds(0.01, 20.0))


def test_the_progress_callback_sees_every_generation_and_changes_nothing():
    obj = PidObjective(PlantParams(), ControllerConfig(), {"kind": "constant", "value_mm": 0.1,
                                                           "duration_s": 0.5})
    calls: list[tuple[int, int, float]] = []
    plain = optimize_pid(obj, maxiter=3, popsize=2, seed=1, tol=0.0)
    watched = optimize_pid(obj, maxiter=3, popsize=2, seed=1, tol=0.0,
                           progress=lambda *a: calls.append(a))
    assert watched == plain
    assert [(g, m) for g, m, _ in calls] == [(1, 3), (2, 3), (3, 3)]
    costs = [c for _, _, c in calls]
    assert costs == sorted(costs, reverse=True) and costs[-1] == pytest.approx(plain.cost)
