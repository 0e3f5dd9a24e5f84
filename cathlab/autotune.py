"""Ziegler-Nichols re-autotuned on a scenario's own loop: the relay experiment on the node stack.

:func:`autotune_zn` swaps the slave's axial PID for a relay (:class:`tuner.zn.Relay`) and runs
the scenario's stack on the lockstep runner until the limit cycle is stable: the relay sees
what the PID would see, where the PID would sit. With the PID on the slave that is
:func:`tuner.zn.relay_autotune`'s experiment on the plant (the same numbers); with the PID
beside the master the measurements and the relay's output cross the network, so the ultimate
gain and period are those of the loop *through the link* - which is what the ZN gains must
stabilise.

:func:`identify_loop` fits a :class:`tuner.loopmodel.LoopModel` through that experiment's point:
the live loop a DRL tuner can then certify its gains on (``cathlab run --identify``).

Example:
    >>> from cathlab.scenario import load_scenario_text
    >>> r = autotune_zn(load_scenario_text(""))
    >>> round(r.ku, 2), round(r.pu, 3)
    (2.34, 0.647)
    >>> identify_loop(load_scenario_text("")).dead_samples   # no link: the sample delay only
    2
"""

from __future__ import annotations

import math
from dataclasses import replace

from cathlab.lockstep import Lockstep
from cathlab.scenario import Scenario
from cathlab.stack import build_stack
from sim import AxisParams
from slave import Gains, Pid
from tuner import FixedTuner
from tuner.loopmodel import LoopModel
from tuner.zn import _FORCE_UNIT, AutotuneError, AutotuneResult, Relay

_MM = 1000.0


class RelayController:
    """The axial PID's stand-in during a relay experiment: the relay's output for each
    measurement (the setpoint is the relay's own)."""

    def __init__(self, relay: Relay, pid: Pid) -> None:
        self.relay = relay
        self.dt, self.bounds, self.gains = pid.dt, pid.bounds, pid.gains
        self.gain_changes = 0
        self.output = 0.0
        self.rejected_inputs = 0

    def update(self, setpoint: float, measurement: float) -> float:
        self.output = self.relay.step(measurement * _MM)
        return self.output

    def set_gains(self, gains: Gains) -> None:
        """Gains do nothing to a relay."""

    def reset(self) -> None:
        """Nothing to clear: the relay keeps its cycle record."""


def autotune_zn(scenario: Scenario, *, seed: int | None = None, setpoint_mm: float = 0.1,
                relay_fraction: float = 0.15, max_time_s: float = 60.0, skip_cycles: int = 2,
                cycles: int = 4, rel_tol: float = 0.01,
                hysteresis_mm: float = 0.0) -> AutotuneResult:
    """Ku, Pu and the ZN gains of ``scenario``'s axial loop, by a relay in the PID's place
    (``hysteresis_mm`` > 0: a relay with that hysteresis, whose point is short of -180 deg by
    asin(h / a); :meth:`tuner.loopmodel.LoopModel.fit_shape`).

    Raises :class:`tuner.zn.AutotuneError` when no stable limit cycle comes within
    ``max_time_s`` (e.g. a relay too weak to cross the setpoint)."""
    if not (isinstance(hysteresis_mm, (int, float)) and not isinstance(hysteresis_mm, bool)
            and math.isfinite(hysteresis_mm) and hysteresis_mm >= 0):
        raise ValueError(f"hysteresis_mm = {hysteresis_mm!r}: expected a finite width >= 0 mm")
    seed = scenario.seed if seed is None else seed
    ctl = scenario.controller
    d = relay_fraction * scenario.plant.axial.force_limit
    run = scenario.edit(duration_s=max_time_s,
                        setpoints={"kind": "constant", "value_mm": setpoint_mm,
                                   "duration_s": max_time_s},
                        safety=replace(scenario.safety, velocity_limit_m_s=100.0))
    relay = Relay(d=d, setpoint=setpoint_mm, dt=ctl.dt, hysteresis=hysteresis_mm,
                  skip_cycles=skip_cycles, cycles=cycles, rel_tol=rel_tol, d_scale=ctl.d_scale)
    stack = build_stack(run, tuner=FixedTuner(), seed=seed)
    core = stack.slave.core
    core.pid_axial = RelayController(relay, core.pid_axial)  # type: ignore[assignment]
    runner = Lockstep(stack.nodes, stack.dt)
    chunk = max(1, int(round(0.1 / stack.dt)))
    for _ in range(int(math.ceil(max_time_s / stack.dt / chunk))):
        runner.run(chunk)
        if relay.result is not None:
            stack.bus.close()
            return relay.result
    stack.bus.close()
    where = ("through the network (the PID beside the master)"
             if scenario.network.topology == "master" else "on the slave")
    raise relay.failure(f"relay +-{d:.4g} {_FORCE_UNIT['axial']} around {setpoint_mm:g} mm "
                        f"{where} for {max_time_s:g} s")


#: ``identify_loop(shape=True)``'s second relay: its hysteresis as a fraction of the first
#: relay's oscillation amplitude (the second oscillates wider, so its h / a is about 0.3 and its
#: point about 17 deg short of -180 deg, at 0.70-0.76 times the frequency on this project's plants).
SHAPE_HYSTERESIS = 0.5


def identify_loop(scenario: Scenario, *, nominal: AxisParams | None = None,
                  seed: int | None = None, shape: bool = False) -> LoopModel:
    """The live loop of ``scenario`` (:mod:`tuner.loopmodel`): :func:`autotune_zn`'s relay point,
    fitted on ``nominal`` (default: the scenario's own axial plant, its design model) with the
    scenario's controller period, D scale and filter. With ``shape`` a second relay, with
    hysteresis :data:`SHAPE_HYSTERESIS` x the first one's amplitude, gives a second point, and
    the plant's mass and motor lag are fitted too (:meth:`LoopModel.fit_shape`). Raises
    :class:`tuner.zn.AutotuneError` or ``ValueError`` (one line) when a relay finds no limit
    cycle or no model explains its point."""
    r = autotune_zn(scenario, seed=seed)
    ctl = scenario.controller
    axis = scenario.plant.axial if nominal is None else nominal
    kw = {"nominal": axis, "dt": ctl.dt, "d_scale": ctl.d_scale, "d_filter_tau": ctl.d_filter_tau}
    if not shape:
        return LoopModel.fit(r.ku, r.pu, **kw)
    h = autotune_zn(scenario, seed=seed, hysteresis_mm=SHAPE_HYSTERESIS * r.amplitude)
    return LoopModel.fit_shape(r.ku, r.pu, h.ku, h.pu, h.hysteresis / h.amplitude, **kw)


__all__ = ["SHAPE_HYSTERESIS", "AutotuneError", "RelayController", "autotune_zn", "identify_loop"]
