"""The ``cathlab`` command line: the project's only command-line code (a lint-imports
contract), one module per kind of command.

==========================  ======================================================================
:mod:`.entry`               the parser (its command table) and the error -> exit status mapping
:mod:`.common`              what commands share: scenario arguments, checked integers, the table
:mod:`.run`                 run, demo, train, tune
:mod:`.experiments`         reproduce, sweep, report, robustness, figures, recording-plot
:mod:`.tools`               view, info, nodes, echo, hz
:mod:`.scenario`            scenarios, params, config
:mod:`.processes`           slave, master, tuner, router, certs
==========================  ======================================================================

This package's ``__init__`` imports nothing heavy: :func:`main` takes over SIGINT and SIGTERM
first and only then imports the commands (MuJoCo, torch, Zenoh), so a signal at any moment ends the
command with one line and 130 / 143, never a traceback. The names other modules use
(``build_parser``, ``SHIPPED``, ``int_in``, ...) are loaded on first use.
"""

from __future__ import annotations

import signal
import sys
import threading
from typing import Any

_LAZY = {"build_parser": "cathlab.cli.entry", "DEFAULT_SCENARIO": "cathlab.cli.common",
         "MAX_SEED": "cathlab.cli.common", "SEED": "cathlab.cli.common",
         "SHIPPED": "cathlab.cli.common", "format_table": "cathlab.cli.common",
         "int_in": "cathlab.cli.common", "resolve_scenario": "cathlab.cli.common"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'cathlab.cli' has no attribute {name!r}")


def main(argv: list[str] | None = None) -> int:
    """``cathlab ARGV...`` (the console script; ``argv`` defaults to ``sys.argv[1:]``): run one
    command and return its exit status (see :mod:`cathlab.cli.entry`).

    From the first line on, SIGTERM raises :class:`cathlab.errors.Interrupted` as Ctrl-C raises
    KeyboardInterrupt, and whatever then ends the command is reported as the interruption: one
    line, 130 / 143. (A signal that lands inside an extension module's import - MuJoCo's,
    torch's - surfaces as an ImportError, not as the exception the handler raised.) Commands that
    run processes install their own handlers and stop cleanly instead."""
    from cathlab.errors import Interrupted

    received: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        received.append(signum)
        raise KeyboardInterrupt if signum == signal.SIGINT else Interrupted(signum)

    in_main = threading.current_thread() is threading.main_thread()
    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)} \
        if in_main else {}
    try:
        from cathlab.cli.entry import main as run_command

        return run_command(argv)
    except (KeyboardInterrupt, Interrupted, Exception) as exc:
        if not received and not isinstance(exc, (KeyboardInterrupt, Interrupted)):
            raise
        signum = received[-1] if received else getattr(exc, "signum", signal.SIGINT)
        print(f"cathlab: interrupted by {signal.Signals(signum).name}", file=sys.stderr)
        return 128 + signum
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


__all__ = ["DEFAULT_SCENARIO", "MAX_SEED", "SEED", "SHIPPED", "build_parser", "format_table",
           "int_in", "main", "resolve_scenario"]
