"""``cathlab view | info | nodes | echo | hz``: the researcher's tools, the ``--web`` flags
``demo`` shares with ``view``, and the shell completion of scenarios, recordings and keys.

Each ``cmd_*`` is thin: the work lives in :mod:`cathlab.viewer`, :mod:`cathlab.info` and
:mod:`cathlab.introspect`; bad input raises :class:`cathlab.errors.UsageError` (exit 2).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from cathlab.errors import UsageError
from cathlab.viewer import DEFAULT_BIND, DEFAULT_GRPC_PORT, DEFAULT_WEB_PORT

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a port in [0, 65535] (0: a free one)")
    return value


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a finite time > 0 s")
    return value


def _complete_files(prefix: str, suffixes: tuple[str, ...]) -> list[str]:
    import glob

    out = []
    for path in glob.glob(os.path.expanduser(prefix) + "*"):
        if os.path.isdir(path):
            out.append(path + "/")
        elif path.endswith(suffixes):
            out.append(path)
    return sorted(out)


def complete_scenario(prefix: str, **_: object) -> list[str]:
    """Shell completion (argcomplete) of a scenario: shipped names and .toml files."""
    from cathlab.scenario import shipped_names

    return [n for n in shipped_names() if n.startswith(prefix)] + _complete_files(prefix, (".toml",))


def complete_rrd(prefix: str, **_: object) -> list[str]:
    """Shell completion (argcomplete) of a recording: .rrd files and folders."""
    return _complete_files(prefix, (".rrd",))


def add_web_args(p: argparse.ArgumentParser, what: str) -> None:
    """``--web``, ``--bind``, ``--web-port``, ``--grpc-port``."""
    g = p.add_argument_group("web viewer")
    g.add_argument("--web", action="store_true",
                   help=f"serve {what} in Rerun's web viewer and print the URL to open")
    g.add_argument("--bind", default=DEFAULT_BIND, metavar="ADDR",
                   help=f"address the viewer listens on (default {DEFAULT_BIND}: this machine "
                        "only; 0.0.0.0 for every interface)")
    g.add_argument("--web-port", type=_port, default=DEFAULT_WEB_PORT, metavar="N",
                   help=f"HTTP port of the web viewer (default {DEFAULT_WEB_PORT}; 0: a free one)")
    g.add_argument("--grpc-port", type=_port, default=DEFAULT_GRPC_PORT, metavar="N",
                   help=f"gRPC port the viewer reads data from (default {DEFAULT_GRPC_PORT}; 0: a "
                        "free one)")


def start_web(args: argparse.Namespace, recording: Path | None = None):
    """The :class:`cathlab.viewer.WebViewer` the ``--web`` flags ask for."""
    from cathlab.viewer import serve_web

    return serve_web(recording, bind=args.bind, web_port=args.web_port, grpc_port=args.grpc_port)


def cmd_view(args: argparse.Namespace) -> int:
    from cathlab.viewer import check_bind, check_recording, has_display, serve_until_stopped

    path = check_recording(args.file)
    check_bind(args.bind)
    if args.web:
        return serve_until_stopped(start_web(args, path), str(path))
    if not has_display():
        raise UsageError(f"no display here (neither DISPLAY nor WAYLAND_DISPLAY is set): open it "
                         f"in a browser with: cathlab view {args.file} --web")
    return _native_viewer(path, args.bind)


def _native_viewer(path: Path, bind: str) -> int:
    from cathlab.realtime import StopFlag
    from cathlab.viewer import start_group, stop_group
    from net.telemetry import rerun_cli

    # --bind: the native viewer's own gRPC server listens on every interface unless told.
    proc = start_group([rerun_cli(), str(path), "--bind", bind])
    stop = StopFlag()
    try:
        while not stop and proc.poll() is None:
            try:
                proc.wait(timeout=0.2)
            except subprocess.TimeoutExpired:  # keep polling the stop flag
                pass
    finally:
        code = proc.poll()
        stop_group(proc)
    return 0 if stop or code is None else code


def cmd_info(args: argparse.Namespace) -> int:
    from cathlab.info import format_info, read_info

    info = read_info(args.file)
    print(json.dumps(info.as_dict()) if args.json else format_info(info))
    return 0 if info.complete or not args.strict else 1


# -- live introspection -----------------------------------------------------------------------
def add_zenoh_args(p: argparse.ArgumentParser, domain_default: str | None) -> None:
    from cathlab.certs import add_security_args

    g = p.add_argument_group("network")
    g.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help=f"Zenoh router to connect to (default {DEFAULT_ROUTER})")
    g.add_argument("--domain", default=domain_default,
                   help="key prefix cathlab/<domain>/... (default "
                        + (f"{domain_default!r}" if domain_default != "*" else "'*': every domain")
                        + ")")
    g.add_argument("--connect-timeout", type=_positive, default=5.0, metavar="S",
                   help="give up with an error if no router answers within S s (default 5)")
    add_security_args(p)


def _config(args: argparse.Namespace):
    from cathlab.certs import security_config
    from net import ZenohConfig

    try:
        return ZenohConfig(mode="client", connect=tuple(args.connect or [DEFAULT_ROUTER]),
                           security=security_config(args),
                           connect_timeout_s=args.connect_timeout)
    except ValueError as exc:
        from cathlab.options import zenoh_flag_message

        raise UsageError(zenoh_flag_message(str(exc))) from None


def _check_domain(domain: str, wildcard: bool) -> str:
    from cathlab.edge import check_domain

    return check_domain("--domain", domain, wildcard=wildcard)


def cmd_nodes(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from cathlab.introspect import format_nodes, list_nodes

    domain = _check_domain(args.domain, wildcard=True)
    nodes = list_nodes(_config(args), domain, wait_s=args.wait)
    print(json.dumps([asdict(n) for n in nodes]) if args.json else format_nodes(nodes))
    return 0


def cmd_echo(args: argparse.Namespace) -> int:
    from cathlab.introspect import echo, resolve_key
    from cathlab.realtime import StopFlag

    key = resolve_key(args.key, _check_domain(args.domain, wildcard=True))
    stop = StopFlag()
    n = echo(_config(args), key, count=args.count, timeout_s=args.timeout, as_json=args.json,
             out=sys.stdout, stop=lambda: bool(stop))
    if args.timeout is not None and n == 0 and not stop:
        print(f"cathlab: error: no message on {key} within {args.timeout:g} s (is a node "
              "publishing there? see cathlab nodes)", file=sys.stderr)
        return 1
    return 0


def cmd_hz(args: argparse.Namespace) -> int:
    from cathlab.introspect import hz, resolve_key
    from cathlab.realtime import StopFlag

    key = resolve_key(args.key, _check_domain(args.domain, wildcard=True))
    config = _config(args)
    stop = StopFlag()
    if not args.json:
        print(f"listening on {key} (one line per {args.every:g} s; Ctrl-C stops)", flush=True)
    emit = (lambda r: print(json.dumps({"key": key, **r.__dict__}), flush=True)) if args.json \
        else None
    total = hz(config, key, every_s=args.every, duration_s=args.duration, out=sys.stdout,
               stop=lambda: bool(stop), emit=emit)
    if not args.json:
        print(f"total: {total.line()}")
    if not total.messages and not stop:
        print(f"cathlab: error: no message on {key} (is a node publishing there? see cathlab "
              "nodes)", file=sys.stderr)
        return 1
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    """The subparsers of ``view``, ``info``, ``nodes``, ``echo`` and ``hz``."""
    v = sub.add_parser("view", help="open a Rerun recording: a native window, or --web in a browser")
    v.add_argument("file", metavar="FILE.rrd", help="a Rerun recording").completer = complete_rrd
    add_web_args(v, "the recording")
    v.set_defaults(func=cmd_view)

    i = sub.add_parser("info", help="what a recording holds: duration, entities, rows, "
                       "processes, verify verdict (like ros2 bag info)")
    i.add_argument("file", metavar="FILE.rrd", help="a Rerun recording").completer = complete_rrd
    i.add_argument("--json", action="store_true", help="one JSON object instead of a table")
    i.add_argument("--strict", action="store_true",
                   help="exit status 1 unless rerun rrd verify finds the file complete")
    i.set_defaults(func=cmd_info)

    n = sub.add_parser("nodes", help="list the live nodes (liveliness tokens) of a running "
                       "deployment (like ros2 node list)")
    add_zenoh_args(n, "*")
    n.add_argument("--wait", type=_positive, default=1.2, metavar="S",
                   help="listen S s for tokens and heartbeats (default 1.2)")
    n.add_argument("--json", action="store_true", help="one JSON list instead of a table")
    n.set_defaults(func=cmd_nodes)

    keyhelp = ("key: state, setpoint, gains, status, command, a key under the domain "
               "(slave/state) or a full key expression (cathlab/lab1/slave/state)")
    e = sub.add_parser("echo", help="decode and print the messages on a key (like ros2 topic echo)")
    e.add_argument("key", metavar="KEY", help=keyhelp).completer = _complete_key
    add_zenoh_args(e, "cathlab")
    e.add_argument("--count", type=_count, metavar="N", help="stop after N messages")
    e.add_argument("--timeout", type=_positive, metavar="S",
                   help="give up (exit 1) after S s without a message")
    e.add_argument("--json", action="store_true", help="one JSON object per message (SI units)")
    e.set_defaults(func=cmd_echo)

    h = sub.add_parser("hz", help="the rate and latency of the messages on a key "
                       "(like ros2 topic hz)")
    h.add_argument("key", metavar="KEY", help=keyhelp).completer = _complete_key
    add_zenoh_args(h, "cathlab")
    h.add_argument("--every", type=_positive, default=1.0, metavar="S",
                   help="one line per S s window (default 1)")
    h.add_argument("--duration", type=_positive, metavar="S", help="stop after S s")
    h.add_argument("--json", action="store_true", help="one JSON object per window")
    h.set_defaults(func=cmd_hz)


def _complete_key(prefix: str, **_: object) -> list[str]:
    from cathlab.introspect import ALIASES

    return [k for k in ALIASES if k.startswith(prefix)]


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected an integer >= 1")
    return value


__all__ = ["add_commands", "add_web_args", "complete_rrd", "complete_scenario", "start_web"]
