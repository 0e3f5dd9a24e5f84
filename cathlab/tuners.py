"""Build a tuner for a scenario by name, and save / load tuned gains.

The tuners themselves live in :mod:`tuner`; this module gives each one what it needs from a
scenario (the plant for the relay test, the setpoints for the optimiser, the tuning bounds).

``cathlab tune`` writes ``tuned/<scenario>.<tuner>.json``; ``cathlab run --tuner zn|optimal``
uses that file when it exists (and says so), otherwise it tunes first. A gains file:

    {"format": 1, "scenario": "paper", "tuner": "zn",
     "gains": {"axial": [kp, ki, kd], "rotation": [kp, ki, kd]}, "details": {...}}
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cathlab.scenario import Scenario, ScenarioError
from slave import Gains
from tuner import FixedTuner, Tuner, known_tuners, make_tuner
from tuner.files import atomic_write

GAINS_FORMAT = 1
TUNED_DIR = Path("tuned")


class TunedGains(FixedTuner):
    """Fixed gains that came from a tuner (keeps that tuner's name for tables)."""

    def __init__(self, name: str, gains: dict[str, Gains]) -> None:
        super().__init__(gains)
        self.name = name


def default_gains_path(scenario: Scenario, tuner: str) -> Path:
    return TUNED_DIR / f"{scenario.name}.{tuner}.json"


def save_gains(path: Path, scenario: Scenario, tuner: str, gains: dict[str, Gains],
               details: dict[str, Any] | None = None) -> Path:
    """Write a gains file atomically (a crash never leaves half a file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {
        "format": GAINS_FORMAT,
        "scenario": scenario.name,
        "tuner": tuner,
        "gains": {axis: list(g.as_tuple()) for axis, g in gains.items()},
        "details": details or {},
    }
    with atomic_write(path) as fh:
        json.dump(doc, fh, indent=2)
        fh.write("\n")
    return path


def load_gains(path: Path) -> tuple[str, dict[str, Gains]]:
    """Read a gains file; every problem is a :class:`ScenarioError` naming the file."""
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"gains file not found: {path}")
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: not a gains file ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != GAINS_FORMAT:
        raise ScenarioError(f"{path}: expected a gains file with format {GAINS_FORMAT}")
    out: dict[str, Gains] = {}
    for axis, g in (doc.get("gains") or {}).items():
        if axis not in ("axial", "rotation"):
            raise ScenarioError(f"{path}: gains.{axis}: expected axial or rotation")
        if not (isinstance(g, list) and len(g) == 3
                and all(isinstance(v, (int, float)) and math.isfinite(v) for v in g)):
            raise ScenarioError(f"{path}: gains.{axis} = {g!r}: expected [kp, ki, kd], finite")
        out[axis] = Gains(*map(float, g))
    if "axial" not in out:
        raise ScenarioError(f"{path}: gains.axial is missing")
    return str(doc.get("tuner", "file")), out


def tune(scenario: Scenario, name: str, *, seed: int | None = None, maxiter: int = 15,
         popsize: int = 8, workers: int = 1,
         progress: Callable[[int, int, float], object] | None = None,
         ) -> tuple[dict[str, Gains], dict[str, Any]]:
    """Run an offline tuner once and return its gains and what it found (``progress``: called
    after each generation of ``optimal``'s search, see :func:`tuner.optimal.optimize_pid`)."""
    ctl = scenario.controller
    initial = {"axial": ctl.axial, "rotation": ctl.rotation}
    seed = scenario.seed if seed is None else seed
    if name == "zn":
        from tuner.zn import ZieglerNicholsTuner

        t = ZieglerNicholsTuner(scenario.plant, ctl.dt, d_scale=ctl.d_scale)
        gains = t.reset(initial, seed=seed)
        r = t.autotune("axial")
        return gains, {"ku_n_per_mm": r.ku, "pu_s": r.pu, "cycles": r.cycles_used,
                       "relay_amplitude_n": r.relay_amplitude}
    if name == "optimal":
        from cathlab.objective import PidObjective
        from tuner.optimal import optimize_pid

        obj = PidObjective.from_scenario(scenario, seed=seed)
        r = optimize_pid(obj, bounds=scenario.tuner.bounds, maxiter=maxiter, popsize=popsize,
                         seed=seed, workers=workers, progress=progress)
        return ({"axial": r.gains, "rotation": ctl.rotation},
                {"criterion": r.criterion, "cost": r.cost, "evaluations": r.nfev,
                 "generations": r.nit, "message": str(r.message)})
    if name == "fuzzy":
        t = build_tuner("fuzzy", scenario)
        gains = t.reset(initial, seed=seed)
        return gains, {"note": "the fuzzy tuner adapts these base gains every "
                       f"{t.period_s * 1e3:g} ms with the 49-rule table"}
    if name == "fixed":
        return initial, {}
    raise ScenarioError(f"cathlab tune --tuner {name!r}: expected one of zn, fuzzy, optimal, fixed")


def _checked(gains: dict[str, Gains], scenario: Scenario, path: Path) -> dict[str, Gains]:
    """Refuse, up front, gains the slave would refuse (it would keep its old gains silently)."""
    bounds = scenario.controller.gain_bounds
    for axis, g in gains.items():
        try:
            bounds.check(g)
        except ValueError as exc:
            raise ScenarioError(f"{path}: gains.{axis}.{exc} (controller.gain_min/max)") from None
    return gains


def build_tuner(name: str, scenario: Scenario, *, gains_file: Path | None = None,
                policy: Path | None = None, online: bool = False,
                checkpoint: Path | None = None, fallback: bool = False,
                progress: Callable[[int, int, float], object] | None = None) -> Tuner:
    """The tuner ``name`` set up for ``scenario``.

    ``zn`` and ``optimal`` use a saved gains file (``gains_file``, else the default
    ``tuned/<scenario>.<tuner>.json`` if present), else they tune now (``progress``: as
    :func:`tune`'s).
    """
    if name not in known_tuners():
        raise ScenarioError(f"tuner {name!r} is not known: expected one of {', '.join(known_tuners())}")
    if gains_file is not None:
        tname, gains = load_gains(gains_file)
        return TunedGains(tname, _checked(gains, scenario, gains_file))
    if name == "fuzzy":
        b = scenario.tuner.bounds
        return make_tuner("fuzzy", bounds=(b.lo, b.hi))
    if name == "drl":
        from tuner.drl import PolicyError
        from tuner.drl.tuner import DrlTuner

        if policy is None:
            raise ScenarioError("tuner 'drl' needs a policy file: --policy FILE (e.g. "
                                "policies/paper-drl.pt)")
        kw = {"online": online}
        if online and checkpoint is not None:
            kw.update(checkpoint_every=10, checkpoint_path=checkpoint)
        if fallback:  # a live tuner process: log and fall back to fixed gains, never garbage
            ctl = scenario.controller
            return DrlTuner.or_fallback(policy, {"axial": ctl.axial, "rotation": ctl.rotation},
                                        **kw)
        try:
            return DrlTuner(policy, **kw)
        except PolicyError as exc:
            raise ScenarioError(str(exc)) from None
    if name in ("zn", "optimal"):
        saved = default_gains_path(scenario, name)
        if saved.is_file():
            _, gains = load_gains(saved)
            return TunedGains(name, _checked(gains, scenario, saved))
        gains, _ = tune(scenario, name, progress=progress)
        return TunedGains(name, gains)
    return make_tuner(name)
