"""The benchmark's condition suite: named changes of a base scenario, grouped in families.

Each condition is a typed edit of the base scenario (no TOML strings): a plant change, a
setpoint amplitude, a link on every direction with the PID on the slave, or a loop through the
network with the PID beside the master. The full suite covers what issue 14 names: nominal;
mass x0.5 and x2; motor lag x2; friction; backlash; the flexible catheter; setpoint amplitude
x10; links of 0 / 100 / 250 ms with 10 % jitter and 5 % loss; the loop closed across 50 and
100 ms.

Example:
    >>> from cathlab.scenario import load_scenario_text
    >>> s = condition(load_scenario_text(""), "loop_50")
    >>> s.network.topology, s.network.master_to_slave.delay_s
    ('master', 0.05)
    >>> sorted(FAMILIES)
    ['amplitude', 'link', 'loop', 'nominal', 'plant']
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from net import Impairments

#: condition -> family
FAMILY_OF: dict[str, str] = {
    "nominal": "nominal",
    "mass_x0.5": "plant", "mass_x2": "plant", "tau_x2": "plant", "friction": "plant",
    "backlash": "plant", "flexible": "plant",
    "amp_x10": "amplitude",
    "link_0": "link", "link_100": "link", "link_250": "link",
    "loop_50": "loop", "loop_100": "loop",
}
FAMILIES: dict[str, tuple[str, ...]] = {}
for _c, _f in FAMILY_OF.items():
    FAMILIES[_f] = (*FAMILIES.get(_f, ()), _c)

ALL_LINKS = ("master_to_slave", "slave_to_master", "tuner_to_slave", "slave_to_tuner")


def condition(base: Any, name: str) -> Any:
    """``base`` (a :class:`cathlab.scenario.Scenario`) under condition ``name``."""
    if name not in FAMILY_OF:
        raise ValueError(f"condition {name!r}: expected one of {', '.join(FAMILY_OF)}")
    s = replace(base, train=None)
    a = s.plant.axial

    def plant(**axial: float) -> Any:
        return s.edit(plant=replace(s.plant, axial=replace(a, **axial)))

    if name == "nominal":
        return s
    if name.startswith("mass_x"):
        return plant(mass=a.mass * float(name[6:]))
    if name == "tau_x2":
        return plant(motor_tau=a.motor_tau * 2.0)
    if name in ("friction", "backlash", "flexible"):
        from sim import PlantParams

        return s.edit(plant=PlantParams.for_variant(name, sensor=s.plant.sensor))
    if name == "amp_x10":
        sp = dict(s.setpoints)
        sp.update(mean_mm=sp.get("mean_mm", 0.1) * 10, std_mm=sp.get("std_mm", 0.05) * 10)
        return s.edit(setpoints=sp)
    ms = float(name.split("_")[1]) / 1000.0
    if name.startswith("link_"):
        imp = Impairments(delay_s=ms, jitter_s=ms / 10.0, loss=0.05)
        return s.edit(network=replace(s.network, topology="slave",
                                      **dict.fromkeys(ALL_LINKS, imp)))
    loop = Impairments(delay_s=ms)
    return s.edit(network=replace(s.network, topology="master", master_to_slave=loop,
                                  slave_to_master=loop))
