"""The cost of a fixed axial gain set on a scenario: one deterministic run on the lockstep
runner, as :func:`tuner.optimal.optimize_pid` needs it.

:class:`PidObjective` runs the scenario's stack (:func:`cathlab.stack.build_stack`: the same
master, slave, channels and topology as ``cathlab run``) with a fixed tuner holding the
candidate gains, and scores the probe's record of it (the run's own metrics, at the slave's
state rate):

* ``"iae"``:  sum |e| dt over the run, in mm s (``iae_mm_s`` of the run's metrics, the
  operator's error ``e`` = the master's setpoint minus the true carriage position), or
* ``"itae"``: sum (t - t_w) |e| dt, in mm s^2, where ``t_w`` is the start of the evaluation
  window (held setpoint) that ``t`` lies in, so every setpoint change weighs the same.

So the oracle is tuned *through the link* when the scenario's loop crosses it, and a candidate
scores exactly what ``cathlab run`` reports for those gains (tested bit for bit).

Example:
    >>> from sim import PlantParams
    >>> from slave import ControllerConfig
    >>> obj = PidObjective(PlantParams(), ControllerConfig(), {"kind": "constant",
    ...                    "value_mm": 0.1, "duration_s": 1.0})
    >>> round(obj.evaluate(Gains(1.2, 1.0, 0.01)), 3)
    0.05
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from cathlab.lockstep import Lockstep, Trace, result_of
from cathlab.scenario import Scenario, ScenarioError, load_scenario_data
from cathlab.stack import build_stack, settle_ticks, ticks_for
from master.setpoints import SetpointSource, make_source
from sim import PlantParams
from slave import ControllerConfig, Gains
from tuner import FixedTuner
from tuner.optimal import CRITERIA, OptimizeError

_MM = 1e-3


def _int_in(name: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise OptimizeError(f"{name} = {value!r}: expected an integer in [{lo}, {hi}]")
    return value


class PidObjective:
    """IAE (or ITAE, or the mean final error) of one run of a scenario, as a function of the
    axial gains.

    Args:
        plant_params: the plant.
        controller: rate, delay, D-scale, filter, gain bounds and the rotation gains; its axial
            gains are replaced by each candidate.
        setpoints: a built :class:`master.SetpointSource`, or a scenario ``[setpoints]`` table
            (built with ``seed`` and ``base_dir``).
        seed: seed of the setpoint draw (for a table), of the sensor noise and the channels.
        publish_hz: how often the master samples the source (``master.publish_hz``).
        duration_s: run length (default: the source's duration).
        criterion: ``"iae"``, ``"itae"`` or ``"final"`` (the mean final error in mm of the
            windows after the first ``warmup``: the benchmark's score).
        warmup: windows the ``final`` criterion leaves out (an integer >= 0; no run's window
            left counts as infinite cost).
        base_dir: folder a ``file`` source's relative path is resolved against.
        scenario: the rest of the run (network, topology, safety; default: none impaired).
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
        scenario: Scenario | None = None,
        warmup: int = 0,
    ) -> None:
        if not isinstance(plant_params, PlantParams):
            raise OptimizeError(f"plant_params = {plant_params!r}: expected a sim.PlantParams")
        if not isinstance(controller, ControllerConfig):
            raise OptimizeError(f"controller = {controller!r}: expected a slave.ControllerConfig")
        if criterion not in CRITERIA:
            raise OptimizeError(f"criterion = {criterion!r}: expected one of {', '.join(CRITERIA)}")
        _int_in("seed", seed, 0, 2**32 - 1)
        _int_in("warmup", warmup, 0, 10**6)
        if not (isinstance(publish_hz, (int, float)) and math.isfinite(publish_hz)
                and 0.1 <= publish_hz <= 1e4):
            raise OptimizeError(f"publish_hz = {publish_hz!r}: expected a number in [0.1, 10000] Hz")
        table = dict(setpoints) if isinstance(setpoints, Mapping) else None
        if table is None and not isinstance(setpoints, SetpointSource):
            raise OptimizeError(
                f"setpoints = {setpoints!r}: expected a SetpointSource or a [setpoints] table")
        source = setpoints if table is None else make_source(table, seed=seed, base_dir=base_dir,
                                                             dt=controller.dt)
        self._base = scenario
        self._table = table
        self._base_dir = base_dir
        self._source = setpoints if table is None else None
        duration = source.duration if duration_s is None else duration_s
        if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
            raise OptimizeError(f"duration_s = {duration_s!r}: expected a finite time > 0 s")
        if int(round(duration / controller.dt)) < 1:
            raise OptimizeError(f"duration_s = {duration!r}: shorter than one control tick "
                                f"({controller.dt} s)")
        self._scenario: Scenario | None = None
        self.plant_params = plant_params
        self.controller = controller
        self.seed = seed
        self.publish_hz = float(publish_hz)
        self.criterion = criterion
        self.warmup = warmup
        self.duration_s = float(duration)

    @classmethod
    def from_scenario(cls, scenario: Scenario, *, seed: int | None = None,
                      criterion: str = "iae", warmup: int = 0) -> PidObjective:
        """The objective of a whole scenario (its network and topology included)."""
        return cls(scenario.plant, scenario.controller, scenario.setpoints,
                   seed=scenario.seed if seed is None else seed,
                   publish_hz=scenario.master.publish_hz, duration_s=scenario.duration_s,
                   criterion=criterion, base_dir=scenario.base_dir, scenario=scenario,
                   warmup=warmup)

    @property
    def scenario(self) -> Scenario:
        """The run the candidates are scored on (built on first use: a controller whose own
        axial gains lie outside its bounds is fine, the candidates replace them)."""
        if self._scenario is None:
            base = self._base or load_scenario_data({"name": "objective"}, base_dir=self._base_dir)
            ctl = self.controller
            ctl = replace(ctl, axial=ctl.gain_bounds.clip(ctl.axial))
            try:
                self._scenario = base.edit(
                    plant=self.plant_params, controller=ctl, seed=self.seed,
                    master=replace(base.master, publish_hz=self.publish_hz),
                    **({"setpoints": self._table} if self._table is not None else {}))
            except ScenarioError as exc:
                raise OptimizeError(str(exc)) from None
        return self._scenario

    def run(self, gains: Gains, *, trace: bool = False):
        """The :class:`~cathlab.lockstep.RunResult` of a run with these axial gains (raises
        :class:`~slave.GainError` for gains outside the controller's bounds)."""
        self.controller.gain_bounds.check(gains)
        tuner = FixedTuner({"axial": gains, "rotation": self.controller.rotation})
        stack = build_stack(self.scenario, tuner=tuner, seed=self.seed,
                            source=self._source)
        n = ticks_for(self.duration_s, stack.dt)
        rec = Trace(stack, n if trace else 0)
        runner = Lockstep(stack.nodes, stack.dt)
        runner.run(n, rec if trace else None)
        runner.run(settle_ticks(self.scenario))
        stack.bus.close()
        return result_of(stack, rec, tuner, duration=n * stack.dt), stack

    def trajectory(self, gains: Gains) -> np.ndarray:
        """True carriage position (m) after each tick of a run with these axial gains."""
        return self.run(gains, trace=True)[0].carriage

    def samples(self, gains: Gains) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(t, setpoint, x)`` of the probe's samples (s, m, m) that the cost is taken over."""
        _, stack = self.run(gains)
        t, x, _ = stack.probe.samples()
        keep = (t > 0.0) & (t <= self.duration_s + 1e-9)
        t, x = t[keep], x[keep]
        return t, stack.source.axial_at(t), x

    def evaluate(self, gains: Gains) -> float:
        """The cost of one run: IAE in mm s (or ITAE in mm s^2) of the operator's error, or the
        mean final error in mm of its windows after the first ``warmup``."""
        if self.criterion == "iae":
            cost = self.run(gains)[0].metrics.iae_mm_s
        elif self.criterion == "final":
            fe = self.run(gains)[0].metrics.final_errors_mm()[self.warmup:]
            cost = float(np.mean(fe)) if fe.size else math.inf
        else:
            t, sp, x = self.samples(gains)
            source = self._source or self.scenario.source(self.seed)
            starts = np.array([w[0] for w in source.windows()] or [0.0])
            idx = np.clip(np.searchsorted(starts, t - 1e-9, side="right") - 1, 0, None)
            dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
            cost = float(((t - starts[idx]) * np.abs(sp - x)).sum() * dt) / _MM
        return cost if math.isfinite(cost) else math.inf

    def __call__(self, x: np.ndarray) -> float:
        """The cost of ``x = (kp, ki, kd)`` (the form scipy's optimisers call)."""
        return self.evaluate(Gains(float(x[0]), float(x[1]), float(x[2])))
