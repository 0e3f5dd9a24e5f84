"""The MuJoCo plant: Eq. 1 plus motor lag, variants, step ratio, sensors, accessors."""

from __future__ import annotations

import math
from dataclasses import replace

import control as ct
import numpy as np
import pytest

from sim import AxisParams, Plant, PlantParams, SensorParams, substeps
from sim.params import check_fields


def test_open_loop_step_matches_linear_model_within_one_percent():
    """MuJoCo's rigid plant vs python-control's forced_response of the same linear model."""
    p = PlantParams.for_variant("rigid")
    a = p.axial
    plant = Plant(p, control_dt=1e-3)
    force = 1.0  # N, well inside the 5 N limit
    n = 10_000
    x = np.empty(n)
    for i in range(n):
        plant.apply(force, 0.0)
        plant.step()
        x[i] = plant.carriage_position()
    s = ct.tf("s")
    g = 1 / ((a.motor_tau * s + 1) * (a.mass * s**2 + a.damping * s + a.stiffness))
    t = (np.arange(n) + 1) * 1e-3
    _, x_lin = ct.forced_response(g, T=np.concatenate([[0.0], t]), U=force)
    x_lin = x_lin[1:]
    final = force / a.stiffness
    assert abs(x[-1] - final) / final < 0.01  # reached the static deflection u/k
    assert np.max(np.abs(x - x_lin)) <= 0.01 * final


def test_step_ratio_must_be_an_integer():
    assert substeps(2e-3, 1e-3) == 2
    assert Plant(PlantParams(), control_dt=2e-3).n_substeps == 2
    with pytest.raises(ValueError, match="positive integer"):
        Plant(PlantParams(), control_dt=1.5e-3)
    with pytest.raises(ValueError, match="positive integer"):
        substeps(0.5e-3, 1e-3)
    with pytest.raises(ValueError, match="control_dt"):
        substeps(float("nan"), 1e-3)


def test_two_substeps_advance_two_physics_steps():
    plant = Plant(PlantParams(), control_dt=2e-3)
    plant.step()
    assert plant.time == pytest.approx(2e-3)


@pytest.mark.parametrize("variant", ["rigid", "friction", "backlash"])
def test_variants_build_and_move(variant):
    plant = Plant(PlantParams.for_variant(variant))
    for _ in range(500):
        plant.apply(2.0, 0.5)
        plant.step()
    assert plant.carriage_position() > 0
    assert plant.rotation_angle() > 0
    assert (plant.tip_position() is not None) == (variant == "backlash")


def test_backlash_tip_stays_within_dead_band_of_carriage():
    p = PlantParams.for_variant("backlash")
    band = p.backlash.half_width_m
    plant = Plant(p)
    b = p.backlash
    lags, speeds = [], []
    for i in range(6000):
        plant.apply(1.0 if (i // 1500) % 2 == 0 else -1.0, 0.0)
        plant.step()
        lags.append(plant.tip_position() - plant.carriage_position())
        speeds.append(abs(plant.carriage_velocity()))
    lags = np.array(lags[500:])
    # Pushing forward the tip trails behind, pulling it trails ahead: a hysteresis loop whose
    # width is the dead band plus the elastic stretch of the shaft under the tip's drag.
    stretch = (b.tip_frictionloss + b.tip_damping * max(speeds)) / b.link_stiffness
    assert lags.min() < -band and lags.max() > band
    assert np.abs(lags).max() < 1.1 * (band + stretch)


def test_friction_holds_carriage_below_breakaway_force():
    p = PlantParams.for_variant("friction")
    assert p.axial.frictionloss > 0
    plant = Plant(p)
    for _ in range(2000):
        plant.apply(0.5 * p.axial.frictionloss, 0.0)
        plant.step()
    assert abs(plant.carriage_position()) < 1e-6
    rigid = Plant(PlantParams.for_variant("rigid"))
    for _ in range(2000):
        rigid.apply(0.5 * p.axial.frictionloss, 0.0)
        rigid.step()
    assert rigid.carriage_position() > 1e-4


def test_actuator_saturates_at_force_limit_and_ignores_nan():
    p = PlantParams()
    plant = Plant(p)
    plant.apply(1e6, -1e6)
    assert plant.data.ctrl[0] == p.axial.force_limit
    assert plant.data.ctrl[1] == -p.rotation_axis.force_limit
    assert plant.nonfinite_commands == 0
    plant.apply(float("nan"), float("nan"))
    assert plant.data.ctrl[0] == 0.0 and plant.data.ctrl[1] == 0.0
    plant.apply(float("inf"), 0.5)  # an infinite command is a fault too, not full force
    assert plant.data.ctrl[0] == 0.0 and plant.data.ctrl[1] == 0.5
    assert plant.nonfinite_commands == 2


def test_motor_lag_is_first_order_with_its_time_constant():
    p = PlantParams()
    plant = Plant(p)
    tau = p.axial.motor_tau
    for _ in range(int(round(tau / 1e-3))):
        plant.apply(1.0, 0.0)
        plant.step()
    fx, _ = plant.motor_forces()
    assert fx == pytest.approx(1 - math.exp(-1), abs=0.02)


def test_encoder_quantises_and_is_seeded():
    p = PlantParams()
    a, b, c = Plant(p, seed=1), Plant(p, seed=1), Plant(p, seed=2)
    for plant in (a, b, c):
        plant.apply(1.0, 0.1)
        for _ in range(300):
            plant.step()
    ra = [a.measure() for _ in range(50)]
    rb = [b.measure() for _ in range(50)]
    rc = [c.measure() for _ in range(50)]
    assert ra == rb and ra != rc
    q = p.sensor.axial_resolution
    for x, _ in ra:
        assert abs(x / q - round(x / q)) < 1e-6
    true = a.carriage_position()
    assert max(abs(x - true) for x, _ in ra) <= q / 2 + 5 * p.sensor.axial_noise_std


def test_named_accessors_agree_with_mujoco_state():
    plant = Plant(PlantParams.for_variant("backlash"))
    plant.apply(1.0, 0.2)
    for _ in range(200):
        plant.step()
    qpos, qvel = plant.data.qpos, plant.data.qvel
    assert plant.carriage_position() == pytest.approx(qpos[0])
    assert plant.rotation_angle() == pytest.approx(qpos[1])
    assert plant.tip_position() == pytest.approx(qpos[2])
    assert plant.carriage_velocity() == pytest.approx(qvel[0])
    assert plant.rotation_velocity() == pytest.approx(qvel[1])


def test_same_seed_same_trajectory():
    def traj(seed):
        plant = Plant(PlantParams.for_variant("backlash"), seed=seed)
        out = []
        for i in range(400):
            plant.apply(math.sin(i / 50), 0.0)
            plant.step()
            out.append((plant.measure(), plant.tip_position()))
        return out

    assert traj(3) == traj(3)


def test_bad_parameters_name_field_value_and_range():
    with pytest.raises(ValueError, match=r"AxisParams.mass = -1.0: expected a finite number in \(0"):
        check_fields(AxisParams(mass=-1.0))
    with pytest.raises(ValueError, match="variant"):
        PlantParams(variant="wobbly")
    with pytest.raises(ValueError, match=r"SensorParams.axial_noise_std = nan"):
        PlantParams(sensor=SensorParams(axial_noise_std=float("nan")))
    with pytest.raises(ValueError, match="expected one of"):
        PlantParams.for_variant("nope")


def test_rotation_axis_is_axial_model_in_degrees():
    p = PlantParams()
    r = p.rotation_axis
    assert r.mass / p.axial.mass == pytest.approx((180 / math.pi) / 1000)
    explicit = replace(p, rotation=AxisParams(mass=2.0))
    assert explicit.rotation_axis.mass == 2.0
