"""``cathlab demo``: router, slave, tuner and master as child processes over Zenoh on loopback.

The launcher picks a free port and a unique key domain, starts ``cathlab router``, ``cathlab
slave`` and ``cathlab tuner`` as separate OS processes (``subprocess``: fork+exec, the child
execs at once), waits until the slave and the tuner are up (:meth:`Demo.wait_up`), then starts
``cathlab master``, whose ``--duration`` is the run. It shows a live one-line status read from
the bus, and when the master finishes (or on Ctrl-C / SIGTERM) stops the others
with SIGTERM (SIGKILL after a grace period), collects the JSON line each prints and reports the
run's metrics. No child is ever left behind.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cathlab.realtime import StopFlag
from net import Decoder, Keys, State, ZenohBus, ZenohConfig

log = logging.getLogger("cathlab.demo")
#: How long the launcher waits for the slave and the tuner to come up before the master starts.
READY_TIMEOUT_S = 120.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Child:
    role: str
    proc: subprocess.Popen
    out: Path
    err: Path

    def result(self) -> dict | None:
        """The last JSON line the child printed (its summary), if any."""
        try:
            lines = self.out.read_text().strip().splitlines()
        except OSError:
            return None
        for line in reversed(lines):
            try:
                return json.loads(line)
            except json.JSONDecodeError:
                continue
        return None


@dataclass
class Demo:
    """Starts and stops the processes of one demo run."""

    scenario: str
    workdir: Path
    overrides: list[str] = field(default_factory=list)
    net_args: list[str] = field(default_factory=list)
    tuner: str | None = None
    duration: float = 20.0
    tuner_args: list[str] = field(default_factory=list)
    record: Path | None = None
    viewer: str | None = None
    recording_id: str = ""
    time_origin: float = 0.0
    port: int = field(default_factory=free_port)
    domain: str = field(default_factory=lambda: f"demo{os.getpid()}")
    children: list[Child] = field(default_factory=list)
    #: Where the processes run (``None``: here, on loopback); see :class:`cathlab.hosts.Placement`.
    placement: Any = None
    #: The master's command line, made by :meth:`start` with the others' (run by :meth:`start_master`).
    _master_args: list[str] = field(default_factory=list, repr=False)

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def _connect(self, role: str) -> str:
        return self.endpoint if self.placement is None else self.placement.connect(role, self.port)

    def _start(self, role: str, args: list[str]) -> Child:
        out = self.workdir / f"{role}.out"
        err = self.workdir / f"{role}.err"
        cmd = [sys.executable, "-m", "cathlab", role, *args]
        if self.placement is not None:
            cmd = [*self.placement.prefix(role), *cmd]
        proc = subprocess.Popen(cmd, stdout=out.open("w"), stderr=err.open("w"),
                                stdin=subprocess.DEVNULL, close_fds=True)
        child = Child(role, proc, out, err)
        self.children.append(child)
        return child

    def start(self) -> None:
        self.workdir.mkdir(parents=True, exist_ok=True)
        common = ["--domain", self.domain]
        if self.record or self.viewer:
            common += ["--recording-id", self.recording_id, "--time-origin", repr(self.time_origin)]
            if self.record:
                common += ["--record", str(self.record)]
            if self.viewer:
                common += ["--viewer", self.viewer]
        sets = [a for o in self.overrides for a in ("--set", o)]
        listen = [self.endpoint] if self.placement is None else self.placement.listen(self.port)
        router = self._start("router", [a for ep in listen for a in ("--listen", ep)])
        deadline = time.monotonic() + 30
        while router.result() is None and router.proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)  # wait for its "up" line: clients then connect at once
        self._start("slave", [self.scenario, *sets, "--connect", self._connect("slave"), *common,
                              *self.net_args])
        tuner = ["--tuner", self.tuner] if self.tuner else []
        self._start("tuner", [self.scenario, *sets, "--connect", self._connect("tuner"), *common,
                              *tuner, *self.tuner_args])
        self._master_args = [self.scenario, *sets, "--connect", self._connect("master"), *common,
                             "--duration", str(self.duration)]

    def start_master(self) -> None:
        """Start the master (after :meth:`start`): its ``duration`` of setpoints begins now."""
        self._start("master", self._master_args)

    def wait_up(self, bus: ZenohBus, stop: StopFlag, timeout_s: float = READY_TIMEOUT_S) -> None:
        """Until the slave and the tuner have declared their liveliness tokens (so their
        transport and telemetry are open), one of them exits, a signal comes, or ``timeout_s``
        passes (then the run goes on: the status line and the summaries show what is missing).

        The master's run is timed from its own start, so starting it before a slow tuner is up
        (a policy's torch import can take seconds on a loaded host) would leave the tuner part
        or all of the run, and the viewer and recording without its figures.
        """
        keys = Keys(self.domain)
        watches = {role: bus.watch_liveliness(keys.liveliness(role, "*"))
                   for role in ("slave", "tuner")}
        deadline = time.monotonic() + timeout_s
        try:
            while not stop and time.monotonic() < deadline:
                for w in watches.values():
                    w.drain()
                if all(w.alive for w in watches.values()):
                    return
                if any(c.proc.poll() is not None for c in self.children):
                    return  # a node died: the run loop reports it
                time.sleep(0.05)
            if not stop:
                log.warning("demo: %s not up after %g s; starting the master anyway",
                            " and ".join(r for r, w in watches.items() if not w.alive), timeout_s)
        finally:
            for w in watches.values():
                w.close()

    def child(self, role: str) -> Child:
        return next(c for c in self.children if c.role == role)

    def stop(self, grace_s: float = 5.0) -> None:
        """SIGTERM every child still running (router last), SIGKILL after ``grace_s``."""
        order = ["master", "tuner", "slave", "router"]
        for role in order:
            for c in self.children:
                if c.role == role and c.proc.poll() is None:
                    c.proc.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + grace_s
            for c in self.children:
                if c.role == role:
                    try:
                        c.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
                    except subprocess.TimeoutExpired:
                        c.proc.kill()
                        c.proc.wait(timeout=5)

    def results(self) -> dict[str, dict | None]:
        return {c.role: c.result() for c in self.children}


def _status_line(st: State, lat_ms: float) -> str:
    g = st.gains_axial
    return (f"t={st.sim_t:7.2f}s  sp={(st.ex + st.x) * 1e3:7.4f}mm  x={st.x * 1e3:7.4f}mm  "
            f"e={st.ex * 1e3:+.4f}mm  kp={g.kp:.3g} ki={g.ki:.3g} kd={g.kd:.3g}  "
            f"state latency={lat_ms:5.1f}ms  loss={(st.sp_loss or 0.0) * 100:.1f}%  "
            f"stale={st.stale_drops} rejects={st.rejects}")


def run_demo(scenario: str, *, overrides: list[str], net_args: list[str], tuner: str | None,
             duration: float, workdir: Path, live: bool = True, record: Path | None = None,
             viewer: str | None = None, tuner_args: list[str] | None = None,
             stop: StopFlag | None = None, placement: Any = None) -> dict[str, dict | None]:
    """Run the multi-process demo; return each process' summary (``None`` if it printed none).

    With ``record``, every process writes its part of one recording (same recording id, one
    time origin) and the parts are merged into ``record`` at the end. ``stop`` (default: a new
    :class:`StopFlag`) ends the run early on SIGINT / SIGTERM; its ``signal`` says which.
    ``placement`` (a :class:`cathlab.hosts.Placement`) runs each process on its own network
    host; the launcher then shows no live status (it is not on their network).
    """
    from net.telemetry import new_recording_id

    demo = Demo(scenario, workdir, overrides, net_args, tuner, duration,
                tuner_args=list(tuner_args or []), record=record, viewer=viewer,
                recording_id=new_recording_id(), time_origin=time.monotonic(), placement=placement)
    stop = StopFlag() if stop is None else stop
    demo.start()
    if placement is not None:
        try:
            demo.start_master()  # the launcher is off their network: it cannot watch them come up
            _wait_for_master(demo, stop)
        finally:
            demo.stop()
            _merge_parts(record)
        return demo.results()
    print(f"router {demo.endpoint}, domain {demo.domain} (look inside: cathlab nodes --connect "
          f"{demo.endpoint})", flush=True)
    try:
        with ZenohBus(ZenohConfig(mode="client", connect=(demo.endpoint,))) as bus:
            demo.wait_up(bus, stop)
            if not stop:  # a signal while they came up: there is no run to start
                demo.start_master()
            inbox = bus.subscribe(Keys(demo.domain).state)
            states = Decoder(State, log, log_first=0)  # the slave counts rejects; just skip them
            master = None if stop else demo.child("master").proc
            last_print = 0.0
            while master is not None and not stop and master.poll() is None:
                if any(c.proc.poll() is not None for c in demo.children if c.role != "master"):
                    break  # a node died: stop the run, report what we have
                inbox.wait(0.05)  # drain as states arrive, so the latency shown is the link's
                now = time.monotonic()
                decoded = states(inbox.drain(now))
                if decoded:
                    # The freshest message of the batch bounds the one-way latency best.
                    lat_ms = min(now - st.t for st in decoded) * 1e3
                    if live and now - last_print > 0.2:
                        last_print = now
                        sys.stdout.write("\r" + _status_line(decoded[-1], lat_ms))
                        sys.stdout.flush()
            if live:
                sys.stdout.write("\n")
    finally:
        demo.stop()
        _merge_parts(record)
    return demo.results()


def _merge_parts(record: Path | None) -> None:
    """Merge the processes' parts of ``record`` into it (and remove the parts)."""
    from net.telemetry import merge_recordings, role_path

    if record is not None:
        parts = [role_path(record, r) for r in ("slave", "master", "tuner")]
        parts = [p for p in parts if p.is_file()]
        if parts:
            merge_recordings(parts, record)
            for p in parts:
                p.unlink()


def _wait_for_master(demo: Demo, stop: StopFlag) -> None:
    """Until the master ends (or a node dies, or a signal): the launcher is off their network."""
    master = demo.child("master").proc
    while not stop and master.poll() is None:
        if any(c.proc.poll() is not None for c in demo.children if c.role != "master"):
            return
        time.sleep(0.1)
