"""The researcher's tools that need no running deployment: `cathlab info`, `view`'s checks,
one-line errors for the flags checked at the edge, did-you-mean, --version, shell completion,
stopping a viewer with its child, and the no-process-left-behind check itself."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import psutil
import pytest

from cathlab.introspect import rate_of, resolve_key
from cathlab.viewer import start_group, stop_group
from net.telemetry import read_entity_paths, read_scalars
from procs import ROOT, free_port


def cathlab(*args: str, env: dict | None = None, timeout: float = 120):
    return subprocess.run([sys.executable, "-m", "cathlab", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout, env={**os.environ, **(env or {})})


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "run.rrd"
    r = cathlab("run", "paper", "--set", "setpoints.count=4", "--record", str(path))
    assert r.returncode == 0, r.stderr
    return path


# -- cathlab info ------------------------------------------------------------------------------
def test_info_reports_entities_rows_processes_duration_and_verdict(recording):
    r = cathlab("info", str(recording), "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    scalars = read_scalars(recording)
    rows = {e["path"]: e["rows"] for e in info["entities"]}
    assert set(rows) == read_entity_paths(recording, static=True)
    for entity, (t, _v) in scalars.items():
        assert rows[entity] == len(t), entity
    t_err = scalars["slave/error"][0]
    assert info["duration_s"] >= t_err[-1] - t_err[0] > 0
    assert list(info["processes"]) == ["lockstep"] and info["processes"]["lockstep"]["pid"] > 0
    assert info["complete"] and info["verdict"].startswith("ok")
    assert info["application_id"] == "cathlab"
    table = cathlab("info", str(recording))
    assert table.returncode == 0 and "slave/error" in table.stdout and "Scalars" in table.stdout
    assert "processes    lockstep (pid" in table.stdout


KILLED_WRITER = """
import os, sys, time
from net.telemetry import Telemetry, TelemetryConfig
tel = Telemetry(TelemetryConfig(recording_id="killed", record_path=sys.argv[1]), role="slave")
for k in range(300):
    tel.scalar("slave/error", k * 1e-3, float(k))
tel.flush()
print("ready", flush=True)
time.sleep(60)
"""


def test_info_of_a_killed_writers_file_says_incomplete(tmp_path):
    path = tmp_path / "killed.rrd"
    proc = subprocess.Popen([sys.executable, "-c", KILLED_WRITER, str(path)], cwd=ROOT,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    time.sleep(1.0)  # the SDK's batcher writes what was sent
    proc.kill()
    proc.wait(timeout=10)
    r = cathlab("info", str(path), "--strict")
    assert r.returncode == 1, r.stderr
    assert "readable but incomplete: no footer" in r.stdout and "slave" in r.stdout


# -- one-line errors at the edge: tests/test_bad_input.py (the table of bad inputs) ------------


def test_version_and_tune_out_says_how_to_use_the_file(tmp_path):
    from cathlab import __version__

    r = cathlab("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"cathlab {__version__}"
    out = tmp_path / "zn.json"
    r = cathlab("tune", "paper", "--tuner", "fixed", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert f"--gains {out}" in r.stdout and "uses it" not in r.stdout


# -- shell completion ----------------------------------------------------------------------------
@pytest.mark.parametrize(("line", "expected"), [
    ("cathlab ru", {"run"}),
    ("cathlab run pap", {"paper"}),
    ("cathlab demo --del", {"--delay-ms"}),
    ("cathlab echo sta", {"state", "status"}),
])
def test_argcomplete_completes_commands_scenarios_flags_and_keys(line, expected, tmp_path):
    out = tmp_path / "completions"
    env = {"_ARGCOMPLETE": "1", "COMP_LINE": line, "COMP_POINT": str(len(line)),
           "_ARGCOMPLETE_STDOUT_FILENAME": str(out)}
    r = subprocess.run([sys.executable, "-m", "cathlab"], cwd=ROOT, env={**os.environ, **env},
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert {w.strip() for w in out.read_text().split("\013")} == expected


# -- viewers stop whole ------------------------------------------------------------------------
def test_stop_group_stops_the_rerun_wrapper_and_its_viewer_binary():
    """The `rerun` console script is Python that runs the viewer binary as a child: signalling
    the wrapper alone would leave the binary running, reparented to init."""
    wrapper = Path(sys.executable).with_name("rerun")
    web, grpc = free_port(), free_port()
    proc = start_group([str(wrapper), "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc),
                        "--web-viewer-port", str(web)], stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 20
        children: list[psutil.Process] = []
        while not children and time.monotonic() < deadline:
            children = psutil.Process(proc.pid).children(recursive=True)
            time.sleep(0.1)
        assert children, "the wrapper started no viewer binary"
    finally:
        stop_group(proc)
    time.sleep(0.2)
    assert not [c for c in children if c.is_running() and c.status() != psutil.STATUS_ZOMBIE]


# -- the leak check can fail -----------------------------------------------------------------
LEAKY = """
import subprocess, sys
def test_leaves_a_process_behind():
    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"],
                         start_new_session=True)
    open("leaked.pid", "w").write(str(p.pid))
def test_cleans_up():
    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    p.kill(); p.wait()
"""


@pytest.mark.parametrize("leak", [True, False])
def test_a_process_left_behind_fails_the_session(tmp_path, leak):
    test = tmp_path / "test_inner.py"
    body = textwrap.dedent(LEAKY)
    if not leak:
        body = body.replace("def test_leaves_a_process_behind", "def _unused")
    test.write_text(body)
    env = {**os.environ, "PYTHONPATH": str(ROOT / "tests")}
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "leaks", "-p", "no:cacheprovider",
                        str(test)], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=120)
    if leak:
        assert r.returncode != 0, r.stdout
        assert "still alive at the end (killed now)" in r.stdout, r.stdout
        pid = int((tmp_path / "leaked.pid").read_text())
        time.sleep(0.2)
        assert not psutil.pid_exists(pid) or psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    else:
        assert r.returncode == 0, r.stdout


# -- small pieces of the introspection tools ---------------------------------------------------
def test_rate_of_counts_periods_not_messages():
    r = rate_of([0.0, 0.5, 1.0], [0.001, 0.002, 0.003], window_s=1.0)
    assert r.rate_hz == pytest.approx(2.0) and r.period_ms_max == pytest.approx(500.0)
    assert r.latency_ms_p50 == pytest.approx(2.0)
    assert rate_of([0.0, 0.1], [1e9, 1e9], 1.0).latency_ms_p50 is None  # another host's clock


@pytest.mark.parametrize(("key", "expected"), [
    ("state", "cathlab/d/slave/state"),
    ("gains", "cathlab/d/tuner/gains"),
    ("status", "cathlab/d/*/status"),
    ("slave/state", "cathlab/d/slave/state"),
    ("cathlab/other/master/setpoint", "cathlab/other/master/setpoint"),
])
def test_keys_resolve_from_aliases_relative_and_full(key, expected):
    assert resolve_key(key, "d") == expected


@pytest.mark.slow
@pytest.mark.parametrize(("sig", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_during_the_demo_exits_128_plus_signal_and_stops_every_child(sig, status, tmp_path):
    out = tmp_path / "demo.out"
    proc = subprocess.Popen([sys.executable, "-m", "cathlab", "demo", "--duration", "60"], cwd=ROOT,
                            stdout=out.open("w"), stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    deadline = time.monotonic() + 60
    children: list[psutil.Process] = []
    # router, slave, tuner, then the master once the slave and the tuner are up
    while len(children) < 4 and time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.1)
        children = psutil.Process(proc.pid).children(recursive=True)
    assert len(children) >= 4, children
    time.sleep(2.0)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == status, err
    assert err.strip().splitlines()[-1] == f"cathlab: interrupted by {sig.name}"
    time.sleep(0.3)
    assert not [c for c in children if c.is_running() and c.status() != psutil.STATUS_ZOMBIE]
