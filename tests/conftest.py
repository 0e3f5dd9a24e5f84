"""Shared fixtures: shipped scenario paths and quiet plants for exact comparisons."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from leaks import no_process_left_behind  # noqa: F401  (session-wide: nothing left running)
from sim import PlantParams, SensorParams

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"


@pytest.fixture
def ideal_sensor_params() -> PlantParams:
    """The rigid plant with a perfect encoder (no quantisation, no noise)."""
    return replace(PlantParams.for_variant("rigid"),
                   sensor=SensorParams(axial_resolution=0.0, axial_noise_std=0.0,
                                       rotation_resolution=0.0, rotation_noise_std=0.0))
