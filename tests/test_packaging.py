"""A plain (non-editable) install carries the shipped data and runs without the repository."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from procs import ROOT

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel built from a copy of the tracked files (the build leaves the checkout alone)."""
    tmp = tmp_path_factory.mktemp("pkg")
    src = tmp / "src"
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True,
                           ).stdout.decode().split("\0")
    for name in filter(None, files):
        s, d = ROOT / name, src / name
        d.parent.mkdir(parents=True, exist_ok=True)
        if s.is_symlink():
            os.symlink(os.readlink(s), d)
        elif s.is_file():
            shutil.copy2(s, d)
    out = tmp / "dist"
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps",
                    "--no-build-isolation", "-q", "-w", str(out)], check=True, timeout=300)
    (whl,) = out.glob("cathlab-*.whl")
    return whl


def test_the_wheel_ships_the_scenarios_and_the_grids(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = {p.name for p in (ROOT / "cathlab" / "scenarios").glob("*.toml")}
    assert {"paper.toml", "constant.toml"} <= shipped
    assert {f"cathlab/scenarios/{n}" for n in shipped} <= names
    assert {"experiments/grids/small.toml", "experiments/grids/default.toml"} <= names


def test_an_installed_copy_runs_a_shipped_scenario_outside_the_checkout(wheel, tmp_path):
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target",
                    str(target), str(wheel)], check=True, timeout=300)
    env = {**os.environ, "PYTHONPATH": str(target)}
    code = ("import cathlab.cli, experiments.sweep, sys; "
            "assert cathlab.cli.__file__.startswith(sys.argv[1]), cathlab.cli.__file__; "
            "assert (experiments.sweep.GRIDS / 'small.toml').is_file(); "
            "sys.exit(cathlab.cli.main(['run', 'paper', '--set', 'setpoints.count=2', '--json']))")
    r = subprocess.run([sys.executable, "-c", code, str(target)], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert '"scenario": "paper"' in r.stdout
