"""Helpers for the tests that drive a real Docker daemon with ``docker compose``.

They run wherever a daemon answers and Compose v2 is installed, and skip with one line
otherwise (:func:`docker_unavailable`). ``.ci/run`` provisions both and sets:

``CATHLAB_TEST_BASE_IMAGE``    the image the Dockerfile builds from (``BASE_IMAGE``); default the
                               Dockerfile's own ``python:3.11-slim`` if the daemon has it
``CATHLAB_TEST_TORCH_WHEELS``  a folder with the CPU torch wheel; default the ``find-links``
                               folder of pip's configuration. It is served to the build on
                               127.0.0.1 (``TORCH_FIND_LINKS``), the build on the host network.

The services run on the host's network, bound to loopback (:func:`hostnet_override`): the daemon
of ``.ci/run`` has no bridge, so the host's networking stays untouched.
"""

from __future__ import annotations

import functools
import http.server
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
TORCH_WHEEL = "torch-2.13.0+cpu-*.whl"
#: The ports the services use on the host's loopback (their container ports).
HOST_PORTS = (7447, 9090, 9876)
IMAGES = ("cathlab:local", "cathlab:viewer")


def _docker(*args: str, timeout: float = 60, env: dict | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["docker", *args], capture_output=True, text=True, timeout=timeout, env=env)


def docker_unavailable() -> str | None:
    """Why the container tests cannot run here (one line), or ``None``."""
    if shutil.which("docker") is None:
        return "no docker CLI on PATH (.ci/run installs docker.io)"
    try:
        info = _docker("info", "--format", "{{.ServerVersion}}", timeout=20)
    except subprocess.TimeoutExpired:
        return "the Docker daemon does not answer `docker info` within 20 s"
    if info.returncode != 0:
        return f"no Docker daemon reachable (`docker info`: {_first_line(info.stderr)})"
    v = _docker("compose", "version", "--short", timeout=20)
    if v.returncode != 0:
        return f"no Docker Compose v2 (`docker compose version`: {_first_line(v.stderr)})"
    if base_image() is None:
        return ("no base image: set CATHLAB_TEST_BASE_IMAGE (.ci/run makes one with debootstrap) "
                "or load python:3.11-slim into the daemon")
    return None


def _first_line(text: str) -> str:
    return (text.strip().splitlines() or ["?"])[-1][:200]


def versions() -> dict[str, str]:
    """The Docker Engine and Compose versions in use (for reports)."""
    return {"engine": _docker("version", "--format", "{{.Server.Version}}").stdout.strip(),
            "compose": _docker("compose", "version", "--short").stdout.strip()}


def base_image() -> str | None:
    """The base image to build from, if the daemon has it."""
    name = os.environ.get("CATHLAB_TEST_BASE_IMAGE") or "python:3.11-slim"
    return name if _docker("image", "inspect", name, timeout=20).returncode == 0 else None


def torch_wheels() -> Path | None:
    """A folder holding the CPU torch wheel: ``CATHLAB_TEST_TORCH_WHEELS``, else pip's find-links."""
    candidates = [os.environ.get("CATHLAB_TEST_TORCH_WHEELS", "")]
    r = subprocess.run([sys.executable, "-m", "pip", "config", "list"], capture_output=True, text=True,
                       timeout=60)
    for line in r.stdout.splitlines():
        key, _, value = line.partition("=")
        if key.strip().endswith("find-links"):
            candidates += value.strip().strip("'\"").split()
    candidates.append(os.environ.get("PIP_FIND_LINKS", ""))
    for c in candidates:
        if c and Path(c).is_dir() and any(Path(c).glob(TORCH_WHEEL)):
            return Path(c)
    return None


class WheelServer:
    """Serve a folder over HTTP on 127.0.0.1 (pip's ``--find-links URL`` reads its listing)."""

    PORT = 47261

    def __init__(self, folder: Path) -> None:
        class Quiet(http.server.SimpleHTTPRequestHandler):
            def log_message(self, *args: object) -> None:
                pass

        handler = functools.partial(Quiet, directory=str(folder))
        # A fixed port where free: the URL is a build argument, part of the layer cache's key.
        try:
            self.server = http.server.ThreadingHTTPServer(("127.0.0.1", self.PORT), handler)
        except OSError:
            self.server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    def __enter__(self) -> WheelServer:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.shutdown()
        self.server.server_close()


def build_images(env: dict[str, str]) -> dict[str, str]:
    """``docker compose build`` (as a user would: one image for the nodes, the slim viewer);
    returns ``{tag: image id}``. Images it replaced (left untagged) are removed."""
    old = {t: image_id(t) for t in IMAGES}
    build_env = {**os.environ, **env, "CATHLAB_BASE_IMAGE": base_image() or "",
                 "CATHLAB_BUILD_NETWORK": "host"}
    wheels = torch_wheels()
    server = WheelServer(wheels) if wheels else None
    try:
        if server:
            server.__enter__()
            build_env["CATHLAB_TORCH_FIND_LINKS"] = server.url
        r = subprocess.run(["docker", "compose", "-p", "cathlab-build", "-f", "compose.yaml", "build"],
                           cwd=ROOT, env=build_env, capture_output=True, text=True, timeout=1500)
    finally:
        if server:
            server.__exit__()
    assert r.returncode == 0, f"docker compose build failed:\n{(r.stdout + r.stderr)[-4000:]}"
    new = {t: image_id(t) for t in IMAGES}
    for t, i in old.items():
        if i and i != new[t] and i not in new.values():
            _docker("image", "rm", i)  # only if no container uses it; never by force
    return new


def image_id(tag: str) -> str | None:
    r = _docker("image", "inspect", "--format", "{{.Id}}", tag)
    return r.stdout.strip() if r.returncode == 0 else None


def ports_in_use(ports=HOST_PORTS) -> list[int]:
    """The ports some process listens on at 127.0.0.1 (connections in TIME_WAIT do not count:
    the servers set SO_REUSEADDR too)."""
    busy = []
    for port in ports:
        with socket.socket() as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                busy.append(port)
    return busy


class Project:
    """One ``docker compose -p NAME -f FILE ...`` project; :meth:`down` removes it all."""

    def __init__(self, files: list[Path], env: dict[str, str], workdir: Path) -> None:
        self.name = "cathlab-t" + uuid.uuid4().hex[:8]
        self.files = list(files)
        self.env = {k: v for k, v in os.environ.items() if not k.startswith("CATHLAB_")} | env
        self.workdir = workdir

    def compose(self, *args: str, timeout: float = 300, check: bool = True) -> subprocess.CompletedProcess[str]:
        argv = ["docker", "compose", "-p", self.name]
        for f in self.files:
            argv += ["-f", str(f)]
        r = subprocess.run([*argv, *args], cwd=ROOT, env=self.env, capture_output=True, text=True,
                           timeout=timeout)
        if check:
            assert r.returncode == 0, f"docker compose {' '.join(args)} failed:\n{(r.stdout + r.stderr)[-4000:]}"
        return r

    def add_hostnet_override(self) -> Path:
        """Write and add :func:`hostnet_override` for this project's merged configuration."""
        cfg = json.loads(self.compose("config", "--format", "json").stdout)
        path = self.workdir / "compose.hostnet.yaml"
        path.write_text(yaml.safe_dump(hostnet_override(cfg), sort_keys=False))
        self.files.append(path)
        return path

    def containers(self) -> dict[str, str]:
        """``{service: container id}`` of every container of the project, running or not."""
        r = _docker("ps", "-a", "--filter", f"label=com.docker.compose.project={self.name}",
                    "--format", '{{.Label "com.docker.compose.service"}} {{.ID}}')
        return dict(line.split() for line in r.stdout.splitlines() if line.strip())

    def health(self, service: str) -> str:
        cid = self.containers()[service]
        r = _docker("inspect", "--format", "{{.State.Status}} {{if .State.Health}}{{.State.Health.Status}}{{end}}", cid)
        return r.stdout.strip()

    def wait_healthy(self, services: list[str], timeout_s: float = 180.0) -> dict[str, float]:
        """Wait until every service is running and healthy; return when each got there (s)."""
        t0 = time.monotonic()
        when: dict[str, float] = {}
        while len(when) < len(services):
            for s in services:
                if s not in when and self.health(s) == "running healthy":
                    when[s] = time.monotonic() - t0
            assert time.monotonic() - t0 < timeout_s, (
                f"not healthy within {timeout_s} s: "
                + ", ".join(f"{s}: {self.health(s)}" for s in services if s not in when)
                + "\n" + self.logs(*[s for s in services if s not in when])[-3000:])
            time.sleep(0.5)
        return when

    def wait_exit(self, service: str, timeout_s: float) -> int:
        r = _docker("wait", self.containers()[service], timeout=timeout_s)
        return int(r.stdout.strip())

    def logs(self, *services: str) -> str:
        return self.compose("logs", "--no-color", "--no-log-prefix", *services, check=False).stdout

    def summary(self, service: str) -> dict:
        """The last JSON line with a ``"signal"`` key a service printed (its summary)."""
        for line in reversed(self.logs(service).splitlines()):
            try:
                d = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(d, dict) and "signal" in d:
                return d
        raise AssertionError(f"{service} printed no summary:\n{self.logs(service)[-3000:]}")

    def down(self) -> None:
        self.compose("down", "-v", "--remove-orphans", "--timeout", "20", check=False)

    def leftovers(self) -> list[str]:
        """Containers, volumes and networks of this project still present."""
        label = f"label=com.docker.compose.project={self.name}"
        out = []
        for kind in ("ps -a", "volume ls", "network ls"):
            r = _docker(*kind.split(), "--filter", label, "-q")
            out += [f"{kind.split()[0]} {x}" for x in r.stdout.split()]
        return out


def hostnet_override(config: dict) -> dict:
    """An override putting every service of a merged compose ``config`` on the host's network:
    the service names ``router`` and ``viewer`` resolve to 127.0.0.1, and a command that binds
    ``0.0.0.0`` binds 127.0.0.1 instead (published ``ports`` are moot on the host network)."""
    services = {}
    for name, s in config["services"].items():
        over: dict = {"network_mode": "host", "extra_hosts": ["router:127.0.0.1", "viewer:127.0.0.1"]}
        cmd = s.get("command") or []
        if any("0.0.0.0" in a for a in cmd):
            over["command"] = [re.sub(r"\b0\.0\.0\.0\b", "127.0.0.1", a) for a in cmd]
        services[name] = over
    return {"services": services}


def shim_pids() -> set[int]:
    """PIDs of containerd shims (one per running container)."""
    r = subprocess.run(["pgrep", "-f", "containerd-shim"], capture_output=True, text=True)
    return {int(x) for x in r.stdout.split()}
