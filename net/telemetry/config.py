"""Where a process's telemetry goes: :class:`TelemetryConfig` (validated once), recording ids,
per-process file names, viewer URLs, and :class:`TelemetryError`.

No rerun import here: a config can be built and checked without the SDK loaded.
"""

from __future__ import annotations

import math
import os
import uuid
from dataclasses import dataclass, replace
from pathlib import Path

_URL_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")


class TelemetryError(RuntimeError):
    """A recording could not be opened, written, merged or verified (the message says which)."""


def new_recording_id() -> str:
    """A fresh recording id; give the same one to every process of a run.

    Example:
        >>> len(new_recording_id())
        36
    """
    return str(uuid.uuid4())


def role_path(record_path: str | os.PathLike[str], role: str) -> Path:
    """The per-process file of ``role`` next to ``record_path``: ``out.rrd`` -> ``out.slave.rrd``.

    Example:
        >>> role_path("runs/out.rrd", "slave").as_posix()
        'runs/out.slave.rrd'
    """
    p = Path(record_path)
    return p.with_name(f"{p.stem}.{role}{p.suffix}")


@dataclass(frozen=True)
class TelemetryConfig:
    """Where a process's telemetry goes. No ``record_path`` and no ``viewer_url``: disabled.

    * ``recording_id``: ``None`` draws a fresh one (fine for one process); a multi-process run
      must pass the same id to all.
    * ``record_path``: the ``.rrd`` this process writes (its directory is created).
    * ``viewer_url``: a Rerun gRPC proxy URL such as ``rerun+http://127.0.0.1:9876/proxy``.
      When nothing listens there at open, a warning is logged and the viewer is skipped
      (rerun would block ~5 s at open and again at close).
    * ``flush_hz``: how often the buffers are sent.
    * ``max_sends_per_call``: sends one :meth:`Telemetry.maybe_flush` makes at most
      (0 = the whole flush at once). One send costs ~0.1 ms in a busy loop, 0.3-1 ms from a
      paced 1 kHz loop on a loaded 2-core machine (code run once per flush runs cold).
    * ``send_mode``: ``"batch"`` sends up to ``max_batch_series`` series whose buffered times
      are equal (the slave's per-tick series) as one Arrow record batch, one column per entity,
      with ``rr.send_record_batch`` (one native call, ~90 us per series against ~150-200 us
      for one ``send_columns`` per series); ``"columns"`` makes one ``rr.send_columns`` per
      entity. Both give the same recording.
    * ``background``: the sends run on a private thread; the owner's ``maybe_flush`` only
      hands the buffers over (a few us per flush), the thread holds the GIL for the Python
      part of each send.
    * ``close_timeout_s``: how long :meth:`Telemetry.close` waits for the sinks.
    * ``footer``: write the ``.rrd`` footer (an index of every chunk, for random access). rerun
      keeps that index in memory until the file closes, about 270 bytes per chunk sent: a
      1 kHz slave grew ~10 MB a minute with it (rerun issue #12623). ``False`` keeps a
      long-running process's memory flat; the file is complete and readable without it, and
      ``rerun rrd merge`` (:func:`~net.telemetry.merge_recordings`) writes one with a footer.

    Example:
        >>> TelemetryConfig(record_path="out.rrd").enabled
        True
        >>> TelemetryConfig(flush_hz=-1.0)
        Traceback (most recent call last):
        ...
        ValueError: flush_hz = -1.0: expected a finite rate in (0, 1000] Hz
    """

    application_id: str = "cathlab"
    recording_id: str | None = None
    record_path: str | None = None
    viewer_url: str | None = None
    flush_hz: float = 25.0
    max_sends_per_call: int = 1
    close_timeout_s: float = 2.0
    send_mode: str = "batch"
    max_batch_series: int = 4
    background: bool = False
    footer: bool = True

    def __post_init__(self) -> None:
        if not (isinstance(self.application_id, str) and self.application_id.strip()):
            raise ValueError(f"application_id = {self.application_id!r}: expected a non-empty string")
        if self.recording_id is not None and not (
                isinstance(self.recording_id, str) and self.recording_id.strip()):
            raise ValueError(f"recording_id = {self.recording_id!r}: expected a non-empty string "
                             "or None (a fresh id)")
        f = self.flush_hz
        if isinstance(f, bool) or not isinstance(f, int | float) or not (math.isfinite(f)
                                                                         and 0 < f <= 1000):
            raise ValueError(f"flush_hz = {f!r}: expected a finite rate in (0, 1000] Hz")
        n = self.max_sends_per_call
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ValueError(f"max_sends_per_call = {n!r}: expected an integer >= 0 (0 = no limit)")
        if not isinstance(self.background, bool):
            raise ValueError(f"background = {self.background!r}: expected True or False")
        if not isinstance(self.footer, bool):
            raise ValueError(f"footer = {self.footer!r}: expected True or False")
        m = self.max_batch_series
        if isinstance(m, bool) or not isinstance(m, int) or m < 1:
            raise ValueError(f"max_batch_series = {m!r}: expected an integer >= 1")
        if self.send_mode not in ("batch", "columns"):
            raise ValueError(f"send_mode = {self.send_mode!r}: expected 'batch' (one Arrow record "
                             "batch per group of series sharing their times) or 'columns' (one "
                             "rr.send_columns per entity)")
        c = self.close_timeout_s
        if not (isinstance(c, int | float) and math.isfinite(c) and c >= 0):
            raise ValueError(f"close_timeout_s = {c!r}: expected a finite time >= 0 s")
        if self.record_path is not None:
            p = os.fspath(self.record_path)
            if not p or Path(p).suffix != ".rrd":
                raise ValueError(f"record_path = {self.record_path!r}: expected a file path "
                                 "ending in .rrd")
            object.__setattr__(self, "record_path", p)
        if self.viewer_url is not None:
            check_viewer_url(self.viewer_url)

    @property
    def enabled(self) -> bool:
        """True when at least one sink is configured."""
        return self.record_path is not None or self.viewer_url is not None

    def for_role(self, role: str) -> TelemetryConfig:
        """This config with the record path made per-process (:func:`role_path`).

        Example:
            >>> TelemetryConfig(record_path="out.rrd").for_role("tuner").record_path
            'out.tuner.rrd'
        """
        if self.record_path is None:
            return self
        return replace(self, record_path=str(role_path(self.record_path, role)))


def check_viewer_url(url: str) -> str:
    """Return ``url`` if it is a Rerun gRPC proxy URL, else raise ``ValueError`` saying why.

    Example:
        >>> check_viewer_url("rerun+http://127.0.0.1:9876/proxy")
        'rerun+http://127.0.0.1:9876/proxy'
        >>> check_viewer_url("http://127.0.0.1:9876")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: viewer_url = 'http://127.0.0.1:9876': expected rerun://, rerun+http:// or ...
    """
    hint = ("expected rerun://, rerun+http:// or rerun+https://<host>:<port>/proxy, "
            "e.g. rerun+http://127.0.0.1:9876/proxy")
    if not isinstance(url, str) or not url.startswith(_URL_SCHEMES):
        raise ValueError(f"viewer_url = {url!r}: {hint}")
    rest = url.split("://", 1)[1]
    host, _, path = rest.partition("/")
    if not host or path.rstrip("/") != "proxy":
        raise ValueError(f"viewer_url = {url!r}: {hint}")
    return url


def viewer_reachable(url: str, timeout_s: float = 0.5) -> bool:
    """Whether something accepts TCP connections at the host:port of a viewer URL (a URL
    without an explicit port is assumed reachable: rerun picks the port)."""
    import socket
    from urllib.parse import urlsplit

    parts = urlsplit(url.replace("rerun+", "", 1))
    try:
        port = parts.port
    except ValueError:
        return True
    if parts.hostname is None or port is None:
        return True
    try:
        with socket.create_connection((parts.hostname, port), timeout=timeout_s):
            return True
    except OSError:
        return False
