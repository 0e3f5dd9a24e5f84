"""The ``flexible`` variant: a flexcomp catheter pushed by the carriage through a curved vessel.

Its cost is printed by ``test_speed_ratio_is_reported`` (run with ``-s``).
"""

from __future__ import annotations

import math
import time

import mujoco
import numpy as np
import pytest

from cathlab.scenario import ScenarioError, load_scenario_text
from sim import Plant, PlantParams
from sim.mjcf import build_mjcf, vessel_path
from sim.params import FlexibleParams
from slave.core import SlaveCore

_SETPOINTS = '[setpoints]\nkind = "constant"\nvalue_mm = 0.1\n'


def _warnings(plant: Plant) -> dict[str, int]:
    """MuJoCo warnings raised so far, by name (empty when the simulation stayed healthy)."""
    names = list(mujoco.mjtWarning.__members__)[: len(plant.data.warning)]
    return {n: w.number for n, w in zip(names, plant.data.warning, strict=True) if w.number}


def _ramp_cycle(core: SlaveCore) -> tuple[np.ndarray, np.ndarray]:
    """PID-track 0 -> 1 mm in 2 s, hold 1 s, back to 0 in 2 s, hold 0.5 s; (carriage, tip) in m."""
    a = 1e-3
    prof = np.concatenate([np.linspace(0, a, 2000), np.full(1000, a), np.linspace(a, 0, 2000),
                           np.zeros(500)])
    c, t = np.empty(len(prof)), np.empty(len(prof))
    plant = core.plant
    for i, s in enumerate(prof):
        core.set_setpoint(float(s), 0.0)
        core.tick()
        c[i], t[i] = plant.carriage_position(), plant.tip_position()
    return c, t


def test_flexible_variant_builds_at_rest_with_contacts_and_substeps():
    p = PlantParams.for_variant("flexible")
    plant = Plant(p)
    m = plant.model
    assert plant.n_substeps == 4 and p.timestep == 2.5e-4
    assert m.nflex == 1 and m.flex_dim[0] == 1 and m.flex_vertnum[0] == p.flexible.n_vertices
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_DISCRETE
    assert not m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert plant.time == 0.0
    assert plant.carriage_position() == 0.0 and plant.tip_position() == 0.0
    assert plant.data.ncon > 0  # the rod rests on the walls of the bend
    # The accessor reads qpos; after a forward pass it agrees with MuJoCo's own vertex position.
    path = vessel_path(p.flexible)
    rest = path.arc_length(*plant.data.flexvert_xpos[-1][:2])  # reset() ran mj_forward
    for _ in range(200):
        plant.apply(1.0, 0.3)
        plant.step()
    mujoco.mj_forward(m, plant.data)
    moved = path.arc_length(*plant.data.flexvert_xpos[-1][:2]) - rest
    assert plant.tip_position() == pytest.approx(moved, abs=1e-12)
    assert moved > 1e-6
    assert plant.rotation_angle() > 0  # the hinge is still on the carriage
    assert _warnings(plant) == {}


@pytest.mark.parametrize("variant", ["rigid", "friction", "backlash"])
def test_other_variants_keep_their_model(variant):
    xml = build_mjcf(PlantParams.for_variant(variant))
    assert "flexcomp" not in xml and "vessel" not in xml
    assert 'integrator="implicitfast"' in xml and '<flag contact="disable"/>' in xml
    assert PlantParams.for_variant(variant).flexible is None


def test_tip_lags_carriage_and_reverses_with_hysteresis():
    core = SlaveCore.build(PlantParams.for_variant("flexible"))
    c, t = _ramp_cycle(core)
    hold, end = 2999, len(c) - 1
    # Pushing into the bend, the rod first takes up its play in the lumen: the tip starts late
    # and ends short of the carriage, but it does follow.
    assert c[hold] == pytest.approx(1e-3, abs=0.1e-3)
    assert 0.5 * c[hold] < t[hold] < c[hold] - 10e-6
    i_start = int(np.argmax(t > 50e-6))
    assert c[i_start] > 80e-6  # a dead band at the carriage before the tip moves
    # Pulling back, it lags the other way: at the same carriage position the tip is further in
    # on the way out than on the way in, and it stays in when the carriage is back at zero.
    up = int(np.argmin(np.abs(c[:2000] - 0.5e-3)))
    down = 3000 + int(np.argmin(np.abs(c[3000:5000] - 0.5e-3)))
    assert t[down] - t[up] > 50e-6
    assert abs(c[end]) < 50e-6 and t[end] - c[end] > 10e-6
    assert _warnings(core.plant) == {}


def test_pid_push_and_pull_with_base_gains_is_stable_for_10_s():
    core = SlaveCore.build(PlantParams.for_variant("flexible"))  # the paper's base gains
    plant = core.plant
    worst = 0.0
    for sp in (1e-3, 0.0, 1e-3, 0.0):
        core.set_setpoint(sp, 0.0)
        for _ in range(2500):
            core.tick()
            tip = plant.tip_position()
            assert math.isfinite(tip) and math.isfinite(plant.carriage_position())
            worst = max(worst, abs(tip), abs(plant.carriage_position()))
    assert plant.time == pytest.approx(10.0)
    assert np.all(np.isfinite(plant.data.qpos)) and np.all(np.isfinite(plant.data.qvel))
    assert worst < 3e-3  # base gains overshoot ~70 %, never more than a few mm
    assert abs(plant.carriage_position()) < 0.3e-3 and abs(plant.tip_position()) < 0.5e-3
    assert _warnings(plant) == {}


def test_same_seed_same_trajectory_and_reset_replays_it():
    def traj(plant: Plant) -> list:
        out = []
        for i in range(300):
            plant.apply(2.0 * math.sin(i / 40), 0.0)
            plant.step()
            out.append((plant.measure(), plant.tip_position()))
        return out

    p = PlantParams.for_variant("flexible")
    a, b = Plant(p, seed=3), Plant(p, seed=3)
    ta = traj(a)
    assert ta == traj(b)
    assert max(abs(tip) for _, tip in ta) > 20e-6  # the tip moved, so the comparison means it
    a.reset()
    assert a.time == 0.0 and a.tip_position() == 0.0
    a.seed(3)
    assert traj(a) == ta
    assert traj(Plant(p, seed=4)) != ta  # sensor noise follows the seed


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("wall_friction", -0.1, r"FlexibleParams.wall_friction = -0.1: expected a finite number in \[0, 2\]"),
        ("young", float("nan"), r"FlexibleParams.young = nan: expected a finite number in \(0, 1e\+11\] Pa"),
        ("n_vertices", 2, r"FlexibleParams.n_vertices = 2: expected a finite number in \[3, 64\]"),
        ("n_vertices", 10.5, r"FlexibleParams.n_vertices = 10.5: expected an integer in \[3, 64\]"),
        ("straight_length", 0.3, r"FlexibleParams.straight_length = 0.3: expected < length = 0.3"),
        ("lumen_radius", 0.5e-3, r"FlexibleParams.lumen_radius = 0.0005: expected > diameter / 2"),
        ("bend_angle", 1.0, r"FlexibleParams.bend_angle = 1.0: expected > 1.974 rad"),
    ],
)
def test_bad_catheter_parameters_name_field_value_and_range(field, value, match):
    with pytest.raises(ValueError, match=match):
        FlexibleParams(**{field: value})


def test_catheter_parameters_belong_to_the_flexible_variant_only():
    with pytest.raises(ValueError, match=r"plant.flexible = None: .*PlantParams.for_variant"):
        PlantParams(variant="flexible")
    with pytest.raises(ValueError, match=r"plant.flexible = FlexibleParams"):
        PlantParams.for_variant("rigid", flexible=FlexibleParams())
    custom = PlantParams.for_variant("flexible", flexible=FlexibleParams(wall_friction=0.05))
    assert custom.flexible.wall_friction == 0.05 and custom.timestep == 2.5e-4


def test_scenario_reads_a_plant_flexible_table():
    s = load_scenario_text('[plant]\nvariant = "flexible"\n[plant.flexible]\nwall_friction = 0.1\n'
                           'n_vertices = 12\n' + _SETPOINTS)
    assert s.plant.flexible == FlexibleParams(wall_friction=0.1, n_vertices=12)
    assert s.plant.timestep == 2.5e-4
    assert Plant(s.plant).model.flex_vertnum[0] == 12
    with pytest.raises(ScenarioError, match=r"plant.flexible.wall_friction = -1: expected a number"):
        load_scenario_text('[plant]\nvariant = "flexible"\n[plant.flexible]\nwall_friction = -1\n'
                           + _SETPOINTS)
    with pytest.raises(ScenarioError, match=r"plant.flexible: only allowed with plant.variant"):
        load_scenario_text('[plant]\nvariant = "rigid"\n[plant.flexible]\nyoung = 1e8\n' + _SETPOINTS)


def test_speed_ratio_is_reported():
    """Control ticks per second of the flexible plant against the rigid one (the cost of the rod)."""

    def rate(variant: str, ticks: int) -> float:
        plant = Plant(PlantParams.for_variant(variant))
        t0 = time.process_time()  # CPU time: other processes on the machine do not count
        for i in range(ticks):
            plant.apply(0.5 if (i // 250) % 2 else -0.5, 0.0)
            plant.step()
        return ticks / (time.process_time() - t0)

    rigid, flexible = rate("rigid", 50_000), rate("flexible", 2_000)
    n_sub = Plant(PlantParams.for_variant("flexible")).n_substeps
    print(f"\ncontrol ticks per CPU second: rigid {rigid:,.0f}, flexible {flexible:,.0f} "
          f"({n_sub} physics steps per tick): flexible is {rigid / flexible:.0f}x slower")
    assert rigid > 3 * flexible
