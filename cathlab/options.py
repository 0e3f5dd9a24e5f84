"""Typed options of the node processes, built once at the command-line edge.

``cathlab slave | master | tuner | router`` parse their flags with argparse (the functions
``add_*_args`` below declare them) and turn the namespace into these frozen dataclasses with
:func:`from_args`; everything past the edge - :mod:`cathlab.processes`, the realtime runner, the
launcher - takes the dataclasses, never an ``argparse.Namespace``.

Example:
    >>> import argparse
    >>> p = argparse.ArgumentParser(); add_network_args(p, "slave"); add_telemetry_args(p)
    >>> net, rec = from_args(p.parse_args(["--connect", "tcp/127.0.0.1:7000", "--delay-ms", "100"]))
    >>> net.connect, net.impairments["delay_s"], rec.record
    (('tcp/127.0.0.1:7000',), 0.1, None)
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from cathlab.scenario import DIRECTIONS, Scenario, ScenarioError
from net import Impairments, ZenohConfig
from net.security import SecurityConfig

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"

#: Zenoh link lease (s): a hung peer's liveliness token disappears within about this long
#: (Zenoh's default is 10 s; the slave must notice a dead tuner within 2 leases).
LEASE_S = 1.0

#: Which directions each role receives (and so models), by topology. With the PID beside the
#: master the master process also runs the controller, which receives the device's samples.
RECEIVES = {
    "slave": ("master_to_slave", "tuner_to_slave"),
    "master": ("slave_to_master",),
    "tuner": ("slave_to_tuner",),
}


@dataclass(frozen=True)
class NetOptions:
    """How a process joins Zenoh, and the impairments of the directions it receives."""

    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    mode: str = "client"
    connect_timeout_s: float = 10.0
    domain: str | None = None
    sender: str | None = None
    security: SecurityConfig | None = None
    #: ``Impairments`` fields set by ``--delay-ms`` & co. for every direction received.
    impairments: dict[str, Any] = field(default_factory=dict)

    def zenoh(self) -> ZenohConfig:
        """The session config (a client of the default router when nothing is given)."""
        connect = self.connect or (() if self.listen else (DEFAULT_ROUTER,))
        try:
            return ZenohConfig(mode=self.mode, connect=connect, listen=self.listen,
                               security=self.security, lease_s=LEASE_S,
                               connect_timeout_s=self.connect_timeout_s)
        except ValueError as exc:  # e.g. --connect-timeout -1, a malformed endpoint
            raise ScenarioError(zenoh_flag_message(str(exc))) from None

    def apply(self, scenario: Scenario, role: str) -> Scenario:
        """``scenario`` with this process's impairment flags on the directions ``role``
        receives (typed edits; the flags are validated like a scenario file)."""
        if not self.impairments:
            return scenario
        net = scenario.network
        try:
            changed = {d: replace(net.impairments(d), **self.impairments)
                       for d in RECEIVES.get(role, ())}
        except ValueError as exc:
            raise ScenarioError(_flag_message(str(exc))) from None
        return scenario.edit(network=replace(net, **changed))


@dataclass(frozen=True)
class RecordOptions:
    """Where a process records (Rerun) and on which time origin."""

    record: Path | None = None
    viewer: str | None = None
    recording_id: str | None = None
    time_origin: float = 0.0
    #: the ``.rrd`` footer of a process's file (off: its memory stays flat over a long run; see
    #: :class:`net.telemetry.TelemetryConfig`); the demo's merged file always has one
    footer: bool = False


_FLAG_OF = {"delay_s": "--delay-ms", "jitter_s": "--jitter-ms", "jitter_dist": "--jitter-dist",
            "loss": "--loss"}


def _flag_message(msg: str) -> str:
    for name, flag in _FLAG_OF.items():
        msg = msg.replace(f"Impairments.{name}", f"{flag} (as {name})")
    return msg


_ZENOH_FLAG_OF = {"connect_timeout_s": "--connect-timeout", "connect": "--connect",
                  "listen": "--listen", "mode": "--mode"}


def zenoh_flag_message(msg: str) -> str:
    """A :class:`net.ZenohConfig` error in the words of the flags that set it.

    Example:
        >>> zenoh_flag_message("ZenohConfig.connect entry 'x': expected '<protocol>/<address>'")
        "--connect 'x': expected '<protocol>/<address>'"
    """
    for name, flag in _ZENOH_FLAG_OF.items():
        msg = msg.replace(f"ZenohConfig.{name} entry ", f"{flag} ").replace(
            f"ZenohConfig.{name} = ", f"{flag} ")
    return msg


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
    g.add_argument("--record-footer", action="store_true",
                   help="end the file with rerun's footer (an index for random access), which "
                        "rerun holds in memory for the whole run (~10 MB a minute at 1 kHz); "
                        "default: none, memory stays flat (`rerun rrd merge` adds one)")


def from_args(args: argparse.Namespace) -> tuple[NetOptions, RecordOptions]:
    """The typed options of a parsed process command line (the one place flags are read)."""
    from cathlab.certs import security_config

    imp: dict[str, Any] = {}
    if getattr(args, "delay_ms", None) is not None:
        imp["delay_s"] = args.delay_ms / 1000.0
    if getattr(args, "jitter_ms", None) is not None:
        imp["jitter_s"] = args.jitter_ms / 1000.0
    if getattr(args, "jitter_dist", None) is not None:
        imp["jitter_dist"] = args.jitter_dist
    if getattr(args, "loss", None) is not None:
        imp["loss"] = args.loss
    if imp:  # checked now, before anything starts: one line naming the flag
        try:
            Impairments(**imp)
        except ValueError as exc:
            raise ScenarioError(_flag_message(str(exc))) from None
    net = NetOptions(connect=tuple(getattr(args, "connect", None) or ()),
                     listen=tuple(getattr(args, "listen", None) or ()),
                     mode=getattr(args, "mode", "client"),
                     connect_timeout_s=getattr(args, "connect_timeout", 10.0),
                     domain=getattr(args, "domain", None), sender=getattr(args, "sender", None),
                     security=security_config(args), impairments=imp)
    rec = getattr(args, "record", None)
    record = RecordOptions(record=Path(rec) if rec else None, viewer=getattr(args, "viewer", None),
                           recording_id=getattr(args, "recording_id", None),
                           time_origin=getattr(args, "time_origin", 0.0) or 0.0,
                           footer=bool(getattr(args, "record_footer", False)))
    return net, record


def check_duration(value: float | None) -> float | None:
    """``--duration S``: a finite time > 0 s, or ``None`` (run until stopped)."""
    return check_time("--duration", value, zero=False)


def check_time(flag: str, value: float | None, *, zero: bool = True) -> float | None:
    """A finite time in seconds, >= 0 (``zero=False``: > 0), or ``None`` (not given).

    Example:
        >>> check_time("--warmup", -1.0)
        Traceback (most recent call last):
        ...
        cathlab.scenario.configs.ScenarioError: --warmup -1.0: expected a finite time >= 0 s
    """
    import math

    if value is not None and not (math.isfinite(value) and (value >= 0 if zero else value > 0)):
        raise ScenarioError(f"{flag} {value!r}: expected a finite time {'>=' if zero else '>'} 0 s")
    return value


__all__ = ["DEFAULT_ROUTER", "DIRECTIONS", "LEASE_S", "RECEIVES", "NetOptions", "RecordOptions",
           "add_network_args", "add_telemetry_args", "check_duration", "check_time", "from_args",
           "zenoh_flag_message"]
