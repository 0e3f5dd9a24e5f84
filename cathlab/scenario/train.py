"""Domain randomisation of training episodes: a scenario's ``[train]`` table.

Without a ``[train]`` table every training episode runs the scenario as it is. With one, each
episode draws its own plant, setpoint amplitude and network from the table's ranges (the
tuning env does, from its seeded ``np_random``), so that a policy learns to adapt to the
conditions it will be deployed in rather than to one plant. Every key is optional; the
defaults below are the ranges of ``scenarios/adaptive.toml``:

==================  =========================  ===============================================
key                 default                    what is drawn per episode
==================  =========================  ===============================================
``mass``            [0.5, 2.0]                 factor on the axial mass (log-uniform)
``damping``         [0.5, 2.0]                 factor on the axial damping (log-uniform)
``stiffness``       [0.5, 2.0]                 factor on the axial stiffness (log-uniform)
``motor_tau``       [1.0, 2.0]                 factor on the motor lag (log-uniform)
``frictionloss_n``  [0.0, 0.15]                axial dry friction, N (uniform; replaces it)
``variants``        ["rigid", "backlash"]      plant variant (uniform choice)
``backlash_m``      [1e-5, 5e-5]               half dead band of a backlash plant, m (uniform)
``setpoint_scale``  [0.5, 4.0]                 factor on the setpoints' mean and std (log-u.)
``delay_s``         [0.0, 0.25]                one-way delay on every link but the loop's, s
``jitter_s``        [0.0, 0.02]                jitter on those links, s (uniform)
``loss``            [0.0, 0.05]                Bernoulli loss on those links (uniform)
``topologies``      ["slave"]                  where the PID runs (uniform choice)
``loop_delay_s``    [0.0, 0.1]                 one-way delay inside the loop (PID beside the
                                               master), s (uniform)
``base_gains``      (the agent's)              start gains of each episode, overriding the
                                               agent's own (paper's agent: "random", uniform
                                               within the bounds; adaptive: "mixed", half at
                                               the evaluation's start, half "log-uniform");
                                               or "paper", the base gains clipped in bounds
==================  =========================  ===============================================

A range ``[a, a]`` fixes the value; ``[1.0, 1.0]`` for a factor keeps the scenario's own.

Example:
    >>> import numpy as np
    >>> cfg = TrainConfig(mass=(2.0, 2.0), delay_s=(0.1, 0.1), jitter_s=(0.0, 0.0), loss=(0.0, 0.0))
    >>> d = cfg.draw(np.random.default_rng(0))
    >>> d.mass, d.delay_s, d.variant in ("rigid", "backlash")
    (2.0, 0.1, True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from sim.params import VARIANTS

TOPOLOGIES = ("slave", "master")
#: The start-gain rules (tuner.drl.config.BASE_GAINS; a test keeps them equal).
BASE_GAINS = ("random", "log-uniform", "paper", "mixed")


def _range(default: tuple[float, float], lo: float, hi: float, unit: str, why: str, *,
           log: bool = False) -> Any:
    """A ``[train]`` range ``[a, b]`` drawn from per episode: ``lo <= a <= b <= hi``, in
    ``unit`` (``x``: a factor on the scenario's own value), log-uniform when ``log``."""
    return field(default=default, metadata={"limits": (lo, hi), "unit": unit, "doc": why,
                                            "log": log})


def _choice(default: Any, why: str) -> Any:
    return field(default=default, metadata={"unit": "", "doc": why})


@dataclass(frozen=True)
class Draw:
    """One episode's conditions drawn from a :class:`TrainConfig`."""

    mass: float
    damping: float
    stiffness: float
    motor_tau: float
    frictionloss_n: float
    variant: str
    backlash_m: float
    setpoint_scale: float
    delay_s: float
    jitter_s: float
    loss: float
    topology: str
    loop_delay_s: float


@dataclass(frozen=True)
class TrainConfig:
    """The ``[train]`` table (see the module docstring). Validated at construction."""

    mass: tuple[float, float] = _range(
        (0.5, 2.0), 0.01, 100.0, "x", log=True,
        why="factor on the axial mass (log-uniform): a heavier or lighter drive train and catheter")
    damping: tuple[float, float] = _range(
        (0.5, 2.0), 0.01, 100.0, "x", log=True,
        why="factor on the axial damping (log-uniform): another motor, lead screw or sheath")
    stiffness: tuple[float, float] = _range(
        (0.5, 2.0), 0.01, 100.0, "x", log=True,
        why="factor on the axial stiffness (log-uniform): a stiffer or softer catheter in its sheath")
    motor_tau: tuple[float, float] = _range(
        (1.0, 2.0), 0.01, 100.0, "x", log=True,
        why="factor on the motor lag (log-uniform): slower drivers only, the lag that destabilises")
    frictionloss_n: tuple[float, float] = _range(
        (0.0, 0.15), 0.0, 10.0, "N",
        why="axial dry friction, replacing the scenario's (uniform): up to 1.5x the friction plant")
    variants: tuple[str, ...] = _choice(
        ("rigid", "backlash"), "plant variants drawn from (uniform choice; not flexible: ~100x slower)")
    backlash_m: tuple[float, float] = _range(
        (1e-5, 5e-5), 0.0, 1e-3, "m",
        why="half dead band of a backlash plant (uniform): 0.4x to 2x the backlash plant's 25 um")
    setpoint_scale: tuple[float, float] = _range(
        (0.5, 4.0), 0.01, 100.0, "x", log=True,
        why="factor on the setpoints' mean and std (log-uniform): small and large moves")
    delay_s: tuple[float, float] = _range(
        (0.0, 0.25), 0.0, 10.0, "s",
        why="one-way delay on every link but the loop's (uniform): up to 2.5x the paper's 100 ms")
    jitter_s: tuple[float, float] = _range(
        (0.0, 0.02), 0.0, 10.0, "s", why="jitter on those links (uniform): up to 2x the paper's 10 ms")
    loss: tuple[float, float] = _range(
        (0.0, 0.05), 0.0, 1.0, "", why="Bernoulli loss on those links (uniform): up to 5 %")
    topologies: tuple[str, ...] = _choice(
        ("slave",), "where the PID runs, drawn per episode: slave, master (uniform choice)")
    loop_delay_s: tuple[float, float] = _range(
        (0.0, 0.1), 0.0, 10.0, "s",
        why="one-way delay inside the loop when the PID sits beside the master (uniform)")
    base_gains: str | None = _choice(
        None, "start gains of each episode, overriding the agent's own (paper's agent: random, "
        "uniform within the bounds; adaptive: mixed, half at the evaluation's start, half "
        "log-uniform): random, log-uniform, paper or mixed")

    def __post_init__(self) -> None:
        for name, (lo_ok, hi_ok, unit, _log) in _RANGES.items():
            v = getattr(self, name)
            want = (f"expected [lo, hi] with {lo_ok:g} <= lo <= hi <= {hi_ok:g}"
                    f"{' ' + unit if unit and unit != 'x' else ''}")
            if not (isinstance(v, (list, tuple)) and len(v) == 2 and all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                    for x in v)):
                raise ValueError(f"train.{name} = {v!r}: {want}")
            lo, hi = float(v[0]), float(v[1])
            if not (lo_ok <= lo <= hi <= hi_ok):
                raise ValueError(f"train.{name} = {list(v)!r}: {want}")
            object.__setattr__(self, name, (lo, hi))
        for name, allowed in (("variants", VARIANTS), ("topologies", TOPOLOGIES)):
            v = getattr(self, name)
            if (isinstance(v, str) or not isinstance(v, (list, tuple)) or not v
                    or any(x not in allowed for x in v)):
                raise ValueError(f"train.{name} = {v!r}: expected a non-empty list of "
                                 f"{', '.join(allowed)}")
            object.__setattr__(self, name, tuple(v))
        if "flexible" in self.variants:
            raise ValueError("train.variants: 'flexible' is not drawn for training (a flexcomp "
                             "catheter is ~100x slower); evaluate on it instead")
        if self.base_gains is not None and self.base_gains not in BASE_GAINS:
            raise ValueError(f"train.base_gains = {self.base_gains!r}: expected one of "
                             f"{', '.join(BASE_GAINS)}")

    @classmethod
    def from_mapping(cls, data: Any) -> TrainConfig:
        """From a ``[train]`` table; unknown keys are named."""
        if not isinstance(data, dict):
            raise ValueError(f"train = {data!r}: expected a table")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"train.{unknown[0]}: unknown key (allowed here: "
                             f"{', '.join(sorted(known))})")
        return cls(**data)

    def to_mapping(self) -> dict[str, Any]:
        """The ``[train]`` table (an unset ``base_gains`` is left out: TOML has no null)."""
        return {f.name: list(v) if isinstance(v, tuple) else v
                for f in fields(self) if (v := getattr(self, f.name)) is not None}

    def draw(self, rng: np.random.Generator) -> Draw:
        """One episode's conditions (``rng``: the env's seeded generator)."""
        def pick(name: str) -> float:
            lo, hi = getattr(self, name)
            if lo == hi:
                return lo
            if _RANGES[name][3]:
                return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
            return float(rng.uniform(lo, hi))

        values = {name: pick(name) for name in _RANGES}
        variant = str(self.variants[int(rng.integers(len(self.variants)))])
        topology = str(self.topologies[int(rng.integers(len(self.topologies)))])
        return Draw(variant=variant, topology=topology, **values)


#: key -> (absolute lower limit, upper limit, unit, log-scale draw), from the fields above.
_RANGES: dict[str, tuple[float, float, str, bool]] = {
    f.name: (*f.metadata["limits"], f.metadata["unit"], f.metadata["log"])
    for f in fields(TrainConfig) if "limits" in f.metadata}


def apply_draw(scenario: Any, d: Draw) -> Any:
    """``scenario`` with one episode's drawn plant and network (typed edits; the setpoint
    scale is the env's to apply to its own setpoint table).

    Example:
        >>> from cathlab.scenario import load_scenario_text
        >>> import numpy as np
        >>> s = load_scenario_text("")
        >>> d = TrainConfig(mass=(2.0, 2.0), variants=["backlash"]).draw(np.random.default_rng(1))
        >>> t = apply_draw(s, d)
        >>> t.plant.variant, t.plant.axial.mass == 2 * s.plant.axial.mass
        ('backlash', True)
    """
    from dataclasses import replace

    from net import Impairments
    from sim import PlantParams

    p = scenario.plant
    a = p.axial
    axial = replace(a, mass=a.mass * d.mass, damping=a.damping * d.damping,
                    stiffness=a.stiffness * d.stiffness, motor_tau=a.motor_tau * d.motor_tau,
                    frictionloss=d.frictionloss_n)
    extra: dict[str, Any] = {}
    if d.variant == "backlash":
        base = PlantParams.for_variant("backlash").backlash
        extra["backlash"] = replace(p.backlash or base, half_width_m=d.backlash_m)
    plant = PlantParams.for_variant(d.variant, axial=axial, sensor=p.sensor, **extra)
    link = Impairments(delay_s=d.delay_s, jitter_s=d.jitter_s, loss=d.loss)
    net = scenario.network
    if d.topology == "master":
        loop = Impairments(delay_s=d.loop_delay_s)
        net = replace(net, topology="master", master_to_slave=loop, slave_to_master=loop,
                      tuner_to_slave=link, slave_to_tuner=link)
    else:
        net = replace(net, topology="slave", master_to_slave=link, slave_to_master=link,
                      tuner_to_slave=link, slave_to_tuner=link)
    return replace(scenario, plant=plant, network=net)
