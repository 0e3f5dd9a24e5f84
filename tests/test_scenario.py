"""Scenario files: shipped ones load, bad input fails in one line naming key, value and range."""

from __future__ import annotations

import pytest

from cathlab.scenario import ScenarioError, load_scenario, load_scenario_text, parse_assignment
from conftest import SCENARIOS


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.toml")), ids=lambda p: p.stem)
def test_shipped_scenarios_load(path):
    s = load_scenario(path)
    assert s.name == path.stem
    assert s.source().windows()


def test_paper_scenario_is_the_papers_protocol():
    s = load_scenario(SCENARIOS / "paper.toml")
    assert s.setpoints == {"kind": "gaussian", "mean_mm": 0.1, "std_mm": 0.05, "count": 100,
                           "hold_s": 1.0}
    assert s.controller.axial.as_tuple() == (1.2, 1.0, 0.01)
    assert s.controller.d_scale == 0.1
    assert (s.tuner.bounds.lo, s.tuner.bounds.hi) == (0.01, 1.0)
    assert len(s.source().windows()) == 100


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ("colour = 1", r"^colour: unknown key \(allowed here: .*seed"),
        ("[plant]\nmas = 1", r"^plant.mas: unknown key"),
        ("[plant.axial]\nmass = 'heavy'", r"^plant.axial.mass = 'heavy' \(str\): expected a number in \(0, 10000\] kg$"),
        ("[plant.axial]\nmass = -2.0", r"^plant.axial.mass = -2.0: expected a number in \(0, 10000\] kg$"),
        ("[plant]\nvariant = 'wobbly'", r"^plant.variant = 'wobbly': expected one of rigid, friction, backlash"),
        ("seed = -1", r"^seed = -1: expected an integer in \[0, "),
        ("seed = true", r"^seed = True \(bool\): expected an integer"),
        ("[controller]\nrate_hz = 0", r"^controller.rate_hz = 0: expected a number in \[1, 20000\] Hz$"),
        ("[controller.axial]\nkp = 50.0", r"^controller.axial.kp = 50.0: expected a number in \[0.01, 10\]$"),
        ("[controller]\ngain_min = 2.0\ngain_max = 1.0", r"controller.gain_min = 2.0: expected < gain_max"),
        ("[tuner]\nname = 'magic'", r"^tuner.name = 'magic': expected one of fixed"),
        ("[setpoints]\nkind = 'gaussian'\nstd_mm = -1", r"^setpoints.std_mm = -1: expected a finite number in \[0, 150\] mm$"),
        ("[setpoints]\nkind = 'gaussian'\nholds = 1", r"^setpoints.holds: unknown key for kind 'gaussian'"),
        ("[setpoints]\nkind = 'file'\npath = 'missing.csv'", r"^setpoint file not found: .*missing.csv"),
        ("[plant]\nvariant = 'rigid'\n[plant.backlash]\nhalf_width_m = 1e-5", r"only allowed with plant.variant"),
        ("seed = = 3", r"not valid TOML"),
    ],
)
def test_bad_scenarios_fail_in_one_line(text, pattern):
    with pytest.raises(ScenarioError, match=pattern) as info:
        load_scenario_text(text)
    assert "\n" not in str(info.value)


def test_missing_scenario_file_names_the_path(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(ScenarioError, match=f"scenario file not found: {missing}"):
        load_scenario(missing)


def test_overrides_are_validated_like_the_file():
    s = load_scenario(SCENARIOS / "paper.toml", overrides=["setpoints.count=7", "plant.variant=friction"])
    assert s.setpoints["count"] == 7 and s.plant.variant == "friction"
    with pytest.raises(ScenarioError, match=r"^plant.axial.mass = 0: expected"):
        s.with_overrides(["plant.axial.mass=0"])
    with pytest.raises(ScenarioError, match="expected key=value"):
        s.with_overrides(["plant.axial.mass"])


def test_parse_assignment_types():
    assert parse_assignment("a.b=3") == ("a.b", 3)
    assert parse_assignment("a=0.5") == ("a", 0.5)
    assert parse_assignment("a=[1, 2]") == ("a", [1, 2])
    assert parse_assignment("a=friction") == ("a", "friction")
    assert parse_assignment('a="x y"') == ("a", "x y")


def test_setpoint_file_relative_to_scenario(tmp_path):
    (tmp_path / "sp.csv").write_text("time_s,position_mm\n0,0.1\n0.5,0.2\n")
    (tmp_path / "s.toml").write_text("[setpoints]\nkind='file'\npath='sp.csv'\n")
    s = load_scenario(tmp_path / "s.toml")
    src = s.source()
    assert src.value(0.7) == pytest.approx((0.2e-3, 0.0))
    assert src.windows() == [(0.0, 0.5), (0.5, 1.0)]
