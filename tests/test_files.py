"""``tuner.files.atomic_write``: a file is replaced whole or not at all."""

from __future__ import annotations

import os

import pytest

from tuner.files import atomic_write


def test_atomic_write_replaces_the_file_whole(tmp_path):
    path = tmp_path / "out.json"
    with atomic_write(path) as fh:
        fh.write("first\n")
    assert path.read_text() == "first\n"
    assert oct(path.stat().st_mode & 0o777) == oct(0o644)  # not mkstemp's 0600
    os.chmod(path, 0o600)
    with atomic_write(path, binary=True) as fh:
        fh.write(b"second\n")
    assert path.read_bytes() == b"second\n"
    assert path.stat().st_mode & 0o777 == 0o600  # an existing file keeps its mode
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]


def test_a_failing_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "results.csv"
    path.write_text("good\n")
    with pytest.raises(RuntimeError, match="disk full"), atomic_write(path) as fh:
        fh.write("half a fi")
        raise RuntimeError("disk full")
    assert path.read_text() == "good\n"
    assert [p.name for p in tmp_path.iterdir()] == ["results.csv"]


def test_a_missing_folder_is_a_clear_error_or_made(tmp_path):
    target = tmp_path / "no" / "such" / "file.txt"
    with pytest.raises(FileNotFoundError, match=r"cannot write .*file\.txt: folder .*such does not exist"):
        with atomic_write(target) as fh:
            fh.write("x")
    with atomic_write(target, make_parents=True) as fh:
        fh.write("x")
    assert target.read_text() == "x"
