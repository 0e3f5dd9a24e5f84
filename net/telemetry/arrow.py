"""Arrow conversion, both ways: buffered samples -> rerun columns and record batches (what
:class:`~net.telemetry.stream.Telemetry` sends), and rerun's stored columns -> numpy (what the
read-back functions return).

``pyarrow`` and ``rerun`` are imported inside the functions (or passed in as ``rr``), so importing
this module stays cheap and a disabled telemetry never loads them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from net.telemetry.entities import TIMELINE


def ns(times: Sequence[float]) -> np.ndarray:
    """Seconds -> int64 nanoseconds, rounded (rerun's own float path truncates).

    Example:
        >>> ns([0.3, 1e-9]).astype(np.int64).tolist()
        [300000000, 1]
    """
    return np.rint(np.asarray(times, dtype=np.float64) * 1e9).astype(np.int64).view("timedelta64[ns]")


def transform_columns(rr: Any, buf: tuple[list[Any], ...]) -> Any:
    """The Transform3D columns of a transform buffer ``(times, positions, quaternions xyzw)``."""
    n = len(buf[0])
    return rr.Transform3D.columns(translation=np.asarray(buf[1], dtype=np.float32).reshape(n, 3),
                                  quaternion=np.asarray(buf[2], dtype=np.float32).reshape(n, 4))


def send_columns(rr: Any, rec: Any, kind: str, path: str, buf: tuple[list[Any], ...]) -> None:
    """One ``rec.send_columns`` of one entity's buffer on :data:`TIMELINE` (``kind``:
    ``"scalar"``, buffer ``(times, values)``, or ``"transform"``)."""
    index = [rr.TimeColumn(TIMELINE, duration=ns(buf[0]))]
    if kind == "scalar":
        cols = rr.Scalars.columns(scalars=np.asarray(buf[1], dtype=np.float64))
    else:
        cols = transform_columns(rr, buf)
    rec.send_columns(path, indexes=index, columns=cols)


class RecordBatchEncoder:
    """Builds one Arrow record batch from several series of one kind whose times are equal,
    one column per entity (Rerun's column metadata names the entity and component): Rerun
    splits it into per-entity chunks in one native call. Caches the fields and the schema of
    each group of entities, so a steady stream builds them once.
    """

    def __init__(self) -> None:
        self._fields: dict[tuple[str | None, str | None], Any] = {}
        self._schemas: dict[tuple[str, ...], Any] = {}

    def encode(self, rr: Any, kind: str, items: list[tuple[str, Any]]) -> Any:
        """The record batch of ``items`` (``[(entity path, buffer), ...]``, equal times)."""
        import pyarrow as pa

        ts = items[0][1][0]
        n = len(ts)
        arrays = [pa.array(ns(ts), pa.duration("ns"))]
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
                for col in transform_columns(rr, buf):
                    array = col.as_arrow_array()
                    arrays.append(array)
                    if fields is not None:
                        fields.append(self._field(path, col.component_descriptor(), array.type))
        if schema is None:
            schema = self._schemas[key] = pa.schema(fields)
        return pa.RecordBatch.from_arrays(arrays, schema=schema)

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


def times(rb: Any) -> np.ndarray:
    """The :data:`TIMELINE` column of a stored record batch, in seconds."""
    return rb.column(TIMELINE).to_numpy(zero_copy_only=False).astype("timedelta64[ns]").astype(
        np.int64) / 1e9


def first_per_row(col: Any, width: int | None = None) -> np.ndarray:
    """A list<...> column with (normally) one element per row -> one value per row (a row of
    ``width`` floats for a fixed-size list such as a translation); an empty row gives NaN
    (None for non-float values)."""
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
