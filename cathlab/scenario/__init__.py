"""Scenario files (TOML): one file describes a whole run.

A scenario names the plant variant and its parameters, the controller and its gains, the tuner,
the setpoints, the duration and the seed. It is validated once, here, at the edge: an unknown
key, a wrong type or an out-of-range value fails with one line naming the key, the value and the
allowed range. ``--set key=value`` overrides use the same dotted keys.

Example:
    >>> s = load_scenario_text('seed = 3\\n[setpoints]\\nkind = "constant"\\nvalue_mm = 1.0\\n')
    >>> s.seed, s.setpoints["kind"], s.plant.variant
    (3, 'constant', 'rigid')
"""

from cathlab.scenario.configs import (
    DIRECTIONS,
    MasterConfig,
    NetworkConfig,
    Scenario,
    ScenarioError,
    TunerConfig,
)
from cathlab.scenario.describe import TABLES, Param, describe
from cathlab.scenario.reader import (
    describe_fields,
    load_scenario,
    load_scenario_data,
    load_scenario_text,
    parse_assignment,
)
from cathlab.scenario.shipped import DEFAULT_SCENARIO, SHIPPED, resolve_scenario, shipped_names
from cathlab.scenario.train import TrainConfig, apply_draw
from cathlab.scenario.writer import to_data, to_toml

__all__ = [
    "DEFAULT_SCENARIO",
    "DIRECTIONS",
    "MasterConfig",
    "Param",
    "NetworkConfig",
    "Scenario",
    "SHIPPED",
    "ScenarioError",
    "TABLES",
    "TrainConfig",
    "TunerConfig",
    "apply_draw",
    "describe",
    "describe_fields",
    "load_scenario",
    "load_scenario_data",
    "load_scenario_text",
    "parse_assignment",
    "resolve_scenario",
    "shipped_names",
    "to_data",
    "to_toml",
]
