"""Ziegler-Nichols by relay autotune: Ku and Pu against python-control, the ZN table, failures."""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import replace

import control as ct
import pytest

from sim import AxisParams, PlantParams
from slave import BASE_GAINS, D_SCALE, Gains
from tuner import ZieglerNicholsTuner, known_tuners, make_tuner
from tuner.zn import AutotuneError, relay_autotune, zn_gains

DT = 1e-3


def linear_margin(p: PlantParams, dt: float = DT) -> tuple[float, float]:
    """Gain margin (N/mm) and phase-crossover period (s) of the rigid axial loop, python-control.

    plant_mm(s) = 1000 / ((tau s + 1)(m s^2 + c s + k)), ZOH at the control period, times the
    one-sample control delay z^-1 of SlaveCore.
    """
    a = p.axial
    s = ct.tf("s")
    g = 1000.0 / ((a.motor_tau * s + 1) * (a.mass * s**2 + a.damping * s + a.stiffness))
    pd = ct.c2d(g, dt, "zoh") * ct.tf([1], [1, 0], dt)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # python-control's 'frd' fallback note
        gm, _pm, wg, _wp = ct.margin(pd)
    return float(gm), 2 * math.pi / float(wg)


@pytest.fixture(scope="module")
def rigid() -> PlantParams:
    return PlantParams.for_variant("rigid")


@pytest.fixture(scope="module")
def reference(rigid) -> tuple[float, float]:
    return linear_margin(rigid)


def test_reference_is_what_the_params_promise(reference):
    ku_ref, pu_ref = reference
    assert ku_ref == pytest.approx(2.42, abs=0.01)
    assert pu_ref == pytest.approx(0.632, abs=0.005)


@pytest.mark.parametrize("sensor", ["measured", "true"])
def test_relay_ku_pu_match_python_control_within_10_percent(rigid, reference, sensor):
    ku_ref, pu_ref = reference
    r = relay_autotune(rigid, control_dt=DT, sensor=sensor)
    assert abs(r.ku / ku_ref - 1) < 0.10, (r.ku, ku_ref)
    assert abs(r.pu / pu_ref - 1) < 0.10, (r.pu, pu_ref)
    # In fact the describing-function estimate is within 5 % here.
    assert abs(r.ku / ku_ref - 1) < 0.05 and abs(r.pu / pu_ref - 1) < 0.05
    assert r.cycles_used == 4 and r.cycles_seen >= 6
    assert max(r.periods) <= 1.01 * min(r.periods)
    assert r.ku == pytest.approx(4 * r.relay_amplitude / (math.pi * r.amplitude))
    assert r.gains == zn_gains(r.ku, r.pu, d_scale=D_SCALE)


def test_relay_estimate_does_not_depend_on_the_relay_amplitude(rigid):
    """A linear plant: Ku and Pu are properties of the plant, not of d."""
    kus, pus = zip(*[(r.ku, r.pu) for r in (relay_autotune(rigid, relay_fraction=f)
                                            for f in (0.05, 0.15, 0.5))], strict=True)
    assert max(kus) / min(kus) < 1.02 and max(pus) / min(pus) < 1.02


def test_rotation_axis_matches_the_axial_axis(rigid):
    """The rotation axis is the axial model mapped mm -> degree: the same Ku, Pu (encoder aside)."""
    ax = relay_autotune(rigid, axis="axial", sensor="true")
    rot = relay_autotune(rigid, axis="rotation", sensor="true")
    assert rot.ku == pytest.approx(ax.ku, rel=0.03)
    assert rot.pu == pytest.approx(ax.pu, rel=0.02)


def test_hysteresis_lowers_the_oscillation_frequency(rigid):
    plain = relay_autotune(rigid)
    hyst = relay_autotune(rigid, hysteresis=0.05)
    assert hyst.pu > plain.pu


def test_deterministic_for_a_seed(rigid):
    assert relay_autotune(rigid, seed=3) == relay_autotune(rigid, seed=3)


def test_zn_table_arithmetic():
    g = zn_gains(2.0, 0.8)
    kp = 0.6 * 2.0
    assert g.kp == pytest.approx(kp)
    assert g.ki == pytest.approx(kp / (0.8 / 2))
    assert g.kd == pytest.approx(kp * (0.8 / 8) / D_SCALE)
    # The derivative action the PID applies (d_scale * kd) is kp * Td whatever the D-scale.
    for d_scale in (0.1, 0.5, 1.0):
        assert d_scale * zn_gains(2.0, 0.8, d_scale=d_scale).kd == pytest.approx(kp * 0.1)


@pytest.mark.parametrize("ku, pu, d_scale, name", [
    (0.0, 0.5, 0.1, "ku"), (-1.0, 0.5, 0.1, "ku"), (math.nan, 0.5, 0.1, "ku"),
    (1.0, 0.0, 0.1, "pu"), (1.0, math.inf, 0.1, "pu"), (1.0, 0.5, 0.0, "d_scale"),
])
def test_zn_table_rejects_bad_input(ku, pu, d_scale, name):
    with pytest.raises(AutotuneError, match=rf"^{name} = "):
        zn_gains(ku, pu, d_scale=d_scale)


def test_tiny_force_limit_fails_clearly_within_the_time_cap():
    weak = PlantParams(axial=AxisParams(force_limit=1e-4))
    t0 = time.perf_counter()
    with pytest.raises(AutotuneError, match="never switched") as info:
        relay_autotune(weak, max_time_s=60.0)
    assert time.perf_counter() - t0 < 5.0  # 60 s of simulated time is well under a second here
    msg = str(info.value)
    assert "1.5e-05 N" in msg and "60 s" in msg and "relay_fraction" in msg


def test_zero_relay_amplitude_fails_at_once(rigid):
    t0 = time.perf_counter()
    with pytest.raises(AutotuneError, match=r"relay_amplitude = 0.0: expected .* \(0, 5\] N"):
        relay_autotune(rigid, relay_amplitude=0.0)
    with pytest.raises(AutotuneError, match=r"relay_fraction = 0: expected .* \(0, 1\]"):
        relay_autotune(rigid, relay_fraction=0)
    assert time.perf_counter() - t0 < 0.5


def test_too_short_a_budget_says_how_many_cycles_it_saw(rigid):
    with pytest.raises(AutotuneError, match=r"only 0 full cycle\(s\).*raise max_time_s"):
        relay_autotune(rigid, max_time_s=0.5)


def test_an_unsettled_limit_cycle_reports_the_spread(rigid):
    # Sampling makes successive cycles differ by ~0.3 %: an impossible tolerance is never met.
    with pytest.raises(AutotuneError, match=r"no stable limit cycle.*periods differ by"):
        relay_autotune(rigid, rel_tol=1e-9, max_time_s=5.0)


@pytest.mark.parametrize("kwargs, match", [
    ({"axis": "yaw"}, r"axis = 'yaw': expected one of axial, rotation"),
    ({"sensor": "ideal"}, r"sensor = 'ideal'"),
    ({"control_dt": 0.0}, r"control_dt = 0.0: expected .* \(0, 1\] s"),
    ({"hysteresis": -0.1}, r"hysteresis = -0.1: expected .* \[0, 100\] mm"),
    ({"cycles": 1}, r"cycles = 1: expected an integer in \[2, 1000\]"),
    ({"skip_cycles": 1.5}, r"skip_cycles = 1.5: expected an integer"),
    ({"rel_tol": 0.0}, r"rel_tol = 0.0"),
    ({"max_time_s": -1.0}, r"max_time_s = -1.0: expected .* \(0, 3600\] s"),
    ({"relay_amplitude": 6.0}, r"relay_amplitude = 6.0: expected .* \(0, 5\] N"),
    ({"delay_ticks": 2}, r"delay_ticks = 2: expected 0 or 1"),
    ({"setpoint": math.nan}, r"setpoint = nan"),
])
def test_bad_parameters_are_named(rigid, kwargs, match):
    with pytest.raises(AutotuneError, match=match):
        relay_autotune(rigid, **kwargs)


def test_control_period_must_be_whole_physics_steps(rigid):
    with pytest.raises(AutotuneError, match="whole number of physics steps"):
        relay_autotune(rigid, control_dt=1.5e-3)


def test_tuner_is_registered_and_gives_zn_gains(rigid):
    assert {"zn", "optimal", "fixed"} <= set(known_tuners())
    t = make_tuner("zn", plant_params=rigid, control_dt=DT)
    assert isinstance(t, ZieglerNicholsTuner) and t.name == "zn"
    start = {"axial": BASE_GAINS, "rotation": Gains(0.5, 0.5, 0.5)}
    g = t.reset(start, seed=1)
    expect = relay_autotune(rigid).gains
    assert g["axial"] == expect
    assert g["rotation"] == Gains(0.5, 0.5, 0.5)  # rotation="keep"
    assert g["axial"].kp == pytest.approx(1.40, abs=0.05)
    first = t.results["axial"]
    assert t.reset(start, seed=2)["axial"] == expect and t.results["axial"] is first  # cached
    assert t.update(None) is None  # type: ignore[arg-type]
    # Inside the controller's default safety bounds [0.01, 10], outside the paper's [0.01, 1].
    assert all(0.01 <= v <= 10.0 for v in expect.as_tuple()) and expect.kp > 1.0


def test_tuner_can_autotune_the_rotation_axis(rigid):
    t = ZieglerNicholsTuner(rigid, rotation="zn", sensor="true")
    g = t.reset({"axial": BASE_GAINS, "rotation": BASE_GAINS})
    assert g["rotation"] == relay_autotune(rigid, axis="rotation", sensor="true").gains


def test_tuner_rejects_unknown_and_reserved_keywords(rigid):
    with pytest.raises(TypeError, match="unexpected keyword 'relay_amp'.*relay_amplitude"):
        ZieglerNicholsTuner(rigid, relay_amp=1.0)
    with pytest.raises(TypeError, match="'axis'"):
        ZieglerNicholsTuner(rigid, axis="rotation")
    with pytest.raises(AutotuneError, match="rotation = 'both'"):
        ZieglerNicholsTuner(rigid, rotation="both")
    with pytest.raises(AutotuneError, match="plant_params"):
        ZieglerNicholsTuner("rigid")  # type: ignore[arg-type]


def test_zn_tuner_failure_surfaces_at_reset():
    t = ZieglerNicholsTuner(replace(PlantParams(), axial=AxisParams(force_limit=1e-4)),
                            max_time_s=5.0)
    with pytest.raises(AutotuneError, match="never switched"):
        t.reset({"axial": BASE_GAINS, "rotation": BASE_GAINS})



@pytest.mark.parametrize("kwargs, match", [
    ({"hysteresis": -1.0}, r"hysteresis = -1.0"),
    ({"control_dt": 1.5e-3}, r"whole number of physics steps"),
    ({"relay_amplitude": 0.0}, r"relay_amplitude = 0.0"),
    ({"rotation": "zn", "relay_amplitude": 5.0,
      "plant_params": replace(PlantParams(), rotation=AxisParams(force_limit=1.0))},
     r"relay_amplitude = 5.0: expected .* \(0, 1\] N m \(the rotation force limit\)"),
])
def test_tuner_validates_its_options_at_construction(rigid, kwargs, match):
    kwargs = {"plant_params": rigid, **kwargs}
    with pytest.raises(AutotuneError, match=match):
        ZieglerNicholsTuner(**kwargs)
