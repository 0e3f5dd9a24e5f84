"""The typed parts of a scenario: every table's dataclass, and the scenario itself.

The plant's parameters live in :mod:`sim.params`, the controller's and the safety
supervisor's in :mod:`slave` (each number with its range, unit and reason, declared once);
this module adds the tuner, master, network and training tables and :class:`Scenario`, which
holds them all. Loading and validation are in :mod:`cathlab.scenario.reader`, the TOML form in
:mod:`cathlab.scenario.writer`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from cathlab.scenario.train import TrainConfig
from master.setpoints import SetpointSource, make_source, setpoint_keys
from net import Impairments
from sim import PlantParams
from sim.params import spec
from slave import ControllerConfig, GainBounds
from slave.safety import SafetyConfig


class ScenarioError(ValueError):
    """A scenario that cannot be run: the message names the key, the value and what is allowed."""


def note(default: Any, why: str, unit: str = "") -> Any:
    """A field that is not a number in a range (a name, a choice, a table), with its meaning:
    the documented metadata of :func:`sim.params.spec` without the range."""
    return field(default=default, metadata={"unit": unit, "doc": why})


@dataclass(frozen=True)
class TunerConfig:
    """Which tuner sets the gains, its tuning range (the paper's [1e-2, 1.0]) and period. Each
    field's unit and reason is declared here (the ``[tuner]`` table reads the ranges)."""

    name: str = note("fixed", "which tuner sets the gains: fixed (the start gains), zn "
                     "(Ziegler-Nichols relay autotune), fuzzy (49-rule self-tuning), optimal "
                     "(differential evolution on IAE), drl (the paper's DQN agent, live)")
    bounds: GainBounds = note(GainBounds(0.01, 1.0), "the range the tuner may set gains in "
                              "(the paper's [1e-2, 1.0])")
    period_s: float = spec(1.0, 0.0, 3600.0, "s", "time between two gain decisions of a live "
                           "tuner: the paper's agent acts once per held setpoint (1 s)",
                           lo_open=True)


@dataclass(frozen=True)
class MasterConfig:
    """Operator side: how often setpoints are sent."""

    publish_hz: float = spec(100.0, 0.1, 10000.0, "Hz", "setpoint messages per second: a "
                             "haptic master sends at 100 Hz-1 kHz; the slave holds the last one")


#: The four directions of the network, each with its own impairment profile.
DIRECTIONS = ("master_to_slave", "slave_to_master", "tuner_to_slave", "slave_to_tuner")


@dataclass(frozen=True)
class NetworkConfig:
    """Impairments per direction (applied at the receiver) and the slave's state rate."""

    master_to_slave: Impairments = field(default_factory=Impairments, metadata={
        "doc": "master -> slave (setpoints; with topology master: the motor commands)"})
    slave_to_master: Impairments = field(default_factory=Impairments, metadata={
        "doc": "slave -> master (state; with topology master: the measurements the PID uses)"})
    tuner_to_slave: Impairments = field(default_factory=Impairments, metadata={
        "doc": "tuner -> slave (gains)"})
    slave_to_tuner: Impairments = field(default_factory=Impairments, metadata={
        "doc": "slave -> tuner (the state the tuner observes)"})
    state_hz: float = spec(100.0, 0.1, 1000.0, "Hz", "state messages per second from the "
                           "slave: what the master and tuner see (the PID runs at rate_hz)")
    domain: str = note("cathlab", "key prefix cathlab/<domain>/...: deployments with different "
                       "domains share a router without seeing each other")
    #: Where the PID sits: "slave" (the card: the loop is local, the network delays the
    #: setpoints and gains) or "master" (the systems the paper cites: the loop closes across
    #: the network, so master_to_slave delays the commands and slave_to_master the feedback).
    topology: str = note("slave", "where the PID runs: slave (on the card, beside the plant: "
                         "the network delays setpoints and gains) or master (beside the master: "
                         "the loop closes across the network)")

    def impairments(self, direction: str) -> Impairments:
        return getattr(self, direction)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (immutable). Edit it with :meth:`edit` (typed, re-validated) or
    :meth:`with_overrides` (``key=value`` strings, for the command line); :meth:`to_data` is
    its TOML form."""

    name: str
    description: str
    seed: int
    duration_s: float | None
    plant: PlantParams
    controller: ControllerConfig
    tuner: TunerConfig
    master: MasterConfig
    network: NetworkConfig
    safety: SafetyConfig
    setpoints: dict
    base_dir: Path | None = None
    #: Domain randomisation of training episodes (the ``[train]`` table; ``None``: none).
    train: TrainConfig | None = None

    def source(self, seed: int | None = None) -> SetpointSource:
        """The setpoint source of this scenario (seeded by the scenario seed unless given)."""
        return make_source(self.setpoints, seed=self.seed if seed is None else seed,
                           base_dir=self.base_dir, dt=self.controller.dt)

    def duration(self, source: SetpointSource | None = None) -> float:
        return self.duration_s if self.duration_s is not None else (source or self.source()).duration

    def with_overrides(self, assignments: list[str]) -> Scenario:
        """A new scenario with ``key=value`` overrides (TOML values) applied and re-validated.

        Overrides apply to :meth:`to_data`: values left at their defaults follow a changed
        ``plant.variant``; setting ``setpoints.kind`` to another kind drops the keys the old
        kind alone used.
        """
        from cathlab.scenario.reader import load_scenario_data, parse_assignment

        data = self.to_data()
        for a in assignments:
            key, value = parse_assignment(a)
            node = data
            parts = key.split(".")
            for p in parts[:-1]:
                nxt = node.setdefault(p, {})
                if not isinstance(nxt, dict):
                    raise ScenarioError(f"--set {a}: {p!r} is a value, not a table")
                node = nxt
            if parts == ["setpoints", "kind"] and value != node.get("kind"):
                for k in set(node) - setpoint_keys(value):
                    del node[k]
            node[parts[-1]] = value
        return load_scenario_data(data, base_dir=self.base_dir)

    def edit(self, **changes: Any) -> Scenario:
        """A new scenario with whole fields replaced by typed values (``controller=``,
        ``network=``, ``setpoints=``, ...), re-validated like a file.

        Example:
            >>> from cathlab.scenario import load_scenario_text
            >>> from slave import Gains
            >>> s = load_scenario_text("")
            >>> t = s.edit(controller=replace(s.controller, axial=Gains(0.5, 0.1, 0.5)))
            >>> t.controller.axial.kd, s.controller.axial.kd
            (0.5, 0.01)
        """
        from cathlab.scenario.reader import load_scenario_data
        from cathlab.scenario.writer import to_data

        return load_scenario_data(to_data(replace(self, **changes)), base_dir=self.base_dir)

    def with_impairments(self, direction: str, impairments: Impairments) -> Scenario:
        """A new scenario with one direction's impairments replaced."""
        if direction not in DIRECTIONS:
            raise ScenarioError(f"direction {direction!r}: expected one of {', '.join(DIRECTIONS)}")
        return self.edit(network=replace(self.network, **{direction: impairments}))

    def to_data(self, resolved: bool = False) -> dict[str, Any]:
        """The scenario as TOML data: what differs from the defaults (``resolved=True``: every
        key of every table). Loading it gives this scenario back."""
        from cathlab.scenario.writer import to_data

        return to_data(self, resolved=resolved)

    def to_toml(self, resolved: bool = False) -> str:
        """The scenario as TOML text (:func:`to_toml` of :meth:`to_data`)."""
        from cathlab.scenario.writer import to_toml

        return to_toml(self.to_data(resolved=resolved))
