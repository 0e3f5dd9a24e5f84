"""The per-process logger: :class:`Telemetry` buffers samples from the owner's loop and sends them
to its sinks (a ``.rrd`` file, a gRPC viewer, both) in spread-out flushes or on a background
sender thread, and closes cleanly (the ``.rrd`` footer). Disabled without a sink: then rerun is
never imported and every method is a cheap no-op.
"""

from __future__ import annotations

import atexit
import logging
import os
import queue
import threading
import time
import weakref
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

from net.telemetry.arrow import RecordBatchEncoder, ns, send_columns
from net.telemetry.config import TelemetryConfig, TelemetryError, new_recording_id, viewer_reachable
from net.telemetry.entities import TIMELINE, WORLD
from net.telemetry.view import send_blueprint, shape_archetype

if TYPE_CHECKING:  # rerun is imported lazily: `import net` must stay cheap
    import rerun as rr

log = logging.getLogger("cathlab.telemetry")

#: One send: (kind, [(entity path, detached buffer), ...]) with equal times.
_Unit = tuple[str, list[tuple[str, Any]]]


def _rerun() -> Any:
    import rerun

    return rerun


class Telemetry:
    """One process's telemetry: a private ``RecordingStream`` plus column buffers.

    ``role`` names the process (``slave``, ``master``, ``tuner``, ...) and is logged as a
    recording property so a merged file tells the processes apart. ``send_blueprint=True``
    sends :func:`blueprint` right after opening (exactly one process of a run should).
    ``clock`` is what ``maybe_flush(..., deadline=)`` compares its deadline with.

    Not thread-safe: one owner thread logs, flushes and closes. With ``background=True`` in
    the config, only the sending happens on a private thread.

    Example:
        >>> from net.telemetry import MASTER_SETPOINT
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
        self._batches = RecordBatchEncoder()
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
            sinks.append(rr.FileSink(str(self.path), write_footer=cfg.footer))
        if cfg.viewer_url is not None:
            try:
                grpc = rr.GrpcSink(cfg.viewer_url)
            except (RuntimeError, ValueError) as exc:
                raise ValueError(f"viewer_url = {cfg.viewer_url!r}: rejected by rerun: {exc}") from exc
            # rerun blocks ~5 s in set_sinks (and again at close) on an unreachable viewer.
            if viewer_reachable(cfg.viewer_url):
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
            >>> from net.telemetry import SLAVE_ERROR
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
            >>> from net.telemetry import WORLD_CARRIAGE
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
                self._rr.send_record_batch(self._batches.encode(self._rr, kind, items),
                                           recording=rec)
            else:
                path, buf = items[0]
                send_columns(self._rr, rec, kind, path, buf)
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

    # -- immediate logging (rare) --------------------------------------------------------------
    def text(self, entity_path: str, t_sim: float, text: str, level: str = "INFO") -> None:
        """Log an event now (e-stop, gains source change, ...), e.g. on ``events/<role>``.

        Example:
            >>> Telemetry(TelemetryConfig(), "slave").text("events/slave", 1.0, "e-stop")
        """
        rec, rr = self._rec, self._rr
        if rec is None:
            return
        rec.send_columns(entity_path, indexes=[rr.TimeColumn(TIMELINE, duration=ns([t_sim]))],
                         columns=rr.TextLog.columns(text=[str(text)], level=[level]))

    def static(self, entity_path: str, archetype: Any) -> None:
        """Log any rerun archetype once, as static data (geometry, series styles).

        Example:
            >>> Telemetry(TelemetryConfig(), "slave").static("world/origin", None)
        """
        if self._rec is not None:
            self._rec.log(entity_path, archetype, static=True)

    def log_shapes(self, shapes: Iterable[Mapping[str, Any]], root: str = WORLD) -> int:
        """Log static device geometry under ``root``: generic shapes, each a mapping with its
        ``entity`` (relative to ``root``) and the ``kind``, pose and sizes
        :mod:`net.telemetry.view` describes (``sim.viz.geom_shapes`` makes them from a
        MuJoCo model); a shape under a body entity moves with that body's :meth:`transform`.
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
            arch = shape_archetype(self._rr, s)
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
