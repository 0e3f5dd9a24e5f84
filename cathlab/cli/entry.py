"""The parser of the ``cathlab`` command (its command table) and :func:`main`, which turns
every error a command raises into one line on stderr and an exit status.

Exit statuses: 0 done; 2 bad input (:class:`~cathlab.errors.UsageError`, a scenario, a
setpoint table or gains that cannot be run), named in one line before anything starts; 1 a
runtime failure of a peer (no router); 128 + N on signal N (130 Ctrl-C, 143 SIGTERM); 141 a
closed output pipe.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import NoReturn

from cathlab.errors import Interrupted, UsageError
from cathlab.hosts import HostsError
from cathlab.scenario import ScenarioError
from master import SetpointError
from net.bus import BusConnectError
from slave import GainError

#: The modules whose ``add_commands(sub)`` add the subcommands, in this order (``--help``
#: lists them so). A new command goes into the module of its kind, or a new module here.
COMMAND_MODULES = (
    "cathlab.cli.run",          # run, demo, train, tune
    "cathlab.cli.experiments",  # reproduce, sweep, report, robustness, figures, recording-plot
    "cathlab.cli.tools",        # view, info, nodes, echo, hz
    "cathlab.cli.scenario",     # scenarios, params, config
    "cathlab.cli.processes",    # slave, master, tuner, router, certs
)


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (its usage text is what ``--help`` is for):
    ``PROG: error: MESSAGE (see: PROG --help)``, exit status 2. Subparsers inherit it."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see: {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The whole ``cathlab`` parser; each subcommand's namespace carries its ``func``."""
    import importlib

    from cathlab import __version__

    p = Parser(
        prog="cathlab",
        description="Robotic catheter simulator: MuJoCo slave, PID gains tuned by RL, over Zenoh.",
    )
    p.add_argument("--version", action="version", version=f"cathlab {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_commands(sub)
    return p


def autocomplete(parser: argparse.ArgumentParser) -> None:
    """Shell completion (argcomplete): answers and exits when the shell asks, else no-op."""
    if "_ARGCOMPLETE" not in os.environ:
        return
    try:
        import argcomplete
    except ImportError:
        return
    argcomplete.autocomplete(parser)


def unknown_command(parser: argparse.ArgumentParser, argv: list[str]) -> str | None:
    """A one-line error with a suggestion when the first word is no command (or ``None``)."""
    if not argv or argv[0].startswith("-"):
        return None
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    names = sorted(sub.choices)
    if argv[0] in names:
        return None
    from cathlab.edge import did_you_mean

    return (f"{argv[0]!r} is not a cathlab command{did_you_mean(argv[0], names)} "
            f"(commands: {', '.join(names)})")


def main(argv: list[str] | None = None) -> int:
    """``cathlab ARGV...``: run one command and return its exit status (see the module)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    autocomplete(parser)
    unknown = unknown_command(parser, argv)
    if unknown:
        print(f"cathlab: error: {unknown}", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ScenarioError, SetpointError, GainError, UsageError) as exc:
        print(f"cathlab: error: {exc}", file=sys.stderr)
        return 2
    except Interrupted as exc:
        print(f"cathlab: {exc}", file=sys.stderr)
        return 128 + exc.signum
    except HostsError as exc:  # `demo --hosts` where namespaces cannot be made
        print(f"cathlab: error: {exc}", file=sys.stderr)
        return 1
    except BusConnectError as exc:  # a dead or missing router / peer: not a usage error
        print(f"cathlab: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("cathlab: interrupted by SIGINT", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away, e.g. `cathlab params | head`: not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        return 141


__all__ = ["COMMAND_MODULES", "Parser", "autocomplete", "build_parser", "main", "unknown_command"]
