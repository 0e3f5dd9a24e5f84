"""A pytest plugin that fails the run if any process the tests started is still alive at the end.

A leaked process is often no longer a descendant of pytest: the ``rerun`` wrapper's viewer
binary, killed wrapper and all, is reparented to init. So every process is marked instead: the
plugin puts ``CATHLAB_TEST_SESSION=<unique id>`` in pytest's environment at start, every child
inherits it (and keeps it when reparented), and at the end of the session any live process
carrying the mark is reported, killed, and turns the run into an error.

Loaded by ``tests/conftest.py`` (``pytest_plugins``).
"""

from __future__ import annotations

import os
import signal
import time
import uuid

import pytest

MARK = "CATHLAB_TEST_SESSION"
#: Processes that were told to stop just before the end may need a moment to go.
GRACE_S = 5.0
#: Helpers the interpreter itself owns: they end when pytest does (their pipe closes).
INTERPRETER_HELPERS = ("from multiprocessing.resource_tracker import main",
                       "from multiprocessing.forkserver import main")


def _marked(token: str) -> list:
    import psutil

    me = os.getpid()
    found = []
    for proc in psutil.process_iter(["pid", "status"]):
        if proc.pid == me or proc.info["status"] == psutil.STATUS_ZOMBIE:
            continue
        try:
            if proc.environ().get(MARK) != token:
                continue
            cmdline = " ".join(proc.cmdline())
            if proc.ppid() == me and any(h in cmdline for h in INTERPRETER_HELPERS):
                continue
            found.append(proc)
        except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
            continue
    return found


def _describe(proc) -> str:
    import psutil

    try:
        return f"pid {proc.pid} (ppid {proc.ppid()}): {' '.join(proc.cmdline())[:200]}"
    except psutil.Error:  # it may have gone meanwhile: still worth naming
        return f"pid {proc.pid}"


@pytest.fixture(scope="session", autouse=True)
def no_process_left_behind():
    """Session-wide: fail if a process started during the tests outlives them."""
    token = f"{os.getpid()}-{uuid.uuid4().hex[:12]}"
    previous = os.environ.get(MARK)
    os.environ[MARK] = token
    yield
    deadline = time.monotonic() + GRACE_S
    left = _marked(token)
    while left and time.monotonic() < deadline:
        time.sleep(0.2)
        left = _marked(token)
    if previous is None:
        os.environ.pop(MARK, None)
    else:
        os.environ[MARK] = previous
    if left:
        import psutil

        names = [_describe(p) for p in left]
        for p in left:  # leave nothing behind, even when failing
            try:
                p.send_signal(signal.SIGKILL)
            except psutil.Error:  # gone already
                pass
        pytest.fail(f"{len(left)} process(es) started by the tests were still alive at the end "
                    "(killed now):\n  " + "\n  ".join(names), pytrace=False)
