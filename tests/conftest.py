"""Shared fixtures: shipped scenario paths and quiet plants for exact comparisons."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import pytest

from leaks import no_process_left_behind  # noqa: F401  (session-wide: nothing left running)
from sim import PlantParams, SensorParams

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"

#: (command line, stderr, exit status) of each bad-input case run (tests/test_bad_input.py).
BAD_INPUT_TABLE = pytest.StashKey[list]()


def pytest_configure(config: pytest.Config) -> None:
    config.stash[BAD_INPUT_TABLE] = []


def pytest_terminal_summary(terminalreporter, exitstatus, config: pytest.Config) -> None:
    """The bad-input table, printed after the run (and written as markdown to
    ``$CATHLAB_BAD_INPUT_TABLE`` when set)."""
    rows = config.stash.get(BAD_INPUT_TABLE, [])
    if not rows:
        return
    terminalreporter.section(f"bad input: {len(rows)} command lines, one line each on stderr")
    w = min(60, max(len(r[0]) for r in rows))
    for argv, err, status in rows:
        terminalreporter.line(f"{argv.ljust(w)}  {status:>3}  {err}")
    target = os.environ.get("CATHLAB_BAD_INPUT_TABLE")
    if target:
        def cell(text: str) -> str:
            return text.replace("|", "\\|")

        lines = ["| command line | exit | stderr (one line) |", "|---|---|---|"]
        lines += [f"| `{cell(a)}` | {s} | {cell(e)} |" for a, e, s in rows]
        Path(target).write_text("\n".join(lines) + "\n")


@pytest.fixture
def ideal_sensor_params() -> PlantParams:
    """The rigid plant with a perfect encoder (no quantisation, no noise)."""
    return replace(PlantParams.for_variant("rigid"),
                   sensor=SensorParams(axial_resolution=0.0, axial_noise_std=0.0,
                                       rotation_resolution=0.0, rotation_noise_std=0.0))
