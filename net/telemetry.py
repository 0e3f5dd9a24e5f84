"""Telemetry to Rerun: every process streams into ONE recording (same application and recording id).

What this module owns:

* :class:`TelemetryConfig` (validated once) and :class:`Telemetry`, one per process, holding its
  own ``rr.RecordingStream`` (never the global one) with a file sink (``.rrd``), a gRPC
  connection to a viewer, both, or none. Without a sink telemetry is *disabled*: rerun is not
  even imported and every method is a cheap no-op.
* **Buffered logging** for loops up to 1 kHz: :meth:`Telemetry.scalar` and
  :meth:`Telemetry.transform` only append to per-entity Python lists (no rerun call, ~0.1-0.3 us);
  :meth:`Telemetry.maybe_flush` (call it every tick) sends the buffers on the ``sim_time``
  timeline ``flush_hz`` times a second, spread over consecutive calls (at most
  ``max_sends_per_call`` sends per call) so that no single control tick pays for a whole flush.
  A send costs about the same whatever its length (~0.1 ms in a busy loop, 0.3-1 ms from a
  paced 1 kHz loop on a loaded 2-core machine; a per-sample ``rr.log`` costs ~30-50 us: that
  is why we buffer), so series that share their times go out together as one Arrow record
  batch (``send_mode="batch"``), or one ``rr.send_columns`` per entity (``"columns"``).
  ``maybe_flush(now, deadline=...)`` defers a send that would overrun the tick; with
  ``background=True`` the sends run on a private thread instead.
* **The entity tree** (constants below) and the default blueprint (:func:`blueprint`,
  :func:`send_blueprint`: exactly one process should send it).
* **Clean end**: :meth:`Telemetry.close` flushes and disconnects, which writes the ``.rrd``
  footer. Idempotent; registered with ``atexit`` as a fallback. Call it from ``finally`` after a
  SIGINT/SIGTERM handler has set the loop's stop flag. A SIGKILLed process (or one killed by an
  *unhandled* SIGTERM) leaves a file without footer: ``rerun rrd verify`` fails on it, but its
  chunks up to the last batcher flush are readable (``read_scalars``, ``verify_recording(...,
  check_footers=False)``) and :func:`merge_recordings` writes a complete file from it.
* **Files**: :func:`merge_recordings` (per-process files of one recording -> one file, through
  ``rerun rrd merge``), :func:`verify_recording` (``rerun rrd verify``), and read-back for
  tests and plots: :func:`read_scalars`, :func:`read_transforms`, :func:`read_texts`,
  :func:`read_entity_paths`, :func:`read_recording_ids`.

Time: ``t_sim`` is seconds on the shared ``sim_time`` (duration) timeline, stored as integer
nanoseconds (rounded, so a read-back time is exact to 1 ns). Processes of one recording must use
one time base (e.g. ``monotonic() - t0`` with a ``t0`` given by the launcher) for their curves to
line up.

Not thread-safe: one owner thread logs, flushes and closes (the node loop).

Example:
    >>> import tempfile, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "run.rrd"
    >>> cfg = TelemetryConfig(recording_id="doc-run", record_path=str(path))
    >>> with Telemetry(cfg, role="slave") as tel:
    ...     for k in range(100):
    ...         tel.scalar(SLAVE_ERROR, k * 1e-3, 0.5 * k)
    ...         _ = tel.maybe_flush(k * 1e-3)
    >>> t, v = read_scalars(path)[SLAVE_ERROR]
    >>> len(t), float(t[-1]), float(v[-1])
    (100, 0.099, 49.5)
    >>> Telemetry(TelemetryConfig(), role="slave").enabled   # no sink: disabled, no-op
    False
"""

from __future__ import annotations

import atexit
import importlib.util
import logging
import math
import os
import queue
import shutil
import subprocess
import sys
import threading
import time
import uuid
import weakref
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # rerun is imported lazily: `import net` must stay cheap
    import rerun as rr
    import rerun.blueprint as rrb

log = logging.getLogger("cathlab.telemetry")

# -- the entity tree -----------------------------------------------------------------------
#: The one timeline every process logs on: simulated / run time in seconds (a duration).
TIMELINE = "sim_time"

MASTER_SETPOINT = "master/setpoint"                  #: mm, what the operator commands
SLAVE_SETPOINT_RECEIVED = "slave/setpoint_received"  #: mm, the setpoint the slave applies
SLAVE_ACTUAL_CARRIAGE = "slave/actual/carriage"      #: mm, true carriage position
SLAVE_ACTUAL_TIP = "slave/actual/tip"                #: mm, true tip position (backlash plant)
SLAVE_ERROR = "slave/error"                          #: mm, setpoint_received - carriage
SLAVE_CONTROL = "slave/control"                      #: N, axial PID output
SLAVE_DEADLINE_MISSES = "slave/deadline_misses"      #: count, cumulative
GAINS_KP = "gains/kp"                                #: N/mm, axial
GAINS_KI = "gains/ki"                                #: N/(mm s), axial
GAINS_KD = "gains/kd"                                #: N s/mm, axial
TUNER_REWARD = "tuner/reward"                        #: reward of the last tuning step
TUNER_EPSILON = "tuner/epsilon"                      #: exploration rate
TUNER_LOSS = "tuner/loss"                            #: training loss
LINK_LATENCY_MS = "link/latency_ms"                  #: ms, one-way setpoint latency
LINK_LOSS = "link/loss"                              #: fraction of setpoints lost
LINK_STALE_DROPS = "link/stale_drops"                #: count, cumulative
WORLD = "world"                                      #: 3D root (metres, world frame)
WORLD_CARRIAGE = "world/carriage"                    #: Transform3D of the carriage body
WORLD_CATHETER = "world/catheter"                    #: Transform3D of the roller / catheter
WORLD_TIP = "world/tip"                              #: Transform3D of the tip body
EVENTS = "events"                                    #: text logs: ``events/<role>``

#: Every time series of the tree, with its unit (for docs, tests and the blueprint).
SCALAR_ENTITIES: dict[str, str] = {
    MASTER_SETPOINT: "mm", SLAVE_SETPOINT_RECEIVED: "mm", SLAVE_ACTUAL_CARRIAGE: "mm",
    SLAVE_ACTUAL_TIP: "mm", SLAVE_ERROR: "mm", SLAVE_CONTROL: "N", SLAVE_DEADLINE_MISSES: "1",
    GAINS_KP: "N/mm", GAINS_KI: "N/(mm s)", GAINS_KD: "N s/mm", TUNER_REWARD: "1",
    TUNER_EPSILON: "1", TUNER_LOSS: "1", LINK_LATENCY_MS: "ms", LINK_LOSS: "1",
    LINK_STALE_DROPS: "1",
}
TRANSFORM_ENTITIES = (WORLD_CARRIAGE, WORLD_CATHETER, WORLD_TIP)

#: One send: (kind, [(entity path, detached buffer), ...]) with equal times.
_Unit = tuple[str, list[tuple[str, Any]]]

_URL_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")


class TelemetryError(RuntimeError):
    """A recording could not be opened, written, merged or verified (the message says which)."""


# -- configuration -------------------------------------------------------------------------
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


def _reachable(url: str, timeout_s: float = 0.5) -> bool:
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


def _rerun() -> Any:
    import rerun

    return rerun


def _ns(times: Sequence[float]) -> np.ndarray:
    """Seconds -> int64 nanoseconds, rounded (rerun's own float path truncates)."""
    return np.rint(np.asarray(times, dtype=np.float64) * 1e9).astype(np.int64).view("timedelta64[ns]")


# -- the per-process logger ----------------------------------------------------------------
class Telemetry:
    """One process's telemetry: a private ``RecordingStream`` plus column buffers.

    ``role`` names the process (``slave``, ``master``, ``tuner``, ...) and is logged as a
    recording property so a merged file tells the processes apart. ``send_blueprint=True``
    sends :func:`blueprint` right after opening (exactly one process of a run should).
    ``clock`` is what ``maybe_flush(..., deadline=)`` compares its deadline with.

    Not thread-safe: one owner thread logs, flushes and closes. With ``background=True`` in
    the config, only the sending happens on a private thread.

    Example:
        >>> tel = Telemetry(TelemetryConfig(), role="master")    # disabled
        >>> tel.scalar(MASTER_SETPOINT, 0.0, 0.1); tel.maybe_flush(1.0); tel.close()
        0
    """

    def __init__(self, config: TelemetryConfig, role: str, *, send_blueprint: bool = False,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not (isinstance(role, str) and role.strip()):
            raise ValueError(f"role = {role!r}: expected a non-empty string such as 'slave'")
        self.config = config
        self.role = role
        self.recording_id = config.recording_id or new_recording_id()
        self.path = Path(config.record_path) if config.record_path else None
        self._rec: rr.RecordingStream | None = None
        self._rr: Any = None
        self._scalars: dict[str, tuple[list[float], list[float]]] = {}
        self._transforms: dict[str, tuple[list[float], list[Any], list[Any]]] = {}
        self._due: list[_Unit] = []  # sends still to make in this (spread) flush
        self._fields: dict[tuple[str | None, str | None], Any] = {}
        self._schemas: dict[tuple[str, ...], Any] = {}
        self._clock = clock
        self._flush_started = 0.0
        self._send_estimate = 3e-4  # s, running mean of one send's cost (for deadlines)
        self._period = 1.0 / config.flush_hz
        self._next_flush: float | None = None
        self._closed = False
        self._atexit: Any = None
        #: True when the gRPC viewer sink is attached (its port answered at open).
        self.viewer_connected = False
        self._queue: queue.SimpleQueue[Any] | None = None
        self._thread: threading.Thread | None = None
        #: Counters: samples sent, sends (native calls), flush cycles, sends deferred for a
        #: deadline, send errors, time spent sending (s).
        self.stats: dict[str, float] = {"samples": 0, "sends": 0, "flushes": 0, "deferred": 0,
                                        "errors": 0, "send_s_total": 0.0, "send_s_max": 0.0}
        if config.enabled:
            self._open()
            if send_blueprint:
                self.send_blueprint()

    # -- lifecycle -----------------------------------------------------------------------------
    def _open(self) -> None:
        rr = self._rr = _rerun()
        cfg = self.config
        sinks = []
        if self.path is not None:
            parent = self.path.parent
            try:
                parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise TelemetryError(f"record_path = {str(self.path)!r}: cannot create its "
                                     f"directory {str(parent)!r}: {exc}") from exc
            if self.path.is_dir():
                raise TelemetryError(f"record_path = {str(self.path)!r} is a directory: "
                                     "expected a file path ending in .rrd")
            sinks.append(rr.FileSink(str(self.path)))
        if cfg.viewer_url is not None:
            try:
                grpc = rr.GrpcSink(cfg.viewer_url)
            except (RuntimeError, ValueError) as exc:
                raise ValueError(f"viewer_url = {cfg.viewer_url!r}: rejected by rerun: {exc}") from exc
            # rerun blocks ~5 s in set_sinks (and again at close) on an unreachable viewer.
            if _reachable(cfg.viewer_url):
                sinks.append(grpc)
                self.viewer_connected = True
            else:
                log.warning("telemetry: no viewer listening at %s; %s", cfg.viewer_url,
                            "recording to the file only" if sinks else "telemetry disabled")
        if not sinks:
            return
        rec = rr.RecordingStream(cfg.application_id, recording_id=self.recording_id)
        try:
            rec.set_sinks(*sinks)
        except (RuntimeError, OSError) as exc:
            raise TelemetryError(f"cannot open the telemetry sinks (record_path = "
                                 f"{cfg.record_path!r}, viewer_url = {cfg.viewer_url!r}): {exc}"
                                 ) from exc
        self._rec = rec
        # One property per role: a merged file keeps every process's entry.
        rec.send_property(f"process_{self.role}", rr.AnyValues(pid=os.getpid(),
                                                               started_unix_s=time.time()))
        if cfg.background:
            self._queue = queue.SimpleQueue()
            self._thread = threading.Thread(target=self._sender, name=f"telemetry-{self.role}",
                                            daemon=True)
            self._thread.start()
        ref = weakref.ref(self)

        def _close_at_exit() -> None:
            tel = ref()
            if tel is not None:
                tel.close()

        self._atexit = _close_at_exit
        atexit.register(_close_at_exit)

    @property
    def enabled(self) -> bool:
        """True while a sink is open (False when disabled or closed)."""
        return self._rec is not None

    @property
    def recording(self) -> rr.RecordingStream | None:
        """The underlying stream, for logging anything else (``None`` when disabled)."""
        return self._rec

    def close(self) -> None:
        """Send what is buffered, wait (``close_timeout_s`` at most for the sinks) and
        disconnect: writes the ``.rrd`` footer. Idempotent; later logging calls are no-ops."""
        if self._closed:
            return
        self._closed = True
        rec = self._rec
        if rec is None:
            return
        try:
            self.flush()
            if self._thread is not None and self._queue is not None:
                self._queue.put(None)
                self._thread.join()
        except Exception as exc:  # never let a telemetry failure mask the caller's own exit path
            log.warning("telemetry flush at close failed: %s", exc)
        try:
            rec.flush(timeout_sec=self.config.close_timeout_s)
        except Exception as exc:  # an unreachable viewer: the file still gets its footer
            log.warning("telemetry: sinks not flushed within %.1f s: %s",
                        self.config.close_timeout_s, exc)
        try:
            rec.disconnect()
        finally:
            self._rec = None
            self._scalars = {}
            self._transforms = {}
            self._due = []
            if self._atexit is not None:
                atexit.unregister(self._atexit)
                self._atexit = None

    def __enter__(self) -> Telemetry:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    # -- buffered logging (hot path) -----------------------------------------------------------
    def scalar(self, entity_path: str, t_sim: float, value: float) -> None:
        """Buffer one sample of a time series (no rerun call). ``t_sim`` in s.

        Example:
            >>> Telemetry(TelemetryConfig(), "slave").scalar(SLAVE_ERROR, 0.001, 0.02)
        """
        buf = self._scalars.get(entity_path)
        if buf is None:
            if self._rec is None:
                return
            buf = self._scalars[entity_path] = ([], [])
        buf[0].append(t_sim)
        buf[1].append(value)

    def transform(self, entity_path: str, t_sim: float, position: Sequence[float],
                  quaternion_xyzw: Sequence[float]) -> None:
        """Buffer one pose (m, unit quaternion x, y, z, w) of a 3D entity, relative to its parent.

        Example:
            >>> Telemetry(TelemetryConfig(), "slave").transform(WORLD_CARRIAGE, 0.0, (0, 0, 0),
            ...                                                 (0, 0, 0, 1))
        """
        buf = self._transforms.get(entity_path)
        if buf is None:
            if self._rec is None:
                return
            buf = self._transforms[entity_path] = ([], [], [])
        buf[0].append(t_sim)
        buf[1].append(position)
        buf[2].append(quaternion_xyzw)

    def maybe_flush(self, now: float, deadline: float | None = None) -> int:
        """Call every tick: starts a flush when ``1 / flush_hz`` has passed since the last one
        (``now`` on any clock, s). A flush takes the buffers as they are (O(entities)); their
        sends are then made at most ``max_sends_per_call`` per call, or on the sender thread
        with ``background``. Returns the number of sends made by this call.

        ``deadline``: when this tick must be over, on the telemetry's ``clock`` (the pacer's
        next due time in a real-time loop). A send then starts only if the time left exceeds
        the running estimate of a send's cost; deferred sends go out in later ticks, and a
        flush pending for a whole flush period is forced, so data is never held back longer.

        Example:
            >>> Telemetry(TelemetryConfig(), "slave").maybe_flush(0.0)
            0
        """
        if self._rec is None:
            return 0
        if not self._due:
            nxt = self._next_flush
            if nxt is None:
                self._next_flush = now + self._period
                return 0
            if now < nxt:
                return 0
            # Absolute schedule, but never a burst of catch-up flushes after a stall.
            self._next_flush = nxt + self._period if now - nxt < self._period else now + self._period
            self.stats["flushes"] += 1
            scalars, transforms = self._detach()
            if self._queue is not None:
                if scalars or transforms:
                    self._queue.put((scalars, transforms))
                return 0
            self._due = self._units(scalars, transforms)
            self._due.reverse()  # pop() from the end sends in plan order
            self._flush_started = now
            if not self._due:
                return 0
        if deadline is not None and now - self._flush_started < self._period:
            if deadline - self._clock() < 1.25 * self._send_estimate:
                self.stats["deferred"] += 1
                return 0
        n = self.config.max_sends_per_call or len(self._due)
        sent = 0
        while self._due and sent < n:
            sent += self._send(self._due.pop())
        return sent

    def flush(self) -> int:
        """Send every buffered sample now (handed to the sender thread with ``background``);
        returns the number of sends made on this thread.

        Example:
            >>> Telemetry(TelemetryConfig(), "slave").flush()
            0
        """
        if self._rec is None:
            return 0
        sent = 0
        while self._due:
            sent += self._send(self._due.pop())
        scalars, transforms = self._detach()
        if self._queue is not None:
            if scalars or transforms:
                self._queue.put((scalars, transforms))
            return sent
        return sent + sum(self._send(u) for u in self._units(scalars, transforms))

    def _detach(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """Take the non-empty buffers, leaving fresh ones (the owner keeps logging meanwhile)."""
        scalars = {p: b for p, b in self._scalars.items() if b[0]}
        for p in scalars:
            self._scalars[p] = ([], [])
        transforms = {p: b for p, b in self._transforms.items() if b[0]}
        for p in transforms:
            self._transforms[p] = ([], [], [])
        return scalars, transforms

    def _units(self, scalars: dict[str, Any], transforms: dict[str, Any]) -> list[_Unit]:
        """The sends of one flush: one per entity (``columns``), or per group of at most
        ``max_batch_series`` entities of one kind whose times are equal (``batch``)."""
        batch = self.config.send_mode == "batch"
        cap = self.config.max_batch_series if batch else 1
        units: list[_Unit] = []
        for kind, bufs in (("scalar", scalars), ("transform", transforms)):
            groups: list[list[tuple[str, Any]]] = []
            for path, buf in bufs.items():
                for members in groups if batch else ():
                    if members[0][1][0] == buf[0]:
                        members.append((path, buf))
                        break
                else:
                    groups.append([(path, buf)])
            units += [(kind, members[i:i + cap]) for members in groups
                      for i in range(0, len(members), cap)]
        return units

    def _sender(self) -> None:
        """Background sender: sends each detached flush until the ``None`` sentinel."""
        q = self._queue
        assert q is not None
        while (item := q.get()) is not None:
            for unit in self._units(*item):
                self._send(unit)

    def _send(self, unit: _Unit) -> int:
        rec = self._rec
        if rec is None:
            return 0
        kind, items = unit
        t0 = time.perf_counter()
        try:
            if self.config.send_mode == "batch":
                self._send_batch(rec, kind, items)
            else:
                path, buf = items[0]
                self._send_columns(rec, kind, path, buf)
        except Exception as exc:  # a bad value must not stop the owner's loop
            self.stats["errors"] += 1
            if self.stats["errors"] <= 5:
                log.warning("telemetry: dropped a send of %s: %s", [p for p, _ in items], exc)
            return 0
        dt = time.perf_counter() - t0
        self._send_estimate += 0.2 * (dt - self._send_estimate)
        st = self.stats
        st["samples"] += len(items[0][1][0]) * len(items)
        st["sends"] += 1
        st["send_s_total"] += dt
        if dt > st["send_s_max"]:
            st["send_s_max"] = dt
        return 1

    def _send_columns(self, rec: Any, kind: str, path: str, buf: tuple[list[Any], ...]) -> None:
        rr = self._rr
        index = [rr.TimeColumn(TIMELINE, duration=_ns(buf[0]))]
        if kind == "scalar":
            cols = rr.Scalars.columns(scalars=np.asarray(buf[1], dtype=np.float64))
        else:
            cols = _transform_columns(rr, buf)
        rec.send_columns(path, indexes=index, columns=cols)

    def _send_batch(self, rec: Any, kind: str, items: list[tuple[str, Any]]) -> None:
        """One Arrow record batch, one column per entity (Rerun's column metadata names the
        entity and component): Rerun splits it into per-entity chunks in one native call."""
        import pyarrow as pa

        rr = self._rr
        ts = items[0][1][0]
        n = len(ts)
        arrays = [pa.array(_ns(ts), pa.duration("ns"))]
        key = (kind, *(p for p, _ in items))
        schema = self._schemas.get(key)
        fields = None if schema is not None else [self._field(None, None)]
        if kind == "scalar":
            offsets = pa.array(np.arange(n + 1, dtype=np.int32))
            flat = pa.array(np.asarray([b[1] for _, b in items], dtype=np.float64).ravel())
            for i in range(len(items)):
                arrays.append(pa.ListArray.from_arrays(offsets, flat.slice(i * n, n)))
            if fields is not None:
                desc, list_type = rr.Scalars.descriptor_scalars(), pa.list_(pa.float64())
                fields += [self._field(p, desc, list_type) for p, _ in items]
        else:
            for path, buf in items:
                for col in _transform_columns(rr, buf):
                    array = col.as_arrow_array()
                    arrays.append(array)
                    if fields is not None:
                        fields.append(self._field(path, col.component_descriptor(), array.type))
        if schema is None:
            schema = self._schemas[key] = pa.schema(fields)
        rr.send_record_batch(pa.RecordBatch.from_arrays(arrays, schema=schema), recording=rec)

    def _field(self, path: str | None, desc: Any = None, arrow_type: Any = None) -> Any:
        """The Arrow field of an entity's component column (or of the index), cached."""
        key = (path, None if desc is None else desc.component)
        f = self._fields.get(key)
        if f is None:
            import pyarrow as pa

            if path is None:
                f = pa.field(TIMELINE, pa.duration("ns"),
                             metadata={"rerun:kind": "index", "rerun:index_name": TIMELINE})
            else:
                f = pa.field(f"{path}:{desc.component}", arrow_type, metadata={
                    "rerun:kind": "data", "rerun:entity_path": "/" + path.lstrip("/"),
                    "rerun:archetype": desc.archetype, "rerun:component": desc.component,
                    "rerun:component_type": desc.component_type})
            self._fields[key] = f
        return f

    # -- immediate logging (rare) --------------------------------------------------------------
    def text(self, entity_path: str, t_sim: float, text: str, level: str = "INFO") -> None:
        """Log an event now (e-stop, gains source change, ...), e.g. on ``events/<role>``.

        Example:
            >>> Telemetry(TelemetryConfig(), "slave").text("events/slave", 1.0, "e-stop")
        """
        rec, rr = self._rec, self._rr
        if rec is None:
            return
        rec.send_columns(entity_path, indexes=[rr.TimeColumn(TIMELINE, duration=_ns([t_sim]))],
                         columns=rr.TextLog.columns(text=[str(text)], level=[level]))

    def static(self, entity_path: str, archetype: Any) -> None:
        """Log any rerun archetype once, as static data (geometry, series styles).

        Example:
            >>> Telemetry(TelemetryConfig(), "slave").static("world/origin", None)
        """
        if self._rec is not None:
            self._rec.log(entity_path, archetype, static=True)

    def log_shapes(self, shapes: Iterable[Mapping[str, Any]], root: str = WORLD) -> int:
        """Log static device geometry under ``root`` (as :func:`sim.viz.geom_shapes` describes
        it: ``entity``, ``kind`` box/capsule/cylinder/sphere, ``pos``, ``quat_xyzw``, ``rgba``
        and sizes); a shape under a body entity moves with that body's :meth:`transform`.
        Returns the number of shapes logged.

        Example:
            >>> Telemetry(TelemetryConfig(), "slave").log_shapes([{"entity": "rail", "kind": "box",
            ...     "pos": (0, 0, 0), "quat_xyzw": (0, 0, 0, 1), "half_size": (1, 1, 1)}])
            0
        """
        if self._rec is None:
            return 0
        n = 0
        for s in shapes:
            arch = _shape_archetype(self._rr, s)
            if arch is None:
                log.debug("telemetry: shape kind %r not drawn", s.get("kind"))
                continue
            self._rec.log(f"{root}/{s['entity']}", arch, static=True)
            n += 1
        return n

    def send_blueprint(self, *, collapse_panels: bool = False) -> None:
        """Send :func:`blueprint` on this recording (one process of a run should)."""
        if self._rec is not None:
            send_blueprint(self._rec, collapse_panels=collapse_panels)


def _transform_columns(rr: Any, buf: tuple[list[Any], ...]) -> Any:
    n = len(buf[0])
    return rr.Transform3D.columns(translation=np.asarray(buf[1], dtype=np.float32).reshape(n, 3),
                                  quaternion=np.asarray(buf[2], dtype=np.float32).reshape(n, 4))


def _rotate(q_xyzw: Sequence[float], v: Sequence[float]) -> np.ndarray:
    x, y, z, w = (float(c) for c in q_xyzw)
    u = np.array([x, y, z])
    v = np.asarray(v, dtype=np.float64)
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def _shape_archetype(rr: Any, s: Mapping[str, Any]) -> Any:
    kind = s.get("kind")
    pos = [tuple(s.get("pos", (0.0, 0.0, 0.0)))]
    quat = tuple(s.get("quat_xyzw", (0.0, 0.0, 0.0, 1.0)))
    color = [tuple(s.get("rgba", (0.7, 0.7, 0.7, 1.0)))]
    if kind == "box":
        return rr.Boxes3D(half_sizes=[tuple(s["half_size"])], centers=pos, quaternions=[quat],
                          colors=color, fill_mode="solid")
    if kind == "cylinder":
        return rr.Cylinders3D(lengths=[2.0 * s["half_length"]], radii=[s["radius"]], centers=pos,
                              quaternions=[quat], colors=color, fill_mode="solid")
    if kind == "capsule":
        # rerun's capsule starts at its translation and runs along +z; MuJoCo's is centred.
        start = np.asarray(pos[0], dtype=np.float64) - _rotate(quat, (0.0, 0.0, s["half_length"]))
        return rr.Capsules3D(lengths=[2.0 * s["half_length"]], radii=[s["radius"]],
                             translations=[tuple(start)], quaternions=[quat], colors=color,
                             fill_mode="solid")
    if kind == "sphere":
        return rr.Ellipsoids3D(half_sizes=[(s["radius"],) * 3], centers=pos, colors=color,
                               fill_mode="solid")
    return None


# -- blueprint -----------------------------------------------------------------------------
def blueprint(*, collapse_panels: bool = False) -> rrb.Blueprint:
    """The default layout: time series on the left, the 3D device on the right.

    Panels: axial position (master/setpoint, slave/setpoint_received, slave/actual/**), error,
    control force, gains, tuner, link; a 3D view of ``world/**``; the event log. The time panel
    follows the newest ``sim_time``. ``collapse_panels`` hides the side panels (screenshots).

    Example:
        >>> type(blueprint()).__name__
        'Blueprint'
    """
    import rerun.blueprint as rrb

    series = rrb.Vertical(
        rrb.TimeSeriesView(name="Axial position (mm)", origin="/",
                           contents=[MASTER_SETPOINT, SLAVE_SETPOINT_RECEIVED, "slave/actual/**"]),
        rrb.TimeSeriesView(name="Error (mm)", origin="/", contents=[SLAVE_ERROR]),
        rrb.TimeSeriesView(name="Control (N)", origin="/", contents=[SLAVE_CONTROL]),
        rrb.TimeSeriesView(name="Gains", origin="/", contents=["gains/**"]),
        rrb.TimeSeriesView(name="Tuner", origin="/", contents=["tuner/**"]),
        rrb.TimeSeriesView(name="Link", origin="/",
                           contents=["link/**", SLAVE_DEADLINE_MISSES]),
        row_shares=[3, 2, 1, 2, 1, 1],
    )
    right = rrb.Vertical(
        rrb.Spatial3DView(name="Device", origin=WORLD),
        rrb.TextLogView(name="Events", origin=EVENTS),
        row_shares=[3, 1],
    )
    return rrb.Blueprint(rrb.Horizontal(series, right, column_shares=[3, 2]),
                         rrb.TimePanel(timeline=TIMELINE, play_state="following",
                                       state="collapsed" if collapse_panels else None),
                         collapse_panels=collapse_panels)


def send_blueprint(target: rr.RecordingStream | Telemetry, *, collapse_panels: bool = False) -> None:
    """Make :func:`blueprint` the active and default layout of ``target``'s recording."""
    rec = target.recording if isinstance(target, Telemetry) else target
    if rec is not None:
        rec.send_blueprint(blueprint(collapse_panels=collapse_panels), make_active=True,
                           make_default=True)


# -- files: CLI, merge, verify -------------------------------------------------------------
def rerun_cli() -> str:
    """Path of the ``rerun`` executable that matches the installed SDK.

    Example:
        >>> Path(rerun_cli()).name
        'rerun'
    """
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        exe = Path(spec.origin).parent / "rerun"
        if exe.is_file():
            return str(exe)
    beside = Path(sys.executable).parent / "rerun"
    if beside.is_file():
        return str(beside)
    found = shutil.which("rerun")
    if found:
        return found
    raise TelemetryError("the rerun CLI was not found (expected with rerun-sdk, in the "
                         "rerun_cli package or next to the Python executable)")


def _run_cli(args: Sequence[str], timeout_s: float) -> subprocess.CompletedProcess[str]:
    try:
        return subprocess.run([rerun_cli(), *args], capture_output=True, text=True,
                              timeout=timeout_s, check=False)
    except subprocess.TimeoutExpired as exc:
        raise TelemetryError(f"rerun {' '.join(args)} did not finish within {timeout_s} s") from exc


def _tail(text: str, n: int = 12) -> str:
    return "\n".join(text.strip().splitlines()[-n:])


def verify_recording(path: str | os.PathLike[str], *, check_footers: bool = True,
                     timeout_s: float = 60.0) -> None:
    """Run ``rerun rrd verify`` on ``path``; raise :class:`TelemetryError` with its output if
    it fails. ``check_footers=False`` accepts a file whose writer was killed.

    Example:
        >>> verify_recording("missing.rrd")
        Traceback (most recent call last):
        ...
        FileNotFoundError: missing.rrd: no such recording
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such recording")
    args = ["rrd", "verify"] + ([] if check_footers else ["--check-footers", "false"]) + [str(p)]
    r = _run_cli(args, timeout_s)
    if r.returncode != 0:
        raise TelemetryError(f"rerun rrd verify {p} failed (exit {r.returncode}):\n"
                             f"{_tail(r.stdout + r.stderr)}")


def merge_recordings(paths: Sequence[str | os.PathLike[str]], out_path: str | os.PathLike[str], *,
                     recording_id: str | None = None, method: str = "auto",
                     timeout_s: float = 120.0) -> Path:
    """Merge per-process ``.rrd`` files of one recording into ``out_path`` (with a footer).

    ``method="cli"`` (``"auto"`` when the CLI exists and no ``recording_id`` override is asked)
    runs ``rerun rrd merge IN... -o OUT``: chunks are compacted, blueprints kept, inputs
    without footer (a killed writer) accepted. ``method="sdk"`` concatenates the recording
    chunks with ``rerun.chunk.LazyChunkStream.merge(...).write_rrd`` under one application and
    recording id (blueprints are dropped). Inputs of different recording ids are refused unless
    ``recording_id`` says which id the output takes (then the SDK path is used).

    Example:
        >>> merge_recordings([], "out.rrd")
        Traceback (most recent call last):
        ...
        ValueError: paths = []: expected at least one .rrd file to merge
    """
    if method not in ("auto", "cli", "sdk"):
        raise ValueError(f"method = {method!r}: expected 'auto', 'cli' or 'sdk'")
    ins = [Path(p) for p in paths]
    if not ins:
        raise ValueError(f"paths = {list(paths)!r}: expected at least one .rrd file to merge")
    for p in ins:
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no such recording")
    out = Path(out_path)
    if out.resolve() in {p.resolve() for p in ins}:
        raise ValueError(f"out_path = {str(out)!r} is also an input: expected a new file")
    out.parent.mkdir(parents=True, exist_ok=True)
    ids = {str(p): read_recording_ids(p, app=True) for p in ins}
    distinct = {i for v in ids.values() for i in v}
    if len({rid for _, rid in distinct}) > 1 and recording_id is None:
        raise ValueError(f"the inputs hold different recordings {ids!r}: pass recording_id= to "
                         "merge them under one id")
    if method == "auto":
        try:
            rerun_cli()
            method = "cli" if recording_id is None else "sdk"
        except TelemetryError:
            method = "sdk"
    if method == "cli":
        if recording_id is not None:
            raise ValueError("recording_id= needs method='sdk' (or 'auto')")
        r = _run_cli(["rrd", "merge", *map(str, ins), "-o", str(out)], timeout_s)
        if r.returncode != 0 or not out.is_file():
            raise TelemetryError(f"rerun rrd merge failed (exit {r.returncode}):\n"
                                 f"{_tail(r.stdout + r.stderr)}")
        return out
    from rerun.chunk import LazyChunkStream

    app, rid = next(iter(sorted(distinct))) if distinct else ("cathlab", None)
    rid = recording_id or rid or new_recording_id()
    streams = []
    for p in ins:
        reader = _reader(p)
        for store in reader.recordings():
            streams.append(reader.stream(store=store))
    LazyChunkStream.merge(*streams).write_rrd(out, application_id=app, recording_id=rid)
    return out


# -- reading back --------------------------------------------------------------------------
def _reader(path: str | os.PathLike[str]) -> Any:
    import warnings

    from rerun.chunk import RrdReader

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such recording")
    with warnings.catch_warnings():
        # A footer-less file (killed writer) still streams; the warning says only that.
        warnings.filterwarnings("ignore", message=".*no footer.*")
        return RrdReader(str(p))


def read_recording_ids(path: str | os.PathLike[str], *, app: bool = False) -> list[Any]:
    """The recording ids stored in ``path`` (``(application_id, recording_id)`` with ``app``).

    Example:
        >>> read_recording_ids("missing.rrd")
        Traceback (most recent call last):
        ...
        FileNotFoundError: missing.rrd: no such recording
    """
    stores = _reader(path).recordings()
    return [(s.application_id, s.recording_id) if app else s.recording_id for s in stores]


def _batches(path: str | os.PathLike[str], recording_id: str | None) -> Iterable[tuple[str, Any]]:
    reader = _reader(path)
    stores = reader.recordings()
    if recording_id is not None:
        stores = [s for s in stores if s.recording_id == recording_id]
        if not stores:
            raise KeyError(f"{path}: no recording {recording_id!r} in it")
    for store in stores[:1] if recording_id is None else stores:
        for chunk in reader.stream(store=store):
            if chunk.is_static or chunk.is_empty:
                continue
            yield chunk.entity_path.lstrip("/"), chunk.to_record_batch()


def _times(rb: Any) -> np.ndarray:
    return rb.column(TIMELINE).to_numpy(zero_copy_only=False).astype("timedelta64[ns]").astype(
        np.int64) / 1e9


def _collect(parts: dict[str, list[tuple[np.ndarray, ...]]]) -> dict[str, tuple[np.ndarray, ...]]:
    out = {}
    for path, chunks in parts.items():
        cols = [np.concatenate(c) for c in zip(*chunks, strict=True)]
        order = np.argsort(cols[0], kind="stable")
        out[path] = tuple(c[order] for c in cols)
    return out


def _first_per_row(col: Any, width: int | None = None) -> np.ndarray:
    """A list<...> column with (normally) one element per row -> one value per row."""
    import pyarrow as pa
    import pyarrow.compute as pc

    if isinstance(col, pa.ChunkedArray):
        col = col.combine_chunks()
    lengths = pc.fill_null(pc.list_value_length(col), 0).to_numpy(zero_copy_only=False)
    flat = col.flatten()
    if width is not None:
        flat = flat.flatten()
        vals = flat.to_numpy(zero_copy_only=False).astype(np.float64).reshape(-1, width)
    else:
        vals = flat.to_numpy(zero_copy_only=False)
    if np.all(lengths == 1):
        return vals
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    shape = (len(lengths),) if width is None else (len(lengths), width)
    res = np.full(shape, np.nan) if vals.dtype.kind == "f" else np.empty(shape, dtype=object)
    has = lengths > 0
    res[has] = vals[starts[has]]
    return res


def read_scalars(path: str | os.PathLike[str], *, recording_id: str | None = None,
                 ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every scalar series of a recording: ``{entity_path: (times s, values)}``, time-sorted.

    Reads the first recording of the file unless ``recording_id`` is given. Entity paths are
    as logged (no leading ``/``). Times are exact to 1 ns; values are the float64 logged.

    Example:
        >>> read_scalars("missing.rrd")
        Traceback (most recent call last):
        ...
        FileNotFoundError: missing.rrd: no such recording
    """
    parts: dict[str, list[tuple[np.ndarray, ...]]] = {}
    for entity, rb in _batches(path, recording_id):
        names = rb.schema.names
        if TIMELINE not in names or "Scalars:scalars" not in names:
            continue
        vals = _first_per_row(rb.column("Scalars:scalars")).astype(np.float64)
        parts.setdefault(entity, []).append((_times(rb), vals))
    return _collect(parts)  # type: ignore[return-value]


def read_transforms(path: str | os.PathLike[str], *, recording_id: str | None = None,
                    ) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Every time-indexed Transform3D: ``{entity_path: (times s, positions (n, 3),
    quaternions xyzw (n, 4))}`` (float32 precision, as rerun stores them).

    Example:
        >>> read_transforms("missing.rrd")
        Traceback (most recent call last):
        ...
        FileNotFoundError: missing.rrd: no such recording
    """
    parts: dict[str, list[tuple[np.ndarray, ...]]] = {}
    for entity, rb in _batches(path, recording_id):
        names = rb.schema.names
        if TIMELINE not in names or "Transform3D:translation" not in names:
            continue
        pos = _first_per_row(rb.column("Transform3D:translation"), width=3)
        if "Transform3D:quaternion" in names:
            quat = _first_per_row(rb.column("Transform3D:quaternion"), width=4)
        else:
            quat = np.tile([0.0, 0.0, 0.0, 1.0], (len(pos), 1))
        parts.setdefault(entity, []).append((_times(rb), pos, quat))
    return _collect(parts)  # type: ignore[return-value]


def read_texts(path: str | os.PathLike[str], *, recording_id: str | None = None,
               ) -> dict[str, list[tuple[float, str]]]:
    """Every text log on ``sim_time``: ``{entity_path: [(t s, text), ...]}``, time-sorted.

    Example:
        >>> read_texts("missing.rrd")
        Traceback (most recent call last):
        ...
        FileNotFoundError: missing.rrd: no such recording
    """
    out: dict[str, list[tuple[float, str]]] = {}
    for entity, rb in _batches(path, recording_id):
        names = rb.schema.names
        if TIMELINE not in names or "TextLog:text" not in names:
            continue
        texts = _first_per_row(rb.column("TextLog:text"))
        out.setdefault(entity, []).extend(zip(_times(rb).tolist(), texts.tolist(), strict=True))
    return {k: sorted(v, key=lambda e: e[0]) for k, v in out.items()}


def read_entity_paths(path: str | os.PathLike[str], *, recording_id: str | None = None,
                      static: bool = False) -> set[str]:
    """The entity paths holding time-indexed data (also static data with ``static``).

    Example:
        >>> read_entity_paths("missing.rrd")
        Traceback (most recent call last):
        ...
        FileNotFoundError: missing.rrd: no such recording
    """
    reader = _reader(path)
    stores = [s for s in reader.recordings()
              if recording_id is None or s.recording_id == recording_id]
    found = set()
    for store in stores[:1] if recording_id is None else stores:
        for chunk in reader.stream(store=store):
            if (static or not chunk.is_static) and not chunk.entity_path.startswith("/__"):
                found.add(chunk.entity_path.lstrip("/"))
    return found


__all__ = [
    "EVENTS",
    "GAINS_KD",
    "GAINS_KI",
    "GAINS_KP",
    "LINK_LATENCY_MS",
    "LINK_LOSS",
    "LINK_STALE_DROPS",
    "MASTER_SETPOINT",
    "SCALAR_ENTITIES",
    "SLAVE_ACTUAL_CARRIAGE",
    "SLAVE_ACTUAL_TIP",
    "SLAVE_CONTROL",
    "SLAVE_DEADLINE_MISSES",
    "SLAVE_ERROR",
    "SLAVE_SETPOINT_RECEIVED",
    "TIMELINE",
    "TRANSFORM_ENTITIES",
    "TUNER_EPSILON",
    "TUNER_LOSS",
    "TUNER_REWARD",
    "WORLD",
    "WORLD_CARRIAGE",
    "WORLD_CATHETER",
    "WORLD_TIP",
    "Telemetry",
    "TelemetryConfig",
    "TelemetryError",
    "blueprint",
    "check_viewer_url",
    "merge_recordings",
    "new_recording_id",
    "read_entity_paths",
    "read_recording_ids",
    "read_scalars",
    "read_texts",
    "read_transforms",
    "rerun_cli",
    "role_path",
    "send_blueprint",
    "verify_recording",
]
