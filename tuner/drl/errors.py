"""Errors of the DRL tuner's policy files (torch-free, so callers can catch them cheaply).

Example:
    >>> issubclass(PolicyNotFoundError, FileNotFoundError), issubclass(PolicyNotFoundError, PolicyError)
    (True, True)
"""

from __future__ import annotations


class PolicyError(ValueError):
    """A policy file that cannot be used: unreadable, corrupt, truncated or incompatible.

    The message names the file and what is wrong (for an incompatible file: what differs).
    """


class PolicyNotFoundError(PolicyError, FileNotFoundError):
    """A policy path that does not exist (both a ``PolicyError`` and a ``FileNotFoundError``)."""
