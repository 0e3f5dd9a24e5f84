"""The web viewer as a user meets it: `cathlab view --web` and `cathlab demo --web` print a URL,
Debian's headless Chromium opens it, and the viewer shows the recording's entities with no
console error of its own (its internet fetches, refused here, are filtered).

Screenshots go to $CATHLAB_ARTEFACTS (default build/artefacts/) as test artefacts.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from browser import chromium_or_skip, viewer_page
from net.telemetry import read_entity_paths
from procs import ROOT

pytestmark = pytest.mark.slow
ARTEFACTS = Path(os.environ.get("CATHLAB_ARTEFACTS", ROOT / "build" / "artefacts"))
URL_RE = re.compile(r"(http://127\.0\.0\.1:(\d+)/\?url=rerun%2Bhttp%3A%2F%2F127\.0\.0\.1%3A(\d+)"
                    r"%2Fproxy)")


def _cathlab(args: list[str], out: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "cathlab", *args], cwd=ROOT,
                            stdout=out.open("w"), stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, env={**os.environ, "PYTHONUNBUFFERED": "1"})


def _wait_for(out: Path, pattern: re.Pattern | str, proc: subprocess.Popen, timeout_s: float):
    pat = re.compile(pattern) if isinstance(pattern, str) else pattern
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = pat.search(out.read_text())
        if m:
            return m
        assert proc.poll() is None, f"exited {proc.returncode}:\n{out.read_text()[-3000:]}"
        time.sleep(0.1)
    raise AssertionError(f"no {pat.pattern!r} in {timeout_s} s:\n{out.read_text()[-3000:]}")


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _rerun_listens_on_loopback_only(web_port: int) -> None:
    owners = [c for c in psutil.net_connections("inet") if c.status == psutil.CONN_LISTEN
              and c.laddr.port == web_port]
    assert owners, f"nothing listens on {web_port}"
    assert {c.laddr.ip for c in owners} == {"127.0.0.1"}, owners


def _stop(proc: subprocess.Popen, out: Path, ports: tuple[int, ...]) -> None:
    """Ctrl-C, as a user would: cathlab exits 0 and takes its viewer (both ports) with it."""
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=30) == 0, out.read_text()[-3000:]
    deadline = time.monotonic() + 5
    while any(_listening(p) for p in ports) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_listening(p) for p in ports), "the viewer outlived cathlab"


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "run.rrd"
    r = subprocess.run([sys.executable, "-m", "cathlab", "run", "paper", "--set",
                        "setpoints.count=8", "--record", str(path)], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return path


def test_view_web_shows_every_entity_of_the_file_in_chromium(recording, tmp_path):
    chromium_or_skip()
    t0 = time.monotonic()
    out = tmp_path / "view.out"
    proc = _cathlab(["view", str(recording), "--web", "--web-port", "0", "--grpc-port", "0"], out)
    ports: tuple[int, ...] = ()
    try:
        m = _wait_for(out, URL_RE, proc, 30)
        url, ports = m[1], (int(m[2]), int(m[3]))
        _rerun_listens_on_loopback_only(ports[0])
        expected = read_entity_paths(recording, static=True)
        with viewer_page(url) as page:
            started = page.wait_started()
            seen = page.wait_entities(expected, tmp_path)
            assert seen == expected, (f"missing {sorted(expected - seen)}, "
                                      f"extra {sorted(seen - expected)}")
            time.sleep(2.0)  # let the plots draw what arrived
            shot = page.screenshot(ARTEFACTS / "web_viewer_view.png")
            assert not page.console.unexpected(), page.console.unexpected()
    finally:
        _stop(proc, out, ports)
    assert shot.stat().st_size > 20_000
    print(f"\nview --web in chromium: app started in {started:.1f} s, whole test "
          f"{time.monotonic() - t0:.1f} s; screenshot {shot}")


def test_demo_web_streams_the_live_run_to_chromium(tmp_path):
    chromium_or_skip()
    t0 = time.monotonic()
    out, rec = tmp_path / "demo.out", tmp_path / "demo.rrd"
    proc = _cathlab(["demo", "--web", "--web-port", "0", "--grpc-port", "0", "--duration", "8",
                     "--tuner", "drl", "--policy", "policies/paper-drl.pt",
                     "--record", str(rec)], out)
    ports: tuple[int, ...] = ()
    try:
        m = _wait_for(out, URL_RE, proc, 30)
        url, ports = m[1], (int(m[2]), int(m[3]))
        _rerun_listens_on_loopback_only(ports[0])
        with viewer_page(url) as page:
            started = page.wait_started()  # while the demo runs: data streams in live
            _wait_for(out, r"recording: ", proc, 120)  # the run is over, the file merged
            expected = read_entity_paths(rec, static=True)
            assert {"slave/error", "gains/kp", "master/setpoint"} <= expected
            seen = page.wait_entities(expected, tmp_path)
            assert seen == expected, (f"missing {sorted(expected - seen)}, "
                                      f"extra {sorted(seen - expected)}; the demo printed:\n"
                                      + out.read_text()[-3000:])
            time.sleep(2.0)
            shot = page.screenshot(ARTEFACTS / "web_viewer_demo.png")
            assert not page.console.unexpected(), page.console.unexpected()
        assert "keeps serving" in out.read_text() or "Ctrl-C stops" in out.read_text()
    finally:
        _stop(proc, out, ports)
    print(f"\ndemo --web in chromium: app started in {started:.1f} s, whole test "
          f"{time.monotonic() - t0:.1f} s; screenshot {shot}")
