"""The best fixed PID for a scenario, found offline by differential evolution.

An :class:`Objective` scores a candidate axial gain set by one deterministic simulated run
(:class:`cathlab.objective.PidObjective`: the scenario's stack on the lockstep runner, IAE or
ITAE of the operator's error). :func:`optimize_pid` minimises it with
:func:`scipy.optimize.differential_evolution` inside the tuning bounds (the paper's
[1e-2, 1.0] by default). A candidate is a deterministic simulation, so the search is
deterministic for a seed. ``workers > 1`` evaluates a generation in a pool of *spawned*
processes (never forked: a forked Zenoh session deadlocks); the objective pickles.

:class:`OptimalTuner` (registered as ``"optimal"``) holds such gains - given, or optimised at
its first ``reset`` - and never changes them. Only the axial axis is optimised; the rotation axis
keeps the gains it is given.

Example:
    >>> from cathlab.objective import PidObjective
    >>> from sim import PlantParams
    >>> from slave import ControllerConfig
    >>> obj = PidObjective(PlantParams.for_variant("rigid"), ControllerConfig(),
    ...                    {"kind": "step", "levels_mm": [0.1], "hold_s": 0.5})
    >>> r = optimize_pid(obj, maxiter=2, popsize=4, seed=0)
    >>> r.cost < obj.evaluate(Gains(1.2, 1.0, 0.01))
    True
"""

from __future__ import annotations

import math
import multiprocessing
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from scipy.optimize import differential_evolution

from slave import ControllerConfig, GainBounds, Gains
from tuner.base import Tuner

#: Cost functions of the axial error: IAE, ITAE (time weighted from each setpoint's start), and
#: ``final``: the mean final error of the windows after the first ``warmup`` (the benchmark's score).
CRITERIA = ("iae", "itae", "final")

#: The paper's tuning bounds.
PAPER_BOUNDS = GainBounds(0.01, 1.0)


class OptimizeError(ValueError):
    """An optimisation that cannot be set up (bad option, bounds the controller refuses)."""


def _int_in(name: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise OptimizeError(f"{name} = {value!r}: expected an integer in [{lo}, {hi}]")
    return value


class Objective(Protocol):
    """What :func:`optimize_pid` minimises: the cost of a run with given axial gains
    (:class:`cathlab.objective.PidObjective` runs one on the lockstep runner)."""

    #: The controller the candidates run in (its gain bounds must contain the search box).
    controller: ControllerConfig
    #: The cost's name (``"iae"``, ``"itae"``, ...).
    criterion: str

    def evaluate(self, gains: Gains) -> float: ...

    def __call__(self, x: np.ndarray) -> float: ...


@dataclass(frozen=True)
class OptimalResult:
    """The best gains found, their cost, and what the search did."""

    gains: Gains
    cost: float
    criterion: str
    nfev: int
    nit: int
    message: str


def _validate_search(objective: Objective, *, bounds: GainBounds, maxiter: int, popsize: int,
                     seed: int, workers: int, polish: bool, tol: float,
                     x0: Gains | None) -> np.ndarray | None:
    """Check the options of :func:`optimize_pid`; return ``x0`` as an array (or ``None``)."""
    if not (callable(objective) and isinstance(getattr(objective, "controller", None),
                                               ControllerConfig)):
        raise OptimizeError(f"objective = {objective!r}: expected an Objective (e.g. "
                            "cathlab.objective.PidObjective)")
    if not isinstance(bounds, GainBounds):
        raise OptimizeError(f"bounds = {bounds!r}: expected a slave.GainBounds")
    ctl = objective.controller.gain_bounds
    if bounds.lo < ctl.lo or bounds.hi > ctl.hi:
        raise OptimizeError(
            f"search bounds [{bounds.lo:g}, {bounds.hi:g}] exceed the controller's gain bounds "
            f"[{ctl.lo:g}, {ctl.hi:g}]: widen controller.gain_min/gain_max or narrow the search"
        )
    _int_in("maxiter", maxiter, 1, 100_000)
    _int_in("popsize", popsize, 1, 10_000)
    _int_in("seed", seed, 0, 2**32 - 1)
    _int_in("workers", workers, 1, 1024)
    if not isinstance(polish, bool):
        raise OptimizeError(f"polish = {polish!r}: expected True or False")
    if not (isinstance(tol, (int, float)) and math.isfinite(tol) and tol >= 0):
        raise OptimizeError(f"tol = {tol!r}: expected a finite number >= 0")
    x0_arr = None
    if x0 is not None:
        try:
            x0_arr = np.array(bounds.check(x0).as_tuple())
        except ValueError as exc:
            raise OptimizeError(f"x0: {exc}") from None
    return x0_arr


def optimize_pid(
    objective: Objective,
    *,
    bounds: GainBounds = PAPER_BOUNDS,
    maxiter: int = 30,
    popsize: int = 10,
    seed: int = 0,
    workers: int = 1,
    polish: bool = False,
    tol: float = 0.01,
    x0: Gains | None = None,
    progress: Callable[[int, int, float], object] | None = None,
) -> OptimalResult:
    """The fixed axial gains minimising ``objective`` inside ``bounds`` (differential evolution).

    Args:
        objective: the run to score candidates on.
        bounds: the search box, the same for kp, ki and kd (the paper's [1e-2, 1.0]); it must
            lie inside the controller's own gain bounds.
        maxiter, popsize, tol, polish: as :func:`scipy.optimize.differential_evolution`
            (population ``popsize * 3``; ``polish`` refines the best with L-BFGS-B).
        seed: the search's RNG seed: the same seed gives the same gains.
        workers: 1 (serial) or the size of a pool of spawned processes.
        x0: a gain set (inside ``bounds``) put into the initial population.
        progress: called after each generation as ``progress(generation, maxiter, best_cost)``
            (e.g. to draw a progress bar; the search may converge before ``maxiter``).

    Example:
        >>> from cathlab.objective import PidObjective
        >>> from sim import PlantParams
        >>> from slave import ControllerConfig
        >>> obj = PidObjective(PlantParams(), ControllerConfig(), {"kind": "constant",
        ...                    "value_mm": 0.1, "duration_s": 0.5})
        >>> optimize_pid(obj, maxiter=1, popsize=2, seed=1).nfev
        12
    """
    x0_arr = _validate_search(objective, bounds=bounds, maxiter=maxiter, popsize=popsize,
                              seed=seed, workers=workers, polish=polish, tol=tol, x0=x0)
    box = [(bounds.lo, bounds.hi)] * 3
    common = dict(maxiter=maxiter, popsize=popsize, tol=tol, polish=polish, x0=x0_arr,
                  rng=np.random.default_rng(seed), init="latinhypercube")
    if progress is not None:
        generation = iter(range(1, maxiter + 1))

        def callback(intermediate_result) -> None:  # scipy's name: an OptimizeResult per generation
            progress(next(generation, maxiter), maxiter, float(intermediate_result.fun))

        common["callback"] = callback
    if workers == 1:
        res = differential_evolution(objective, box, updating="immediate", **common)
    else:
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            res = differential_evolution(objective, box, updating="deferred", workers=pool.map,
                                         **common)
    best = Gains(*(float(np.clip(v, bounds.lo, bounds.hi)) for v in res.x))
    return OptimalResult(gains=best, cost=float(res.fun), criterion=objective.criterion,
                         nfev=int(res.nfev), nit=int(res.nit), message=str(res.message))


class OptimalTuner(Tuner):
    """The best fixed axial gains for one scenario: given, or optimised at the first ``reset``.

    Either pass ``gains`` (e.g. from an earlier :func:`optimize_pid`) or an ``objective`` and the
    search options of :func:`optimize_pid`; the search runs once and is kept for later resets.
    The rotation axis keeps the gains it is given; ``update`` never changes anything.

    Example:
        >>> from slave import BASE_GAINS
        >>> t = OptimalTuner(Gains(0.9, 0.5, 0.3))
        >>> t.reset({"axial": BASE_GAINS, "rotation": BASE_GAINS})["axial"]
        Gains(kp=0.9, ki=0.5, kd=0.3)
    """

    name = "optimal"

    def __init__(self, gains: Gains | None = None, *, objective: Objective | None = None,
                 bounds: GainBounds = PAPER_BOUNDS, maxiter: int = 30, popsize: int = 10,
                 seed: int = 0, workers: int = 1, polish: bool = False, tol: float = 0.01,
                 x0: Gains | None = None) -> None:
        if (gains is None) == (objective is None):
            raise OptimizeError(
                "OptimalTuner needs exactly one of gains= (precomputed) or objective= (a "
                "Objective to optimise on); got "
                f"{'both' if gains is not None else 'neither'}"
            )
        if gains is not None and not isinstance(gains, Gains):
            raise OptimizeError(f"gains = {gains!r}: expected a slave.Gains")
        self._options = dict(bounds=bounds, maxiter=maxiter, popsize=popsize, seed=seed,
                             workers=workers, polish=polish, tol=tol, x0=x0)
        if objective is not None:
            _validate_search(objective, **self._options)  # fail at construction, not at reset
        self.gains = gains
        self.objective = objective
        self.result: OptimalResult | None = None

    def optimal_gains(self) -> Gains:
        """The gains this tuner applies (running the search the first time if needed)."""
        if self.gains is None:
            assert self.objective is not None
            self.result = optimize_pid(self.objective, **self._options)
            self.gains = self.result.gains
        return self.gains

    def reset(self, gains: dict[str, Gains], *, seed: int | None = None) -> dict[str, Gains]:
        """The optimal axial gains; other axes as given. ``seed`` does not re-run the search."""
        return {**gains, "axial": self.optimal_gains()}

