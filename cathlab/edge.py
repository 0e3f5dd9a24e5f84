"""Checks of command-line values at the edge, before any run or process starts.

Each check returns the value it was given or raises :class:`cathlab.errors.UsageError` with one
line that names the flag, the value and what is allowed: a user learns of a bad ``--loss`` in
milliseconds, not from a child process's traceback after the demo has started.

Example:
    >>> check_probability("--loss", 1.5)
    Traceback (most recent call last):
    ...
    cathlab.errors.UsageError: --loss 1.5: expected a probability in [0, 1]
"""

from __future__ import annotations

import math
import os
from difflib import get_close_matches
from pathlib import Path

from cathlab.errors import UsageError


def did_you_mean(word: str, choices: list[str] | tuple[str, ...]) -> str:
    """``"; did you mean 'x'?"`` for the closest of ``choices``, or ``""``.

    Example:
        >>> did_you_mean("papr", ["paper", "sine", "step"])
        "; did you mean 'paper'?"
    """
    close = get_close_matches(word, list(choices), n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


def check_record_path(flag: str, value: str | None) -> str | None:
    """A path where a ``.rrd`` can be written: not a directory, ending in ``.rrd``, in a folder
    that exists or can be made and is writable.

    Example:
        >>> check_record_path("--record", "/")
        Traceback (most recent call last):
        ...
        cathlab.errors.UsageError: --record '/': is a directory (expected a file path ending in .rrd)
    """
    if value is None:
        return None
    p = Path(value)
    if p.is_dir():
        raise UsageError(f"{flag} {value!r}: is a directory (expected a file path ending in .rrd)")
    if p.suffix != ".rrd":
        raise UsageError(f"{flag} {value!r}: expected a file path ending in .rrd")
    _check_writable_folder(flag, value, p.parent)
    return value


def check_out_path(flag: str, value: str | os.PathLike[str]) -> Path:
    """A file path whose folder exists or can be made, and is writable; not a directory."""
    p = Path(value)
    if p.is_dir():
        raise UsageError(f"{flag} {str(value)!r}: is a directory (expected a file path)")
    _check_writable_folder(flag, str(value), p.parent)
    return p


def check_out_dir(flag: str, value: str | os.PathLike[str]) -> Path:
    """An output folder: made now if missing (with its parents), writable, not a file.

    Example:
        >>> check_out_dir("--out", "/proc/nope/x")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        cathlab.errors.UsageError: --out '/proc/nope/x': cannot create the folder '/proc/nope/x' (...)
    """
    p = Path(value)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{flag} {str(value)!r}: is a file (expected a folder)")
    _check_writable_folder(flag, str(value), p)
    return p


def _check_writable_folder(flag: str, value: str, folder: Path) -> None:
    """The folder of an output file: made now if missing (the command would make it a moment
    later anyway), so that any reason it cannot be is reported here, in one line."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{flag} {value!r}: cannot create the folder {str(folder)!r} "
                         f"({exc.strerror})") from None
    if not folder.is_dir():
        raise UsageError(f"{flag} {value!r}: {str(folder)!r} is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {value!r}: cannot write in {str(folder)!r} (permission denied)")


def check_viewer_url(flag: str, value: str | None) -> str | None:
    """A Rerun gRPC proxy URL, e.g. ``rerun+http://127.0.0.1:9876/proxy``."""
    if value is None:
        return None
    from net.telemetry import check_viewer_url as check

    try:
        return check(value)
    except ValueError as exc:
        why = str(exc).split(": ", 1)[-1]
        raise UsageError(f"{flag} {value!r}: {why}") from None


def check_domain(flag: str, value: str | None, *, wildcard: bool = False) -> str | None:
    """A Zenoh key domain (``cathlab/<domain>/...``), or ``*`` for every domain if ``wildcard``.

    Example:
        >>> check_domain("--domain", "a/b")
        Traceback (most recent call last):
        ...
        cathlab.errors.UsageError: --domain 'a/b': expected 1..64 characters of [A-Za-z0-9_-]
    """
    if value is None or (wildcard and value == "*"):
        return value
    from net import Keys

    try:
        Keys(value)
    except ValueError:
        raise UsageError(f"{flag} {value!r}: expected 1..64 characters of [A-Za-z0-9_-]"
                         + (" or '*' (every domain)" if wildcard else "")) from None
    return value


def check_nonneg_ms(flag: str, value: float | None) -> float | None:
    """A finite time >= 0 ms (or ``None``: not given)."""
    if value is not None and not (math.isfinite(value) and value >= 0):
        raise UsageError(f"{flag} {value!r}: expected a finite time >= 0 ms")
    return value


def check_probability(flag: str, value: float | None) -> float | None:
    """A probability in [0, 1] (or ``None``: not given)."""
    if value is not None and not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise UsageError(f"{flag} {value!r}: expected a probability in [0, 1]")
    return value


def check_policy(tuner: str | None, policy: Path | None) -> Path | None:
    """``--tuner drl`` runs ``--policy FILE``, by default the shipped policy
    (:data:`cathlab.tuners.SHIPPED_POLICY`); the file must be a valid policy (it is loaded
    here, so a bad one is refused before any process starts)."""
    if tuner == "drl" and policy is None:
        from cathlab.tuners import SHIPPED_POLICY

        if not SHIPPED_POLICY.is_file():
            raise UsageError("--tuner drl needs --policy FILE (the shipped policies/paper-drl.pt "
                             "is not there; make one with cathlab train)")
        policy = SHIPPED_POLICY
    if policy is None:
        return None
    if not Path(policy).is_file():
        raise UsageError(f"--policy {str(policy)!r}: no such file (expected a policy file made "
                         "by cathlab train, e.g. policies/paper-drl.pt)")
    if tuner == "drl":
        from tuner.drl.policy import PolicyError, load_policy

        try:
            load_policy(policy)
        except PolicyError as exc:
            raise UsageError(f"--policy: {exc}") from None
    return policy


def check_demo_flags(args: object, tuner: str | None) -> None:
    """Every ``cathlab demo`` flag, before any process starts (a child would find a bad one
    10-20 s later, after the others had started)."""
    check_nonneg_ms("--delay-ms", args.delay_ms)
    check_nonneg_ms("--jitter-ms", args.jitter_ms)
    check_probability("--loss", args.loss)
    check_record_path("--record", args.record)
    check_viewer_url("--viewer", args.viewer)
    if args.web and args.viewer:
        raise UsageError("--web and --viewer: give one (--web serves its own viewer)")
    check_policy(tuner, args.policy)


__all__ = ["check_demo_flags", "check_domain", "check_nonneg_ms", "check_out_dir", "check_out_path",
           "check_policy", "check_probability", "check_record_path", "check_viewer_url", "did_you_mean"]
