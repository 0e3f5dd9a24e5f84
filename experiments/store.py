"""A resumable CSV of results: one row per finished run, durable as soon as it is appended.

A run that was interrupted and started again skips the rows already written (their keys are
in :attr:`CsvStore.done`), drops a half-written last line, and at :meth:`CsvStore.finish`
rewrites the file sorted by key, so an interrupted run, resumed, ends with the same file as an
uninterrupted one (for deterministic runs).

Example:
    >>> import pathlib, tempfile
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "r.csv"
    >>> st = CsvStore(path, ("cond", "seed", "err"), key=("cond", "seed"))
    >>> st.append({"cond": "b", "seed": 1, "err": 0.5}); st.append({"cond": "a", "seed": 0, "err": 0.25})
    >>> st.finish()
    >>> path.read_text().splitlines()
    ['cond,seed,err', 'a,0,0.25', 'b,1,0.5']
    >>> sorted(CsvStore(path, ("cond", "seed", "err"), key=("cond", "seed")).done)
    [('a', '0'), ('b', '1')]
"""

from __future__ import annotations

import csv
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from tuner.files import atomic_write


def fmt_field(v: Any) -> str:
    """A CSV field: floats in their shortest round-trip form, bools as 0/1."""
    if isinstance(v, bool):
        return str(int(v))
    if isinstance(v, float):
        return repr(v)
    return "" if v is None else str(v)


class CsvStore:
    """Rows of ``fields`` keyed by ``key`` in the CSV at ``path`` (see the module docstring)."""

    def __init__(self, path: Path, fields: Sequence[str], *, key: Sequence[str],
                 resume: bool = True) -> None:
        self.path = Path(path)
        self.fields = tuple(fields)
        self.key = tuple(key)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        rows = self.read() if resume else []
        self.done: dict[tuple[str, ...], dict[str, str]] = {self._key(r): r for r in rows}
        self._rewrite(list(self.done.values()))
        self._fh = self.path.open("a", newline="")
        self._w = csv.DictWriter(self._fh, fieldnames=list(self.fields), lineterminator="\n")

    def _key(self, row: dict[str, Any]) -> tuple[str, ...]:
        return tuple(fmt_field(row[k]) if not isinstance(row[k], str) else row[k]
                     for k in self.key)

    def read(self) -> list[dict[str, str]]:
        """The complete rows of the file (a row with a missing field is a half-written one)."""
        if not self.path.is_file():
            return []
        with self.path.open(newline="") as fh:
            reader = csv.reader(fh)
            if next(reader, None) != list(self.fields):
                return []
            return [dict(zip(self.fields, rec, strict=True)) for rec in reader
                    if len(rec) == len(self.fields) and all(rec[i] != "" for i in range(len(self.key)))]

    def _rewrite(self, rows: Iterable[dict[str, Any]]) -> None:
        ordered = sorted(({k: fmt_field(r[k]) if not isinstance(r[k], str) else r[k]
                           for k in self.fields} for r in rows), key=self._sort)
        with atomic_write(self.path, make_parents=True, newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(self.fields), lineterminator="\n")
            w.writeheader()
            w.writerows(ordered)

    def _sort(self, row: dict[str, str]) -> tuple:
        def part(v: str) -> tuple:
            try:
                return (0, float(v), v)
            except ValueError:
                return (1, 0.0, v)
        return tuple(part(row[k]) for k in self.key)

    def append(self, row: dict[str, Any]) -> None:
        """Add one finished run's row, flushed and fsynced."""
        self._w.writerow({k: fmt_field(row[k]) for k in self.fields})
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self.done[self._key(row)] = {k: fmt_field(row[k]) for k in self.fields}

    def finish(self) -> None:
        """Close the file and rewrite it sorted by key."""
        self._fh.close()
        self._rewrite(self.read())
