"""The ``cathlab`` command line: the project's only command-line code (a lint-imports
contract), one module per kind of command.

==========================  ======================================================================
:mod:`.entry`               the parser (its command table) and :func:`main` (errors -> statuses)
:mod:`.common`              what commands share: scenario arguments, checked integers, the table
:mod:`.run`                 run, demo, train, tune
:mod:`.experiments`         reproduce, sweep, report, robustness, figures, recording-plot
:mod:`.tools`               view, info, nodes, echo, hz
:mod:`.scenario`            scenarios, params, config
:mod:`.processes`           slave, master, tuner, router, certs
==========================  ======================================================================
"""

from cathlab.cli.common import (
    DEFAULT_SCENARIO,
    MAX_SEED,
    SEED,
    SHIPPED,
    format_table,
    int_in,
    resolve_scenario,
)
from cathlab.cli.entry import build_parser, main

__all__ = ["DEFAULT_SCENARIO", "MAX_SEED", "SEED", "SHIPPED", "build_parser", "format_table",
           "int_in", "main", "resolve_scenario"]
