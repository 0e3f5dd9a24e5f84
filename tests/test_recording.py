"""Rerun recordings of real multi-process runs: every entity, consistent data, valid files."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from net import telemetry as tm
from net.telemetry import (
    merge_recordings,
    new_recording_id,
    read_scalars,
    read_transforms,
    role_path,
    verify_recording,
)
from procs import ROOT, Cluster

pytestmark = pytest.mark.slow
PAPER = str(ROOT / "scenarios" / "paper.toml")


def test_demo_recording_has_every_entity_and_consistent_data(tmp_path):
    rec = tmp_path / "demo.rrd"
    duration = 5.0
    out = subprocess.run([sys.executable, "-m", "cathlab", "demo", "--duration", str(duration),
                          "--record", str(rec), "--delay-ms", "100", "--jitter-ms", "10"],
                         capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    assert f"cathlab view {rec}" in out.stdout
    verify_recording(rec)  # raises on failure
    data = read_scalars(rec)
    expected_hz = {  # entity -> samples per second
        tm.MASTER_SETPOINT: 100, tm.SLAVE_SETPOINT_RECEIVED: 100, tm.SLAVE_ACTUAL_CARRIAGE: 100,
        tm.SLAVE_ERROR: 100, tm.SLAVE_CONTROL: 100, tm.GAINS_KP: 100, tm.GAINS_KI: 100,
        tm.GAINS_KD: 100, tm.LINK_LATENCY_MS: 100, tm.LINK_LOSS: 100, tm.LINK_STALE_DROPS: 100,
        tm.TUNER_REWARD: 1, tm.SLAVE_DEADLINE_MISSES: 1,
    }
    # The slave and the tuner log from their own start, before the master's (the demo starts
    # it once they are up), and a little after its end; so count within the master's run.
    t_run = data[tm.MASTER_SETPOINT][0]
    for entity, hz in expected_hz.items():
        assert entity in data, f"{entity} missing; have {sorted(data)}"
        t = data[entity][0]
        n = int(np.count_nonzero((t >= t_run[0]) & (t <= t_run[-1])))
        assert hz * duration * 0.9 - 3 <= n <= hz * (duration + 0.5) + 3, (entity, n)
    t_sp, sp = data[tm.SLAVE_SETPOINT_RECEIVED]
    t_x, x = data[tm.SLAVE_ACTUAL_CARRIAGE]
    t_e, e = data[tm.SLAVE_ERROR]
    assert np.array_equal(t_sp, t_x) and np.array_equal(t_x, t_e)
    assert np.allclose(sp - x, e, atol=1e-12)
    assert np.abs(e).max() > 0.01  # the setpoint jumps of the paper protocol are in there
    poses = read_transforms(rec)
    assert {tm.WORLD_CARRIAGE, tm.WORLD_CATHETER} <= set(poses)
    assert 30 * duration * 0.8 <= len(poses[tm.WORLD_CARRIAGE][0])
    # the master's setpoint and the slave's received setpoint share the timeline: the slave's
    # is the master's delayed by ~100 ms
    t_m, m = data[tm.MASTER_SETPOINT]
    master_changes = t_m[1:][np.abs(np.diff(m)) > 1e-9]
    slave_changes = t_sp[1:][np.abs(np.diff(sp)) > 1e-9]
    lags = [slave_changes[slave_changes > tc][0] - tc for tc in master_changes
            if (slave_changes > tc).any()]
    assert len(lags) >= 3
    assert 0.08 <= float(np.median(lags)) <= 0.13


@pytest.mark.parametrize("sig", [None, signal.SIGINT, signal.SIGTERM])
def test_recordings_verify_after_normal_end_sigint_and_sigterm(tmp_path, sig):
    cluster = Cluster(tmp_path)
    rec = tmp_path / "run.rrd"
    rid = new_recording_id()
    args = ["--record", str(rec), "--recording-id", rid, "--time-origin", repr(time.monotonic())]
    try:
        slave = cluster.start("slave", [PAPER, *args] + (["--duration", "3"] if sig is None else []))
        master = cluster.start("master", [PAPER, "--duration", "2.5", *args])
        if sig is None:
            assert slave.wait(60) == 0 and master.wait(60) == 0
        else:
            time.sleep(4.0)
            assert slave.stop(sig) == 0
            master.stop(sig)
    finally:
        cluster.close()
    parts = [role_path(rec, r) for r in ("slave", "master")]
    for p in parts:  # a process's file has no footer unless --record-footer (memory stays flat)
        verify_recording(p, check_footers=False)  # raises on failure
    merge_recordings(parts, rec)
    verify_recording(rec)  # raises on failure
    data = read_scalars(rec)
    assert tm.SLAVE_ERROR in data and tm.MASTER_SETPOINT in data
