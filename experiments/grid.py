"""A sweep's grid: its axes (``experiments/grids/*.toml``, validated by :func:`load_grid`),
the per-cell network overrides, and the identity of a cell (its key, its name, filters).

Example:
    >>> sorted(load_grid("small").methods)[:2]
    ['fixed', 'zn']
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from experiments.reproduce import METHODS, OPTIMAL_SEED, resolve_path

GRIDS = Path(__file__).resolve().parent / "grids"  # package data
TOPOLOGIES = ("slave", "master")
TRANSPORTS = ("lockstep", "zenoh")
KEY_FIELDS = ("transport", "topology", "method", "delay_ms", "jitter_ms", "loss", "seed")
METRIC_FIELDS = ("n", "final_mean_mm", "final_std_mm", "final_max_mm", "rms_mm", "iae_mm_s",
                 "max_error_mm", "unstable", "gain_rejects")
RESULT_FIELDS = KEY_FIELDS + METRIC_FIELDS
ERROR_FIELDS = KEY_FIELDS + ("setpoint", "setpoint_mm", "final_error_mm")
#: Methods a zenoh cell runs (drl runs in lockstep cells).
ZENOH_METHODS = ("fixed", "zn", "optimal", "fuzzy")
FLOAT_AXES = ("delay_ms", "jitter_ms", "loss")


class GridError(ValueError):
    """A grid file that cannot be run: the message names the key and what is allowed."""


@dataclass(frozen=True)
class Grid:
    """The axes of a sweep (validated by :func:`load_grid`)."""

    name: str
    scenario: str
    delay_ms: tuple[float, ...]
    jitter_ms: tuple[float, ...] = (0.0,)
    loss: tuple[float, ...] = (0.0,)
    methods: tuple[str, ...] = ("fixed", "zn")
    seeds: tuple[int, ...] = (0,)
    topologies: tuple[str, ...] = ("slave",)
    setpoints: int | None = None
    hold_s: float | None = None
    overrides: tuple[str, ...] = ()
    policy: str = "policies/paper-drl.pt"
    description: str = ""
    optimal: dict = field(default_factory=lambda: {"seed": OPTIMAL_SEED, "maxiter": 8, "popsize": 6})

    def base_overrides(self) -> list[str]:
        """Scenario overrides every cell shares (setpoint count and hold, extra keys)."""
        out = []
        if self.setpoints is not None:
            out.append(f"setpoints.count={self.setpoints}")
        if self.hold_s is not None:
            out.append(f"setpoints.hold_s={self.hold_s!r}")
        return out + list(self.overrides)

    def cells(self, transport: str = "lockstep") -> list[dict[str, Any]]:
        """Every (cell, seed) as a dict of axis values, in key order."""
        return [{"transport": transport, "topology": t, "method": m, "delay_ms": d,
                 "jitter_ms": j, "loss": p, "seed": s}
                for t in self.topologies for m in self.methods for d in self.delay_ms
                for j in self.jitter_ms for p in self.loss for s in self.seeds]


def _numbers(data: dict, key: str, lo: float, hi: float, default: Any = None) -> tuple[float, ...]:
    v = data.get(key, default)
    if v is None:
        raise GridError(f"{key}: missing (expected a list of numbers in [{lo:g}, {hi:g}])")
    vals = v if isinstance(v, list) else [v]
    if not vals or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                           and lo <= x <= hi for x in vals):
        raise GridError(f"{key} = {v!r}: expected a non-empty list of numbers in [{lo:g}, {hi:g}]")
    return tuple(float(x) for x in vals)


def _strings(data: dict, key: str, allowed: Sequence[str], default: Sequence[str]) -> tuple[str, ...]:
    v = data.get(key, list(default))
    vals = v if isinstance(v, list) else [v]
    bad = [x for x in vals if x not in allowed]
    if not vals or bad:
        raise GridError(f"{key} = {v!r}: expected a non-empty list of {', '.join(allowed)}")
    return tuple(dict.fromkeys(vals))


def load_grid(grid: str | Path) -> Grid:
    """Read and validate a grid: a TOML path, or the name of a shipped grid (``small``)."""
    p = Path(grid)
    if not p.is_file() and (GRIDS / f"{grid}.toml").is_file():
        p = GRIDS / f"{grid}.toml"
    if not p.is_file():
        shipped = ", ".join(sorted(f.stem for f in GRIDS.glob("*.toml")))
        raise GridError(f"grid {grid!r}: not a file nor a shipped grid ({shipped})")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise GridError(f"{p}: not valid TOML: {exc}") from None
    known = {f for f in Grid.__dataclass_fields__}
    unknown = sorted(set(data) - known)
    if unknown:
        raise GridError(f"{p}: {unknown[0]}: unknown key (allowed: {', '.join(sorted(known))})")
    seeds = data.get("seeds", [0])
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        seeds = list(range(seeds))
    if not (isinstance(seeds, list) and seeds and all(isinstance(s, int) and not isinstance(s, bool)
                                                      and s >= 0 for s in seeds)):
        raise GridError(f"seeds = {seeds!r}: expected a count or a non-empty list of integers >= 0")
    setpoints = data.get("setpoints")
    if setpoints is not None and not (isinstance(setpoints, int) and setpoints >= 1):
        raise GridError(f"setpoints = {setpoints!r}: expected an integer >= 1")
    hold = data.get("hold_s")
    if hold is not None and not (isinstance(hold, (int, float)) and hold > 0):
        raise GridError(f"hold_s = {hold!r}: expected a number > 0 s")
    overrides = data.get("overrides", [])
    if not (isinstance(overrides, list) and all(isinstance(o, str) for o in overrides)):
        raise GridError(f"overrides = {overrides!r}: expected a list of \"key=value\" strings")
    optimal = {"seed": OPTIMAL_SEED, "maxiter": 8, "popsize": 6, **data.get("optimal", {})}
    if set(optimal) - {"seed", "maxiter", "popsize"}:
        raise GridError(f"optimal = {optimal!r}: expected the keys seed, maxiter, popsize")
    if optimal["seed"] in seeds:
        raise GridError(f"optimal.seed = {optimal['seed']}: one of the grid's seeds; the optimal "
                        "gains must be tuned on held-out setpoints")
    g = Grid(
        name=str(data.get("name", p.stem)),
        description=str(data.get("description", "")),
        scenario=str(data.get("scenario", "scenarios/paper.toml")),
        delay_ms=_numbers(data, "delay_ms", 0, 10000),
        jitter_ms=_numbers(data, "jitter_ms", 0, 10000, [0]),
        loss=_numbers(data, "loss", 0, 1, [0.0]),
        methods=_strings(data, "methods", METHODS, ("fixed", "zn")),
        seeds=tuple(dict.fromkeys(seeds)),
        topologies=_strings(data, "topologies", TOPOLOGIES, ("slave",)),
        setpoints=setpoints, hold_s=None if hold is None else float(hold),
        overrides=tuple(overrides), policy=str(data.get("policy", "policies/paper-drl.pt")),
        optimal=optimal,
    )
    from cathlab.scenario import load_scenario

    load_scenario(resolve_path(g.scenario, what="scenario"), overrides=g.base_overrides())
    return g


def network_overrides(topology: str, delay_ms: float, jitter_ms: float, loss: float) -> list[str]:
    """The scenario overrides of one cell's network (nothing for a perfect network).

    Example:
        >>> network_overrides("master", 100, 0, 0.0)
        ['network.topology="master"', 'network.master_to_slave.delay_s=0.1', \
'network.slave_to_master.delay_s=0.1']
    """
    if topology == "slave":
        dirs = ("master_to_slave", "slave_to_master", "tuner_to_slave", "slave_to_tuner")
        out = []
    else:
        dirs = ("master_to_slave", "slave_to_master")
        out = ['network.topology="master"']
    for d in dirs:
        if delay_ms:
            out.append(f"network.{d}.delay_s={delay_ms / 1000.0!r}")
        if jitter_ms:
            out.append(f"network.{d}.jitter_s={jitter_ms / 1000.0!r}")
        if loss:
            out.append(f"network.{d}.loss={float(loss)!r}")
    return out


# -- cell keys and CSV rows -------------------------------------------------------------
def norm_key(cell: dict[str, Any]) -> tuple[str, ...]:
    """A cell's identity as CSV strings (floats as ``repr(float)``, the seed as an int)."""
    out = []
    for f in KEY_FIELDS:
        v = cell[f]
        if f in FLOAT_AXES:
            v = repr(float(v))
        elif f == "seed":
            v = str(int(v))
        out.append(str(v))
    return tuple(out)


def sort_key(key: Sequence[str]) -> tuple:
    """Numeric order of a normalised key (transport, topology, method, delay, jitter, loss, seed)."""
    return (key[0], key[1], key[2], float(key[3]), float(key[4]), float(key[5]), int(key[6]))


def cell_name(key: Sequence[str]) -> str:
    """A file-name-safe name of a cell, e.g. ``lockstep-slave-zn-d100-j0-l0-s3``."""
    d, j, p = (f"{float(x):g}" for x in key[3:6])
    return f"{key[0]}-{key[1]}-{key[2]}-d{d}-j{j}-l{p}-s{key[6]}"


def parse_filter(text: str) -> dict[str, str]:
    """``"method=zn,delay_ms=100"`` -> ``{"method": "zn", "delay_ms": "100"}`` (keys checked)."""
    out = {}
    for part in filter(None, (s.strip() for s in text.split(","))):
        if "=" not in part:
            raise GridError(f"cell filter {text!r}: expected key=value[,key=value], e.g. "
                            "method=zn,delay_ms=100")
        k, v = (s.strip() for s in part.split("=", 1))
        if k not in KEY_FIELDS:
            raise GridError(f"cell filter {text!r}: {k!r} is not an axis ({', '.join(KEY_FIELDS)})")
        out[k] = v
    return out


def matches(cell: dict[str, Any], filters: Sequence[dict[str, str]] | None) -> bool:
    """True when ``cell`` matches any filter (no filters: everything matches)."""
    if not filters:
        return True
    for f in filters:
        ok = True
        for k, v in f.items():
            c = cell[k]
            if k in FLOAT_AXES or k == "seed":
                try:
                    ok = math.isclose(float(c), float(v), rel_tol=1e-12, abs_tol=1e-12)
                except ValueError:
                    ok = False
            else:
                ok = str(c) == v
            if not ok:
                break
        if ok:
            return True
    return False
