"""``cathlab scenarios | params | config``: what the shipped scenarios are, what every number
of a scenario means, and the whole of a scenario after its defaults and overrides."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

from cathlab.cli.common import SHIPPED, load, scenario_args
from cathlab.scenario import TABLES, Scenario, ScenarioError, describe, load_scenario


def cmd_scenarios(args: argparse.Namespace) -> int:
    for p in sorted(SHIPPED.glob("*.toml")):
        try:
            s = load_scenario(p)
            print(f"{p.stem:12s} {s.description}")
        except ScenarioError as exc:  # a broken shipped file must still be listed, loudly
            print(f"{p.stem:12s} INVALID: {exc}")
    return 0


def _value(v: Any) -> str:
    if v is None:
        return "(not set)"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return str(v)


def cmd_params(args: argparse.Namespace) -> int:
    scenario = load(args)
    rows = [p for p in describe(scenario) if args.table is None or p.key.split(".")[0] == args.table]
    if args.json:
        print(json.dumps([{"key": p.key, "value": p.value, "unit": p.unit, "why": p.why}
                          for p in rows]))
        return 0
    wk = max(len(p.key) for p in rows)
    wv = min(12, max(len(_value(p.value)) for p in rows))
    table = None
    for p in rows:
        if p.key.split(".")[0] != table:
            table = p.key.split(".")[0]
            note = ("  (not in this scenario: the defaults a [train] table starts from; with one, "
                    "each training episode draws its conditions from these ranges)"
                    if table == "train" and scenario.train is None else "")
            print(f"{'' if p is rows[0] else chr(10)}[{table}]{note}")
        print(f"{p.key.ljust(wk)}  {_value(p.value).ljust(wv)}  {p.unit:11s} {p.why}")
    return 0


def portable(scenario: Scenario) -> Scenario:
    """``scenario`` with a setpoint file's relative path made absolute, so that its TOML form
    loads from any folder."""
    sp = scenario.setpoints
    if sp.get("kind") == "file" and scenario.base_dir is not None and "path" in sp \
            and not Path(sp["path"]).is_absolute():
        return replace(scenario, setpoints={**sp, "path": str((scenario.base_dir / sp["path"]).resolve())})
    return scenario


def cmd_config(args: argparse.Namespace) -> int:
    scenario = portable(load(args))
    given = " ".join(["cathlab", "config", args.scenario, *(f"--set {a}" for a in args.set or ())])
    print(f"# {given}\n# The whole scenario: every key of every table, defaults included; it "
          f"loads back as the same scenario.")
    print(scenario.to_toml(resolved=True), end="")
    if scenario.train is None:
        print("\n# [train] is not set: training episodes run this scenario as it is (cathlab "
              "params lists its keys).")
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    """The subparsers of ``scenarios``, ``params`` and ``config``."""
    s = sub.add_parser("scenarios", help="list the shipped scenarios")
    s.set_defaults(func=cmd_scenarios)

    pa = sub.add_parser("params", help="every key of a scenario's tables with its value, unit and "
                        "why it is plausible")
    scenario_args(pa, optional=True)
    pa.add_argument("--table", choices=TABLES, help="only this table")
    pa.add_argument("--json", action="store_true", help="one JSON list of {key, value, unit, why}")
    pa.set_defaults(func=cmd_params)

    co = sub.add_parser("config", help="the fully resolved scenario as TOML: every table with its "
                        "defaults, after --set")
    scenario_args(co)
    co.set_defaults(func=cmd_config)


__all__ = ["add_commands", "cmd_config", "cmd_params", "cmd_scenarios", "portable"]
