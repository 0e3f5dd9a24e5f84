"""Reading a recording back, for tests and plots: :func:`read_scalars`, :func:`read_transforms`,
:func:`read_texts`, :func:`read_entity_paths` and :func:`read_recording_ids`.

Reads ``.rrd`` files with ``rerun.chunk.RrdReader`` (imported when called), footer-less ones
(a killed writer) included. Times come back in seconds on :data:`TIMELINE`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from net.telemetry.arrow import first_per_row, times
from net.telemetry.entities import TIMELINE


def open_reader(path: str | os.PathLike[str]) -> Any:
    """An ``RrdReader`` of ``path`` (``FileNotFoundError`` when there is no such file)."""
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
    stores = open_reader(path).recordings()
    return [(s.application_id, s.recording_id) if app else s.recording_id for s in stores]


def _batches(path: str | os.PathLike[str], recording_id: str | None,
             component: str) -> Iterable[tuple[str, Any]]:
    """``(entity path, record batch)`` of every time-indexed chunk on :data:`TIMELINE` holding
    ``component`` (a column name such as ``"Scalars:scalars"``)."""
    reader = open_reader(path)
    stores = reader.recordings()
    if recording_id is not None:
        stores = [s for s in stores if s.recording_id == recording_id]
        if not stores:
            raise KeyError(f"{path}: no recording {recording_id!r} in it")
    for store in stores[:1] if recording_id is None else stores:
        for chunk in reader.stream(store=store):
            if chunk.is_static or chunk.is_empty:
                continue
            rb = chunk.to_record_batch()
            if TIMELINE in rb.schema.names and component in rb.schema.names:
                yield chunk.entity_path.lstrip("/"), rb


def _series(path: str | os.PathLike[str], recording_id: str | None, component: str,
            values: Callable[[Any], tuple[np.ndarray, ...]]) -> dict[str, tuple[np.ndarray, ...]]:
    """``{entity path: (times, *values(batch)))}`` over the chunks holding ``component``, each
    array concatenated over the chunks and sorted by time (stable)."""
    parts: dict[str, list[tuple[np.ndarray, ...]]] = {}
    for entity, rb in _batches(path, recording_id, component):
        parts.setdefault(entity, []).append((times(rb), *values(rb)))
    out = {}
    for path, chunks in parts.items():
        cols = [np.concatenate(c) for c in zip(*chunks, strict=True)]
        order = np.argsort(cols[0], kind="stable")
        out[path] = tuple(c[order] for c in cols)
    return out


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
    def values(rb: Any) -> tuple[np.ndarray]:
        return (first_per_row(rb.column("Scalars:scalars")).astype(np.float64),)

    return _series(path, recording_id, "Scalars:scalars", values)  # type: ignore[return-value]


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
    def values(rb: Any) -> tuple[np.ndarray, np.ndarray]:
        pos = first_per_row(rb.column("Transform3D:translation"), width=3)
        if "Transform3D:quaternion" in rb.schema.names:
            quat = first_per_row(rb.column("Transform3D:quaternion"), width=4)
        else:
            quat = np.tile([0.0, 0.0, 0.0, 1.0], (len(pos), 1))
        return pos, quat

    return _series(path, recording_id, "Transform3D:translation", values)  # type: ignore[return-value]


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
    for entity, rb in _batches(path, recording_id, "TextLog:text"):
        texts = first_per_row(rb.column("TextLog:text"))
        out.setdefault(entity, []).extend(zip(times(rb).tolist(), texts.tolist(), strict=True))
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
    reader = open_reader(path)
    stores = [s for s in reader.recordings()
              if recording_id is None or s.recording_id == recording_id]
    found = set()
    for store in stores[:1] if recording_id is None else stores:
        for chunk in reader.stream(store=store):
            if (static or not chunk.is_static) and not chunk.entity_path.startswith("/__"):
                found.add(chunk.entity_path.lstrip("/"))
    return found
