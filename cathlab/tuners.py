"""Build a tuner for a scenario by name, and save / load tuned gains.

The tuners themselves live in :mod:`tuner`; this module gives each one what it needs from a
scenario (the plant for the relay test, the setpoints for the optimiser, the tuning bounds).

``cathlab tune`` writes ``tuned/<scenario>.<tuner>.json``; ``cathlab run --tuner zn|optimal``
uses that file when it was tuned for the same content - the parts of the scenario the tuning
depends on (:func:`tuning_key`: the plant, the controller, the network, and for ``optimal`` the
setpoints too) - otherwise it tunes again, says why, and saves the new gains there. A gains
file:

    {"format": 1, "scenario": "paper", "tuner": "zn", "key": "3f0c...",
     "gains": {"axial": [kp, ki, kd], "rotation": [kp, ki, kd]}, "details": {...}}

ZN is re-autotuned on the scenario's own loop (:func:`cathlab.autotune.autotune_zn`: through
the network when the PID sits beside the master).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from cathlab.scenario import Scenario, ScenarioError
from slave import Gains
from tuner import FixedTuner, Tuner, known_tuners, make_tuner
from tuner.files import atomic_write

GAINS_FORMAT = 1
TUNED_DIR = Path("tuned")
#: The policy ``drl`` uses when none is given: the one shipped beside the code (trained on the
#: paper scenario, ``cathlab train``), so ``--tuner drl`` works out of the box, in the image too.
SHIPPED_POLICY = Path(__file__).resolve().parents[1] / "policies" / "paper-drl.pt"


class TunedGains(FixedTuner):
    """Fixed gains that came from a tuner (keeps that tuner's name for tables)."""

    def __init__(self, name: str, gains: dict[str, Gains]) -> None:
        super().__init__(gains)
        self.name = name


log = logging.getLogger("cathlab.tuners")


def default_gains_path(scenario: Scenario, tuner: str) -> Path:
    return TUNED_DIR / f"{scenario.name}.{tuner}.json"


def tuning_key(scenario: Scenario, tuner: str) -> str:
    """A digest of what ``tuner``'s result depends on (not the name, the description, the
    tuner choice, the start gains or the training ranges; for ``zn`` not the setpoints either:
    the relay runs its own).

    Example:
        >>> from cathlab.scenario import load_scenario_text
        >>> a = load_scenario_text("")
        >>> b = a.with_overrides(["setpoints.count=7"])
        >>> tuning_key(a, "zn") == tuning_key(b, "zn"), tuning_key(a, "optimal") == tuning_key(b, "optimal")
        (True, False)
    """
    data = scenario.to_data(resolved=True)
    for k in ("name", "description", "train"):
        data.pop(k, None)
    data["tuner"].pop("name", None)
    data["controller"].pop("axial", None)
    if tuner == "zn":
        for k in ("setpoints", "master", "duration_s"):
            data.pop(k, None)
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


def save_gains(path: Path, scenario: Scenario, tuner: str, gains: dict[str, Gains],
               details: dict[str, Any] | None = None) -> Path:
    """Write a gains file atomically (a crash never leaves half a file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {
        "format": GAINS_FORMAT,
        "scenario": scenario.name,
        "tuner": tuner,
        "key": tuning_key(scenario, tuner),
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
        from cathlab.autotune import autotune_zn
        from tuner.zn import AutotuneError

        try:
            r = autotune_zn(scenario, seed=seed)
        except AutotuneError as exc:
            raise ScenarioError(str(exc)) from None
        return ({**initial, "axial": r.gains},
                {"ku_n_per_mm": r.ku, "pu_s": r.pu, "cycles": r.cycles_used,
                 "relay_amplitude_n": r.relay_amplitude,
                 "topology": scenario.network.topology})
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
                progress: Callable[[int, int, float], object] | None = None,
                identify: bool = False, rank: int | None = None, shape: bool = False,
                rank_periods: int | None = None) -> Tuner:
    """The tuner ``name`` set up for ``scenario``.

    ``drl`` runs ``policy``, by default :data:`SHIPPED_POLICY`; with ``identify`` it first
    identifies the scenario's loop (:func:`cathlab.autotune.identify_loop`: ZN's relay through
    the link, fitted on the scenario's own plant) and takes, while the loop crosses the network,
    only the actions the model certifies (:mod:`tuner.loopmodel`); with ``rank`` K as well, the
    model picks at reset the set held for the run among the policy's K best (``DrlTuner``'s
    ``rank``; ``rank_periods`` P: scored over P periods of stepping setpoints); with ``shape``
    the identification runs a second relay and fits the plant's mass and motor lag too
    (``identify_loop(shape=True)``). ``zn`` and ``optimal`` use a
    saved gains file (``gains_file``, else the default ``tuned/<scenario>.<tuner>.json`` if
    present), else they tune now (``progress``: as :func:`tune`'s).
    """
    if name not in known_tuners():
        raise ScenarioError(f"tuner {name!r} is not known: expected one of {', '.join(known_tuners())}")
    if identify and (name != "drl" or gains_file is not None):
        raise ScenarioError(f"--identify applies to --tuner drl (without --gains); got tuner {name!r}"
                            + (" with --gains" if gains_file is not None else ""))
    if rank is not None:
        from tuner.actions import GRID

        if isinstance(rank, bool) or not isinstance(rank, int) or not 1 <= rank <= len(GRID):
            raise ScenarioError(f"--rank {rank!r}: expected an integer in [1, {len(GRID)}] (the "
                                "grid's sets)")
        if not identify:
            raise ScenarioError("--rank needs --identify (the identified loop ranks the policy's "
                                "candidates)")
    if shape and not identify:
        raise ScenarioError("--shape needs --identify (it is how the loop is identified)")
    if rank_periods is not None:
        if (isinstance(rank_periods, bool) or not isinstance(rank_periods, int)
                or not 1 <= rank_periods <= 1000):
            raise ScenarioError(f"--rank-periods {rank_periods!r}: expected an integer in "
                                "[1, 1000]")
        if rank is None:
            raise ScenarioError("--rank-periods needs --rank (it is how the model scores the "
                                "candidates)")
    if gains_file is not None:
        tname, gains = load_gains(gains_file)
        return TunedGains(tname, _checked(gains, scenario, gains_file))
    if name == "fuzzy":
        return fuzzy_for(scenario)
    if name == "drl":
        from tuner.drl import PolicyError
        from tuner.drl.tuner import DrlTuner

        if policy is None:
            if not SHIPPED_POLICY.is_file():
                raise ScenarioError("tuner 'drl' needs a policy file: --policy FILE (the shipped "
                                    f"{SHIPPED_POLICY} is not there)")
            policy = SHIPPED_POLICY
        kw: dict[str, Any] = {"online": online}
        if identify:
            from cathlab.autotune import identify_loop
            from tuner.zn import AutotuneError

            try:
                kw["model"] = identify_loop(scenario, shape=shape)
            except (AutotuneError, ValueError) as exc:
                raise ScenarioError("--identify: " + " ".join(str(exc).split())) from None
            print(f"cathlab: {kw['model'].describe()}", file=sys.stderr)
            if rank is not None:
                kw["rank"] = rank
                kw["rank_periods"] = 1 if rank_periods is None else rank_periods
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
        except ValueError as exc:  # an option the policy cannot take (--rank on a paper policy)
            raise ScenarioError(f"--policy {policy}: {exc}") from None
    if name in ("zn", "optimal"):
        saved = default_gains_path(scenario, name)
        why = f"no {saved} yet"
        if saved.is_file():
            if _saved_key(saved) == tuning_key(scenario, name):
                _, gains = load_gains(saved)
                return TunedGains(name, _checked(gains, scenario, saved))
            why = (f"{saved} was tuned for other content (plant, controller, network"
                   f"{', setpoints' if name == 'optimal' else ''} or seed differ)")
        print(f"cathlab: tuning {name} on {scenario.name}: {why}", file=sys.stderr)
        gains, details = tune(scenario, name, progress=progress)
        try:
            save_gains(saved, scenario, name, gains, details)
            print(f"cathlab: saved {saved}", file=sys.stderr)
        except OSError as exc:  # a read-only folder: the tuned gains are still used
            log.warning("could not save %s: %s", saved, exc)
        return TunedGains(name, gains)
    return make_tuner(name)


#: The fuzzy tuner's period (s): ten state samples at the default 100 Hz, so de/dt is seen.
FUZZY_PERIOD_S = 0.1


def fuzzy_for(scenario: Scenario, base: Gains | None = None) -> Tuner:
    """The 49-rule self-tuning fuzzy PID, set up for the scenario as the classic scheme is.

    The gains are corrected around base gains ``K0``: by default the scenario's own
    Ziegler-Nichols gains (re-autotuned on its loop, and cached like ``zn``'s), so the fuzzy
    tuner starts where the classical method lands rather than pinned at the paper's base
    gains. Inputs: ``e`` saturates (the universe's edge) at the largest setpoint magnitude of
    the scenario's source, ``de/dt`` at that error vanishing in 0.1 s (the loop's rise time).
    Outputs: up to +-50 % of each base gain at the universe's edge, clipped to the tuning
    bounds. Every 0.1 s (ten state samples at the default rate, so ``de/dt`` is seen).

    Example:
        >>> from cathlab.scenario import load_scenario_text
        >>> from slave import Gains
        >>> t = fuzzy_for(load_scenario_text(""), base=Gains(1.0, 0.5, 0.2))
        >>> t.period_s, [round(v, 3) for v in t.rule_base.scales]
        (0.1, [0.5, 0.25, 0.1])
    """
    if base is None:
        base = build_tuner("zn", scenario).reset(
            {"axial": scenario.controller.axial, "rotation": scenario.controller.rotation})["axial"]
    src = scenario.source()
    e_scale = max(float(np.max(np.abs(src.axial_at(np.asarray(src.change_times))))) * 1e3, 1e-3)
    b = scenario.tuner.bounds
    k0 = b.clip(base)
    return _BasedFuzzy(k0, make_tuner("fuzzy", bounds=(b.lo, b.hi), period_s=FUZZY_PERIOD_S,
                                      e_scale_mm=e_scale, de_scale_mm_s=e_scale / 0.1,
                                      scales=(0.5 * k0.kp, 0.5 * k0.ki, 0.5 * k0.kd)))


class _BasedFuzzy(Tuner):
    """A fuzzy tuner whose base gains are ``k0`` whatever the run starts from."""

    name = "fuzzy"

    def __init__(self, k0: Gains, inner: Tuner) -> None:
        self.k0, self.inner = k0, inner
        self.period_s = inner.period_s
        self.rule_base = inner.rule_base

    def reset(self, gains: dict[str, Gains], *, seed: int | None = None) -> dict[str, Gains]:
        return self.inner.reset({**gains, "axial": self.k0}, seed=seed)

    def update(self, obs):  # noqa: ANN001, ANN201 (the Tuner interface)
        return self.inner.update(obs)


def _saved_key(path: Path) -> str | None:
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    return doc.get("key") if isinstance(doc, dict) else None
