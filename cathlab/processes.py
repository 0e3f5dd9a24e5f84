"""The node processes: ``cathlab slave | master | tuner | router``, each its own OS process
over Zenoh, paced in real time with absolute deadlines.

Every process:

* joins Zenoh with explicit endpoints (client of a router by default; multicast scouting off),
* declares a liveliness token ``cathlab/<domain>/<role>/alive/<id>``,
* applies the network impairments of the directions it *receives* (receiver side, on its own
  clock): the slave master->slave and tuner->slave, the master slave->master, the tuner
  slave->tuner; ``--delay-ms/--jitter-ms/--jitter-dist/--loss`` set them all at once,
  ``--set network.<direction>.<key>=...`` one at a time,
* stops cleanly on SIGINT, SIGTERM or at ``--duration``, closes its session, and prints one
  JSON line (``{"role": ..., ...}``) with its figures on stdout.

The master also computes the run's metrics (operator's view: its own setpoint at the time of
each state sample minus the position in that sample; one host, one monotonic clock).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import time

import numpy as np

from cathlab.realtime import Pacer, StopFlag, configure_realtime
from cathlab.scenario import DIRECTIONS, Scenario, ScenarioError
from net import Channel, Impairments, Keys, ZenohBus, ZenohConfig

log = logging.getLogger("cathlab")

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"

#: Zenoh link lease (s): a hung peer's liveliness token disappears within about this long
#: (Zenoh's default is 10 s; the slave must notice a dead tuner within 2 leases).
LEASE_S = 1.0

#: Which directions each role receives (and so models).
RECEIVES = {
    "slave": ("master_to_slave", "tuner_to_slave"),
    "master": ("slave_to_master",),
    "tuner": ("slave_to_tuner",),
}


def add_network_args(p: argparse.ArgumentParser, role: str) -> None:
    g = p.add_argument_group("network")
    g.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help=f"Zenoh endpoint to connect to (default {DEFAULT_ROUTER}, the router)")
    g.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (peer mode)")
    g.add_argument("--mode", choices=("client", "peer"), default="client",
                   help="Zenoh mode (default client: talk through the router)")
    g.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                   help="give up with an error if no router or peer answers within S s "
                        "(default 10)")
    g.add_argument("--domain", help="key prefix cathlab/<domain>/... (default: the scenario's)")
    g.add_argument("--id", dest="sender", help=f"sender id (default {role}-<pid>)")
    if role in RECEIVES:
        g.add_argument("--delay-ms", type=float, help="injected one-way delay on what this "
                       "process receives, ms")
        g.add_argument("--jitter-ms", type=float, help="injected jitter, ms")
        g.add_argument("--jitter-dist", choices=("uniform", "normal", "pareto"))
        g.add_argument("--loss", type=float, help="Bernoulli loss probability [0, 1]")
    from cathlab.certs import add_security_args

    add_security_args(p)


def add_telemetry_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("recording (Rerun)")
    g.add_argument("--record", metavar="FILE.rrd",
                   help="record to this file (a process writes FILE.<role>.rrd; the demo merges)")
    g.add_argument("--viewer", metavar="URL",
                   help="stream to a live Rerun viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    g.add_argument("--recording-id", metavar="ID",
                   help="recording id shared by every process of one run (default: a new one)")
    g.add_argument("--time-origin", type=float, default=0.0, metavar="T",
                   help="monotonic-clock time that is t = 0 on the recording (the launcher's)")


def open_telemetry(args: argparse.Namespace, role: str, *, per_role_file: bool = True,
                   send_blueprint: bool = False, background: bool = False):
    """The process' :class:`net.telemetry.Telemetry` (disabled when no sink was asked for)."""
    from net.telemetry import Telemetry, TelemetryConfig, role_path

    record = getattr(args, "record", None)
    if record and per_role_file:
        record = str(role_path(record, role))
    cfg = TelemetryConfig(recording_id=getattr(args, "recording_id", None), record_path=record,
                          viewer_url=getattr(args, "viewer", None), background=background,
                          flush_hz=10.0 if background else 25.0)
    return Telemetry(cfg, role, send_blueprint=send_blueprint)


def impairment_overrides(args: argparse.Namespace, role: str) -> list[str]:
    """``--delay-ms`` & co. as ``--set network.<dir>.<key>=...`` for the directions received."""
    out = []
    for d in RECEIVES.get(role, ()):
        if getattr(args, "delay_ms", None) is not None:
            out.append(f"network.{d}.delay_s={args.delay_ms / 1000.0!r}")
        if getattr(args, "jitter_ms", None) is not None:
            out.append(f"network.{d}.jitter_s={args.jitter_ms / 1000.0!r}")
        if getattr(args, "jitter_dist", None) is not None:
            out.append(f'network.{d}.jitter_dist="{args.jitter_dist}"')
        if getattr(args, "loss", None) is not None:
            out.append(f"network.{d}.loss={args.loss!r}")
    return out


def zenoh_config(args: argparse.Namespace) -> ZenohConfig:
    connect = tuple(args.connect or ([] if args.listen else [DEFAULT_ROUTER]))
    from cathlab.certs import security_config

    try:
        return ZenohConfig(mode=args.mode, connect=connect, listen=tuple(args.listen or ()),
                           security=security_config(args), lease_s=LEASE_S,
                           connect_timeout_s=getattr(args, "connect_timeout", 10.0))
    except ValueError as exc:  # e.g. --connect-timeout -1, a malformed endpoint
        raise ScenarioError(str(exc)) from None


def _channel(scenario: Scenario, direction: str, seed: int, time_origin: float | None = None,
             ) -> Channel | None:
    """The receiver-side channel of ``direction``; its outage windows count from
    ``time_origin`` (the run's start on the monotonic clock; default: now)."""
    imp: Impairments = scenario.network.impairments(direction)
    if imp.is_none:
        return None
    origin = time.monotonic() if time_origin is None else time_origin
    return Channel(imp, seed=seed * 4 + DIRECTIONS.index(direction) + 1, time_origin=origin)


def _keys(scenario: Scenario, args: argparse.Namespace) -> Keys:
    return Keys(args.domain or scenario.network.domain)


def _emit(summary: dict) -> None:
    print(json.dumps(summary), flush=True)


# -- slave ---------------------------------------------------------------------------------
def run_slave(scenario: Scenario, args: argparse.Namespace) -> int:
    from slave import SlaveCore
    from slave.node import SlaveNode

    sender = args.sender or f"slave-{os.getpid()}"
    seed = scenario.seed
    stop = StopFlag()
    core = SlaveCore.build(scenario.plant, scenario.controller, seed=seed)
    keys = _keys(scenario, args)
    dt = scenario.controller.dt
    tel = open_telemetry(args, "slave", send_blueprint=True, background=True)
    origin = args.time_origin
    with tel, ZenohBus(zenoh_config(args)) as bus:
        token = bus.liveliness_token(keys.liveliness("slave", sender))
        watch = bus.watch_liveliness(keys.liveliness("tuner", "*"))
        node = SlaveNode(core, bus, keys, sender=sender, state_hz=scenario.network.state_hz,
                         safety=scenario.safety, tuner_watch=watch,
                         setpoint_channel=_channel(scenario, "master_to_slave", seed,
                                                   origin or None),
                         gains_channel=_channel(scenario, "tuner_to_slave", seed, origin or None),
                         telemetry=tel, time_origin=origin)
        # Promote only this thread, now that the Zenoh and telemetry threads exist.
        scheduling = configure_realtime(getattr(args, "rt_priority", 0))
        pacer = Pacer(dt)
        status_every = int(round(1.0 / dt))
        end = None if args.duration is None else pacer.t0 + args.duration
        warm_until = pacer.t0 + args.warmup if args.warmup > 0 else None
        while not stop:
            now = pacer.wait()
            if end is not None and now >= end:
                break
            if warm_until is not None and now >= warm_until:
                pacer.reset_stats()  # deadline figures count from the end of the warm-up
                warm_until = None
            node.step(now)
            if pacer.ticks % status_every == 0:
                bus.publish(keys.status("slave"), node.status(now, 1.0 / dt))
                tel.scalar("slave/deadline_misses", now - origin, float(pacer.misses))
            pacer.done()
        token.undeclare()
    lat = np.array(node.latencies) if node.latencies else np.zeros(1)
    _emit({
        "role": "slave", "id": sender, **node.stats, **pacer.stats(),
        "setpoint_loss": node.setpoint_loss(),
        "latency_ms_p25": float(np.percentile(lat, 25) * 1e3),
        "latency_ms_p50": float(np.percentile(lat, 50) * 1e3),
        "latency_ms_p75": float(np.percentile(lat, 75) * 1e3),
        "latency_ms_p99": float(np.percentile(lat, 99) * 1e3),
        "latency_ms_std": float(lat.std() * 1e3),
        "gains_source": node.gains_source,
        "scheduling": scheduling,
        "events": [[t, e] for t, e in node.events[-200:]],
        "gains_axial": list(core.pid_axial.gains.as_tuple()),
        "signal": stop.signal,
    })
    return 0


# -- master --------------------------------------------------------------------------------
def run_master(scenario: Scenario, args: argparse.Namespace) -> int:
    sender = args.sender or f"master-{os.getpid()}"
    stop = StopFlag()
    keys = _keys(scenario, args)
    keyboard = None
    if getattr(args, "input", "scenario") == "keyboard":
        from master.keyboard import KeyboardSource

        source = keyboard = KeyboardSource(0, step_mm=args.step_mm, step_deg=args.step_deg)
        duration = args.duration if args.duration is not None else math.inf
        print("keyboard: Up/Down push/pull, Left/Right rotate, 0 zero, q quit", file=sys.stderr)
    else:
        source = scenario.source()
        duration = args.duration if args.duration is not None else scenario.duration(source)
    try:
        return _master_loop(scenario, args, source, keyboard, duration, sender, stop, keys)
    finally:
        if keyboard is not None:
            keyboard.restore()


def _master_loop(scenario, args, source, keyboard, duration, sender, stop, keys) -> int:
    from master import run_metrics
    from master.node import MasterNode

    tel = open_telemetry(args, "master")
    with tel, ZenohBus(zenoh_config(args)) as bus:
        token = bus.liveliness_token(keys.liveliness("master", sender))
        if args.wait_slave > 0 and not bus.wait_matching(keys.setpoint, timeout_s=args.wait_slave):
            log.warning("no slave matched %s within %.1f s; sending anyway", keys.setpoint,
                        args.wait_slave)
        pacer = Pacer(1.0 / scenario.master.publish_hz)
        node = MasterNode(source, bus, keys, sender=sender,
                          publish_hz=scenario.master.publish_hz, t0=pacer.t0,
                          state_channel=_channel(scenario, "slave_to_master", scenario.seed),
                          record_states=True, telemetry=tel, time_origin=args.time_origin)
        # Run a little past the end so the states of the last moments (sent before the end,
        # still in flight) are in; the metrics only use samples up to `duration`.
        grace = 0.3 + 2.0 * scenario.network.slave_to_master.delay_s
        last_line = 0.0
        while not stop:
            now = pacer.wait()
            if now - pacer.t0 >= duration + grace:
                break
            if keyboard is not None:
                keyboard.poll(now - pacer.t0)
                if keyboard.quit:
                    duration = now - pacer.t0
                    break
            node.step(now)
            if keyboard is not None and now - last_line > 0.1:
                last_line = now
                st = node.last_state
                x, th = node.current
                actual = (f"actual {st.x * 1e3:8.4f} mm  error {st.ex * 1e3:+.4f} mm"
                          if st else "waiting for the slave ...")
                sys.stderr.write(f"\rtarget {x * 1e3:8.4f} mm {math.degrees(th):7.2f} deg  "
                                 f"{actual}   ")
                sys.stderr.flush()
            pacer.done()
        token.undeclare()
    states = node.state_log or []
    summary: dict = {"role": "master", "id": sender, "setpoints_sent": node._seq,
                     "states_received": len(states), "rejects": node.rejects,
                     **pacer.stats(), "signal": stop.signal}
    if states:
        ts = np.array([s[0] for s in states]) - pacer.t0
        xs = np.array([s[1] for s in states])
        order = np.argsort(ts, kind="stable")
        ts, xs = ts[order], xs[order]
        keep = (ts > 0) & (ts <= duration + 1e-9)
        ts, xs = ts[keep], xs[keep]
        sp = np.array([source.value(t)[0] for t in ts])
        # Windows that ended by the last sample (within one state period).
        last = ts[-1] if len(ts) else 0.0
        windows = source.windows()
        if keyboard is not None and (not windows or windows[-1][1] < duration):
            windows.append((windows[-1][1] if windows else 0.0, duration))  # the last target
        wins = [w for w in windows if w[1] <= last + 1.5 / scenario.network.state_hz]
        if len(ts) and wins:
            summary.update(run_metrics(ts, sp, xs, wins).summary())
        lat = np.array(node.state_latencies)
        summary["state_latency_ms_p50"] = float(np.percentile(lat, 50) * 1e3)
    _emit(summary)
    return 0


# -- tuner ---------------------------------------------------------------------------------
def run_tuner(scenario: Scenario, args: argparse.Namespace) -> int:
    from cathlab.tuners import build_tuner
    from tuner.node import TunerNode

    sender = args.sender or f"tuner-{os.getpid()}"
    stop = StopFlag()
    keys = _keys(scenario, args)
    tuner = build_tuner(args.tuner or scenario.tuner.name, scenario,
                        gains_file=getattr(args, "gains", None), policy=getattr(args, "policy", None),
                        online=getattr(args, "online", False),
                        checkpoint=getattr(args, "checkpoint", None), fallback=True)
    ctl = scenario.controller
    tel = open_telemetry(args, "tuner")
    with tel, ZenohBus(zenoh_config(args)) as bus:
        token = bus.liveliness_token(keys.liveliness("tuner", sender))
        bus.wait_matching(keys.gains, timeout_s=args.wait_slave)
        node = TunerNode(tuner, bus, keys, initial={"axial": ctl.axial, "rotation": ctl.rotation},
                         period_s=scenario.tuner.period_s, sender=sender,
                         state_channel=_channel(scenario, "slave_to_tuner", scenario.seed),
                         seed=scenario.seed, telemetry=tel, time_origin=args.time_origin)
        pacer = Pacer(0.005)
        end = None if args.duration is None else pacer.t0 + args.duration
        while not stop:
            now = pacer.wait()
            if end is not None and now >= end:
                break
            node.step(now)
            pacer.done()
        token.undeclare()
    _emit({"role": "tuner", "id": sender, "tuner": tuner.name, "gains_published": node.published,
           "rejects": node.rejects, "gains_axial": list(node.gains["axial"].as_tuple()),
           **pacer.stats(), "signal": stop.signal})
    return 0


# -- router --------------------------------------------------------------------------------
def run_router(args: argparse.Namespace) -> int:
    stop = StopFlag()
    listen = tuple(args.listen or [DEFAULT_ROUTER])
    cfg = ZenohConfig(mode="router", listen=listen)
    with ZenohBus(cfg):
        print(json.dumps({"role": "router", "listen": list(listen), "state": "up"}), flush=True)
        t0 = time.monotonic()
        while not stop and (args.duration is None or time.monotonic() - t0 < args.duration):
            time.sleep(0.05)
    _emit({"role": "router", "state": "down", "signal": stop.signal})
    return 0


def with_impairments(scenario: Scenario, args: argparse.Namespace, role: str) -> Scenario:
    ov = impairment_overrides(args, role)
    return scenario.with_overrides(ov) if ov else scenario


def check_duration(value: float | None) -> float | None:
    if value is not None and not (value > 0):
        raise ScenarioError(f"--duration = {value!r}: expected a time > 0 s")
    return value


__all__ = [
    "DEFAULT_ROUTER",
    "RECEIVES",
    "add_network_args",
    "impairment_overrides",
    "run_master",
    "run_router",
    "run_slave",
    "run_tuner",
    "with_impairments",
    "zenoh_config",
]
