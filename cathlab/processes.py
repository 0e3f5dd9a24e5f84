"""The node processes: ``cathlab slave | master | tuner | router``, each its own OS process
over Zenoh, stepped by the realtime runner (:func:`cathlab.realtime.run_nodes`).

Every process:

* joins Zenoh with explicit endpoints (client of a router by default; multicast scouting off),
* declares a liveliness token ``cathlab/<domain>/<role>/alive/<id>``,
* applies the network impairments of the directions it *receives* (receiver side, on its own
  clock, seeded as in the lockstep runner: :func:`cathlab.stack.channel_for`),
* stops cleanly on SIGINT, SIGTERM or at ``duration``, closes its session, and prints one JSON
  line (``{"role": ..., ...}``: its nodes' summaries and the pacing figures) on stdout.

Node placement follows ``network.topology``, as :func:`cathlab.stack.build_stack` places it in
lockstep: with ``"slave"`` (the card) the slave process runs the PID around the plant; with
``"master"`` (the PID beside the master) the slave process runs only the device (plant,
sensors, motors) and the master process runs the PID next to the setpoint source, at the
control rate, with the network inside the loop.

The master process also measures the run with a :class:`~master.metrics.Probe` on its own,
unimpaired subscription to the State stream - the same probe, and so the same figures, as the
lockstep runner (one host, one monotonic clock).
"""

from __future__ import annotations

import json
import logging
import math
import os
import sys
import time
from pathlib import Path

from cathlab.options import NetOptions, RecordOptions
from cathlab.realtime import Pacer, StopFlag, run_nodes
from cathlab.scenario import Scenario
from cathlab.stack import channel_for, tuner_step_s
from net import Keys, ZenohBus, ZenohConfig

log = logging.getLogger("cathlab")


def open_telemetry(rec: RecordOptions, role: str, *, per_role_file: bool = True,
                   send_blueprint: bool = False, background: bool = False):
    """The process' :class:`net.telemetry.Telemetry` (disabled when no sink was asked for)."""
    from net.telemetry import Telemetry, TelemetryConfig, role_path

    record = str(rec.record) if rec.record else None
    if record and per_role_file:
        record = str(role_path(record, role))
    cfg = TelemetryConfig(recording_id=rec.recording_id, record_path=record,
                          viewer_url=rec.viewer, background=background,
                          flush_hz=10.0 if background else 25.0, footer=rec.footer)
    return Telemetry(cfg, role, send_blueprint=send_blueprint)


def _keys(scenario: Scenario, net: NetOptions) -> Keys:
    return Keys(net.domain or scenario.network.domain)


def _origin(rec: RecordOptions) -> float:
    """Where the run's clock starts (outage windows count from it): the launcher's time
    origin, else now."""
    return rec.time_origin or time.monotonic()


def _emit(summary: dict) -> None:
    print(json.dumps(summary), flush=True)


# -- slave ---------------------------------------------------------------------------------
def run_slave(scenario: Scenario, net: NetOptions, rec: RecordOptions, *,
              duration: float | None = None, warmup: float = 1.0, rt_priority: int = 0) -> int:
    """The robot side: the PID loop around the plant (or, PID beside the master, the device)."""
    from slave import SlaveCore
    from slave.node import SlaveNode

    scenario = net.apply(scenario, "slave")
    sender = net.sender or f"slave-{os.getpid()}"
    seed, dt = scenario.seed, scenario.controller.dt
    stop = StopFlag()
    keys = _keys(scenario, net)
    origin = _origin(rec)
    tel = open_telemetry(rec, "slave", send_blueprint=True, background=True)
    with tel, ZenohBus(net.zenoh()) as bus:
        token = bus.liveliness_token(keys.liveliness("slave", sender))
        if scenario.network.topology == "master":
            from sim import Plant
            from slave.device import DeviceNode

            node = DeviceNode(Plant(scenario.plant, control_dt=dt, seed=seed), bus, keys,
                              sender=sender, watchdog_s=scenario.safety.watchdog_s,
                              command_channel=channel_for(scenario, "master_to_slave", seed, origin))
        else:
            node = SlaveNode(SlaveCore.build(scenario.plant, scenario.controller, seed=seed),
                             bus, keys, sender=sender, state_hz=scenario.network.state_hz,
                             safety=scenario.safety,
                             tuner_watch=bus.watch_liveliness(keys.liveliness("tuner", "*")),
                             setpoint_channel=channel_for(scenario, "master_to_slave", seed, origin),
                             gains_channel=channel_for(scenario, "tuner_to_slave", seed, origin),
                             telemetry=tel, time_origin=rec.time_origin)
        pacer = Pacer(dt)
        per_s = int(round(1.0 / dt))

        def deadlines(now: float) -> None:
            if pacer.ticks % per_s == 0:
                tel.scalar("slave/deadline_misses", now - rec.time_origin, float(pacer.misses))

        stats = run_nodes([node], dt, stop, duration=duration, warmup=warmup,
                          rt_priority=rt_priority, on_tick=deadlines if tel.enabled else None,
                          pacer=pacer)
        token.undeclare()
    _emit({"role": "slave", "id": sender, "topology": scenario.network.topology,
           **node.summary(), **stats})
    return 0


# -- master --------------------------------------------------------------------------------
def run_master(scenario: Scenario, net: NetOptions, rec: RecordOptions, *,
               duration: float | None = None, keyboard: bool = False, step_mm: float = 0.05,
               step_deg: float = 5.0, wait_slave: float = 10.0,
               source_origin: float | None = None) -> int:
    """The operator side: setpoints out, the operator's metrics from the probe (and, with the
    PID beside the master, the PID itself). The source's t = 0 is ``source_origin`` on the
    monotonic clock (default: the start of the master's loop); ``duration`` counts from the
    start either way."""
    scenario = net.apply(scenario, "master")
    sender = net.sender or f"master-{os.getpid()}"
    keys = _keys(scenario, net)
    kb = None
    if keyboard:
        from master.keyboard import KeyboardSource

        source = kb = KeyboardSource(0, step_mm=step_mm, step_deg=step_deg)
        run_s = math.inf if duration is None else duration
        print("keyboard: Up/Down push/pull, Left/Right rotate, 0 zero, q quit", file=sys.stderr)
    else:
        source = scenario.source()
        run_s = scenario.duration(source) if duration is None else duration
    try:
        return _master(scenario, net, rec, source, kb, run_s, sender, keys, wait_slave,
                       source_origin)
    finally:
        if kb is not None:
            kb.restore()


def _master(scenario: Scenario, net: NetOptions, rec: RecordOptions, source, kb, run_s: float,
            sender: str, keys: Keys, wait_slave: float, source_origin: float | None) -> int:
    from master.metrics import Probe
    from master.node import MasterNode

    stop = StopFlag()
    networked = scenario.network.topology == "master"
    ctl = scenario.controller
    period = ctl.dt if networked else 1.0 / scenario.master.publish_hz
    tel = open_telemetry(rec, "master")
    with tel, ZenohBus(net.zenoh()) as bus:
        token = bus.liveliness_token(keys.liveliness("master", sender))
        wait_on = keys.actuation if networked else keys.setpoint
        if wait_slave > 0 and not bus.wait_matching(wait_on, timeout_s=wait_slave):
            log.warning("no slave matched %s within %.1f s; sending anyway", wait_on, wait_slave)
        pacer = Pacer(period)
        origin = _origin(rec)
        t0 = pacer.t0 if source_origin is None else source_origin
        late = pacer.t0 - t0  # source time at this master's start
        master = MasterNode(source, bus, keys, sender=sender,
                            publish_hz=scenario.master.publish_hz, t0=t0,
                            state_channel=(None if networked else
                                           channel_for(scenario, "slave_to_master",
                                                       scenario.seed, origin)),
                            telemetry=tel, time_origin=rec.time_origin)
        probe = Probe(bus, keys, t0=t0, period=1.0 / scenario.network.state_hz)
        nodes = [master, probe]
        if networked:
            nodes.insert(1, _controller(scenario, bus, keys, sender, origin, tel, rec))
        # Run a little past the end so the states of the last moments (sent before the end,
        # still in flight) are in; the metrics only use samples up to the duration.
        grace = 0.3 + 2.0 * scenario.network.slave_to_master.delay_s
        end = {"s": late + run_s}
        last_line = [0.0]

        def on_tick(now: float) -> bool | None:
            if kb is None:
                return None
            kb.poll(now - t0)
            if kb.quit:
                end["s"] = now - t0
                return False
            if now - last_line[0] > 0.1:
                last_line[0] = now
                _keyboard_line(master)
            return None

        stats = run_nodes(nodes, period, stop, duration=run_s + grace, on_tick=on_tick,
                          pacer=pacer)
        token.undeclare()
    summary: dict = {"role": "master", "id": sender, **master.summary(), **stats}
    # a master that joined a trajectory late measures the windows it saw from their start
    windows = [w for w in source.windows() if w[0] >= late - 1e-9]
    if kb is not None and (not windows or windows[-1][1] < end["s"]):
        windows.append((windows[-1][1] if windows else 0.0, end["s"]))  # the last target
    try:
        summary.update(probe.metrics(source, duration=end["s"], windows=windows).summary())
    except ValueError as exc:  # no state came (no slave): no figures, said so
        summary["metrics_error"] = str(exc)
    summary["states_measured"] = probe.n
    _emit(summary)
    return 0


def _controller(scenario: Scenario, bus, keys: Keys, sender: str, origin: float, tel,
                rec: RecordOptions):
    """The PID node of the master side (the device is across the network)."""
    from slave import SlaveCore
    from slave.drive import RemoteDrive
    from slave.node import SlaveNode

    ctl, seed = scenario.controller, scenario.seed
    drive = RemoteDrive(bus, keys, control_dt=ctl.dt, sender=f"{sender}-pid",
                        feedback=channel_for(scenario, "slave_to_master", seed, origin))
    return SlaveNode(SlaveCore.build(scenario.plant, ctl, drive=drive), bus, keys,
                     sender=f"{sender}-pid", state_hz=scenario.network.state_hz,
                     safety=scenario.safety,
                     tuner_watch=bus.watch_liveliness(keys.liveliness("tuner", "*")),
                     gains_channel=channel_for(scenario, "tuner_to_slave", seed, origin),
                     telemetry=tel, time_origin=rec.time_origin)


def _keyboard_line(master) -> None:
    st = master.last_state
    x, th = master.current
    actual = (f"actual {st.x * 1e3:8.4f} mm  error {st.ex * 1e3:+.4f} mm"
              if st else "waiting for the slave ...")
    sys.stderr.write(f"\rtarget {x * 1e3:8.4f} mm {math.degrees(th):7.2f} deg  {actual}   ")
    sys.stderr.flush()


# -- tuner ---------------------------------------------------------------------------------
def run_tuner(scenario: Scenario, net: NetOptions, rec: RecordOptions, *,
              duration: float | None = None, tuner: str | None = None, policy: Path | None = None,
              online: bool = False, checkpoint: Path | None = None, gains: Path | None = None,
              wait_slave: float = 10.0) -> int:
    """The tuner: gains out every tuning period, live."""
    from cathlab.tuners import build_tuner
    from tuner.node import TunerNode

    scenario = net.apply(scenario, "tuner")
    sender = net.sender or f"tuner-{os.getpid()}"
    stop = StopFlag()
    keys = _keys(scenario, net)
    t = build_tuner(tuner or scenario.tuner.name, scenario, gains_file=gains, policy=policy,
                    online=online, checkpoint=checkpoint, fallback=True)
    ctl = scenario.controller
    tel = open_telemetry(rec, "tuner")
    with tel, ZenohBus(net.zenoh()) as bus:
        token = bus.liveliness_token(keys.liveliness("tuner", sender))
        bus.wait_matching(keys.gains, timeout_s=wait_slave)
        tune = getattr(t, "period_s", None) or scenario.tuner.period_s
        node = TunerNode(t, bus, keys, initial={"axial": ctl.axial, "rotation": ctl.rotation},
                         period_s=scenario.tuner.period_s, step_s=tuner_step_s(tune, ctl.dt),
                         sender=sender,
                         state_channel=channel_for(scenario, "slave_to_tuner", scenario.seed,
                                                   _origin(rec)),
                         seed=scenario.seed, telemetry=tel, time_origin=rec.time_origin,
                         loop=scenario.network.topology == "master")
        stats = run_nodes([node], node.period, stop, duration=duration)
        token.undeclare()
    _emit({"role": "tuner", "id": sender, **node.summary(), **stats})
    return 0


# -- router --------------------------------------------------------------------------------
def run_router(listen: tuple[str, ...], duration: float | None = None) -> int:
    from cathlab.options import DEFAULT_ROUTER

    stop = StopFlag()
    listen = listen or (DEFAULT_ROUTER,)
    with ZenohBus(ZenohConfig(mode="router", listen=listen)):
        print(json.dumps({"role": "router", "listen": list(listen), "state": "up"}), flush=True)
        t0 = time.monotonic()
        while not stop and (duration is None or time.monotonic() - t0 < duration):
            time.sleep(0.05)
    _emit({"role": "router", "state": "down", "signal": stop.signal})
    return 0


__all__ = ["open_telemetry", "run_master", "run_router", "run_slave", "run_tuner"]
