"""Recording files: the ``rerun`` CLI that matches the SDK (:func:`rerun_cli`),
:func:`verify_recording` (``rerun rrd verify``) and :func:`merge_recordings` (per-process files
of one recording -> one complete file, also from writers that were killed).
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from net.telemetry.config import TelemetryError, new_recording_id
from net.telemetry.readback import open_reader, read_recording_ids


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
        reader = open_reader(p)
        for store in reader.recordings():
            streams.append(reader.stream(store=store))
    LazyChunkStream.merge(*streams).write_rrd(out, application_id=app, recording_id=rid)
    return out
