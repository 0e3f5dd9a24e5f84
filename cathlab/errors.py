"""The command line's error kinds: what ends a command with one line on stderr, and which status.

* :class:`UsageError`: bad input (a value, a path, a name); exit status 2.
* Runtime failures of a peer (``net.bus.BusConnectError``) exit 1, signals 130 / 143.
"""

from __future__ import annotations


class UsageError(ValueError):
    """Bad input from the command line: the message names the value and what is allowed."""


class Interrupted(BaseException):
    """A run stopped by SIGINT / SIGTERM after cleaning up: the command exits 128 + signal
    (130 for Ctrl-C, 143 for SIGTERM), the shell's convention. A ``BaseException``, like
    ``KeyboardInterrupt``: an ``except Exception`` on the way up must not swallow a stop."""

    def __init__(self, signum: int) -> None:
        import signal

        self.signum = signum
        super().__init__(f"interrupted by {signal.Signals(signum).name}")


__all__ = ["Interrupted", "UsageError"]
