"""Loading a scenario: TOML text or data -> a validated :class:`~cathlab.scenario.Scenario`.

Validated once, here, at the edge: an unknown key, a wrong type or an out-of-range value fails
with one line naming the key, the value and the allowed range. ``--set key=value`` overrides
use the same dotted keys.
"""

from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Mapping
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any

from cathlab.scenario.configs import (
    DIRECTIONS,
    MasterConfig,
    NetworkConfig,
    Scenario,
    ScenarioError,
    TunerConfig,
)
from cathlab.scenario.train import TrainConfig
from master.setpoints import SetpointError
from net import Impairments
from sim import AxisParams, BacklashParams, PlantParams, SensorParams
from sim.params import VARIANTS, FlexibleParams
from slave import ControllerConfig, GainBounds, Gains
from slave.pid import BASE_GAINS
from slave.safety import SafetyConfig
from tuner import known_tuners

_MISSING = object()


class _Table:
    """A TOML table read key by key with a spec; leftover keys are reported as unknown."""

    def __init__(self, data: Any, path: str) -> None:
        if not isinstance(data, Mapping):
            raise ScenarioError(f"{path or 'scenario'} = {data!r}: expected a table")
        self.data = dict(data)
        self.path = path
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def has(self, name: str) -> bool:
        return name in self.data

    def num(self, name: str, default: float, lo: float, hi: float, unit: str = "", *,
            lo_open: bool = False, integer: bool = False) -> float:
        self.used.add(name)
        v = self.data.get(name, default)
        b = "(" if lo_open else "["
        kind = "an integer" if integer else "a number"
        want = f"expected {kind} in {b}{lo:g}, {hi:g}]{' ' + unit if unit else ''}"
        if isinstance(v, bool) or not isinstance(v, int if integer else (int, float)):
            raise ScenarioError(f"{self.key(name)} = {v!r} ({type(v).__name__}): {want}")
        if not (math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi):
            raise ScenarioError(f"{self.key(name)} = {v!r}: {want}")
        return int(v) if integer else float(v)

    def text(self, name: str, default: str, choices: tuple[str, ...] | None = None) -> str:
        self.used.add(name)
        v = self.data.get(name, default)
        if not isinstance(v, str):
            raise ScenarioError(f"{self.key(name)} = {v!r} ({type(v).__name__}): expected a string")
        if choices is not None and v not in choices:
            raise ScenarioError(f"{self.key(name)} = {v!r}: expected one of {', '.join(choices)}")
        return v

    def sub(self, name: str) -> _Table:
        self.used.add(name)
        return _Table(self.data.get(name, {}), self.key(name))

    def raw(self, name: str, default: Any = _MISSING) -> Any:
        self.used.add(name)
        return self.data.get(name, default)

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            allowed = ", ".join(sorted(self.used))
            raise ScenarioError(
                f"{self.key(unknown[0])}: unknown key (allowed here: {allowed})"
            )


def _spec_values(cls: type, table: _Table, base: Any) -> dict[str, Any]:
    """Every ``spec`` field of ``cls`` read from ``table`` (defaults from ``base``)."""
    values = {}
    for f in fields(cls):
        rng = f.metadata.get("range")
        if rng is None:
            continue
        lo, hi = rng
        values[f.name] = table.num(f.name, getattr(base, f.name), lo, hi, f.metadata["unit"],
                                   lo_open=f.metadata.get("lo_open", False),
                                   integer=f.metadata.get("integer", False))
    return values


def _dataclass_from(cls: type, table: _Table, base: Any) -> Any:
    """Read every ``spec`` field of a params dataclass from ``table`` (defaults from ``base``)."""
    values = _spec_values(cls, table, base)
    table.done()
    return cls(**values)


def _plant(t: _Table) -> PlantParams:
    variant = t.text("variant", "rigid", VARIANTS)
    base = PlantParams.for_variant(variant)
    timestep = t.num("timestep", base.timestep, 0.0, 0.01, "s", lo_open=True)
    axial = _dataclass_from(AxisParams, t.sub("axial"), base.axial)
    rotation = None
    if t.has("rotation"):
        rotation = _dataclass_from(AxisParams, t.sub("rotation"), base.rotation_axis)
    sensor = _dataclass_from(SensorParams, t.sub("sensor"), base.sensor)
    backlash = base.backlash
    if t.has("backlash"):
        if variant != "backlash":
            raise ScenarioError(
                f"{t.key('backlash')}: only allowed with plant.variant = \"backlash\" "
                f"(got {variant!r})"
            )
        backlash = _dataclass_from(BacklashParams, t.sub("backlash"), base.backlash)
    flexible = base.flexible
    if t.has("flexible"):
        if variant != "flexible":
            raise ScenarioError(
                f"{t.key('flexible')}: only allowed with plant.variant = \"flexible\" "
                f"(got {variant!r})"
            )
        flexible = _dataclass_from(FlexibleParams, t.sub("flexible"), base.flexible)
    t.done()
    return PlantParams(variant=variant, axial=axial, rotation=rotation, backlash=backlash,
                       sensor=sensor, timestep=timestep, flexible=flexible)


def _gains(t: _Table, default: Gains, bounds: GainBounds) -> Gains:
    g = Gains(*(t.num(n, getattr(default, n), bounds.lo, bounds.hi) for n in ("kp", "ki", "kd")))
    t.done()
    return g


def _bounds(t: _Table, lo: float, hi: float) -> GainBounds:
    glo = t.num("gain_min", lo, 0.0, 1e3)
    ghi = t.num("gain_max", hi, 0.0, 1e3, lo_open=True)
    if not glo < ghi:
        raise ScenarioError(f"{t.key('gain_min')} = {glo!r}: expected < gain_max = {ghi!r}")
    return GainBounds(glo, ghi)


def _controller(t: _Table) -> ControllerConfig:
    base = ControllerConfig()
    values = _spec_values(ControllerConfig, t, base)
    bounds = _bounds(t, base.gain_bounds.lo, base.gain_bounds.hi)
    axial = _gains(t.sub("axial"), BASE_GAINS, bounds)
    rotation = _gains(t.sub("rotation"), BASE_GAINS, bounds)
    t.done()
    return ControllerConfig(axial=axial, rotation=rotation, gain_bounds=bounds, **values)


def _tuner(t: _Table) -> TunerConfig:
    name = t.text("name", "fixed", known_tuners())
    base = TunerConfig()
    bounds = _bounds(t, base.bounds.lo, base.bounds.hi)
    values = _spec_values(TunerConfig, t, base)
    t.done()
    return TunerConfig(name=name, bounds=bounds, **values)


def _safety(t: _Table, bounds: GainBounds) -> SafetyConfig:
    kw: dict[str, Any] = _spec_values(SafetyConfig, t, SafetyConfig())
    if t.has("safe_gains"):
        kw["safe_gains"] = _gains(t.sub("safe_gains"), BASE_GAINS, bounds)
    t.done()
    return SafetyConfig(**kw)


def _network(t: _Table) -> NetworkConfig:
    base = NetworkConfig()
    values = _spec_values(NetworkConfig, t, base)
    domain = t.text("domain", base.domain)
    topology = t.text("topology", base.topology, ("slave", "master"))
    dirs = {}
    for d in DIRECTIONS:
        table = t.raw(d, {})
        try:
            dirs[d] = Impairments.from_mapping(table)
        except (ValueError, TypeError) as exc:
            msg = str(exc).replace("Impairments.", f"network.{d}.").replace(
                "Impairments:", f"network.{d}:")
            raise ScenarioError(msg) from None
    t.done()
    return NetworkConfig(domain=domain, topology=topology, **values, **dirs)


def parse_assignment(text: str) -> tuple[str, Any]:
    """Parse ``key=value`` where value is a TOML value (bare words are taken as strings)."""
    if "=" not in text:
        raise ScenarioError(f"--set {text!r}: expected key=value, e.g. setpoints.count=10")
    key, value = (s.strip() for s in text.split("=", 1))
    if not key or not all(p.replace("_", "").isalnum() for p in key.split(".")):
        raise ScenarioError(f"--set {text!r}: expected a dotted key such as plant.axial.mass")
    try:
        parsed = tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value
    return key, parsed


def _check_step_ratio(controller: ControllerConfig, plant: PlantParams) -> None:
    """The control period must be a whole number of physics steps (the plant refuses any other
    ratio): say so here, naming the key and the rates that work with this plant.timestep."""
    from sim import substeps

    try:
        substeps(controller.dt, plant.timestep)
    except ValueError:
        base = 1.0 / plant.timestep
        # Whole-number rates only: a rate typed as 333.333 misses 1000/3 by more than the
        # plant's tolerance.
        rates = [base / n for n in range(1, 1001) if (base / n).is_integer()][:8]
        allowed = (f"{base:g}/n Hz, e.g. {', '.join(f'{r:g}' for r in rates)}" if rates else
                   f"a rate whose period is a multiple of {plant.timestep * 1e3:g} ms")
        raise ScenarioError(
            f"controller.rate_hz = {controller.rate_hz:g}: the control period "
            f"({controller.dt * 1e3:.6g} ms) must be a whole number of physics steps "
            f"(plant.timestep = {plant.timestep * 1e3:g} ms); expected {allowed} (or change "
            "plant.timestep)") from None


def load_scenario_data(data: Mapping[str, Any], base_dir: Path | None = None) -> Scenario:
    """Validate a scenario given as a mapping (parsed TOML)."""
    t = _Table(data, "")
    name = t.text("name", "scenario")
    description = t.text("description", "")
    seed = int(t.num("seed", 0, 0, 2**32 - 1, integer=True))
    dur = t.raw("duration_s", None)
    if dur is not None:
        dur = t.num("duration_s", 0.0, 0.0, 86400.0, "s", lo_open=True)
    try:
        plant = _plant(t.sub("plant"))
    except ValueError as exc:
        raise ScenarioError(str(exc).replace("PlantParams.", "plant.")) from None
    controller = _controller(t.sub("controller"))
    _check_step_ratio(controller, plant)
    tuner = _tuner(t.sub("tuner"))
    mt = t.sub("master")
    master = _dataclass_from(MasterConfig, mt, MasterConfig())
    network = _network(t.sub("network"))
    safety = _safety(t.sub("safety"), controller.gain_bounds)
    sp = t.raw("setpoints", {})
    if not isinstance(sp, Mapping):
        raise ScenarioError(f"setpoints = {sp!r}: expected a table")
    train = None
    if t.has("train"):
        try:
            train = TrainConfig.from_mapping(t.raw("train"))
        except ValueError as exc:
            raise ScenarioError(str(exc)) from None
    t.done()
    scenario = Scenario(name=name, description=description, seed=seed, duration_s=dur,
                        plant=plant, controller=controller, tuner=tuner, master=master,
                        network=network, safety=safety, setpoints=copy.deepcopy(dict(sp)),
                        base_dir=base_dir, train=train)
    try:
        scenario.source()  # validates the setpoint table (and the file, if any)
    except SetpointError as exc:
        raise ScenarioError(str(exc)) from None
    return scenario


def load_scenario_text(text: str, base_dir: Path | None = None) -> Scenario:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"scenario is not valid TOML: {exc}") from None
    return load_scenario_data(data, base_dir=base_dir)


def load_scenario(path: str | Path, overrides: list[str] | None = None) -> Scenario:
    """Load and validate a scenario file; a missing file names the path."""
    p = Path(path)
    if not p.is_file():
        raise ScenarioError(f"scenario file not found: {p}")
    try:
        text = p.read_text()
    except OSError as exc:
        raise ScenarioError(f"cannot read scenario file {p}: {exc.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{p}: not valid TOML: {exc}") from None
    s = load_scenario_data(data, base_dir=p.parent)
    if s.name == "scenario" and "name" not in data:
        s = load_scenario_data({**data, "name": p.stem}, base_dir=p.parent)
    return s.with_overrides(overrides) if overrides else s


def describe_fields(obj: Any, prefix: str) -> list[tuple[str, Any, str, str]]:
    """(key, value, unit, why) of every documented parameter: the README's parameter table."""
    rows = []
    for f in fields(obj):
        v = getattr(obj, f.name)
        if is_dataclass(v):
            rows += describe_fields(v, f"{prefix}.{f.name}")
        elif "unit" in f.metadata:
            rows.append((f"{prefix}.{f.name}", v, f.metadata["unit"], f.metadata["doc"]))
    return rows


# -- the TOML form ---------------------------------------------------------------------------
