"""Real-time pacing and the multi-process demo end to end."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import psutil
import pytest

from cathlab.realtime import Pacer
from procs import ROOT


def _virtual_pacer(period: float = 0.001) -> tuple[Pacer, list[float]]:
    """A pacer on a virtual clock (``clock[0]``, s) whose sleep advances that clock."""
    clock = [0.0]

    def sleep(dt):
        clock[0] += dt

    return Pacer(period, clock=lambda: clock[0], sleep=sleep), clock


def test_pacer_uses_absolute_deadlines_without_drift():
    p, clock = _virtual_pacer()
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
    p, clock = _virtual_pacer()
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


def test_pacer_memory_does_not_grow_with_ticks():
    """A slave runs for hours at 1 kHz: its pacer's statistics must be bounded in memory (a
    list of every tick's lateness grew ~32 bytes per tick, ~115 MB an hour)."""
    import tracemalloc

    p, clock = _virtual_pacer()
    rng = np.random.default_rng(0)
    late = rng.exponential(50e-6, 300_000)

    def run(n, k0):
        for k in range(k0, k0 + n):
            p.wait()
            clock[0] += late[k]  # lateness of the next wake-up: the tick overruns its sleep
            p.done()

    run(1000, 0)
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    run(200_000, 1000)
    grown = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    assert grown < 100_000, f"the pacer grew {grown} bytes over 200,000 ticks"


def test_pacer_lateness_percentiles_match_the_samples():
    p, clock = _virtual_pacer()
    rng = np.random.default_rng(1)
    work = rng.uniform(0.0, 0.0008, 20_000)
    work[::500] = 0.003  # a few overruns: the next wake-ups are late
    lateness = []
    for w in work:
        due = p.t0 + p.ticks * p.period
        lateness.append(max(p.wait() - due, 0.0))
        clock[0] += w
        p.done()
    st = p.stats()
    lat_us = np.array(lateness) * 1e6
    # 1 us resolution (the histogram's bins), exact maximum
    assert st["lateness_us_p50"] == pytest.approx(np.percentile(lat_us, 50), abs=1.0)
    assert st["lateness_us_p99"] == pytest.approx(np.percentile(lat_us, 99), abs=1.0)
    assert st["lateness_us_max"] == pytest.approx(lat_us.max(), abs=1e-6)
    assert st["lateness_us_max"] > 1000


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


@pytest.mark.slow
def test_the_demo_starts_the_master_only_once_a_slow_tuner_is_up(tmp_path, monkeypatch):
    """A tuner that takes 6 s to start (a policy's torch import on a loaded host is seconds)
    still tunes through the whole 4 s run: the master's run begins when the tuner is up.
    Before the launcher waited, this tuner came up after the master had finished (0 decisions)."""
    from cathlab.demo import run_demo
    from cathlab.scenario import resolve_scenario

    site = tmp_path / "site"
    site.mkdir()  # sitecustomize runs in every child interpreter; it slows down the tuner only
    (site / "sitecustomize.py").write_text(
        "import sys, time\nif sys.argv[1:2] == ['tuner']:\n    time.sleep(6.0)\n")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(
        p for p in (str(site), os.environ.get("PYTHONPATH")) if p))
    t0 = time.monotonic()
    res = run_demo(str(resolve_scenario("paper")), overrides=[], net_args=[], tuner=None,
                   duration=4.0, workdir=tmp_path / "demo", live=False)
    tuner, master = res["tuner"], res["master"]
    assert tuner is not None and master is not None, res
    assert time.monotonic() - t0 > 6.0 + 4.0  # the slow start did happen, then the whole run
    assert tuner["decisions"] >= 3, tuner  # one per 1 s tuning period of the 4 s run
    assert "final_error_mm" in master, master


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
