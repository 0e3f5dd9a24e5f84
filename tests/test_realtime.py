"""Real-time pacing and the multi-process demo end to end."""

from __future__ import annotations

import subprocess
import sys
import time

import psutil
import pytest

from cathlab.realtime import Pacer
from procs import ROOT


def test_pacer_uses_absolute_deadlines_without_drift():
    clock = [0.0]

    def sleep(dt):
        clock[0] += dt

    p = Pacer(0.001, clock=lambda: clock[0], sleep=sleep)
    wakes = []
    for k in range(1000):
        wakes.append(p.wait())
        # a tick takes 0.4 ms; every tenth takes 1.9 ms: it misses, and so does the next one,
        # which starts 0.9 ms late; the one after that is back on time
        clock[0] += 0.0019 if k % 10 == 0 else 0.0004
        p.done()
    assert p.misses == 200
    assert p.stats()["miss_rate"] == pytest.approx(0.2)
    # deadlines stay on the grid t0 + k * period: the overruns cost misses, never drift
    assert wakes[-1] == pytest.approx(0.999)
    assert all(w == pytest.approx(k * 1e-3) for k, w in enumerate(wakes) if k % 10 not in (1, 2))


def test_pacer_counts_consecutive_misses_as_one_burst():
    clock = [0.0]

    def sleep(dt):
        clock[0] += dt

    p = Pacer(0.001, clock=lambda: clock[0], sleep=sleep)
    for k in range(1000):
        p.wait()
        # one 50 ms stall at tick 100 (the loop was off the CPU), one slow tick at tick 500
        clock[0] += 0.050 if k == 100 else (0.0015 if k == 500 else 0.0004)
        p.done()
    st = p.stats()
    # the stall: its own tick and every tick until the loop has caught up (49 ms behind,
    # 0.6 ms gained per 0.4 ms tick: 81 more) are late, one burst; the slow tick: another
    assert st["miss_bursts"] == 2 and st["miss_burst_max"] == 82, st
    assert p.misses == 83
    p.reset_stats()
    assert p.stats()["miss_bursts"] == p.stats()["miss_burst_max"] == 0


def test_pacer_rejects_bad_period():
    with pytest.raises(ValueError, match="period"):
        Pacer(0.0)


@pytest.mark.slow
def test_demo_runs_end_to_end_and_leaves_no_process_behind():
    proc = subprocess.Popen([sys.executable, "-m", "cathlab", "demo", "--duration", "4"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr[-3000:]
    assert "final error (mm)" in stdout and "link: setpoint latency p50" in stdout
    assert "processes over Zenoh" in stdout
    time.sleep(0.5)
    # the demo's children all carry its key domain, demo<launcher pid>, on their command line
    domain = f"demo{proc.pid}"
    left = [p for p in psutil.process_iter(["pid", "cmdline"])
            if domain in (p.info["cmdline"] or [])]
    assert not left, left


def test_realtime_scheduling_is_requested_and_reported():
    """SCHED_FIFO on the calling thread when permitted (root or RLIMIT_RTPRIO), else normal
    scheduling with a reason; either way a description the slave reports in its summary."""
    import os
    import threading

    from cathlab.realtime import configure_realtime

    out = {}

    def in_thread():  # a throwaway thread, so the test runner keeps its own policy
        out["desc"] = configure_realtime(10)
        out["policy"] = os.sched_getscheduler(0)

    t = threading.Thread(target=in_thread)
    t.start()
    t.join()
    if out["desc"].startswith("SCHED_FIFO"):
        assert out["desc"] == "SCHED_FIFO 10"
        assert out["policy"] & ~getattr(os, "SCHED_RESET_ON_FORK", 0) == os.SCHED_FIFO
    else:
        assert out["desc"].startswith("SCHED_OTHER (") and out["policy"] == os.SCHED_OTHER
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # this thread untouched
    assert configure_realtime(0) == "SCHED_OTHER (not requested)"


@pytest.mark.parametrize("bad", [-1, 100, 2.5, "50", True])
def test_realtime_priority_out_of_range_is_refused(bad):
    from cathlab.realtime import configure_realtime

    with pytest.raises(ValueError, match=r"priority = .*expected an integer in \[0, 99\]"):
        configure_realtime(bad)


def test_slave_cli_refuses_a_bad_rt_priority():
    proc = subprocess.run([sys.executable, "-m", "cathlab", "slave", "--rt-priority", "120",
                           "--duration", "1"], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert proc.returncode == 2
    assert "argument --rt-priority: '120': expected an integer in [0, 99]" in proc.stderr
