"""Lockstep runner and CLI: determinism, the JSON contract, one-line errors, --help."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from cathlab.cli import build_parser, main
from cathlab.lockstep import run_lockstep
from cathlab.scenario import load_scenario
from conftest import SCENARIOS

SMALL = ["setpoints.count=8"]


def test_same_seed_same_metrics_other_seed_other_setpoints():
    s = load_scenario(SCENARIOS / "paper.toml", overrides=SMALL)
    a, b, c = run_lockstep(s), run_lockstep(s), run_lockstep(s, seed=1)
    assert a.summary() == b.summary()
    assert (a.carriage == b.carriage).all()
    assert not (a.setpoint == c.setpoint).all()
    assert a.summary()["final_error_mm"] != c.summary()["final_error_mm"]


def test_backlash_reports_carriage_and_tip():
    s = load_scenario(SCENARIOS / "backlash.toml", overrides=["setpoints.count=4"])
    summary = run_lockstep(s).summary()
    assert "tip" in summary and summary["tip"]["final_error_mm"]["mean"] >= 0


def test_cli_json_contract(capsys):
    assert main(["run", str(SCENARIOS / "paper.toml"), "--json", "--set", "setpoints.count=5"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("rms_error_mm", "max_error_mm", "n_setpoints"):
        assert key in out
    assert set(out["final_error_mm"]) >= {"mean", "std"}
    assert out["n_setpoints"] == 5


def test_cli_table_and_shipped_name(capsys):
    assert main(["run", "constant"]) == 0
    out = capsys.readouterr().out
    assert "final error (mm)" in out and "constant" in out


@pytest.mark.parametrize(
    ("argv", "pattern"),
    [
        (["run", "no/such/file.toml"], "scenario file not found: no/such/file.toml"),
        (["run", "paper", "--set", "plant.axial.mass=-1"], "plant.axial.mass = -1: expected"),
        (["run", "paper", "--set", "setpoints.count=abc"], "setpoints.count = 'abc': expected an integer"),
    ],
)
def test_cli_bad_input_one_line_exit_2(argv, pattern, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and pattern in err and err.startswith("cathlab: error: ")


def test_help_lists_every_command_with_one_line():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    names = set(sub.choices)
    assert {"run", "demo", "scenarios", "params"} <= names
    helps = {a.dest: a.help for a in sub._choices_actions}
    assert all(helps[n] and "\n" not in helps[n] for n in names)


def test_console_script_help_runs():
    out = subprocess.run([sys.executable, "-m", "cathlab", "--help"], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0
    for name in ("run", "demo", "scenarios", "params"):
        assert name in out.stdout


def test_unknown_tuner_lists_known_ones():
    from tuner import make_tuner

    with pytest.raises(ValueError, match="expected one of fixed"):
        make_tuner("magic")


def test_master_topology_puts_the_network_inside_the_loop():
    """With the PID on the master side, 2 x 50 ms in the loop destabilises the base gains,
    while the card's topology (PID on the slave) only sees the setpoints late."""
    base = ["setpoints.count=6", "network.master_to_slave.delay_s=0.05",
            "network.slave_to_master.delay_s=0.05"]
    card = run_lockstep(load_scenario(SCENARIOS / "paper.toml", overrides=base)).summary()
    loop = run_lockstep(load_scenario(SCENARIOS / "paper.toml",
                                      overrides=[*base, "network.topology=master"])).summary()
    none = run_lockstep(load_scenario(SCENARIOS / "paper.toml",
                                      overrides=["setpoints.count=6", "network.topology=master"]))
    assert card["max_error_mm"] < 0.5
    assert loop["max_error_mm"] > 10 * card["max_error_mm"]
    # with no impairment the two topologies are the same loop
    plain = run_lockstep(load_scenario(SCENARIOS / "paper.toml", overrides=["setpoints.count=6"]))
    assert (none.carriage == plain.carriage).all()


@pytest.mark.parametrize(("argv", "message"), [
    (["train", "--episodes", "0"], "argument --episodes: '0': expected an integer >= 1"),
    (["train", "--steps", "-5"], "argument --steps: '-5': expected an integer >= 1"),
    (["train", "--env-steps", "0"], "argument --env-steps: '0': expected an integer >= 1"),
    (["run", "paper", "--seed", "-1"], "argument --seed: '-1': expected an integer in [0, 2147483647]"),
    (["demo", "--seed", "x"], "argument --seed: 'x': expected an integer in [0, 2147483647]"),
    (["tune", "paper", "--tuner", "optimal", "--workers", "0"], "argument --workers: '0'"),
    (["sweep", "--jobs", "-3"], "argument --jobs: '-3': expected an integer >= 1"),
    (["reproduce", "--trials", "0"], "argument --trials: '0': expected an integer >= 1"),
    (["robustness", "--seeds", "0"], "argument --seeds: '0': expected an integer >= 1"),
])
def test_bad_integers_are_usage_errors_naming_the_range(argv, message, capsys):
    from cathlab.cli import main

    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_a_closed_pipe_is_not_a_traceback():
    from procs import ROOT

    # `true` exits before cathlab has imported, so every write meets a closed pipe
    r = subprocess.run(f"{sys.executable} -m cathlab params paper | true", shell=True,
                       capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert "Traceback" not in r.stderr and "BrokenPipe" not in r.stderr, r.stderr
