"""One run's nodes, placed by topology: what a scenario turns into on the lockstep runner.

:func:`build_stack` is the one place where a scenario becomes nodes over a bus - used by
``cathlab run``, the sweeps, the tuning objective and the Gymnasium env alike, so that the same
scenario, gains and seed give the same trajectory everywhere.

Placement (``network.topology``; the probe is stepped last in every topology):

* ``"slave"`` (the card: the PID on the slave). Nodes, in step order: master, tuner, slave.
  ``master_to_slave`` delays the setpoints, ``slave_to_master`` the state the master sees,
  ``tuner_to_slave`` the gains, ``slave_to_tuner`` the tuner's state feed.
* ``"master"`` (the PID beside the master: the network inside the loop). Nodes: device (the
  plant, at the robot), master, tuner, slave (the PID, with a :class:`~slave.drive.RemoteDrive`).
  ``master_to_slave`` delays the motor commands to the device, ``slave_to_master`` the
  measurements back; the setpoints and the master's view are local; the tuner's two
  directions are as configured.

Every node's impairments are receiver-side :class:`net.Channel` models seeded from the run's
seed and the direction (:func:`channel_for`), on the receiving node's clock.

The :class:`~master.metrics.Probe` of the stack is the experimenter's instrument: an undelayed
subscription to the slave's State, from which the run's metrics are computed in both runners.

Example:
    >>> from cathlab.scenario import load_scenario_text
    >>> from tuner import FixedTuner
    >>> s = load_scenario_text('[setpoints]\\nkind = "constant"\\nvalue_mm = 0.1\\n')
    >>> st = build_stack(s, tuner=FixedTuner(), seed=0)
    >>> [n.role for n in st.nodes]
    ['master', 'tuner', 'slave', 'probe']
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from cathlab.scenario import DIRECTIONS, Scenario, ScenarioError
from master.metrics import Probe
from master.node import MasterNode
from master.setpoints import SetpointSource
from net import Bus, Channel, Keys, LocalBus
from net.node import Node
from net.telemetry import Telemetry
from sim import Plant
from slave import SlaveCore
from slave.device import DeviceNode
from slave.drive import RemoteDrive
from slave.node import SlaveNode
from tuner import Tuner
from tuner.node import TunerNode

#: How often the tuner node is stepped at most (s): 100 Hz, the slave's default state rate,
#: in lockstep and in the tuner process alike.
TUNER_STEP_S = 0.01


def channel_for(scenario: Scenario, direction: str, seed: int, time_origin: float = 0.0
                ) -> Channel | None:
    """The receiver-side channel of ``direction`` for a run with ``seed`` (``None`` where the
    direction is unimpaired); its outage windows count from ``time_origin``."""
    imp = scenario.network.impairments(direction)
    if imp.is_none:
        return None
    return Channel(imp, seed=seed * 4 + DIRECTIONS.index(direction) + 1, time_origin=time_origin)


def tuner_step_s(tune_period: float, dt: float) -> float:
    """The tuner node's step: the largest multiple of ``dt`` up to :data:`TUNER_STEP_S` that
    divides the tuning period, so every decision falls on a step."""
    ticks = round(tune_period / dt)
    for k in range(max(1, round(TUNER_STEP_S / dt)), 0, -1):
        if ticks % k == 0:
            return k * dt
    return dt


@dataclass
class Stack:
    """The nodes of one run over one bus, and the probe that measures it."""

    scenario: Scenario
    seed: int
    bus: Bus
    keys: Keys
    source: SetpointSource
    master: MasterNode
    tuner: TunerNode
    slave: SlaveNode
    probe: Probe
    device: DeviceNode | None = None
    nodes: list[Node] = field(default_factory=list)

    @property
    def plant(self) -> Plant:
        """The plant (at the slave, or at the device when the PID runs beside the master)."""
        return self.device.plant if self.device is not None else self.slave.core.plant

    @property
    def dt(self) -> float:
        return self.scenario.controller.dt


def build_stack(scenario: Scenario, *, tuner: Tuner, seed: int | None = None,
                telemetry: Telemetry | None = None, source: SetpointSource | None = None,
                bus: Bus | None = None) -> Stack:
    """The nodes of ``scenario`` with ``tuner`` in the tuner's slot, placed by its topology
    (module docstring), over ``bus`` (default: a new :class:`~net.LocalBus`)."""
    seed = scenario.seed if seed is None else seed
    source = scenario.source(seed) if source is None else source
    ctl = scenario.controller
    net_cfg = scenario.network
    bus = LocalBus() if bus is None else bus
    keys = Keys(net_cfg.domain)
    ch = {d: channel_for(scenario, d, seed) for d in DIRECTIONS}
    probe = Probe(bus, keys, period=1.0 / net_cfg.state_hz)
    device = None
    if net_cfg.topology == "master":
        if ctl.control_delay_ticks != 1:
            raise ScenarioError(
                "controller.control_delay_ticks = 0 with network.topology = \"master\": expected "
                "1 (the networked loop has at least one tick between sample and actuation)")
        drive = RemoteDrive(bus, keys, control_dt=ctl.dt, feedback=ch["slave_to_master"])
        core = SlaveCore.build(scenario.plant, ctl, drive=drive)
        device = DeviceNode(Plant(scenario.plant, control_dt=ctl.dt, seed=seed), bus, keys,
                            command_channel=ch["master_to_slave"],
                            watchdog_s=scenario.safety.watchdog_s)
        sp_channel = state_to_master = None
    else:
        core = SlaveCore.build(scenario.plant, ctl, seed=seed)
        sp_channel, state_to_master = ch["master_to_slave"], ch["slave_to_master"]
    slave = SlaveNode(core, bus, keys, state_hz=net_cfg.state_hz, safety=scenario.safety,
                      setpoint_channel=sp_channel, gains_channel=ch["tuner_to_slave"],
                      telemetry=telemetry)
    tune = getattr(tuner, "period_s", None) or scenario.tuner.period_s
    tuner_node = TunerNode(tuner, bus, keys, initial={"axial": ctl.axial, "rotation": ctl.rotation},
                           period_s=scenario.tuner.period_s, step_s=tuner_step_s(tune, ctl.dt),
                           state_channel=ch["slave_to_tuner"], seed=seed, telemetry=telemetry,
                           loop=net_cfg.topology == "master")
    master = MasterNode(source, bus, keys, publish_hz=scenario.master.publish_hz,
                        state_channel=state_to_master, telemetry=telemetry)
    nodes: list[Node] = [master, tuner_node, slave, probe]
    if device is not None:
        nodes.insert(0, device)
    return Stack(scenario=scenario, seed=seed, bus=bus, keys=keys, source=source, master=master,
                 tuner=tuner_node, slave=slave, probe=probe, device=device, nodes=nodes)


def settle_ticks(scenario: Scenario) -> int:
    """Ticks to run past a run's end so that its last samples reach the probe: with the PID
    beside the master the State reports the device's sample of a feedback delay ago."""
    if scenario.network.topology != "master":
        return 0
    imp = scenario.network.slave_to_master
    late = imp.delay_s + 4.0 * imp.jitter_s + 2.0 / scenario.network.state_hz
    return int(math.ceil(late / scenario.controller.dt))


def ticks_for(duration_s: float, dt: float) -> int:
    """Control ticks of a run of ``duration_s``; a run shorter than a tick is refused."""
    n = int(round(duration_s / dt))
    if n < 1 or not math.isfinite(duration_s):
        raise ScenarioError(f"duration {duration_s!r} s is shorter than one control tick")
    return n
