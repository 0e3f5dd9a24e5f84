"""Helpers for tests that run cathlab nodes as real OS processes over Zenoh on loopback."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def unique_domain() -> str:
    return "t" + uuid.uuid4().hex[:10]


class Proc:
    """One ``python -m cathlab ROLE ...`` child with its output in files."""

    def __init__(self, role: str, args: list[str], workdir: Path, name: str | None = None,
                 module: str = "cathlab", *, prefix: list[str] = (),
                 launcher: list[str] | None = None) -> None:
        """``prefix`` runs it elsewhere (``ip netns exec NS``, which execs: the pid is the
        node's); ``launcher`` replaces ``python -m MODULE ROLE`` (e.g. a test's wrapper)."""
        self.role = role
        self.name = name or role
        self.out = workdir / f"{self.name}.out"
        self.err = workdir / f"{self.name}.err"
        head = launcher if launcher is not None else [
            sys.executable, "-m", module, *([role] if module == "cathlab" else [])]
        cmd = [*prefix, *head, *args]
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen(cmd, stdout=self.out.open("w"), stderr=self.err.open("w"),
                                     stdin=subprocess.DEVNULL, cwd=ROOT, env=env)

    def lines(self) -> list[dict]:
        out = []
        for line in self.out.read_text().splitlines():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                pass
        return out

    def result(self) -> dict:
        lines = [d for d in self.lines() if d.get("role") == self.role and "signal" in d]
        assert lines, f"{self.name} printed no summary; stderr:\n{self.err.read_text()[-3000:]}"
        return lines[-1]

    def wait_line(self, pred, timeout: float = 30.0) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for d in self.lines():
                if pred(d):
                    return d
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError(f"{self.name}: no matching line; stderr:\n{self.err.read_text()[-3000:]}")

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 15.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5)
            raise AssertionError(f"{self.name} did not exit on signal {sig}") from None

    def wait(self, timeout: float = 60.0) -> int:
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5)
            raise AssertionError(f"{self.name} did not finish in {timeout} s") from None

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5)


class Cluster:
    """A router plus nodes on one port and one key domain; ``close`` leaves nothing behind."""

    def __init__(self, workdir: Path) -> None:
        self.workdir = workdir
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.domain = unique_domain()
        self.procs: list[Proc] = []
        self.router = self.start("router", ["--listen", self.endpoint])
        self.router.wait_line(lambda d: d.get("state") == "up")

    def start(self, role: str, args: list[str], name: str | None = None) -> Proc:
        if role != "router":
            args = [*args, "--connect", self.endpoint, "--domain", self.domain]
        p = Proc(role, args, self.workdir, name)
        self.procs.append(p)
        return p

    def bus(self):
        from net import ZenohBus, ZenohConfig

        return ZenohBus(ZenohConfig(mode="client", connect=(self.endpoint,),
                                    congestion_control="block"))

    def keys(self):
        from net import Keys

        return Keys(self.domain)

    def close(self) -> None:
        for p in reversed(self.procs):
            try:
                p.stop(timeout=10)
            except AssertionError:
                pass
        for p in self.procs:
            p.kill()
