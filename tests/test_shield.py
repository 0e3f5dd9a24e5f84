"""The stability shield (tuner/shield.py): it must cut a diverging loop short, never trip on a
stable one, and leave the learning tuner's bookkeeping where the trip left the gains.

The loop that diverges: the PID beside the master (``network.topology = "master"``) with 50 ms
each way, at gains that suit the plant without the network (3, 1.5, 3). Unshielded its error
grows to ~3.9 mm within 15 s; shielded it stays under 1 mm.
"""

from __future__ import annotations

import numpy as np
import pytest

from cathlab.env import PidTuningEnv
from cathlab.lockstep import run_lockstep
from cathlab.scenario import load_scenario
from net import Impairments
from slave import GainBounds, Gains
from tuner.base import FixedTuner
from tuner.shield import Shield, ShieldConfig

BOUNDS = GainBounds(0.01, 10.0)
HIGH = Gains(3.0, 1.5, 3.0)


class Shielded(FixedTuner):
    """Fixed gains with a shield: the shield alone decides any change."""

    name = "fixed"

    def __init__(self, gains: Gains, shield: Shield | None, rotation: Gains) -> None:
        super().__init__({"axial": gains, "rotation": rotation})
        self.shield = shield


def _delayed_loop(count: int = 15, delay_s: float = 0.05):
    s = load_scenario("scenarios/adaptive.toml").with_overrides(
        [f"setpoints.count={count}", "network.topology=master"])
    for d in ("master_to_slave", "slave_to_master"):
        s = s.with_impairments(d, Impairments(delay_s=delay_s))
    return s


def test_shield_cuts_a_diverging_delayed_loop_short():
    s = _delayed_loop()
    bare = run_lockstep(s, tuner=Shielded(HIGH, None, s.controller.rotation), seed=1)
    shield = Shield(ShieldConfig(), BOUNDS)
    t = Shielded(HIGH, shield, s.controller.rotation)
    run = run_lockstep(s, tuner=t, seed=1)
    assert bare.metrics.max_error_mm > 2.0  # the case is a real divergence
    assert shield.trips >= 1
    assert run.metrics.max_error_mm < 1.2, run.metrics.max_error_mm
    final = run.gains_log[-1][1]["axial"]
    assert final.kp < HIGH.kp * 0.5 and final.kd < HIGH.kd * 0.5  # backed off, all three
    assert run.link["gains_rejected"] == 0  # within the slave's max_gain_rate


@pytest.mark.parametrize("overrides", [[], ["setpoints.mean_mm=1.0", "setpoints.std_mm=0.5"],
                                       ["plant.variant=friction"], ["plant.variant=backlash"]],
                         ids=["nominal", "amplitude_x10", "friction", "backlash"])
def test_shield_never_trips_on_a_stable_loop(overrides):
    s = load_scenario("scenarios/adaptive.toml").with_overrides(["setpoints.count=20", *overrides])
    for g in (Gains(1.2, 1.0, 0.01), HIGH, Gains(10, 0.3, 10), Gains(1.4, 4.3, 1.1),
              Gains(0.2, 0.05, 0.2)):
        shield = Shield(ShieldConfig(), BOUNDS)
        run_lockstep(s, tuner=Shielded(g, shield, s.controller.rotation), seed=3)
        assert shield.trips == 0, (overrides, g)


def test_shield_rule_on_sequences():
    sh = Shield(ShieldConfig(growth=1.25, floor_mm=0.05, holdoff_s=0.3), BOUNDS)
    g = Gains(1, 1, 1)
    # a step, then a decaying oscillation: quiet
    for i, e in enumerate([0.1, 0.08, -0.06, 0.04, -0.02, 0.01]):
        assert sh.check(t=0.01 * i, error_mm=e, setpoint_mm=0.1, gains=g) is None
    # a new step mid-swing is allowed its size
    assert sh.check(t=0.1, error_mm=0.25, setpoint_mm=0.35, gains=g) is None
    assert sh.check(t=0.11, error_mm=-0.2, setpoint_mm=0.35, gains=g) is None
    # growing swings trip, once per holdoff
    assert sh.check(t=0.2, error_mm=0.4, setpoint_mm=0.35, gains=g) is not None
    assert sh.check(t=0.3, error_mm=-0.9, setpoint_mm=0.35, gains=g) is None  # held off
    assert sh.check(t=0.6, error_mm=2.0, setpoint_mm=0.35, gains=g) is not None
    assert sh.trips == 2
    # never right before a decision (the slave's gain-rate limit would refuse the decision)
    sh.reset()
    sh.check(t=0.0, error_mm=0.1, setpoint_mm=0.1, gains=g)
    assert sh.check(t=0.1, error_mm=-1.0, setpoint_mm=0.1, gains=g, until_decision=0.05) is None
    assert sh.check(t=0.1, error_mm=1.5, setpoint_mm=0.1, gains=g, until_decision=0.5) is not None
    # a non-finite error trips
    sh.reset()
    sh.check(t=0.0, error_mm=0.1, setpoint_mm=0.1, gains=g)
    assert sh.check(t=0.5, error_mm=float("nan"), setpoint_mm=0.1, gains=g) is not None


@pytest.mark.parametrize("field, value", [("growth", 1.0), ("backoff", 1.0), ("backoff", 0.0),
                                          ("floor_mm", float("nan")), ("holdoff_s", -1.0)])
def test_shield_config_names_the_bad_value(field, value):
    with pytest.raises(ValueError, match=f"ShieldConfig.{field} = "):
        ShieldConfig(**{field: value})


def test_env_with_shield_steps_from_where_the_trip_left_the_gains():
    s = _delayed_loop(count=16)
    env = PidTuningEnv(s, discrete=True, base_gains=HIGH, shield=True, zero_first=10,
                       actions="grid", features="adaptive", randomize=False)
    env.reset(seed=1)
    trips, info = 0, {}
    for _ in range(16):
        _, _, terminated, _, info = env.step(0)  # keep the gains: only the shield changes them
        assert not terminated
        if info["shield_trips"] > trips:
            trips = info["shield_trips"]
            break
    assert trips >= 1
    applied = env.core.pid_axial.gains
    assert applied.kp < HIGH.kp
    _, _, _, _, info = env.step(0)  # "keep" now keeps the backed-off gains
    assert np.allclose(info["commanded_gains"].as_tuple(), applied.as_tuple())
    assert env.stack.slave.stats["gains_rejected"] == 0


class Insistent(Shielded):
    """Commands the same (diverging) gains at every decision, as a policy that prefers them."""

    def update(self, obs):  # noqa: ANN001, ANN201
        return {"axial": self._gains["axial"]}


def test_after_a_trip_later_commands_stay_under_the_ceiling():
    s = _delayed_loop(count=20)
    shield = Shield(ShieldConfig(), BOUNDS)
    run = run_lockstep(s, tuner=Insistent(HIGH, shield, s.controller.rotation), seed=1)
    assert shield.trips >= 1 and shield.ceiling is not None
    assert run.metrics.max_error_mm < 1.2, run.metrics.max_error_mm
    later = [g["axial"] for _, g in run.gains_log[1:]]  # every change after the start
    assert later and all(g.kp <= 0.3 * HIGH.kp + 1e-12 and g.kd <= 0.3 * HIGH.kd + 1e-12
                         for g in later), later
