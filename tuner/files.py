"""Files that a crash cannot corrupt: policies, checkpoints and gains files (and, for the
layers above the tuner, results).

``atomic_write(path)`` yields a file object on a temporary file in the target's folder; when
the ``with`` block ends normally the data are flushed and fsynced, the temporary is
``os.replace``-d over the target and the folder is fsynced (best effort), so a reader sees the
old file or the new one, never half of one. On any exception the temporary is removed and the
old file is left as it was. A new file gets mode 0644 (``mkstemp`` would make it 0600); an
existing one keeps its mode.

Example:
    >>> import pathlib, tempfile
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "gains.json"
    >>> with atomic_write(p) as fh:
    ...     _ = fh.write('{"kp": 1.0}')
    >>> p.read_text()
    '{"kp": 1.0}'
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any


@contextmanager
def atomic_write(path: str | os.PathLike[str], *, binary: bool = False,
                 make_parents: bool = False, newline: str | None = None) -> Iterator[IO[Any]]:
    """Write ``path`` atomically (see the module docstring); ``binary`` for bytes,
    ``make_parents`` to create missing folders (else ``FileNotFoundError`` naming the folder)."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if make_parents:
        folder.mkdir(parents=True, exist_ok=True)
    elif not folder.is_dir():
        raise FileNotFoundError(f"cannot write {path}: folder {folder} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    try:
        os.fchmod(fd, path.stat().st_mode & 0o777 if path.exists() else 0o644)
        mode = "wb" if binary else "w"
        with os.fdopen(fd, mode, **({} if binary else {"newline": newline})) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    try:  # make the rename itself durable (best effort: not every filesystem allows it)
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass
