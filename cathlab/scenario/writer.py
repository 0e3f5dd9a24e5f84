"""The TOML form of a scenario: :func:`to_data` (what differs from the defaults, or every key)
and :func:`to_toml`. Loading either gives the scenario back (tested for every shipped one).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import fields
from typing import Any

from cathlab.scenario.configs import (
    DIRECTIONS,
    MasterConfig,
    NetworkConfig,
    Scenario,
    TunerConfig,
)
from net import Impairments
from sim import PlantParams
from slave import ControllerConfig, Gains
from slave.pid import BASE_GAINS
from slave.safety import SafetyConfig


def _spec_data(obj: Any, base: Any, resolved: bool) -> dict[str, Any]:
    return {f.name: getattr(obj, f.name) for f in fields(obj) if "range" in f.metadata
            and (resolved or getattr(obj, f.name) != getattr(base, f.name))}


def _gains_data(g: Gains) -> dict[str, float]:
    return {"kp": g.kp, "ki": g.ki, "kd": g.kd}


def _prune(d: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in d.items() if v != {}}


def to_data(s: Scenario, resolved: bool = False) -> dict[str, Any]:
    """See :meth:`Scenario.to_data`."""
    r = resolved
    p = s.plant
    base = PlantParams.for_variant(p.variant)
    plant: dict[str, Any] = {"variant": p.variant, **_spec_data(p, base, r),
                             "axial": _spec_data(p.axial, base.axial, r),
                             "sensor": _spec_data(p.sensor, base.sensor, r)}
    if p.rotation is not None:
        plant["rotation"] = _spec_data(p.rotation, base.rotation_axis, True)
    if p.backlash is not None and base.backlash is not None:
        plant["backlash"] = _spec_data(p.backlash, base.backlash, r)
    if p.flexible is not None and base.flexible is not None:
        plant["flexible"] = _spec_data(p.flexible, base.flexible, r)
    c, dc = s.controller, ControllerConfig()
    ctl: dict[str, Any] = _spec_data(c, dc, r)
    if r or c.gain_bounds != dc.gain_bounds:
        ctl.update(gain_min=c.gain_bounds.lo, gain_max=c.gain_bounds.hi)
    for axis in ("axial", "rotation"):
        g = getattr(c, axis)
        if r or g != BASE_GAINS:
            ctl[axis] = _gains_data(g)
    t, dt = s.tuner, TunerConfig()
    tuner: dict[str, Any] = {}
    if r or t.name != dt.name:
        tuner["name"] = t.name
    if r or t.bounds != dt.bounds:
        tuner.update(gain_min=t.bounds.lo, gain_max=t.bounds.hi)
    if r or t.period_s != dt.period_s:
        tuner["period_s"] = t.period_s
    n, dn = s.network, NetworkConfig()
    net: dict[str, Any] = {k: getattr(n, k) for k in ("state_hz", "domain", "topology")
                           if r or getattr(n, k) != getattr(dn, k)}
    none = Impairments().to_mapping()
    for d in DIRECTIONS:
        m = n.impairments(d).to_mapping()
        net[d] = m if r else {k: v for k, v in m.items() if v != none[k]}
    saf = _spec_data(s.safety, SafetyConfig(), r)
    if s.safety.safe_gains is not None:
        saf["safe_gains"] = _gains_data(s.safety.safe_gains)
    out: dict[str, Any] = {"name": s.name, "description": s.description, "seed": s.seed}
    if s.duration_s is not None:
        out["duration_s"] = s.duration_s
    master = ({"publish_hz": s.master.publish_hz}
              if r or s.master.publish_hz != MasterConfig().publish_hz else {})
    out.update(plant=_prune(plant), controller=ctl, tuner=tuner, master=master,
               network=_prune(net) if not r else net, safety=saf,
               setpoints=copy.deepcopy(s.setpoints))
    if s.train is not None:
        out["train"] = s.train.to_mapping()
    return out if r else _prune(out)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace('\\', '\\\\').replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, float):
        return repr(v)  # shortest round-trip form; a scenario holds only finite numbers
    return str(v)


def to_toml(data: Mapping[str, Any]) -> str:
    """TOML text of scenario data (:meth:`Scenario.to_data`): plain keys first, then one
    ``[table]`` per nested table. Loading it gives the data back.

    Example:
        >>> print(to_toml({"seed": 1, "plant": {"variant": "rigid", "axial": {"mass": 40.0}}}))
        seed = 1
        <BLANKLINE>
        [plant]
        variant = "rigid"
        <BLANKLINE>
        [plant.axial]
        mass = 40.0
        <BLANKLINE>
    """
    out: list[str] = []

    def table(prefix: str, d: Mapping[str, Any]) -> None:
        plain = [(k, v) for k, v in d.items() if not isinstance(v, Mapping)]
        if prefix and (plain or not any(isinstance(v, Mapping) for v in d.values())):
            out.extend(["", f"[{prefix}]"])
        out.extend(f"{k} = {_toml_value(v)}" for k, v in plain)
        for k, v in d.items():
            if isinstance(v, Mapping):
                table(f"{prefix}.{k}" if prefix else k, v)

    table("", data)
    return "\n".join(out).lstrip("\n") + "\n"
