"""`cathlab nodes`, `echo` and `hz` against a running deployment: a router, a slave, a tuner and
a master as real processes over Zenoh on loopback, each command run as a user would run it."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from procs import ROOT, Cluster

pytestmark = pytest.mark.slow
#: The paper scenario's rates: master setpoints and slave states, both 100 Hz.
PUBLISH_HZ = 100.0


def cathlab(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cathlab", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp("introspect"))
    try:
        c.start("slave", ["paper", "--id", "slave-a", "--rt-priority", "0"])
        c.start("tuner", ["paper", "--id", "tuner-a", "--tuner", "fixed"])
        c.start("master", ["paper", "--id", "master-a", "--duration", "600"])
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # up when the slave's states flow
            r = cathlab("echo", "state", "--connect", c.endpoint, "--domain", c.domain,
                        "--count", "1", "--timeout", "5")
            if r.returncode == 0:
                break
        else:
            raise AssertionError(f"no state from the slave: {r.stderr}")
        yield c
    finally:
        c.close()


def _net(c: Cluster) -> list[str]:
    return ["--connect", c.endpoint, "--domain", c.domain]


def test_nodes_lists_every_live_node_with_the_slave_heartbeat(cluster):
    r = cathlab("nodes", *_net(cluster), "--json")
    assert r.returncode == 0, r.stderr
    nodes = {n["id"]: n for n in json.loads(r.stdout)}
    assert set(nodes) == {"slave-a", "tuner-a", "master-a"}
    assert {n["role"] for n in nodes.values()} == {"slave", "tuner", "master"}
    assert {n["domain"] for n in nodes.values()} == {cluster.domain}
    assert nodes["slave-a"]["state"] == "running" and nodes["slave-a"]["rate_hz"] > 0
    table = cathlab("nodes", "--connect", cluster.endpoint)  # every domain, as a table
    assert table.returncode == 0, table.stderr
    assert table.stdout.splitlines()[0].split() == ["DOMAIN", "ROLE", "ID", "STATE"]
    assert all(i in table.stdout for i in nodes)


def test_echo_decodes_states_and_setpoints_in_millimetres(cluster):
    r = cathlab("echo", "state", *_net(cluster), "--count", "5")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert len(lines) == 5 and all(ln.startswith("state seq=") for ln in lines), lines
    assert all(" mm " in ln and "sender=slave-a" in ln for ln in lines)
    seqs = [int(ln.split()[1].split("=")[1]) for ln in lines]
    assert seqs == sorted(seqs)
    js = cathlab("echo", "master/setpoint", *_net(cluster), "--count", "3", "--json")
    assert js.returncode == 0, js.stderr
    msgs = [json.loads(ln) for ln in js.stdout.splitlines()]
    assert [m["type"] for m in msgs] == ["setpoint"] * 3
    assert all(m["sender"] == "master-a" and abs(m["x"]) < 0.01 for m in msgs)   # SI: metres
    assert msgs[0]["key"] == f"cathlab/{cluster.domain}/master/setpoint"


def test_echo_on_a_silent_key_gives_up_with_one_line(cluster):
    r = cathlab("echo", "command", *_net(cluster), "--timeout", "1")
    assert r.returncode == 1
    assert r.stderr.strip().count("\n") == 0 and "no message on" in r.stderr


def test_hz_reports_the_publish_rate_and_a_loopback_latency(cluster):
    r = cathlab("hz", "setpoint", *_net(cluster), "--duration", "3.5", "--json")
    assert r.returncode == 0, r.stderr
    windows = [json.loads(ln) for ln in r.stdout.splitlines()]
    assert len(windows) == 3, windows
    for w in windows:
        assert w["rate_hz"] == pytest.approx(PUBLISH_HZ, rel=0.15), w
        assert w["senders"] == 1 and w["rejected"] == 0
        # One host, one monotonic clock: the latency is the real loopback hop (no injected
        # delay here), far below one publish period.
        assert 0 < w["latency_ms_p50"] < 1e3 / PUBLISH_HZ, w
    text = cathlab("hz", "state", *_net(cluster), "--duration", "2.2")
    assert text.returncode == 0, text.stderr
    assert text.stdout.startswith(f"listening on cathlab/{cluster.domain}/slave/state")
    assert "total: rate" in text.stdout


def test_a_killed_node_leaves_the_list_at_once(cluster):
    tuner = next(p for p in cluster.procs if p.role == "tuner")
    tuner.kill()  # SIGKILL: no clean undeclare; Zenoh reports the token gone with the session
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        ids = {n["id"] for n in json.loads(cathlab("nodes", *_net(cluster), "--json").stdout)}
        if "tuner-a" not in ids:
            break
    assert ids == {"slave-a", "master-a"}
