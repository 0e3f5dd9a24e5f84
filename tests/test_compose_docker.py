"""The compose demo for real: ``docker compose up`` on a Docker daemon, as docs/DEPLOY.md says.

One image for every node and the slim viewer image are built once (``docker compose build``,
from the base image and torch wheel folder of :mod:`containers`); each test then brings a project
up on the host network (the only test-only change: :func:`containers.hostnet_override`), waits
until every service is healthy by its own healthcheck, and checks what a user would: the slave
tracks, the tuner changes the gains live with the shipped DRL policy, the Rerun web viewer
answers on 127.0.0.1, the recordings on the volume verify with ``rerun rrd verify``, and ``down``
leaves nothing. Skipped (one line) where no daemon or no Compose v2 is available.
"""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import time
import urllib.request
import uuid
from pathlib import Path

import numpy as np
import pytest

from containers import (
    ROOT,
    Project,
    build_images,
    docker_unavailable,
    ports_in_use,
    shim_pids,
    versions,
)

WHY = docker_unavailable()
pytestmark = [pytest.mark.slow, pytest.mark.skipif(WHY is not None, reason=WHY or "")]

SERVICES = ["router", "viewer", "slave", "tuner", "master"]
NODES = ("slave", "tuner", "master")
BASE_GAINS = (1.2, 1.0, 0.01)  # the paper scenario's axial gains
#: What the viewer prints (bound to 127.0.0.1 here) and docs/DEPLOY.md tells the user to open.
VIEWER_URL = "http://127.0.0.1:9090?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A9876%2Fproxy"


@pytest.fixture(scope="module")
def images() -> dict[str, str]:
    t0 = time.monotonic()
    ids = build_images({})
    print(f"\nimages built in {time.monotonic() - t0:.0f} s ({versions()}): {ids}")
    return ids


def _run_demo(project: Project, run: str, duration: float, probe=None) -> dict:
    """Up, healthy, viewer, ``probe()`` while it runs, master's end, stop; returns the
    summaries, the recordings copied from the volume and the timings."""
    busy = ports_in_use()
    assert not busy, f"127.0.0.1 port(s) {busy} are in use: the services need them on the host network"
    shims = shim_pids()
    t0 = time.monotonic()
    project.add_hostnet_override()
    try:
        project.compose("up", "-d", "--no-build", timeout=400)
        healthy = project.wait_healthy(SERVICES)
        # The viewer the user opens: the page, and the gRPC port the page and the SDKs use.
        with urllib.request.urlopen("http://127.0.0.1:9090/", timeout=10) as r:
            assert r.status == 200 and b"rerun" in r.read().lower()
        with urllib.request.urlopen(VIEWER_URL, timeout=10) as r:
            viewer_status = r.status
        with socket.create_connection(("127.0.0.1", 9876), timeout=5):
            pass
        extra = probe() if probe else None
        assert project.wait_exit("master", timeout_s=duration + 120) == 0, project.logs("master")[-3000:]
        project.compose("stop", "--timeout", "20")  # SIGTERM: each node prints its summary
        out = {s: project.summary(s) for s in (*NODES, "router")}
        out["healthy_after_s"] = healthy
        out["viewer_status"] = viewer_status
        out["probe"] = extra
        recs = project.workdir / "volume"  # the recordings volume's files, as DEPLOY.md copies them
        project.compose("cp", "master:/data/recordings/.", str(recs))
        out["recordings"] = sorted(recs.glob(f"{run}.*.rrd"))
        out["router_log"] = project.logs("router")
        out["viewer_log"] = project.logs("viewer")
    finally:
        project.down()
    out["wall_s"] = time.monotonic() - t0
    assert project.leftovers() == [], project.leftovers()
    deadline = time.monotonic() + 15  # a container's shim exits just after `down` returns
    while not shim_pids() <= shims and time.monotonic() < deadline:
        time.sleep(0.2)
    assert shim_pids() <= shims, "a container process outlived `docker compose down`"
    return out


def _check_run(out: dict, run: str, duration: float) -> None:
    from net.telemetry import GAINS_KP, read_recording_ids, read_scalars, verify_recording

    m, s, t = out["master"], out["slave"], out["tuner"]
    # The slave tracked the master's setpoints, over the injected 100 ms delay.
    assert m["setpoints_sent"] >= 0.5 * 100 * duration and m["states_received"] > 0, m  # 100 Hz, loaded CPUs
    assert m["n_setpoints"] >= duration - 2 and m["final_error_mm"]["mean"] < 0.05, m
    assert s["setpoints_applied"] > 0.5 * m["setpoints_sent"] and s["rejects"] == 0, s
    assert 90 < s["latency_ms_p50"] < 150, s
    # Real-time priority is optional: the slave asked, and ran at 1 kHz either way.
    assert s["scheduling"].startswith(("SCHED_FIFO", "SCHED_OTHER (SCHED_FIFO 50 refused")), s
    assert s["rate_hz"] > 900, s
    # The DRL tuner (the shipped policy, no --policy given) changed the gains live.
    assert t["tuner"] == "drl" and t["gains_published"] >= duration - 2 and t["rejects"] == 0, t
    assert s["gains_applied"] >= duration - 2 and s["gains_rejected"] == 0, s
    assert tuple(t["gains_axial"]) != BASE_GAINS, t
    # The recordings on the volume: complete, one recording id, the gains changing over time.
    roles = {p.name.split(".")[1] for p in out["recordings"]}
    assert roles == set(NODES), out["recordings"]
    for p in out["recordings"]:
        # `rerun rrd verify`; a process's file has no footer unless --record-footer
        verify_recording(p, check_footers=False)
        assert {str(i) for i in read_recording_ids(p)} == {run}, p
    r = subprocess.run([str(Path(sys.executable).with_name("rerun")), "rrd", "verify",
                        "--check-footers", "false", *map(str, out["recordings"])],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    kp = read_scalars(next(p for p in out["recordings"] if ".slave." in p.name))[GAINS_KP][1]
    assert len(np.unique(np.round(kp, 6))) >= 2, "the slave's kp never changed"


@pytest.mark.timeout(1800)
def test_compose_demo_for_real(images, tmp_path: Path) -> None:
    run = "run-" + uuid.uuid4().hex[:6]
    duration = 12.0
    env = {"CATHLAB_DURATION": f"{duration:g}", "CATHLAB_TUNER": "drl", "CATHLAB_RUN": run,
           "CATHLAB_DOMAIN": "t" + uuid.uuid4().hex[:10]}
    project = Project([ROOT / "compose.yaml"], env, tmp_path)
    out = _run_demo(project, run, duration)
    _check_run(out, run, duration)
    # The URL the viewer prints is the one docs/DEPLOY.md gives, and it opens the viewer.
    printed = re.search(r"connect at (http://\S+)", out["viewer_log"])
    assert printed and printed[1] == VIEWER_URL, out["viewer_log"][-2000:]
    assert VIEWER_URL in (ROOT / "docs" / "DEPLOY.md").read_text()
    assert out["viewer_status"] == 200
    print(f"\ncompose demo: healthy after {out['healthy_after_s']}, wall {out['wall_s']:.0f} s")


# -- the secure profile ----------------------------------------------------------------------

def _client(certs: Path, role: str | None, *, timeout: float = 2.0):
    """A Zenoh client config for the secure router on 127.0.0.1 with ``role``'s files
    (``None``: no credentials at all, only the CA to trust the router)."""
    from net import ZenohConfig
    from net.security import SecurityConfig, read_secret

    if role is None:
        sec = SecurityConfig(ca=str(certs / "master" / "ca.pem"))
    else:
        d = certs / role
        sec = SecurityConfig(ca=str(d / "ca.pem"), cert=str(d / "cert.pem"), key=str(d / "key.pem"),
                             user=role, password=read_secret(d / "password"))
    return ZenohConfig(mode="client", connect=("tls/127.0.0.1:7447",), connect_timeout_s=timeout,
                       congestion_control="block", security=sec)


def _acl_probe(certs: Path) -> dict:
    """While the secure stack runs: who may connect, and whose setpoints reach a subscriber."""
    from dataclasses import replace

    from net import Keys, Setpoint, ZenohBus, decode
    from net.bus import BusConnectError

    refused = []
    no_password = _client(certs, "master")  # valid TLS client certificate, no user/password
    no_password = replace(no_password, security=replace(no_password.security, user=None, password=None))
    for what, cfg in (("no credentials", _client(certs, None)), ("no password", no_password)):
        with pytest.raises(BusConnectError, match="TLS certificate and credentials"):
            ZenohBus(cfg).close()
        refused.append(what)
    keys = Keys("probe" + uuid.uuid4().hex[:8])  # not the running demo's domain
    got: dict[str, list[str]] = {}
    with ZenohBus(_client(certs, "slave")) as sub:
        inbox = sub.subscribe(keys.setpoint)
        for role in ("tuner", "master"):   # the wrong role first, then the right one
            with ZenohBus(_client(certs, role)) as pub:
                pub.wait_matching(keys.setpoint, timeout_s=3)
                for seq in range(10):
                    pub.publish(keys.setpoint, Setpoint(x=1e-4, theta=0.0, seq=seq, sender=role,
                                                        t=time.monotonic()).encode())
                    time.sleep(0.005)
                time.sleep(0.5)
            got[role] = [decode(p).sender for p in inbox.drain(time.monotonic() + 1)]
    return {"refused": refused, "received": got}


@pytest.mark.timeout(1800)
def test_secure_compose_demo_for_real(images, tmp_path: Path) -> None:
    # The certificate step of docs/DEPLOY.md, in the image, as this host user (root in CI).
    uid, gid = os.getuid(), os.getgid()
    r = subprocess.run(["docker", "run", "--rm", "--user", f"{uid}:{gid}", "-v", f"{tmp_path}:/work",
                        "-w", "/work", "cathlab:local", "certs", "certs/"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    certs = tmp_path / "certs"
    assert (certs / "router" / "key.pem").stat().st_uid == uid
    assert (certs / "router" / "key.pem").stat().st_mode & 0o777 == 0o600
    run = "sec-" + uuid.uuid4().hex[:6]
    duration = 12.0
    env = {"CATHLAB_DURATION": f"{duration:g}", "CATHLAB_TUNER": "drl", "CATHLAB_RUN": run,
           "CATHLAB_DOMAIN": "t" + uuid.uuid4().hex[:10], "CATHLAB_CERTS": str(certs),
           "CATHLAB_UID": str(uid), "CATHLAB_GID": str(gid)}
    project = Project([ROOT / "compose.yaml", ROOT / "compose.secure.yaml"], env, tmp_path)
    out = _run_demo(project, run, duration, probe=lambda: _acl_probe(certs))
    _check_run(out, run, duration)
    assert out["probe"]["refused"] == ["no credentials", "no password"]
    assert out["probe"]["received"] == {"tuner": [], "master": ["master"] * 10}, out["probe"]
    up = [json.loads(line) for line in out["router_log"].splitlines() if '"state": "up"' in line]
    assert up and up[0]["secure"] is True and up[0]["listen"] == ["tls/127.0.0.1:7447"], up
    print(f"\nsecure compose demo: healthy after {out['healthy_after_s']}, wall {out['wall_s']:.0f} s")


def test_a_key_the_container_user_cannot_read_is_one_line_not_a_traceback(images, tmp_path: Path) -> None:
    """The image's user (uid 1000) writing certificates into a root-owned folder, and the secure
    router run as a uid that does not own the 0600 keys: one line each, naming the fix."""
    os.chmod(tmp_path, 0o755)
    r = subprocess.run(["docker", "run", "--rm", "-v", f"{tmp_path}:/work", "-w", "/work", "cathlab:local",
                        "certs", "certs/"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "Permission denied" in r.stderr and 'docker run --user "$(id -u):$(id -g)"' in r.stderr, r.stderr
    subprocess.run(["docker", "run", "--rm", "--user", "0:0", "-v", f"{tmp_path}:/work", "-w", "/work",
                    "cathlab:local", "certs", "certs/"], capture_output=True, text=True, timeout=120, check=True)
    r = subprocess.run(["docker", "run", "--rm", "--user", "1000:1000", "--network", "none", "-v",
                        f"{tmp_path}/certs/router:/run/cathlab/certs:ro", "cathlab:local", "router",
                        "--listen", "tls/127.0.0.1:7447", "--secure", "/run/cathlab/certs"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "not readable by this process (uid 1000)" in r.stderr and "CATHLAB_UID" in r.stderr
