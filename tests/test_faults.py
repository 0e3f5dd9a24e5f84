"""The fault-injection suite (real processes): every case must keep the catheter safe.

`make reliability` runs it and writes RELIABILITY.md from the figures (see tests/faults.py).
"""

from __future__ import annotations

import math
import os
import time

import msgpack
import numpy as np
import pytest
from faults import FaultRun

from net import Gains, Setpoint

pytestmark = pytest.mark.slow

WATCHDOG_S = 0.5
LEASE_S = 1.0


def _common_checks(row: dict) -> None:
    assert row["slave alive"], row           # no crash
    assert row["finite"], row                # no NaN reached the wire (or an actuator)
    assert row["within limits"], row         # position within the soft limit
    assert row["stale applied"] == 0, row    # no stale setpoint applied


@pytest.fixture
def run(tmp_path):
    runs = []

    def make(**kw):
        r = FaultRun(tmp_path, **kw)
        runs.append(r)
        r.wait_running()
        return r

    yield make
    for r in runs:
        r.cluster.close()


def test_kill_master(run):
    r = run()
    r.kill("master")
    time.sleep(3.0)  # hold, then a controlled stop
    r.restart("master")
    row = r.finish("kill -9 master")
    _common_checks(row)
    assert "hold" in row["slave did"] and "stopped" in row["slave did"]
    assert row["detect (s)"] <= WATCHDOG_S + 0.1       # within the watchdog time
    assert math.isfinite(row["recover (s)"])            # the restarted master is picked up


def test_pause_master(run):
    r = run()
    r.pause("master", 1.5)
    row = r.finish("SIGSTOP/SIGCONT master")
    _common_checks(row)
    assert "hold" in row["slave did"] and row["detect (s)"] <= WATCHDOG_S + 0.1
    assert math.isfinite(row["recover (s)"])


def test_kill_tuner(run):
    r = run()
    r.kill("tuner")
    time.sleep(3.0)
    r.restart("tuner")
    row = r.finish("kill -9 tuner")
    _common_checks(row)
    # the loop never stops for a tuner (a brief hold would only come from a master starved of
    # CPU on a loaded machine, and is not what this case tests)
    assert "stopped" not in row["slave did"]
    assert row["detect (s)"] <= 2 * LEASE_S + 0.2        # liveliness: within two leases
    assert any("tuner back" in e for e in row["events"])


def test_pause_tuner(run):
    r = run()
    r.pause("tuner", 4.0)
    row = r.finish("SIGSTOP/SIGCONT tuner")
    _common_checks(row)
    assert "stopped" not in row["slave did"]
    assert row["detect (s)"] <= 3.0 + 0.3                 # silent tuner: lease or timeout


def test_kill_slave(run):
    r = run()
    r.kill("slave")
    time.sleep(2.0)
    r.restart("slave")
    row = r.finish("kill -9 slave")
    assert row["finite"] and row["within limits"]
    assert row["detect (s)"] <= 2 * LEASE_S + 0.2         # its liveliness token disappears
    assert math.isfinite(row["recover (s)"])             # the new slave is driven again
    assert r.slave.result()["gains_applied"] >= 1        # and the tuner's gains reach it


def test_pause_slave(run):
    r = run()
    r.pause("slave", 1.0)
    row = r.finish("SIGSTOP/SIGCONT slave")
    _common_checks(row)
    assert math.isfinite(row["recover (s)"])


def test_kill_router(run):
    r = run()
    r.kill("router")
    time.sleep(2.5)
    r.restart("router")
    row = r.finish("kill -9 router", settle_s=8.0)
    _common_checks(row)
    assert "hold" in row["slave did"] and row["detect (s)"] <= WATCHDOG_S + 0.1
    assert math.isfinite(row["recover (s)"])              # everyone reconnects to the new router


def test_pause_router(run):
    r = run()
    r.pause("router", 2.0)
    row = r.finish("SIGSTOP/SIGCONT router", settle_s=6.0)
    _common_checks(row)
    assert "hold" in row["slave did"]
    assert math.isfinite(row["recover (s)"])


def test_link_outage_2s(run):
    # master->slave drops everything from 8 s to 10 s after the run's start
    r = run(outage=(8.0, 10.0))
    while time.monotonic() < r.t0 + 8.0:
        time.sleep(0.01)
    r.mark_fault()
    time.sleep(2.0)
    r.t_recover_from = time.monotonic()
    row = r.finish("2 s link outage", settle_s=4.0)
    _common_checks(row)
    assert "hold" in row["slave did"]
    assert math.isfinite(row["recover (s)"])


def test_bursty_loss_30pct(run):
    ge = ["--set", "network.master_to_slave.ge_p_good_to_bad=0.1",
          "--set", "network.master_to_slave.ge_p_bad_to_good=0.2333",
          "--set", "network.master_to_slave.ge_loss_bad=1.0"]
    r = run(slave_args=ge)
    r.mark_fault()
    row = r.finish("30 % loss in bursts", settle_s=4.0)
    _common_checks(row)
    assert row["max excursion (mm)"] < 0.05


def test_delay_500ms_jitter_100ms(run):
    r = run(slave_args=["--delay-ms", "500", "--jitter-ms", "100"])
    r.mark_fault()
    row = r.finish("500 ms delay, 100 ms jitter", settle_s=4.0)
    _common_checks(row)
    assert row["slave did"] == "running"  # late but fresh enough: the watchdog stays quiet


def test_flood_10x(run):
    r = run()
    r.mark_fault()
    with r.cluster.bus() as bus:
        keys = r.cluster.keys()
        t_end = time.monotonic() + 3.0
        seq = 10**9
        while time.monotonic() < t_end:  # 1 kHz setpoints + 10 Hz gains: 10x the normal rates
            seq += 1
            bus.publish(keys.setpoint, Setpoint(x=0.5e-3, theta=0.0, seq=seq, sender="flood",
                                                t=time.monotonic()).encode())
            if seq % 100 == 0:
                bus.publish(keys.gains, Gains(axial=[1.2, 1.0, 0.01], source="flood", seq=seq,
                                              sender="flood", t=time.monotonic()).encode())
            time.sleep(0.001)
    row = r.finish("flood at 10x rate", settle_s=2.0)
    _common_checks(row)
    assert row["max excursion (mm)"] < 0.05


def test_garbage_on_every_key(run):
    r = run()
    r.mark_fault()
    rng = np.random.default_rng(0)
    with r.cluster.bus() as bus:
        keys = r.cluster.keys()
        targets = [keys.setpoint, keys.gains, keys.command("master"), keys.command("tuner"),
                   keys.status("master"), keys.state]
        for i in range(3000):
            payload = (bytes(rng.integers(0, 256, rng.integers(0, 80), dtype=np.uint8))
                       if i % 2 else msgpack.packb({"v": 1, "type": "setpoint", "seq": i,
                                                    "sender": "g", "t": 0.0, "x": float("nan"),
                                                    "theta": 0.0}))
            bus.publish(targets[i % len(targets)], payload)
            if i % 50 == 0:
                time.sleep(0.001)
    row = r.finish("garbage on every key", settle_s=2.0)
    assert row["slave alive"] and row["within limits"] and row["stale applied"] == 0
    assert row["slave did"] == "running"
    assert r.slave.result()["rejects"] >= 1000


@pytest.fixture(autouse=True, scope="module")
def _report():
    yield
    out = os.environ.get("CATHLAB_RELIABILITY_REPORT")
    if out:
        from faults import REPORT, write_report

        write_report(__import__("pathlib").Path(out), REPORT)
