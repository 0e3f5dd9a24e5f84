"""``cathlab scenarios | params``: what the shipped scenarios are and what their numbers mean."""

from __future__ import annotations

import argparse

from cathlab.cli.common import SHIPPED, load, scenario_args
from cathlab.scenario import ScenarioError, describe_fields, load_scenario


def cmd_scenarios(args: argparse.Namespace) -> int:
    for p in sorted(SHIPPED.glob("*.toml")):
        try:
            s = load_scenario(p)
            print(f"{p.stem:12s} {s.description}")
        except ScenarioError as exc:  # a broken shipped file must still be listed, loudly
            print(f"{p.stem:12s} INVALID: {exc}")
    return 0


def cmd_params(args: argparse.Namespace) -> int:
    scenario = load(args)
    rows = describe_fields(scenario.plant, "plant")
    w = max(len(r[0]) for r in rows)
    for key, value, unit, why in rows:
        print(f"{key.ljust(w)}  {value:<10.4g} {unit:8s} {why}")
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    """The subparsers of ``scenarios`` and ``params``."""
    s = sub.add_parser("scenarios", help="list the shipped scenarios")
    s.set_defaults(func=cmd_scenarios)

    pa = sub.add_parser("params", help="print every plant parameter with its unit and rationale")
    scenario_args(pa, optional=True)
    pa.set_defaults(func=cmd_params)


__all__ = ["add_commands", "cmd_params", "cmd_scenarios"]
