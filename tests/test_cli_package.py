"""The command line as a package: small modules, a light entry point, the experiments reached
only by their typed functions, whose defaults are the ones the help texts state."""

from __future__ import annotations

import argparse
import importlib
import inspect
import re
import subprocess
import sys
from pathlib import Path

import pytest

from cathlab.cli import build_parser
from cathlab.cli.experiments import EXPERIMENTS
from procs import ROOT


def test_every_module_of_the_cli_package_is_under_500_lines():
    sizes = {p.name: len(p.read_text().splitlines()) for p in (ROOT / "cathlab" / "cli").glob("*.py")}
    assert len(sizes) >= 7 and max(sizes.values()) < 500, sizes


def test_importing_the_cli_loads_nothing_heavy():
    """So that main() holds the signal handlers before MuJoCo, SciPy or torch start loading."""
    code = ("import sys, cathlab.cli; heavy = {'mujoco', 'scipy', 'torch', 'zenoh', 'cathlab.cli.entry'}"
            " & set(sys.modules); assert not heavy, heavy")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr


def test_the_names_other_modules_import_from_cathlab_cli_are_there():
    import cathlab.cli as cli

    for name in ("main", "build_parser", "SHIPPED", "int_in", "SEED", "resolve_scenario", "format_table"):
        assert getattr(cli, name) is not None, name
    assert cli.SHIPPED == ROOT / "cathlab" / "scenarios"


def _options(name: str) -> dict[str, argparse.Action]:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return {a.dest: a for a in sub.choices[name]._actions if a.help and a.dest != "help"}


def _text(value: object) -> str:
    if isinstance(value, Path) and value.is_absolute():
        value = value.relative_to(ROOT)
    if isinstance(value, (tuple, list)):
        return ",".join(map(str, value))
    return str(value)


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_the_defaults_an_experiments_help_states_are_its_functions(name):
    exp = EXPERIMENTS[name]
    params = inspect.signature(getattr(importlib.import_module(f"experiments.{exp.module}"),
                                       exp.function)).parameters
    checked = 0
    for dest, action in _options(name).items():
        stated = re.search(r"\(default ([^):;]+)\)", action.help)
        if dest not in params or stated is None or params[dest].default is inspect.Parameter.empty:
            continue
        assert stated.group(1) == _text(params[dest].default), (name, dest, action.help)
        checked += 1
    assert checked >= {"reproduce": 9, "sweep": 1, "robustness": 4}.get(name, 0), checked


@pytest.mark.parametrize("module", ["sweep", "reproduce", "report", "robustness", "figures",
                                    "recording_plot"])
def test_python_m_experiments_x_is_the_cathlab_command(module):
    command = next(k for k, e in EXPERIMENTS.items() if e.module == module)
    shim = subprocess.run([sys.executable, "-m", f"experiments.{module}", "--help"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    cli = subprocess.run([sys.executable, "-m", "cathlab", command, "--help"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert shim.returncode == cli.returncode == 0, shim.stderr
    assert shim.stdout == cli.stdout and f"usage: cathlab {command}" in cli.stdout


def _help(command: str, dest: str) -> str:
    return " ".join(_options(command)[dest].help.split())


def test_the_help_names_every_agent_preset_and_every_learned_method_with_its_files():
    """The lists in ``train --agent``, ``benchmark --policies`` and ``--methods`` are written
    out by hand (the CLI must not import the agent or the experiments to build its help); a
    preset, method or suite added without them fails here. Also the README's ``cathlab train``
    line."""
    from experiments.benchmark import POLICY_PREFIXES
    from tuner.drl.config import PRESETS

    agent = _help("train", "agent")
    missing = [p for p in PRESETS if not re.search(rf"\({re.escape(p)}\)|\b{re.escape(p)}\b", agent)]
    assert not missing, f"train --agent help lacks {missing}"
    line = next(x for x in (ROOT / "README.md").read_text().splitlines()
                if x.startswith("cathlab train [SCENARIO] [--agent "))
    listed = line.split("[--agent ", 1)[1].split("]", 1)[0].split("|")
    assert listed == list(PRESETS), listed
    from experiments.benchmark import SUITES

    assert tuple(_options("benchmark")["suite"].choices) == tuple(SUITES)
    policies, methods = _help("benchmark", "policies"), _help("benchmark", "methods")
    for method, prefix in POLICY_PREFIXES.items():
        assert f"{prefix}-s<k>.pt ({method})" in policies, method
        assert re.search(rf"[ ,]{re.escape(method)}[ ,]", methods), method
