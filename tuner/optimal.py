"""The best fixed PID for a scenario, found offline by differential evolution on IAE or ITAE.

:class:`PidObjective` simulates the slave (a :class:`slave.SlaveCore` around a fresh plant) over
a setpoint source exactly as the lockstep runner does - same control period, one-sample control
delay, setpoints sampled by the master at ``publish_hz``, same seed for the sensor noise - and
scores a candidate axial gain set by

* ``"iae"``:  sum |sp - x| dt over the run, in mm s (the ``iae_mm_s`` of :mod:`master.metrics`,
  on the true carriage position ``x``), or
* ``"itae"``: sum (t - t_w) |sp - x| dt, in mm s^2, where ``t_w`` is the start of the evaluation
  window (held setpoint) that ``t`` lies in, so every setpoint change weighs the same.

:func:`optimize_pid` minimises it with :func:`scipy.optimize.differential_evolution` inside the
tuning bounds (the paper's [1e-2, 1.0] by default). A candidate is a deterministic simulation,
so the search is deterministic for a seed. ``workers > 1`` evaluates a generation in a pool of
*spawned* processes (never forked: a forked Zenoh session deadlocks); the objective pickles
without its cached simulator.

:class:`OptimalTuner` (registered as ``"optimal"``) holds such gains - given, or optimised at
its first ``reset`` - and never changes them. Only the axial axis is optimised; the rotation axis
keeps the gains it is given.

Example:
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
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import differential_evolution

from master.setpoints import SetpointSource, make_source
from sim import PlantParams
from slave import ControllerConfig, GainBounds, Gains, SlaveCore
from tuner.base import Tuner

#: Cost functions of the axial error.
CRITERIA = ("iae", "itae")

#: The paper's tuning bounds.
PAPER_BOUNDS = GainBounds(0.01, 1.0)

_MM = 1e-3


class OptimizeError(ValueError):
    """An optimisation that cannot be set up (bad option, bounds the controller refuses)."""


def _int_in(name: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise OptimizeError(f"{name} = {value!r}: expected an integer in [{lo}, {hi}]")
    return value


class PidObjective:
    """IAE (or ITAE) of the axial error of one simulated run, as a function of the axial gains.

    Args:
        plant_params: the plant.
        controller: rate, delay, D-scale, filter, gain bounds and the rotation gains; its axial
            gains are replaced by each candidate.
        setpoints: a built :class:`master.SetpointSource`, or a scenario ``[setpoints]`` table
            (built with ``seed`` and ``base_dir``).
        seed: seed of the setpoint draw (for a table) and of the sensor noise.
        publish_hz: how often the master samples the source (the scenario's
            ``master.publish_hz``).
        duration_s: run length (default: the source's duration).
        criterion: ``"iae"`` or ``"itae"``.
        base_dir: folder a ``file`` source's relative path is resolved against.

    Example:
        >>> from sim import PlantParams
        >>> from slave import ControllerConfig
        >>> obj = PidObjective(PlantParams(), ControllerConfig(), {"kind": "constant",
        ...                    "value_mm": 0.1, "duration_s": 1.0})
        >>> round(obj.evaluate(Gains(1.2, 1.0, 0.01)), 4)
        0.0501
    """

    def __init__(
        self,
        plant_params: PlantParams,
        controller: ControllerConfig,
        setpoints: SetpointSource | Mapping[str, Any],
        *,
        seed: int = 0,
        publish_hz: float = 100.0,
        duration_s: float | None = None,
        criterion: str = "iae",
        base_dir: Path | None = None,
    ) -> None:
        if not isinstance(plant_params, PlantParams):
            raise OptimizeError(f"plant_params = {plant_params!r}: expected a sim.PlantParams")
        if not isinstance(controller, ControllerConfig):
            raise OptimizeError(f"controller = {controller!r}: expected a slave.ControllerConfig")
        if criterion not in CRITERIA:
            raise OptimizeError(f"criterion = {criterion!r}: expected one of {', '.join(CRITERIA)}")
        _int_in("seed", seed, 0, 2**32 - 1)
        if not (isinstance(publish_hz, (int, float)) and math.isfinite(publish_hz)
                and 0.1 <= publish_hz <= 1e4):
            raise OptimizeError(f"publish_hz = {publish_hz!r}: expected a number in [0.1, 10000] Hz")
        dt = controller.dt
        if isinstance(setpoints, SetpointSource):
            source = setpoints
        elif isinstance(setpoints, Mapping):
            source = make_source(setpoints, seed=seed, base_dir=base_dir, dt=dt)
        else:
            raise OptimizeError(
                f"setpoints = {setpoints!r}: expected a SetpointSource or a [setpoints] table"
            )
        duration = source.duration if duration_s is None else duration_s
        if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
            raise OptimizeError(f"duration_s = {duration_s!r}: expected a finite time > 0 s")
        n = int(round(duration / dt))
        if n < 1:
            raise OptimizeError(f"duration_s = {duration!r}: shorter than one control tick ({dt} s)")
        self.plant_params = plant_params
        self.controller = controller
        self.seed = seed
        self.publish_hz = float(publish_hz)
        self.criterion = criterion
        self.n_ticks = n
        # The master's publish schedule, precomputed once (as the lockstep runner samples it).
        pub_every = max(1, int(round(1.0 / (publish_hz * dt))))
        value = source.value
        sx, sth = value(0.0)
        ax, rot = [], []
        for k in range(n):
            if k % pub_every == 0:
                sx, sth = value(k * dt)
            ax.append(sx)
            rot.append(sth)
        self._pub_every = pub_every
        self._sp_axial = np.array(ax)
        self._sp_rotation = rot
        t = (np.arange(n) + 1) * dt
        self._dt = float(np.median(np.diff(t))) if n > 1 else 1.0  # as master.metrics does
        if criterion == "itae":
            starts = np.array([w[0] for w in source.windows()] or [0.0])
            idx = np.clip(np.searchsorted(starts, t - 1e-9, side="right") - 1, 0, None)
            self._weight: np.ndarray | None = t - starts[idx]
        else:
            self._weight = None
        self._core: SlaveCore | None = None

    # -- pickling: a spawned worker rebuilds its own simulator -------------------------------
    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_core"] = None
        return state

    def _simulator(self) -> SlaveCore:
        if self._core is None:
            self._core = SlaveCore.build(self.plant_params, self.controller, seed=self.seed)
        return self._core

    def trajectory(self, gains: Gains) -> np.ndarray:
        """True carriage position (m) after each tick of a run with these axial gains."""
        core = self._simulator()
        core.reset()
        core.plant.seed(self.seed)  # the same noise for every candidate
        core.pid_axial.set_gains(gains)  # raises GainError outside the controller's bounds
        n = self.n_ticks
        xs = np.empty(n)
        sp_x = self._sp_axial
        sp_th = self._sp_rotation
        every = self._pub_every
        tick = core.tick
        carriage = core.plant.carriage_position
        for k in range(n):
            if k % every == 0:
                core.sp_axial = float(sp_x[k])
                core.sp_rotation = sp_th[k]
            tick()
            xs[k] = carriage()
        return xs

    def evaluate(self, gains: Gains) -> float:
        """The cost of one run: IAE in mm s (or ITAE in mm s^2) of the axial error."""
        xs = self.trajectory(gains)
        ae = np.abs(self._sp_axial - xs)
        if self._weight is not None:
            ae = ae * self._weight
        cost = float(ae.sum() * self._dt) / _MM
        return cost if math.isfinite(cost) else math.inf

    def __call__(self, x: np.ndarray) -> float:
        """The cost of ``x = (kp, ki, kd)`` (the form scipy's optimisers call)."""
        return self.evaluate(Gains(float(x[0]), float(x[1]), float(x[2])))


@dataclass(frozen=True)
class OptimalResult:
    """The best gains found, their cost, and what the search did."""

    gains: Gains
    cost: float
    criterion: str
    nfev: int
    nit: int
    message: str


def _validate_search(objective: PidObjective, *, bounds: GainBounds, maxiter: int, popsize: int,
                     seed: int, workers: int, polish: bool, tol: float,
                     x0: Gains | None) -> np.ndarray | None:
    """Check the options of :func:`optimize_pid`; return ``x0`` as an array (or ``None``)."""
    if not isinstance(objective, PidObjective):
        raise OptimizeError(f"objective = {objective!r}: expected a PidObjective")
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
    objective: PidObjective,
    *,
    bounds: GainBounds = PAPER_BOUNDS,
    maxiter: int = 30,
    popsize: int = 10,
    seed: int = 0,
    workers: int = 1,
    polish: bool = False,
    tol: float = 0.01,
    x0: Gains | None = None,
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

    Example:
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

    def __init__(self, gains: Gains | None = None, *, objective: PidObjective | None = None,
                 bounds: GainBounds = PAPER_BOUNDS, maxiter: int = 30, popsize: int = 10,
                 seed: int = 0, workers: int = 1, polish: bool = False, tol: float = 0.01,
                 x0: Gains | None = None) -> None:
        if (gains is None) == (objective is None):
            raise OptimizeError(
                "OptimalTuner needs exactly one of gains= (precomputed) or objective= (a "
                "PidObjective to optimise on); got "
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

