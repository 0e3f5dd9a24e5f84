"""The lockstep runner: master, slave and tuner in one process on a virtual clock.

As fast as the CPU allows and deterministic for a seed: the same scenario and seed give
bit-identical trajectories. Time advances one control tick at a time; the master samples its
setpoint source at ``master.publish_hz`` and the tuner is consulted every ``tuner.period_s``.

Example:
    >>> from cathlab.scenario import load_scenario_text
    >>> s = load_scenario_text('[setpoints]\\nkind = "constant"\\nvalue_mm = 0.1\\nduration_s = 1.0\\n')
    >>> r = run_lockstep(s)
    >>> r.summary()["n_setpoints"]
    1
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cathlab.scenario import Scenario
from master import RunMetrics, run_metrics
from slave import SlaveCore
from tuner import Tuner, TuningObservation, make_tuner


@dataclass
class RunResult:
    """A finished run: per-tick trajectory (SI) and its metrics (mm)."""

    scenario: Scenario
    tuner: str
    seed: int
    t: np.ndarray = field(repr=False)
    setpoint: np.ndarray = field(repr=False)
    carriage: np.ndarray = field(repr=False)
    tip: np.ndarray | None = field(repr=False)
    force: np.ndarray = field(repr=False)
    metrics: RunMetrics = field(repr=False)
    tip_metrics: RunMetrics | None = field(repr=False, default=None)
    gains_log: list = field(default_factory=list, repr=False)

    def summary(self) -> dict:
        """The JSON summary of ``cathlab run --json``."""
        out = {
            "scenario": self.scenario.name,
            "tuner": self.tuner,
            "seed": self.seed,
            "plant": self.scenario.plant.variant,
            "duration_s": float(self.t[-1]),
            **self.metrics.summary(),
        }
        if self.tip_metrics is not None:
            tm = self.tip_metrics.summary()
            out["tip"] = {k: tm[k] for k in ("final_error_mm", "rms_error_mm", "max_error_mm")}
        out["final_gains"] = {
            axis: dict(zip(("kp", "ki", "kd"), g.as_tuple(), strict=True))
            for axis, g in (self.gains_log[-1][1].items() if self.gains_log else [])
        }
        return out


def run_lockstep(scenario: Scenario, *, tuner: Tuner | None = None, seed: int | None = None,
                 ) -> RunResult:
    """Run ``scenario`` to the end on a virtual clock and return trajectory and metrics."""
    seed = scenario.seed if seed is None else seed
    source = scenario.source(seed)
    ctl = scenario.controller
    core = SlaveCore.build(scenario.plant, ctl, seed=seed)
    tuner = tuner or make_tuner(scenario.tuner.name)
    dt = ctl.dt
    n = int(round(scenario.duration(source) / dt))
    if n < 1:
        raise ValueError(f"duration {scenario.duration(source)!r} s is shorter than one tick")

    gains = tuner.reset({"axial": ctl.axial, "rotation": ctl.rotation}, seed=seed)
    for axis, g in gains.items():
        core.set_gains(axis, g)
    gains_log = [(0.0, {a: core.pid(a).gains for a in ("axial", "rotation")})]

    pub_every = max(1, int(round(1.0 / (scenario.master.publish_hz * dt))))
    tune_every = max(1, int(round(scenario.tuner.period_s / dt)))
    t = (np.arange(n) + 1) * dt
    sp = np.empty(n)
    xs = np.empty(n)
    fs = np.empty(n)
    has_tip = core.plant.tip_position() is not None
    tips = np.empty(n) if has_tip else None
    value = source.value
    plant = core.plant
    pid = core.pid_axial
    sx, sth = value(0.0)
    core.set_setpoint(sx, sth)
    tick = core.tick
    carriage = plant.carriage_position
    tip_pos = plant.tip_position
    start = 0
    for k in range(n):
        if k % pub_every == 0:
            sx, sth = value(k * dt)
            core.sp_axial = sx
            core.sp_rotation = sth
        tick()
        sp[k] = sx
        xs[k] = carriage()
        fs[k] = pid._u
        if tips is not None:
            tips[k] = tip_pos()
        if (k + 1) % tune_every == 0:
            obs = TuningObservation(
                t=float(t[k]), setpoint_mm=sx * 1e3,
                errors_mm=(sp[start:k + 1] - xs[start:k + 1]) * 1e3,
                gains={a: core.pid(a).gains for a in ("axial", "rotation")},
            )
            new = tuner.update(obs)
            if new:
                for axis, g in new.items():
                    core.set_gains(axis, g)
                gains_log.append((float(t[k]), {a: core.pid(a).gains for a in ("axial", "rotation")}))
            start = k + 1
    windows = source.windows()
    metrics = run_metrics(t, sp, xs, windows)
    tip_metrics = run_metrics(t, sp, tips, windows) if tips is not None else None
    return RunResult(scenario=scenario, tuner=getattr(tuner, "name", type(tuner).__name__),
                     seed=seed, t=t, setpoint=sp, carriage=xs, tip=tips, force=fs,
                     metrics=metrics, tip_metrics=tip_metrics, gains_log=gains_log)
