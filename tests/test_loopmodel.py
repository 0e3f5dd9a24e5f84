"""The identified loop (tuner/loopmodel.py): its fit, its stability count against python-control,
its certificates against the simulator, and the live tuner's mask that uses it."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import control as ct
import numpy as np
import pytest
from loop_reference import python_control_step_error, python_control_unstable

from sim import AxisParams
from tuner.actions import GRID
from tuner.loopmodel import MAX_DEAD_S, LoopModel, _plant_z

ROOT = Path(__file__).resolve().parents[1]
NOMINAL = AxisParams()
DT = 1e-3


def test_the_fit_finds_the_dead_time_and_the_gain_of_a_known_loop():
    """A loop with 40 samples of dead time and gain x1.6 on the nominal plant: its phase
    crossover (python-control's margin) fitted back gives 40 and 1.6."""
    num, den = _plant_z(NOMINAL, DT)
    plant = 1.6 * ct.tf(list(num), list(den), DT) * ct.tf([1.0], [1.0] + [0.0] * 40, DT)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        gm, _pm, wg, _wp = ct.margin(plant)
    fitted = LoopModel.fit(float(gm), 2 * math.pi / float(wg), nominal=NOMINAL)
    assert fitted.dead_samples == 40
    assert fitted.gain == pytest.approx(1.6, rel=1e-3)


@pytest.mark.parametrize("n", [0, 7, 60])
def test_the_unstable_root_count_matches_python_control_on_every_grid_set(n):
    """The argument-principle count equals the closed-loop poles outside the unit circle that
    python-control finds, for every grid set, with and without a gain factor."""
    model = LoopModel(NOMINAL, n, 0.8)
    counts = model.unstable_roots(GRID)
    scaled = model.unstable_roots(GRID, factor=2.0)
    for i, g in enumerate(GRID):
        assert counts[i] == python_control_unstable(model, g), (n, g)
        doubled = (2 * g[0], 2 * g[1], 2 * g[2])
        assert scaled[i] == python_control_unstable(model, doubled), (n, g, "x2")
    assert 0 < int(np.sum(counts == 0)) < len(GRID)  # both kinds are in the check


@pytest.mark.parametrize("n", [0, 7, 205])
def test_the_step_error_matches_python_control_s_simulation_of_the_loop(n):
    """The model's |1 - y| a tuning period after a unit step equals python-control's forced
    response of the same loop (state space, the derivative on the measurement) on the grid's
    stable sets, to 1e-8; an unstable set is inf."""
    model = LoopModel(NOMINAL, n, 0.9)
    err = model.step_errors(GRID, hold_s=1.0)
    stable = model.unstable_roots(GRID) == 0
    assert (np.isinf(err) == ~stable).all()
    for i in np.flatnonzero(stable)[::3]:
        assert err[i] == pytest.approx(python_control_step_error(model, GRID[i], 1.0), abs=1e-8), \
            (n, GRID[i])
    assert 0 < stable.sum() < len(GRID)
    with pytest.raises(ValueError, match=r"hold_s = 0: expected a finite value > 0 s"):
        model.step_errors(GRID, hold_s=0)


@pytest.mark.parametrize("n, mass, tau", [(0, 2.0, 1.0), (40, 0.5, 2.0)])
def test_the_step_error_over_periods_matches_python_control_on_a_shaped_model(n, mass, tau):
    """With ``periods`` 10: the root of the sum of the squared errors at the ends of 10 periods,
    python-control's forced response of the same loop on a plant with its mass and motor lag
    scaled (so both use the shaped plant), to 1e-8."""
    model = LoopModel(NOMINAL, n, 0.9, mass_scale=mass, tau_scale=tau)
    err = model.step_errors(GRID, hold_s=0.5, periods=10)
    one = model.step_errors(GRID, hold_s=0.5)
    stable = np.flatnonzero(np.isfinite(err))
    assert len(stable) > 4
    for i in stable[::5]:
        assert err[i] == pytest.approx(python_control_step_error(model, GRID[i], 0.5, 10),
                                       abs=1e-8), (n, GRID[i])
    assert (err[stable] >= one[stable] - 1e-15).all()  # it sums the first period's square too
    for bad in (0, 1001, 2.0, True):
        with pytest.raises(ValueError, match=r"periods = .*: expected an integer in \[1, 1000\]"):
            model.step_errors(GRID, periods=bad)


def _relay_points(axis: AxisParams, n: int, gain: float, ratio: float) -> tuple[float, ...]:
    """The two points a plain relay and a relay with hysteresis h / a = ``ratio`` would report
    on the loop ``gain`` z^-n x ``axis`` (ZOH, with the sample delay): each frequency where the
    loop's phase is -180 deg (+ asin(ratio)), and 1 / its gain there."""
    from scipy.optimize import brentq

    num, den = _plant_z(axis, DT)

    def loop(w: float) -> complex:
        z = np.exp(1j * w * DT)
        return gain * np.polyval(num, z) / np.polyval(den, z) * z ** (-n)

    ws = np.geomspace(0.05, 200.0, 20_000)
    z = np.exp(1j * ws * DT)
    unwrapped = np.unwrap(np.angle(gain * np.polyval(num, z) / np.polyval(den, z) * z ** (-n)))
    out = []
    for target in (-math.pi, -math.pi + math.asin(ratio)):
        i = int(np.argmax(unwrapped < target))  # the first grid point past the target phase
        lo, ref = ws[i - 1], unwrapped[i - 1]
        w = brentq(lambda v, t=target, r=ref, a=lo: r + np.angle(loop(v) / loop(a)) - t, lo, ws[i])
        out += [1.0 / abs(loop(w)), 2 * math.pi / w]
    return tuple(out)


@pytest.mark.parametrize("mass, tau, n, gain", [(2.0, 1.0, 0, 1.0), (1.0, 2.0, 0, 1.0),
                                                (0.5, 2.0, 0, 1.0), (1.0, 1.0, 100, 1.0),
                                                (2.0, 1.0, 60, 0.8)])
def test_the_shape_fit_recovers_mass_motor_lag_and_dead_time_from_two_exact_points(
        mass, tau, n, gain):
    """Two exact relay points of a loop whose plant has the mass and motor lag scaled (on the
    fit's grid), and whose dead time and gain are known: the fit gives them back, within 10 %
    where a lighter mass and a longer lag nearly trade (0.5 and 2 read as 0.54 and 1.87). The
    one-point fit reads the heavier plant as dead time."""
    axis = AxisParams(mass=NOMINAL.mass * mass, motor_tau=NOMINAL.motor_tau * tau)
    ku, pu, ku_h, pu_h = _relay_points(axis, n, gain, 0.3)
    m = LoopModel.fit_shape(ku, pu, ku_h, pu_h, 0.3, nominal=NOMINAL)
    assert (m.mass_scale, m.tau_scale) == (pytest.approx(mass, rel=0.1), pytest.approx(tau, rel=0.1))
    assert abs(m.dead_samples - n) <= 1 and m.gain == pytest.approx(gain, rel=0.02)
    assert m.plant.mass == pytest.approx(axis.mass, rel=0.1)
    assert ("mass x" in m.describe()) == ((m.mass_scale, m.tau_scale) != (1.0, 1.0))
    if (mass, n) == (2.0, 0):
        assert LoopModel.fit(ku, pu, nominal=NOMINAL).dead_samples * DT > 0.03


@pytest.mark.parametrize("kwargs, what", [
    (dict(hysteresis_ratio=0.0), "hysteresis_ratio = 0.0: expected h / a in (0, 1)"),
    (dict(hysteresis_ratio=1.0), "hysteresis_ratio = 1.0"),
    (dict(ku_h=-1.0), "ku_h = -1.0: expected a finite value > 0 N/mm"),
    (dict(pu_h=1e-3), "pu_h = 0.001: expected a period longer than two control periods"),
    (dict(scales=[1.0, -2.0]), "scales = [1.0, -2.0]: expected finite factors > 0"),
])
def test_a_bad_second_point_is_refused_in_one_line(kwargs, what):
    args = {"ku": 2.35, "pu": 0.646, "ku_h": 1.25, "pu_h": 0.892, "hysteresis_ratio": 0.27,
            **kwargs}
    with pytest.raises(ValueError) as exc:
        LoopModel.fit_shape(nominal=NOMINAL, **args)
    assert what in str(exc.value) and "\n" not in str(exc.value)


def test_certified_means_stable_with_the_gain_margin_too():
    m = LoopModel(NOMINAL, 106, 1.0)
    one = m.unstable_roots(GRID) == 0
    margin = m.unstable_roots(GRID, m.gain_margin) == 0
    assert (m.certified(GRID) == (one & margin)).all()
    assert not (m.certified(GRID) & ~one).any()
    assert (LoopModel(NOMINAL, 106, 1.0, gain_margin=1.0).certified(GRID) == one).all()


@pytest.mark.parametrize("kwargs, what", [
    (dict(ku=0.0, pu=1.0), "ku = 0.0: expected a finite value > 0 N/mm"),
    (dict(ku=math.nan, pu=1.0), "ku = nan"),
    (dict(ku=True, pu=1.0), "ku = True"),
    (dict(ku=1.0, pu=-1.0), "pu = -1.0: expected a finite value > 0 s"),
    (dict(ku=1.0, pu=1e-3), "expected a period longer than two control periods"),
    (dict(ku=1.0, pu=60.0), "of dead time, expected at most 5 s"),
    (dict(ku=1.0, pu=1.0, gain_margin=0.5), "gain_margin = 0.5: expected a finite factor >= 1"),
])
def test_a_bad_relay_point_or_margin_is_refused_in_one_line(kwargs, what):
    with pytest.raises(ValueError) as exc:
        LoopModel.fit(nominal=NOMINAL, **kwargs)
    assert what in str(exc.value) and "\n" not in str(exc.value)


def test_a_bad_model_field_is_refused_in_one_line():
    for kw, what in ((dict(dead_samples=-1), "dead_samples = -1"),
                     (dict(dead_samples=int(MAX_DEAD_S / DT) + 1), "dead_samples = 5001"),
                     (dict(dead_samples=2.0), "dead_samples = 2.0"),
                     (dict(gain=0.0), "gain = 0.0")):
        args = {"dead_samples": 3, "gain": 1.0, **kw}
        with pytest.raises(ValueError, match=what):
            LoopModel(NOMINAL, **args)


# -- against the simulator: the relay through the link, then the sets it certifies --------------

@pytest.fixture(scope="module")
def loop_100():
    """The benchmark's loop_100 condition (100 ms each way, PID beside the master) and its
    model, from ZN's relay experiment on it."""
    from cathlab.autotune import autotune_zn
    from cathlab.scenario import load_scenario, resolve_scenario
    from experiments.conditions import condition

    base = load_scenario(resolve_scenario("adaptive"))
    s = condition(base, "loop_100")
    r = autotune_zn(s, seed=1000)
    ctl = s.controller
    return s, LoopModel.fit(r.ku, r.pu, nominal=base.plant.axial, dt=ctl.dt,
                            d_scale=ctl.d_scale, d_filter_tau=ctl.d_filter_tau)


def _max_error(s, gains, seconds: int = 30) -> float:
    from cathlab.lockstep import run_lockstep
    from cathlab.tuners import TunedGains
    from slave import Gains

    run = s.edit(setpoints={**s.setpoints, "count": seconds}, duration_s=None)
    tuner = TunedGains("x", {"axial": Gains(*gains), "rotation": s.controller.rotation})
    return run_lockstep(run, tuner=tuner, seed=10_084, trace=False).metrics.max_error_mm


def test_on_the_100_ms_loop_the_model_finds_the_network_delay(loop_100):
    _s, m = loop_100
    # 2 x 100 ms of link plus the lockstep's sampling of it: 200-210 ms beyond the sample delay
    assert 0.200 <= m.dead_samples * m.dt <= 0.210
    assert m.gain == pytest.approx(1.0, abs=0.1)  # the plant is the nominal one


def test_the_second_relay_reads_the_heavier_carriage_as_mass_not_dead_time():
    """The benchmark's mass x2 condition in the simulator (MuJoCo, the relay on the slave): the
    one-point fit reads more than 30 ms of dead time; with the hysteresis relay's second point
    the fit reads mass x2 (within 10 %) and at most 2 ms of dead time. A relay hysteresis out of
    range is refused in one line."""
    from cathlab.autotune import autotune_zn, identify_loop
    from cathlab.scenario import load_scenario, resolve_scenario
    from experiments.conditions import condition

    base = load_scenario(resolve_scenario("adaptive"))
    s = condition(base, "mass_x2")
    plain = identify_loop(s, nominal=base.plant.axial, seed=1000)
    shaped = identify_loop(s, nominal=base.plant.axial, seed=1000, shape=True)
    assert plain.dead_samples * plain.dt > 0.030 and plain.mass_scale == 1.0
    assert shaped.mass_scale == pytest.approx(2.0, rel=0.1)
    assert shaped.dead_samples * shaped.dt <= 0.002
    for bad in (-0.1, math.inf):
        with pytest.raises(ValueError, match=r"hysteresis_mm = .*: expected a finite width >= 0"):
            autotune_zn(s, hysteresis_mm=bad)


def test_the_benchmark_s_shape_methods_get_the_shape_model_and_score_over_10_periods():
    """The benchmark's identified model for a shape method is the two-relay fit (mass x2 read
    as such), for the other identified methods the one-point fit, cached apart; the rank
    methods' periods are those the README states."""
    from cathlab.scenario import load_scenario, resolve_scenario
    from experiments.benchmark import IDENTIFIED, Task, _scenario, identified_model

    base = load_scenario(resolve_scenario("adaptive"))
    data = base.to_data(resolved=True)
    bdir = str(base.base_dir) if base.base_dir else None
    common = dict(base=data, base_dir=bdir, condition="mass_x2", train_seed=0,
                  eval_seed=10_001, setpoints=24, warmup=14, policy=str(CAP_POLICY))
    s = _scenario(data, bdir, "mass_x2", 24)
    shaped = identified_model(Task(method="drl-loop-cap-shape-rank48-only", **common), s)
    plain = identified_model(Task(method="drl-loop-cap-ident-rank48-only", **common), s)
    assert shaped.mass_scale == pytest.approx(2.0, rel=0.1) and plain.mass_scale == 1.0
    assert {m for m, how in IDENTIFIED.items() if how.shape} == {
        "drl-loop-cap-shape-only", "drl-loop-cap-shape-rank-only",
        "drl-loop-cap-shape-rank48-only"}
    assert IDENTIFIED["drl-loop-cap-shape-rank-only"].rank == 4
    assert {m: how.periods for m, how in IDENTIFIED.items() if how.rank is not None} == {
        "drl-loop-cap-ident-rank-only": 1, "drl-loop-cap-ident-rank48-only": 1,
        "drl-loop-cap-ident-rank48-p10-only": 10, "drl-loop-cap-shape-rank-only": 10,
        "drl-loop-cap-shape-rank48-only": 10}


@pytest.mark.slow
def test_on_the_100_ms_loop_what_the_model_certifies_holds_and_what_it_rejects_diverges(loop_100):
    """The start gains and a set the loop-delay cap allowed at 100 ms diverge in the simulator,
    and the model rejects them; two sets it certifies hold."""
    s, m = loop_100
    rejected = [(1.2, 1.0, 0.01), (0.8, 0.05, 0.8)]
    accepted = [(0.2, 0.05, 0.2), (0.2, 0.3, 0.8)]
    assert m.certified(rejected).tolist() == [False, False]
    assert m.certified(accepted).tolist() == [True, True]
    for g in rejected:
        assert _max_error(s, g) > 2.0, g
    for g in accepted:
        assert _max_error(s, g) < 0.5, g


# -- the live tuner's mask ----------------------------------------------------------------------

CAP_POLICY = ROOT / "policies" / "adaptive" / "adaptive-loop-cap-only-s3.pt"


def test_with_a_model_every_pick_on_a_loop_is_certified_and_without_the_loop_flag_none_is_masked():
    from slave import Gains
    from tuner.base import TuningObservation
    from tuner.drl import DrlTuner

    model = LoopModel(NOMINAL, 205, 1.0)
    start = {"axial": Gains(1.2, 1.0, 0.01)}
    rng = np.random.default_rng(0)

    def picks(tuner: DrlTuner, loop: bool) -> list[Gains]:
        tuner.loop = loop
        out = [tuner.reset(start)["axial"]]
        for k in range(12):
            errors = rng.normal(0.0, 0.02, 1000)
            obs = TuningObservation(t=float(k + 1), setpoint_mm=0.1, errors_mm=errors,
                                    gains={"axial": tuner.state.gains}, loop=loop,
                                    loop_latency_s=0.1 if loop else 0.0)
            new = tuner.update(obs)
            out.append(new["axial"] if new else out[-1])
        return out

    on = picks(DrlTuner(CAP_POLICY, model=model), True)
    assert model.certified([g.as_tuple() for g in on]).all(), on
    assert not model.certified([start["axial"].as_tuple()]).any()  # so the first pick moved
    # without the loop flag (the PID on the slave) the model changes nothing
    rng = np.random.default_rng(0)
    off_with = picks(DrlTuner(CAP_POLICY, model=model), False)
    rng = np.random.default_rng(0)
    off_without = picks(DrlTuner(CAP_POLICY), False)
    assert off_with == off_without


def test_a_model_that_certifies_nothing_leaves_the_policys_own_mask():
    from slave import Gains
    from tuner.drl import DrlTuner

    hopeless = LoopModel(NOMINAL, 2000, 50.0)  # 2 s of dead time and x50: nothing holds
    t = DrlTuner(CAP_POLICY, model=hopeless)
    t.loop = True
    t.reset({"axial": Gains(1.2, 1.0, 0.01)})
    assert not t.state.certified_actions().any()
    plain = DrlTuner(CAP_POLICY)
    plain.loop = True
    plain.reset({"axial": Gains(1.2, 1.0, 0.01)})
    assert (t.state.mask() == plain.state.mask()).all()


def test_rank_holds_the_model_s_best_of_the_policy_s_best_sets_from_reset():
    """rank=K: at reset the tuner commands, of the policy's K best allowed grid sets, the one
    whose step the model tracks best, and holds it whatever the windows show; with the model
    holding none of them stable the policy acts as without rank."""
    from slave import Gains
    from tuner.base import TuningObservation
    from tuner.drl import DrlTuner

    model = LoopModel(NOMINAL, 42, 0.86)  # the motor-lag x2 plant's fit (README)
    start = {"axial": Gains(1.2, 1.0, 0.01)}
    t = DrlTuner(CAP_POLICY, model=model, rank=4)
    first = t.reset(start)["axial"]
    assert len(t.ranked) == 4
    errs = [e for _, _, e in t.ranked]
    assert first == t.ranked[int(np.argmin(errs))][1] and t.held is not None
    plain = DrlTuner(CAP_POLICY).reset(start)["axial"]
    assert plain == t.ranked[0][1] and first != plain  # the policy's own first pick differs
    rng = np.random.default_rng(0)
    for k in range(6):
        obs = TuningObservation(t=float(k + 1), setpoint_mm=0.1 * (k % 2),
                                errors_mm=rng.normal(0.0, 0.05, 1000), gains={"axial": first})
        assert t.update(obs) is None
    hopeless = LoopModel(NOMINAL, 2000, 50.0)
    t = DrlTuner(CAP_POLICY, model=hopeless, rank=4)
    assert t.reset(start)["axial"] == plain and t.held is None


def test_rank_periods_scores_the_candidates_over_that_many_periods():
    """rank_periods=10: the ranked errors are the model's over 10 periods, and on the nominal
    plant's shape fit (seed 1,000) they pick (10, 0.3, 10) where one period picks
    (10, 0.05, 10); refused out of [1, 1000]."""
    from slave import Gains
    from tuner.drl import DrlTuner

    model = LoopModel(NOMINAL, 2, 1.031, mass_scale=1.07, tau_scale=0.93)
    start = {"axial": Gains(1.2, 1.0, 0.01)}
    one = DrlTuner(CAP_POLICY, model=model, rank=48).reset(start)["axial"]
    t = DrlTuner(CAP_POLICY, model=model, rank=48, rank_periods=10)
    ten = t.reset(start)["axial"]
    errs = model.step_errors([g.as_tuple() for _, g, _ in t.ranked], hold_s=t.period_s,
                             periods=10)
    assert [e for _, _, e in t.ranked] == pytest.approx(errs.tolist())
    assert ten == t.ranked[int(np.argmin(errs))][1]
    assert one.as_tuple() == pytest.approx((10.0, 0.05, 10.0))
    assert ten.as_tuple() == pytest.approx((10.0, 0.3, 10.0))
    for bad in (0, 1001, True):
        with pytest.raises(ValueError, match=r"rank_periods = .*: expected an integer in"):
            DrlTuner(CAP_POLICY, model=model, rank=4, rank_periods=bad)


@pytest.mark.parametrize("kwargs, what", [
    ({"rank": 4}, "rank needs model"),
    ({"rank": 0, "model": LoopModel(NOMINAL, 2, 1.0)}, "rank = 0: expected an integer >= 1"),
    ({"rank": 4, "model": LoopModel(NOMINAL, 2, 1.0), "online": True}, "rank does not apply"),
])
def test_rank_refuses_what_it_cannot_do(kwargs, what):
    from tuner.drl import DrlTuner

    with pytest.raises(ValueError, match=what):
        DrlTuner(CAP_POLICY, **kwargs)
    with pytest.raises(ValueError, match="needs a policy with the 'grid' action set"):
        DrlTuner(ROOT / "policies" / "paper-drl.pt", model=LoopModel(NOMINAL, 2, 1.0), rank=4)


def test_a_model_of_the_wrong_type_is_refused():
    from tuner.drl import DrlTuner

    with pytest.raises(TypeError, match="expected a tuner.loopmodel.LoopModel"):
        DrlTuner(CAP_POLICY, model=(205, 1.0))


@pytest.mark.slow
def test_the_identified_loop_keeps_a_diverging_benchmark_run_under_2_mm():
    """drl-loop-cap-only seed 3 leaves 2 mm on the full suite's loop_100, evaluation seed 10,001
    (docs/results/benchmark); the same policy deployed with the identified loop does not. The
    safety property of drl-loop-cap-ident-only: breaking the mask (ignoring the model) fails
    here."""
    from cathlab.scenario import load_scenario, resolve_scenario
    from experiments.benchmark import SUITES, Task, run_task

    base = load_scenario(resolve_scenario("adaptive"))
    suite = SUITES["full"]
    common = dict(base=base.to_data(resolved=True),
                  base_dir=str(base.base_dir) if base.base_dir else None, condition="loop_100",
                  train_seed=3, eval_seed=10_001, setpoints=suite.setpoints, warmup=suite.warmup,
                  policy=str(CAP_POLICY))
    capped = run_task(Task(method="drl-loop-cap-only", **common))
    identified = run_task(Task(method="drl-loop-cap-ident-only", **common))
    assert capped["unstable"], capped
    assert not identified["unstable"] and identified["max_error_mm"] < 1.0, identified


# -- the command line -----------------------------------------------------------------------------

LOOP_100 = ["--set", "network.topology=master", "--set", "network.master_to_slave.delay_s=0.1",
            "--set", "network.slave_to_master.delay_s=0.1", "--set", "setpoints.count=16"]


def test_run_identify_says_what_it_found_and_holds_only_certified_gains(capsys, tmp_path,
                                                                         monkeypatch):
    import json

    from cathlab.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["run", "adaptive", *LOOP_100, "--tuner", "drl", "--policy", str(CAP_POLICY),
                 "--identify", "--json"]) == 0
    out = capsys.readouterr()
    assert "identified loop: 205 ms of dead time" in out.err
    summary = json.loads(out.out)
    g = summary["final_gains"]["axial"]
    assert summary["max_error_mm"] < 2.0
    model = LoopModel(NOMINAL, 205, 1.04)
    assert model.certified([(g["kp"], g["ki"], g["kd"])]).all(), g


@pytest.mark.parametrize("args, what", [
    (["--tuner", "zn", "--identify"], "--identify applies to --tuner drl (without --gains); got "
                                      "tuner 'zn'"),
    (["--tuner", "drl", "--identify", "--set", "network.topology=master",
      "--set", "network.master_to_slave.delay_s=6.0"], "--identify: "),
])
def test_run_identify_refuses_what_it_cannot_do_in_one_line(args, what, capsys, tmp_path,
                                                           monkeypatch):
    from cathlab.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["run", "adaptive", "--policy", str(CAP_POLICY), "--set", "setpoints.count=12",
                 *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and what in err[0], err
