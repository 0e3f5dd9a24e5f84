"""`cathlab config` prints the whole resolved scenario and it loads back as the same scenario;
`cathlab params` documents every key of every table with a unit and a reason; `--set
setpoints.kind=...` switches kinds from the command line."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
from dataclasses import fields, replace
from pathlib import Path

import pytest

from cathlab.cli import main
from cathlab.cli.scenario import portable
from cathlab.scenario import TABLES, describe, load_scenario, load_scenario_text, resolve_scenario
from conftest import SCENARIOS
from net.channel import Impairments
from procs import ROOT

CSV = "time_s,position_mm\n0.0,0.0\n0.5,0.1\n1.0,0.05\n"
TRAIN = ["train.mass=[1.0, 1.5]", "train.topologies=['slave', 'master']", "train.loss=[0.0, 0.0]"]

CASES = {
    **{p.stem: (p.stem, []) for p in sorted(SCENARIOS.glob("*.toml"))},
    "flexible": ("paper", ["plant.variant=flexible", "plant.flexible.wall_friction=0.2"]),
    "backlash-edited": ("paper", ["plant.variant=backlash", "plant.backlash.half_width_m=1e-5"]),
    # plant.rotation.travel: the default, 4 pi rad from the axial mapping, fails the (0, 10] range.
    "rotation+safe-gains": ("paper", ["plant.rotation.mass=0.5", "plant.rotation.travel=6.0",
                                      "safety.safe_gains.kp=0.5",
                                      "safety.safe_gains.ki=0.1", "safety.safe_gains.kd=0.2"]),
    "master-topology": ("paper", ["network.topology=master", "network.master_to_slave.delay_s=0.02",
                                  "network.slave_to_tuner.outages=[[1.0, 2.0]]"]),
    "train": ("paper", TRAIN),
    "file-setpoints": ("paper", ["setpoints.kind=file", "setpoints.path=sp.csv"]),
}


def _loaded(name: str, sets: list[str], tmp_path: Path):
    path = resolve_scenario(name)
    if any("sp.csv" in s for s in sets):  # a relative setpoint file beside a copy of the scenario
        (tmp_path / "sp.csv").write_text(CSV)
        path = tmp_path / "copy.toml"
        path.write_text(resolve_scenario(name).read_text())
    return path, load_scenario(path, overrides=sets or None)


def _argv(path: Path, sets: list[str]) -> list[str]:
    return [str(path), *[a for s in sets for a in ("--set", s)]]


@pytest.mark.parametrize("case", CASES)
def test_config_prints_every_table_and_loads_back_as_the_same_scenario(case, tmp_path, capsys,
                                                                        monkeypatch):
    name, sets = CASES[case]
    path, scenario = _loaded(name, sets, tmp_path)
    assert main(["config", *_argv(path, sets)]) == 0
    text = capsys.readouterr().out
    elsewhere = tmp_path / "elsewhere"  # loads from any folder: a setpoint file's path is absolute
    elsewhere.mkdir()
    (elsewhere / "resolved.toml").write_text(text)
    monkeypatch.chdir(elsewhere)
    back = load_scenario(elsewhere / "resolved.toml")
    assert replace(back, base_dir=None) == replace(portable(scenario), base_dir=None)
    data = tomllib.loads(text)
    for table in ("plant", "controller", "tuner", "master", "network", "safety", "setpoints"):
        assert table in data, table
    # every default is written out: each spec field of each table, each impairment of each link
    assert set(data["plant"]["axial"]) == {f.name for f in fields(scenario.plant.axial)}
    assert set(data["safety"]) >= {f.name for f in fields(scenario.safety) if "range" in f.metadata}
    for d in ("master_to_slave", "slave_to_master", "tuner_to_slave", "slave_to_tuner"):
        assert set(data["network"][d]) == {f.name for f in fields(Impairments)}, d
    assert {"gain_min", "gain_max", "period_s", "name"} <= set(data["tuner"])
    assert ("train" in data) == (scenario.train is not None)
    if case == "train":
        assert data["train"]["mass"] == [1.0, 1.5] and back.train.topologies == ("slave", "master")


@pytest.mark.parametrize("case", CASES)
def test_params_documents_every_key_of_every_table(case, tmp_path, capsys):
    name, sets = CASES[case]
    path, scenario = _loaded(name, sets, tmp_path)
    rows = describe(scenario)
    keys = {p.key for p in rows}
    assert {k.split(".")[0] for k in keys} == set(TABLES)
    undocumented = [p.key for p in rows if not p.why.strip()]
    assert not undocumented, undocumented
    data = scenario.to_data(resolved=True)

    def leaves(d, prefix):
        for k, v in d.items():
            yield from leaves(v, f"{prefix}.{k}") if isinstance(v, dict) else [f"{prefix}.{k}"]

    for table in TABLES:
        if table in data:
            missing = set(leaves(data[table], table)) - keys
            assert not missing, missing
    by_key = {p.key: p for p in rows}
    assert by_key["plant.axial.mass"].unit == "kg" and by_key["tuner.period_s"].unit == "s"
    assert by_key["master.publish_hz"].unit == "Hz" and by_key["network.state_hz"].unit == "Hz"
    assert by_key["network.slave_to_tuner.delay_s"].unit == "s"
    assert by_key["network.slave_to_tuner.delay_s"].why.startswith("slave -> tuner")
    assert by_key["controller.rotation.kp"].unit == "N m/deg"
    assert by_key["controller.axial.kp"].unit == "N/mm"
    assert by_key["train.delay_s"].unit == "s" and by_key["train.mass"].unit == "x"
    assert main(["params", *_argv(path, sets), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert [r["key"] for r in printed] == [p.key for p in rows]
    if case == "train":
        assert by_key["train.mass"].value == [1.0, 1.5]
    if case == "rotation+safe-gains":
        assert by_key["plant.rotation.mass"].value == 0.5 and by_key["plant.rotation.mass"].unit == "kg"
        assert by_key["safety.safe_gains.kd"].value == 0.2
    else:
        assert by_key["safety.safe_gains"].value is None


def test_params_table_lists_one_table_with_units(capsys):
    assert main(["params", "paper", "--table", "tuner"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "[tuner]"
    assert {line.split()[0] for line in out[1:]} == {"tuner.name", "tuner.gain_min", "tuner.gain_max",
                                                     "tuner.period_s"}
    period = next(line for line in out if line.startswith("tuner.period_s"))
    assert period.split()[1:3] == ["1", "s"]


def cathlab(*args: str, cwd: Path = ROOT):
    return subprocess.run([sys.executable, "-m", "cathlab", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=120, env={**os.environ})


def test_set_switches_the_setpoint_kind_from_the_command_line(tmp_path):
    """paper's gaussian table has count, mean_mm, std_mm: switching kind drops them."""
    r = cathlab("config", "paper", "--set", "setpoints.kind=constant", "--set", "setpoints.value_mm=0.2",
                "--set", "setpoints.duration_s=2.0")
    assert r.returncode == 0, r.stderr
    sp = tomllib.loads(r.stdout)["setpoints"]
    assert sp == {"kind": "constant", "value_mm": 0.2, "duration_s": 2.0, "hold_s": 1.0}
    (tmp_path / "sp.csv").write_text(CSV)
    r = cathlab("run", "paper", "--set", "setpoints.kind=file", "--set",
                f"setpoints.path={tmp_path / 'sp.csv'}", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["n_setpoints"] == 3
    r = cathlab("run", "paper", "--set", "setpoints.kind=sine", "--set", "setpoints.count=3")
    assert r.returncode == 2 and r.stderr.strip().startswith("cathlab: error: setpoints.count: unknown key"), r.stderr


def test_config_of_an_edited_scenario_runs_like_the_edits(tmp_path):
    """The resolved file is a scenario in its own right: running it gives the same summary."""
    sets = ["setpoints.count=3", "plant.variant=backlash", "controller.axial.kp=0.8"]
    r = cathlab("config", "paper", *[a for s in sets for a in ("--set", s)])
    assert r.returncode == 0, r.stderr
    (tmp_path / "resolved.toml").write_text(r.stdout)
    direct = cathlab("run", "paper", *[a for s in sets for a in ("--set", s)], "--json")
    via = cathlab("run", str(tmp_path / "resolved.toml"), "--json")
    assert direct.returncode == via.returncode == 0, (direct.stderr, via.stderr)
    assert json.loads(direct.stdout) == json.loads(via.stdout)
    assert load_scenario_text(r.stdout).plant.backlash is not None
