"""The tuners through the product's face: cathlab tune / run --tuner, saved gains, fairness."""

from __future__ import annotations

import json

import pytest

from cathlab.cli import main
from cathlab.lockstep import run_lockstep
from cathlab.scenario import ScenarioError, load_scenario
from cathlab.tuners import build_tuner, load_gains, save_gains, tune
from conftest import SCENARIOS
from slave import Gains

SMALL = ["setpoints.count=6"]


@pytest.fixture(autouse=True)
def _tmp_cwd(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # tuned/ files land in a scratch folder


@pytest.fixture(scope="module")
def small():
    return load_scenario(SCENARIOS / "paper.toml", overrides=SMALL)


@pytest.mark.parametrize("name", ["fixed", "zn", "fuzzy"])
def test_run_prints_the_table_for_each_tuner(name, capsys):
    assert main(["run", str(SCENARIOS / "paper.toml"), "--tuner", name, "--set", SMALL[0]]) == 0
    out = capsys.readouterr().out
    assert f"tuner                 {name}" in out and "final error (mm)" in out


def test_optimal_is_never_worse_than_zn_on_its_own_scenario(small):
    """Both are fixed PIDs; optimal searched the paper's bounds on this very scenario."""
    gains, details = tune(small, "optimal", maxiter=6, popsize=6)
    assert details["evaluations"] > 10
    from cathlab.tuners import TunedGains

    opt = run_lockstep(small, tuner=TunedGains("optimal", gains)).summary()
    zn = run_lockstep(small, tuner=build_tuner("zn", small)).summary()
    base = run_lockstep(small, tuner=build_tuner("fixed", small)).summary()
    assert opt["iae_mm_s"] <= zn["iae_mm_s"]
    assert opt["final_error_mm"]["mean"] <= zn["final_error_mm"]["mean"]
    assert opt["final_error_mm"]["mean"] < base["final_error_mm"]["mean"]
    lo, hi = small.tuner.bounds.lo, small.tuner.bounds.hi
    assert all(lo <= v <= hi for v in gains["axial"].as_tuple())


def test_tune_saves_and_run_uses_the_saved_gains(capsys):
    paper = str(SCENARIOS / "paper.toml")
    assert main(["tune", paper, "--tuner", "zn", "--set", SMALL[0]]) == 0
    out = capsys.readouterr().out
    assert "ku_n_per_mm" in out and "saved tuned/paper.zn.json" in out
    name, gains = load_gains("tuned/paper.zn.json")
    assert name == "zn" and gains["axial"].kp > 1.0  # ZN lands above the paper's bounds
    # run --tuner zn now uses the file: edit it and see the edit take effect
    doc = json.load(open("tuned/paper.zn.json"))
    doc["gains"]["axial"] = [0.5, 0.2, 0.5]
    json.dump(doc, open("tuned/paper.zn.json", "w"))
    assert main(["run", paper, "--tuner", "zn", "--json", "--set", SMALL[0]]) == 0
    assert json.loads(capsys.readouterr().out)["final_gains"]["axial"]["kp"] == 0.5


def test_gains_file_errors_are_named(tmp_path, small):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ScenarioError, match="bad.json: not a gains file"):
        load_gains(bad)
    with pytest.raises(ScenarioError, match="gains file not found: .*missing.json"):
        load_gains(tmp_path / "missing.json")
    bad.write_text(json.dumps({"format": 1, "gains": {"axial": [1, "x", 0]}}))
    with pytest.raises(ScenarioError, match=r"gains.axial = \[1, 'x', 0\]"):
        load_gains(bad)
    path = save_gains(tmp_path / "g.json", small, "zn", {"axial": Gains(1, 2, 3)})
    assert load_gains(path)[1]["axial"] == Gains(1.0, 2.0, 3.0)


def test_gains_outside_controller_limits_are_refused_with_bounds(tmp_path, capsys):
    g = tmp_path / "g.json"
    g.write_text(json.dumps({"format": 1, "tuner": "x", "gains": {"axial": [50.0, 1.0, 0.1]}}))
    rc = main(["run", str(SCENARIOS / "paper.toml"), "--gains", str(g), "--set", SMALL[0]])
    assert rc == 2
    assert "gains.axial.kp = 50.0: expected a finite gain in [0.01, 10]" in capsys.readouterr().err


def test_unknown_tuner_lists_the_known_ones(small):
    with pytest.raises(ScenarioError, match="expected one of fixed, zn, optimal, fuzzy"):
        build_tuner("magic", small)
    with pytest.raises(ScenarioError, match="tuner.name = 'magic': expected one of fixed, zn"):
        small.with_overrides(['tuner.name="magic"'])
