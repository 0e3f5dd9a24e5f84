"""The keyboard master in a real terminal: arrow keys typed into a pty move the slave."""

from __future__ import annotations

import math
import os
import pty
import subprocess
import sys
import time

import pytest

from net import Setpoint, State, decode
from procs import ROOT, Cluster

pytestmark = pytest.mark.slow


def test_arrow_keys_push_pull_and_rotate_the_slave(tmp_path):
    cluster = Cluster(tmp_path)
    try:
        cluster.start("slave", [str(ROOT / "scenarios" / "paper.toml")])
        with cluster.bus() as bus:
            keys = cluster.keys()
            sp_inbox = bus.subscribe(keys.setpoint)
            st_inbox = bus.subscribe(keys.state)
            assert bus.wait_matching(keys.gains, timeout_s=30)  # the slave is up
            master_fd, slave_fd = pty.openpty()
            out = (tmp_path / "kb.out").open("w")
            proc = subprocess.Popen(
                [sys.executable, "-m", "cathlab", "master", "--input", "keyboard",
                 "--step-mm", "0.05", "--step-deg", "5",
                 "--connect", cluster.endpoint, "--domain", cluster.domain],
                stdin=slave_fd, stdout=out, stderr=slave_fd, cwd=ROOT, close_fds=True)
            os.close(slave_fd)
            screen = b""
            deadline = time.monotonic() + 30
            while b"q quit" not in screen and time.monotonic() < deadline:
                try:
                    screen += os.read(master_fd, 4096)
                except OSError:
                    break
            assert b"q quit" in screen, screen
            time.sleep(1.0)
            for key in [b"\x1b[A"] * 3 + [b"\x1b[B"] + [b"\x1b[C"] * 2:  # up x3, down, right x2
                os.write(master_fd, key)
                time.sleep(0.15)
            time.sleep(1.5)
            os.write(master_fd, b"q")
            assert proc.wait(timeout=20) == 0
            os.close(master_fd)
            sps = [decode(p, Setpoint) for p in sp_inbox.drain(time.monotonic())]
            states = [decode(p, State) for p in st_inbox.drain(time.monotonic())]
    finally:
        cluster.close()
    last = sps[-1]
    assert last.x == pytest.approx(0.10e-3)                 # 3 pushes, 1 pull of 0.05 mm
    assert last.theta == pytest.approx(math.radians(10.0))  # 2 rotations of 5 degrees
    assert states[-1].x == pytest.approx(0.10e-3, abs=0.05e-3)  # the carriage followed
    summary = (tmp_path / "kb.out").read_text()
    assert '"role": "master"' in summary and "final_error_mm" in summary
