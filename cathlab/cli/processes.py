"""``cathlab slave | master | tuner | router | certs``: one node (or the router) as a process.

Flags become typed options here (:func:`cathlab.options.from_args`), every one checked before
the process starts; the work lives in :mod:`cathlab.processes` and :mod:`cathlab.certs`.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

from cathlab.cli.common import int_in, load, scenario_args
from cathlab.errors import UsageError
from cathlab.scenario import ScenarioError
from tuner import known_tuners


def _process(args: argparse.Namespace, role: str):
    """Scenario and typed options of a node process, everything checked before it starts."""
    from cathlab.edge import check_domain, check_out_path, check_record_path, check_viewer_url
    from cathlab.options import check_duration, check_time, from_args

    check_duration(args.duration)
    check_domain("--domain", args.domain)
    if not math.isfinite(args.time_origin):
        raise UsageError(f"--time-origin {args.time_origin!r}: expected a finite time (s, on the "
                         "monotonic clock)")
    for flag in ("warmup", "wait_slave"):
        check_time(f"--{flag.replace('_', '-')}", getattr(args, flag, None))
    for flag, unit in (("step_mm", "mm"), ("step_deg", "deg")):
        v = getattr(args, flag, None)
        if v is not None and not (math.isfinite(v) and v > 0):
            raise UsageError(f"--{flag.replace('_', '-')} {v!r}: expected a finite step > 0 {unit}")
    if getattr(args, "checkpoint", None) is not None:
        check_out_path("--checkpoint", args.checkpoint)
    check_record_path("--record", args.record)
    check_viewer_url("--viewer", args.viewer)
    scenario = load(args)
    net, rec = from_args(args)
    net.zenoh()  # endpoints, mode and timeout: checked now, not when the session opens
    net.apply(scenario, role)  # the impairment flags on this scenario: checked now, once
    return scenario, net, rec


def cmd_slave(args: argparse.Namespace) -> int:
    from cathlab.processes import run_slave

    scenario, net, rec = _process(args, "slave")
    return run_slave(scenario, net, rec, duration=args.duration, warmup=args.warmup,
                     rt_priority=args.rt_priority)


def cmd_master(args: argparse.Namespace) -> int:
    from cathlab.processes import run_master

    scenario, net, rec = _process(args, "master")
    origin = args.source_origin
    if origin is not None and not (math.isfinite(origin) and origin <= time.monotonic()):
        raise UsageError(f"--source-origin {origin!r}: expected a finite time (s, on the "
                         f"monotonic clock) not after now ({time.monotonic():.3f})")
    return run_master(scenario, net, rec, duration=args.duration,
                      keyboard=args.input == "keyboard", step_mm=args.step_mm,
                      step_deg=args.step_deg, wait_slave=args.wait_slave, source_origin=origin)


def cmd_tuner(args: argparse.Namespace) -> int:
    from cathlab.processes import run_tuner

    scenario, net, rec = _process(args, "tuner")
    return run_tuner(scenario, net, rec, duration=args.duration, tuner=args.tuner,
                     policy=args.policy, online=args.online, checkpoint=args.checkpoint,
                     gains=args.gains, wait_slave=args.wait_slave)


def cmd_router(args: argparse.Namespace) -> int:
    from cathlab.options import check_duration
    from cathlab.processes import run_router

    check_duration(args.duration)
    if args.listen:
        from cathlab.options import NetOptions

        NetOptions(mode="peer", listen=tuple(args.listen)).zenoh()  # endpoints checked now
    if getattr(args, "secure", None):
        from cathlab.certs import run_secure_router

        return run_secure_router(args)
    return run_router(tuple(args.listen or ()), args.duration)


def cmd_certs(args: argparse.Namespace) -> int:
    from cathlab.certs import CertsError, main_certs

    try:
        print(main_certs(args.dir, force=args.force, dns=args.dns or (), ips=args.ip or ()))
    except CertsError as exc:
        raise ScenarioError(str(exc)) from None
    except OSError as exc:  # e.g. certs /proc/nope: a folder that cannot be made or written
        where = exc.filename or args.dir
        # In a container as the image's user, the mounted folder is someone else's.
        hint = (f"; run it as the folder's owner (uid {os.getuid()} here), in a container with "
                "docker run --user \"$(id -u):$(id -g)\"" if isinstance(exc, PermissionError) else "")
        raise UsageError(f"certs DIR {args.dir!r}: cannot write {str(where)!r} "
                         f"({exc.strerror or exc}){hint}") from None
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    """The subparsers of ``slave``, ``master``, ``tuner``, ``router`` and ``certs``."""
    from cathlab.options import add_network_args, add_telemetry_args
    from cathlab.realtime import DEFAULT_RT_PRIORITY

    for role, helptext, func in (
        ("slave", "run the slave (PID loop around the MuJoCo plant) as a real-time process",
         cmd_slave),
        ("master", "run the master (setpoint source, operator metrics) as a process", cmd_master),
        ("tuner", "run the tuner (publishes gains live) as a process", cmd_tuner),
    ):
        sp = sub.add_parser(role, help=helptext)
        scenario_args(sp, optional=True)
        add_network_args(sp, role)
        add_telemetry_args(sp)
        sp.add_argument("--duration", type=float, metavar="S",
                        help="stop after S seconds (master default: the scenario's length)")
        if role == "slave":
            sp.add_argument("--warmup", type=float, default=1.0, metavar="S",
                            help="deadline statistics start after S seconds (default 1)")
            sp.add_argument("--rt-priority", type=int_in(0, 99), default=DEFAULT_RT_PRIORITY,
                            metavar="N",
                            help="run the control loop under SCHED_FIFO at priority N, 1-99, "
                                 f"when permitted (default {DEFAULT_RT_PRIORITY}; 0: normal "
                                 "scheduling)")
        if role == "master":
            sp.add_argument("--input", choices=("scenario", "keyboard"), default="scenario",
                            help="setpoints from the scenario, or from the arrow keys")
            sp.add_argument("--step-mm", type=float, default=0.05,
                            help="keyboard: mm per Up/Down press (default 0.05)")
            sp.add_argument("--step-deg", type=float, default=5.0,
                            help="keyboard: degrees per Left/Right press (default 5)")
            sp.add_argument("--source-origin", type=float, metavar="T",
                            help="monotonic-clock time that is t = 0 of the setpoint source "
                                 "(default: this master's start); a master restarted with its "
                                 "predecessor's origin resumes the same trajectory")
        if role in ("master", "tuner"):
            sp.add_argument("--wait-slave", type=float, default=10.0, metavar="S",
                            help="wait up to S seconds for a slave before starting (default 10)")
        if role == "tuner":
            sp.add_argument("--tuner", choices=known_tuners(), help="tuner (overrides tuner.name)")
            sp.add_argument("--policy", type=Path, metavar="FILE", help="policy file for --tuner drl")
            sp.add_argument("--online", action="store_true",
                            help="drl: keep learning from live transitions")
            sp.add_argument("--checkpoint", type=Path, metavar="FILE",
                            help="drl --online: checkpoint the policy here (atomically)")
            sp.add_argument("--gains", type=Path, metavar="FILE", help="gains saved by cathlab tune")
        sp.set_defaults(func=func)

    ro = sub.add_parser("router", help="run a Zenoh router (from Python; no zenohd needed)")
    ro.add_argument("--listen", action="append", metavar="ENDPOINT",
                    help="endpoint to listen on (default tcp/127.0.0.1:7447)")
    ro.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    ro.add_argument("--secure", metavar="DIR", help="TLS only (tls/ endpoints), mutual TLS, "
                    "user/password and access control from DIR = `cathlab certs` OUT/router")
    ro.set_defaults(func=cmd_router)

    ce = sub.add_parser("certs", help="make a local CA, router and per-role certificates and "
                        "passwords for the secure profile")
    ce.add_argument("dir", metavar="DIR", help="output folder (DIR/ca, DIR/router, DIR/<role>)")
    ce.add_argument("--dns", action="append", metavar="NAME",
                    help="another DNS name for the router certificate (repeatable)")
    ce.add_argument("--ip", action="append", metavar="ADDR",
                    help="another IP address for the router certificate (repeatable)")
    ce.add_argument("--force", action="store_true", help="replace an existing CA and every key")
    ce.set_defaults(func=cmd_certs)


__all__ = ["add_commands", "cmd_certs", "cmd_master", "cmd_router", "cmd_slave", "cmd_tuner"]
