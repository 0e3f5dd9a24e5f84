"""Beyond one machine: ``cathlab sweep --ray ADDRESS`` on a Ray cluster whose head and worker are
separate network hosts (:class:`cathlab.hosts.Hosts`), against the local process pool, cell for
cell. Skipped (one line) without Ray (the ``[ray]`` extra; ``.ci/run`` installs it) or where
network namespaces cannot be made.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from cathlab.hosts import Hosts, unavailable

WHY = unavailable()
pytestmark = [pytest.mark.slow, pytest.mark.skipif(WHY is not None, reason=WHY or "")]
ROOT = Path(__file__).resolve().parents[1]
RAY = Path(sys.executable).with_name("ray")

GRID = """name = "ray-test"
scenario = "paper"
setpoints = 3
hold_s = 0.5
delay_ms = [0, 50, 100]
methods = ["fixed", "zn"]
seeds = [0]
topologies = ["slave"]
"""


def _sweep(prefix: list[str], grid: Path, out: Path, env: dict, *extra: str) -> dict:
    r = subprocess.run([*prefix, sys.executable, "-m", "cathlab", "sweep", "--grid", str(grid), "--out",
                        str(out), "--no-progress", *extra], capture_output=True, text=True, cwd=ROOT,
                       env=env, timeout=600)
    assert r.returncode == 0, (r.stdout + r.stderr)[-4000:]
    return json.loads((out / "meta.json").read_text())


def test_sweep_on_a_ray_cluster_across_two_hosts_matches_the_local_pool(tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="Ray is not installed (pip install -c constraints.txt -e '.[ray]')")
    grid = tmp_path / "grid.toml"
    grid.write_text(GRID)
    env = {**os.environ, "RAY_AUTH_TOKEN_PATH": str(tmp_path / "ray-token")}
    fd = os.open(env["RAY_AUTH_TOKEN_PATH"], os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    os.write(fd, secrets.token_hex(32).encode())  # Ray's token authentication, one token per cluster
    os.close(fd)
    t0 = time.monotonic()
    local = _sweep([], grid, tmp_path / "local", env, "--jobs", "2")
    t_local = time.monotonic() - t0
    # Ray's session folders hold unix sockets: their paths must stay under 108 bytes.
    tmp = Path(tempfile.mkdtemp(prefix="ray-", dir="/tmp"))
    with Hosts(["worker"], hub="head") as h:
        head = f"{h.address('worker', 'hub')}:6379"
        common = ["--num-cpus", "1", "--disable-usage-stats", "--object-store-memory", "150000000", "--block"]
        head_proc = h.popen("head", [str(RAY), "start", "--head", "--include-dashboard", "false", "--port", "6379",
                         "--node-ip-address", h.address("worker", "hub"),
                         "--temp-dir", str(tmp / "head"), *common],
                stdout=(tmp_path / "head.log").open("w"), stderr=subprocess.STDOUT, env=env)
        h.popen("worker", [str(RAY), "start", "--address", head, "--node-ip-address", h.address("worker"),
                           "--temp-dir", str(tmp / "worker"), *common],
                stdout=(tmp_path / "worker.log").open("w"), stderr=subprocess.STDOUT, env=env)
        probe = (f"import ray; ray.init(address='{head}', log_to_driver=False); "
                 "print(sum(n['Alive'] for n in ray.nodes()))")
        deadline = time.monotonic() + 120
        logs = lambda: ((tmp_path / "head.log").read_text()[-2000:]  # noqa: E731
                        + (tmp_path / "worker.log").read_text()[-2000:])
        while True:  # both nodes up
            assert head_proc.poll() is None and time.monotonic() < deadline, logs()
            try:
                r = subprocess.run([*h.prefix("head"), sys.executable, "-c", probe], capture_output=True,
                                   text=True, env=env, timeout=60)
            except subprocess.TimeoutExpired:
                continue
            if r.returncode == 0 and r.stdout.strip().endswith("2"):
                break
            time.sleep(1)
        t1 = time.monotonic()
        # The driver on the head's host, as on a real cluster's head node.
        meta = _sweep(h.prefix("head"), grid, tmp_path / "ray", env, "--ray", head)
        t_ray = time.monotonic() - t1
    shutil.rmtree(tmp, ignore_errors=True)
    print(f"\nsweep of 6 cells: local pool {t_local:.0f} s, Ray cluster of two hosts {t_ray:.0f} s "
          f"(cluster start {t1 - t0 - t_local:.0f} s); nodes: {meta['nodes']}")
    for name in ("results.csv", "errors.csv"):  # the same numbers, cell for cell
        assert (tmp_path / "ray" / name).read_text() == (tmp_path / "local" / name).read_text(), name
    assert len(meta["nodes"]) == 6 == meta["cells_run"]
    ips = {h.address("worker", "hub"), h.address("worker")}
    assert {n.split(":")[1] for n in meta["nodes"].values()} == ips, meta["nodes"]  # both hosts ran cells
    assert {n.split(":")[0] for n in meta["ray_nodes"]} == ips
    assert all(v.startswith("local:") for v in local["nodes"].values()) and len(local["nodes"]) == 6
