"""``cathlab info FILE.rrd``: what a recording holds, as ``ros2 bag info`` tells of a bag.

The application and recording id, when it started, how long it runs on the ``sim_time``
timeline, every entity with its kind (the archetype logged) and row count, the processes that
wrote it (each :class:`net.telemetry.Telemetry` stores a ``process_<role>`` property with its
pid), and a verdict of ``rerun rrd verify``: complete, readable but without footer (a writer
was killed: ``merge_recordings`` repairs it), or broken.

Example:
    >>> _kind(["rerun.controls.RowId", "sim_time", "Scalars:scalars"])
    'Scalars'
"""

from __future__ import annotations

import datetime as _dt
import os
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from cathlab.viewer import check_recording
from net.telemetry import TIMELINE, TelemetryError, verify_recording

_CONTROL_PREFIX = "rerun.controls."
_PROCESS = "/__properties/process_"


@dataclass
class EntityInfo:
    """One entity: the archetypes logged on it, rows on the timeline and static rows."""

    path: str
    kinds: list[str] = field(default_factory=list)
    rows: int = 0
    static_rows: int = 0


@dataclass
class RecordingInfo:
    """What :func:`read_info` found in one file (its first recording)."""

    path: str
    size_bytes: int
    application_id: str
    recording_id: str
    recordings_in_file: int
    started_utc: str | None
    t_first_s: float | None
    t_last_s: float | None
    processes: dict[str, dict] = field(default_factory=dict)
    entities: list[EntityInfo] = field(default_factory=list)
    verdict: str = ""
    complete: bool = False

    @property
    def duration_s(self) -> float | None:
        if self.t_first_s is None or self.t_last_s is None:
            return None
        return self.t_last_s - self.t_first_s

    def as_dict(self) -> dict:
        return {**asdict(self), "duration_s": self.duration_s}


def _kind(names: list[str]) -> str:
    kinds = {n.split(":", 1)[0] for n in names
             if ":" in n and not n.startswith(_CONTROL_PREFIX)}
    return ",".join(sorted(kinds)) or "?"


def _verdict(path: Path) -> tuple[str, bool]:
    try:
        verify_recording(path)
        return "ok (rerun rrd verify: complete, with footer)", True
    except TelemetryError as full:
        try:
            verify_recording(path, check_footers=False)
        except TelemetryError:
            lines = [ln for ln in str(full).splitlines()[1:] if ln.strip()]
            return f"BROKEN: {lines[-1] if lines else full}", False
        return ("readable but incomplete: no footer (a process's file, written without one "
                "unless --record-footer, or one whose writer was killed); `rerun rrd merge` or "
                "net.telemetry.merge_recordings writes a copy with one", False)


def read_info(path: str | os.PathLike[str]) -> RecordingInfo:
    """Read everything ``cathlab info`` shows; a file that is no recording raises
    :class:`cathlab.errors.UsageError` (as ``cathlab view`` does)."""
    from rerun.chunk import RrdReader

    p = check_recording(path)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*no footer.*")
        reader = RrdReader(str(p))
    stores = reader.recordings()
    store = stores[0]
    entities: dict[str, EntityInfo] = {}
    processes: dict[str, dict] = {}
    started = None
    lo, hi = np.inf, -np.inf
    for chunk in reader.stream(store=store):
        ep = chunk.entity_path
        rb = chunk.to_record_batch()
        names = rb.schema.names
        if ep.startswith(_PROCESS):
            row = rb.to_pylist()[0] if rb.num_rows else {}
            processes[ep[len(_PROCESS):]] = {k: (v[0] if isinstance(v, list) and v else v)
                                             for k, v in row.items()
                                             if not k.startswith(_CONTROL_PREFIX)}
            continue
        if ep.startswith("/__"):
            if "RecordingInfo:start_time" in names and started is None and rb.num_rows:
                ns = rb.column("RecordingInfo:start_time").to_pylist()[0]
                ns = ns[0] if isinstance(ns, list) else ns
                if isinstance(ns, int):
                    started = _dt.datetime.fromtimestamp(ns / 1e9, _dt.UTC).strftime(
                        "%Y-%m-%d %H:%M:%S")
            continue
        e = entities.setdefault(ep.lstrip("/"), EntityInfo(ep.lstrip("/")))
        kind = _kind(names)
        if kind not in e.kinds:
            e.kinds.append(kind)
        if chunk.is_static:
            e.static_rows += chunk.num_rows
            continue
        e.rows += chunk.num_rows
        if TIMELINE in names and chunk.num_rows:
            t = rb.column(TIMELINE).to_numpy(zero_copy_only=False)
            t = t.astype("timedelta64[ns]").astype(np.int64) / 1e9
            lo, hi = min(lo, float(t.min())), max(hi, float(t.max()))
    verdict, complete = _verdict(p)
    return RecordingInfo(
        path=str(p), size_bytes=p.stat().st_size, application_id=store.application_id,
        recording_id=str(store.recording_id), recordings_in_file=len(stores),
        started_utc=started, t_first_s=None if lo == np.inf else lo,
        t_last_s=None if hi == -np.inf else hi, processes=dict(sorted(processes.items())),
        entities=sorted(entities.values(), key=lambda e: e.path), verdict=verdict,
        complete=complete)


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} B"


def format_info(info: RecordingInfo) -> str:
    """The human form of :func:`read_info`, ``ros2 bag info``-like."""
    d = info.duration_s
    span = (f"{d:.3f} s on {TIMELINE} ({info.t_first_s:.3f} .. {info.t_last_s:.3f} s)"
            if d is not None else f"no data on {TIMELINE}")
    procs = ", ".join(f"{role} (pid {v.get('pid', '?')})" for role, v in info.processes.items())
    head = [
        ("file", f"{info.path} ({_size(info.size_bytes)})"),
        ("application", info.application_id),
        ("recording", info.recording_id + (f"  (first of {info.recordings_in_file} in the file)"
                                           if info.recordings_in_file > 1 else "")),
        ("started", f"{info.started_utc} UTC" if info.started_utc else "unknown"),
        ("duration", span),
        ("processes", procs or "none recorded"),
        ("verify", info.verdict),
        ("entities", f"{len(info.entities)}, "
                     f"{sum(e.rows for e in info.entities)} rows on {TIMELINE}"),
    ]
    w = max(len(k) for k, _ in head)
    lines = [f"{k.ljust(w)}  {v}" for k, v in head]
    if info.entities:
        pw = max(len(e.path) for e in info.entities)
        kw = max(len("/".join(e.kinds)) for e in info.entities)
        lines.append("")
        lines.append(f"  {'ENTITY'.ljust(pw)}  {'KIND'.ljust(kw)}  {'ROWS':>7}  STATIC")
        for e in info.entities:
            lines.append(f"  {e.path.ljust(pw)}  {'/'.join(e.kinds).ljust(kw)}  {e.rows:>7}  "
                         f"{e.static_rows or ''}".rstrip())
    return "\n".join(lines)


__all__ = ["EntityInfo", "RecordingInfo", "format_info", "read_info"]
