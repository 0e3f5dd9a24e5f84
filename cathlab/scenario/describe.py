"""What each key of a scenario means, with its unit and why its value is plausible
(``cathlab params``).

Every key is documented once, on the dataclass field that holds it: :func:`sim.params.spec`
for a number in a range (plant, controller, safety, tuner, master, network), :func:`note`
(:mod:`cathlab.scenario.configs`) and the like for names and choices, the ``[train]`` ranges in
:mod:`cathlab.scenario.train`, the impairments on :class:`net.Impairments`. A field holding a
table (``network.master_to_slave``) prefixes its own meaning to its keys' (and may give
their ``units``: ``controller.rotation`` works in degrees). :func:`describe`
pairs that documentation with every key of the scenario's resolved TOML form.

Example:
    >>> from cathlab.scenario import load_scenario_text
    >>> rows = {p.key: p for p in describe(load_scenario_text(""))}
    >>> rows["tuner.period_s"].value, rows["tuner.period_s"].unit
    (1.0, 's')
    >>> rows["controller.axial.kp"].why
    "the axial PID's start gains (the paper's base gains 1.2, 1.0, 0.01): proportional gain"
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, fields, is_dataclass, replace
from typing import Any

from cathlab.scenario.configs import Scenario
from cathlab.scenario.train import TrainConfig
from sim import AxisParams
from slave.pid import BASE_GAINS, GainBounds

#: The tables :func:`describe` covers, in the order it lists them.
TABLES = ("plant", "controller", "safety", "tuner", "master", "network", "train")


@dataclass(frozen=True)
class Param:
    """One key of a scenario: its value (``None``: an optional table not set), unit and why."""

    key: str
    value: Any
    unit: str
    why: str


def _join(outer: str | None, inner: str) -> str:
    return f"{outer}: {inner}" if outer else inner


def field_docs(obj: Any, prefix: str) -> tuple[dict[str, tuple[str, str]], dict[str, str]]:
    """``({key: (unit, why)}, {key: why})`` of a dataclass's documented fields, recursively;
    the second map holds optional tables that are not set (``None``)."""
    docs: dict[str, tuple[str, str]] = {}
    unset: dict[str, str] = {}
    for f in fields(obj):
        v = getattr(obj, f.name)
        doc = f.metadata.get("doc")
        if isinstance(v, GainBounds):  # a TOML table holds it as gain_min / gain_max
            for key, bound in (("gain_min", "lo"), ("gain_max", "hi")):
                inner = next(g for g in fields(GainBounds) if g.name == bound).metadata["doc"]
                docs[f"{prefix}.{key}"] = ("", _join(doc, inner))
        elif is_dataclass(v):
            inner_docs, inner_unset = field_docs(v, f"{prefix}.{f.name}")
            units = f.metadata.get("units", {})  # the holder's own units for its keys
            docs.update({k: (units.get(k.rsplit(".", 1)[-1], unit), _join(doc, why))
                         for k, (unit, why) in inner_docs.items()})
            unset.update({k: _join(doc, why) for k, why in inner_unset.items()})
        elif v is None and doc:
            unset[f"{prefix}.{f.name}"] = doc
        elif doc is not None:
            docs[f"{prefix}.{f.name}"] = (f.metadata.get("unit", ""), doc)
    return docs, unset


def _leaves(data: Mapping[str, Any], prefix: str) -> Iterator[tuple[str, Any]]:
    for k, v in data.items():
        if isinstance(v, Mapping):
            yield from _leaves(v, f"{prefix}.{k}")
        else:
            yield f"{prefix}.{k}", v


def describe(scenario: Scenario) -> list[Param]:
    """Every key of :data:`TABLES` in ``scenario``'s resolved TOML form
    (:meth:`Scenario.to_data`), with its value, unit and why; an optional table that is not set
    (``plant.rotation``, ``safety.safe_gains``) is one row with value ``None``. Without a
    ``[train]`` table the rows are its defaults (``scenario.train is None`` says so)."""
    data = scenario.to_data(resolved=True)
    # The documentation of optional sub-tables comes from their defaults when they are not set.
    plant = scenario.plant
    holders: dict[str, Any] = {
        "plant": plant, "controller": scenario.controller, "safety": scenario.safety,
        "tuner": scenario.tuner, "master": scenario.master, "network": scenario.network,
        "train": scenario.train or TrainConfig()}
    filled = {"plant": lambda: replace(plant, rotation=AxisParams()),
              "safety": lambda: replace(scenario.safety, safe_gains=BASE_GAINS)}
    rows: list[Param] = []
    for table in TABLES:
        docs, unset = field_docs(holders[table], table)
        if table in filled:  # the keys a rotation / safe_gains table would have
            docs = {**field_docs(filled[table](), table)[0], **docs}
        values = holders["train"].to_mapping() if table == "train" else data[table]
        for key, value in _leaves(values, table):
            unit, why = docs.get(key, ("", ""))
            rows.append(Param(key, value, unit, why))
        rows += [Param(key, None, "", why) for key, why in unset.items()]
    return rows


__all__ = ["TABLES", "Param", "describe", "field_docs"]
