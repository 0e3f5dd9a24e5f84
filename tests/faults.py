"""The fault-injection harness: a real router, slave, tuner and master, a fault, and its schedule.

A :class:`FaultRun` starts the four processes on loopback or each on its own network-namespace
host (:mod:`cathlab.hosts`; the router on the hub, the slave's link over TCP or UDP), with the
carriage tracking a moving target (a 0.2 Hz sine, 0.2-0.8 mm), and an independent observer
(``tests/fault_monitor.py``) on the router's host. A case calls the fault methods (kill, pause,
cut a link, kernel loss bursts, a bandwidth limit, hostile traffic, ...), each of which acts on
the real processes and links and also writes what it did into a :class:`reference.Schedule`;
:meth:`FaultRun.finish` stops everything and hands the observations, the schedule and the
lockstep reference to :mod:`fault_figures`.

Every time is on the monotonic clock, shared by all processes and namespaces of the machine;
the schedule is in source time (s since :attr:`FaultRun.origin`, the master's
``--source-origin``), the clock of the lockstep reference.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

from reference import Schedule

from procs import Cluster, Proc, unique_domain

SCENARIO = "sine"
#: The moving target (0.5 +- 0.3 mm at 0.2 Hz, so every fault meets a moving carriage) and gains
#: near the optimal fixed PID, so excursions measure the fault, not the ringing of base gains.
SETS = ["setpoints.offset_mm=0.5", "setpoints.amplitude_mm=0.3", "setpoints.freq_hz=0.2",
        "setpoints.duration_s=300", "setpoints.window_s=1.0", "network.state_hz=200",
        "controller.axial.kp=1.0", "controller.axial.ki=0.11", "controller.axial.kd=1.0"]
ARGS = [a for s in SETS for a in ("--set", s)]
#: Source time at which scheduled (channel-model) faults start: the processes are up by then
#: (usually tracking by ~8.5 s; on a loaded machine once only at 13.6 s, hence the margin).
FAULT_AT = 16.0
TESTS = Path(__file__).resolve().parent
#: The directions a node's link carries towards the slave (what a cut of it removes).
INTO_SLAVE = {"slave": ("master_to_slave", "tuner_to_slave"), "tuner": ("tuner_to_slave",),
              "master": ("master_to_slave",), "router": ("master_to_slave", "tuner_to_slave")}


class Loopback:
    """The processes on this host's loopback, through one router (:class:`procs.Cluster`)."""

    name = "loopback"

    def __init__(self, workdir: Path, link: str = "tcp") -> None:
        if link != "tcp":
            raise ValueError(f"link = {link!r}: loopback runs use tcp")
        self.workdir = workdir
        self.cluster = Cluster(workdir)
        self.domain = self.cluster.domain
        self.tool_endpoint = self.cluster.endpoint

    def start(self, role: str, args: list[str], name: str, launcher: list[str] | None = None
              ) -> Proc:
        p = Proc(role, [*args, "--connect", self.cluster.endpoint, "--domain", self.domain],
                 self.workdir, name, launcher=launcher)
        self.cluster.procs.append(p)
        return p

    def tool(self, name: str, argv: list[str]) -> Proc:
        p = Proc("tool", argv, self.workdir, name, launcher=[sys.executable])
        self.cluster.procs.append(p)
        return p

    @property
    def router(self) -> Proc:
        return self.cluster.router

    def restart_router(self, name: str) -> None:
        self.cluster.procs.remove(self.cluster.router)
        self.cluster.router = self.cluster.start("router", ["--listen", self.cluster.endpoint],
                                                 name=name)

    def close(self) -> None:
        self.cluster.close()


class OnHosts:
    """Router, slave, tuner and master each on a network-namespace host of its own (the router
    on the hub, listening on TCP and UDP), the slave's link over ``link``; the tools (monitor,
    injector) on the router's host."""

    def __init__(self, workdir: Path, link: str = "tcp") -> None:
        from cathlab.hosts import Hosts

        if link not in ("tcp", "udp"):
            raise ValueError(f"link = {link!r}: expected 'tcp' or 'udp'")
        self.name = f"hosts, slave over {link.upper()}"
        self.workdir, self.link = workdir, link
        self.hosts = Hosts(["slave", "tuner", "master"], net=234)
        self.hosts.create()
        self.domain = unique_domain()
        self.tool_endpoint = "tcp/127.0.0.1:7447"
        self.procs: list[Proc] = []
        try:
            self.router = self._router("router")
        except BaseException:
            self.close()
            raise

    def _router(self, name: str) -> Proc:
        p = Proc("router", ["--listen", "tcp/0.0.0.0:7447", "--listen", "udp/0.0.0.0:7447"],
                 self.workdir, name, prefix=self.hosts.prefix("router"))
        self.procs.append(p)
        p.wait_line(lambda d: d.get("state") == "up")
        return p

    def start(self, role: str, args: list[str], name: str, launcher: list[str] | None = None
              ) -> Proc:
        ep = self.hosts.hub_endpoint(role, proto=self.link if role == "slave" else "tcp")
        p = Proc(role, [*args, "--connect", ep, "--domain", self.domain], self.workdir, name,
                 prefix=self.hosts.prefix(role), launcher=launcher)
        self.procs.append(p)
        return p

    def tool(self, name: str, argv: list[str]) -> Proc:
        p = Proc("tool", argv, self.workdir, name, prefix=self.hosts.prefix("router"),
                 launcher=[sys.executable])
        self.procs.append(p)
        return p

    def restart_router(self, name: str) -> None:
        self.router = self._router(name)  # same host, same addresses, same endpoints

    def close(self) -> None:
        for p in reversed(self.procs):
            try:
                p.stop(timeout=10)
            except AssertionError:
                p.kill()
        self.hosts.close()


class FaultRun:
    """Router + slave + tuner + master (+ the observer), faults, and what they did.

    ``model``: channel-model fields per direction (windows in source time) that the real slave
    applies from its start (``--set network.<direction>.<field>=...``) and the reference too.
    ``slave_launcher`` replaces ``python -m cathlab slave`` (the broken slaves of the tests).
    """

    def __init__(self, workdir: Path, *, place: str = "loopback", link: str = "tcp",
                 model: dict[str, dict] | None = None, slave_launcher: list[str] | None = None,
                 ) -> None:
        self.workdir = workdir
        self.origin = time.monotonic()
        self.schedule = Schedule(model={d: dict(f) for d, f in (model or {}).items()})
        self.slave_sets = [a for d, f in (model or {}).items() for k, v in f.items()
                           for a in ("--set", f"network.{d}.{k}={json.dumps(v)}")]
        self.slave_launcher = slave_launcher
        (workdir / "run.json").write_text(json.dumps({"origin": self.origin}))  # for a post-mortem
        self.place = (Loopback if place == "loopback" else OnHosts)(workdir, link)
        self.link = link
        self.t_fault: float | None = None
        self.t_end: float | None = None
        self.restarted: dict[str, int] = {}
        #: the case's fault is one the channel model cannot follow (see fault_figures' vs ref)
        self.align_blackouts = False
        self._open: dict[tuple[int, str], float] = {}
        self.procs: dict[str, Proc] = {}
        self.killed: list[Proc] = []
        try:
            self.monitor = self.place.tool("monitor", [str(TESTS / "fault_monitor.py"),
                                                       self.place.tool_endpoint,
                                                       self.place.domain,
                                                       str(workdir / "monitor.jsonl")])
            self.monitor.wait_line(lambda d: d.get("state") == "ready")
            for role in ("slave", "tuner", "master"):
                self.procs[role] = self._start(role, role)
        except BaseException:
            self.place.close()
            raise

    # -- processes -------------------------------------------------------------------------
    def _start(self, role: str, name: str) -> Proc:
        common = [SCENARIO, *ARGS, "--time-origin", repr(self.origin)]
        extra = {"slave": self.slave_sets,
                 "master": ["--source-origin", repr(self.origin), "--duration", "600"],
                 "tuner": ["--tuner", "fixed"]}[role]
        launcher = self.slave_launcher if role == "slave" else None
        return self.place.start(role, [*common, *extra], name, launcher=launcher)

    def proc(self, role: str) -> Proc:
        return self.place.router if role == "router" else self.procs[role]

    def now_s(self) -> float:
        """Source time now (s since the origin)."""
        return time.monotonic() - self.origin

    def wait_until(self, t_s: float) -> None:
        """Sleep until source time ``t_s`` (fails if that is already past: a slow start)."""
        left = t_s - self.now_s()
        assert left > 0, f"source time {t_s} s already past ({self.now_s():.1f} s): slow start"
        time.sleep(left)

    def wait_running(self, timeout: float = 40.0) -> None:
        """Until the slave has been running and tracking its target within 0.2 mm for 3 s
        (past the transient of its start: a fault then meets the steady state)."""
        from fault_figures import read_monitor

        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            now = time.monotonic()
            recent = [s for s in read_monitor(self.workdir / "monitor.jsonl")["s"]
                      if s["r"] > now - 3.0]
            if (len(recent) > 450 and all(s["m"] == "running" for s in recent)
                    and all(abs(s["x"] - s["sp"]) < 0.2e-3 for s in recent)):
                return
            time.sleep(0.2)
        raise AssertionError("the system never tracked its target; slave stderr:\n"
                             + self.procs["slave"].err.read_text()[-2000:])

    # -- the fault's span --------------------------------------------------------------------
    def begin(self) -> float:
        """Mark the fault's start (the first mark counts); returns its source time."""
        if self.t_fault is None:
            self.t_fault = time.monotonic()
        return self.t_fault - self.origin

    def end(self) -> float:
        """Mark the fault's end (the last mark counts); returns its source time."""
        self.t_end = time.monotonic()
        return self.t_end - self.origin

    def _window(self, what: dict[str, list], key: str, start: bool) -> None:
        """Open (``start``) or close a window of ``what[key]`` at the source time now."""
        if start:
            self._open[(id(what), key)] = self.now_s()
        else:
            what.setdefault(key, []).append((self._open.pop((id(what), key)), self.now_s()))

    def _outage(self, role: str, start: bool) -> None:
        for d in INTO_SLAVE[role]:
            self._window(self.schedule.outages, d, start)

    # -- faults ------------------------------------------------------------------------------
    def kill(self, role: str) -> None:
        """SIGKILL ``role`` (the router: every link to the slave is down until restarted)."""
        self.begin()
        p = self.proc(role)
        os.kill(p.proc.pid, signal.SIGKILL)
        p.proc.wait(timeout=10)
        if role == "router":
            self._outage(role, True)
        else:
            self.killed.append(p)
            self._window(self.schedule.down, role, True)

    def restart(self, role: str) -> None:
        """Start ``role`` afresh (a master resumes its trajectory: same source origin)."""
        n = self.restarted[role] = self.restarted.get(role, 0) + 1
        if role == "router":
            self._outage(role, False)
            self.place.restart_router(f"router{n}")
        else:
            self._window(self.schedule.down, role, False)
            self.procs[role] = self._start(role, f"{role}{n}")
        t = self.end()
        self.wait_back(role, t)

    def wait_back(self, role: str, since_s: float, timeout: float = 60.0) -> float:
        """Until the observer sees ``role`` back after source time ``since_s`` (a restarted
        master's setpoints, slave's or tuner's liveliness token, a router's forwarded States),
        so that a case's settling time starts once it is: a process start took 1.3-2.8 s on an
        idle machine and 4.4-4.8 s under emulated CPU steal. Returns the source time it was
        seen."""
        from fault_figures import read_monitor

        kind, ok = {"master": ("p", lambda d: True),
                    "router": ("s", lambda d: True),
                    "slave": ("l", lambda d: d["role"] == "slave" and d["alive"]),
                    "tuner": ("l", lambda d: d["role"] == "tuner" and d["alive"])}[role]
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            seen = [d["r"] for d in read_monitor(self.workdir / "monitor.jsonl")[kind]
                    if d["r"] - self.origin >= since_s and ok(d)]
            if seen:
                return min(seen) - self.origin
            time.sleep(0.2)
        raise AssertionError(f"{role} not back {timeout:.0f} s after its restart")

    def pause(self, role: str, seconds: float) -> None:
        """SIGSTOP ``role`` for ``seconds``, then SIGCONT (it catches up; a paused router is an
        outage of every link)."""
        self.begin()
        pid = self.proc(role).proc.pid
        os.kill(pid, signal.SIGSTOP)
        if role == "router":
            self._outage(role, True)
        else:
            self._window(self.schedule.stalls, role, True)
        time.sleep(seconds)
        if role == "router":
            self._outage(role, False)
        else:
            self._window(self.schedule.stalls, role, False)
        os.kill(pid, signal.SIGCONT)
        self.end()

    def cut(self, spoke: str, seconds: float) -> None:
        """Take ``spoke``'s link down for ``seconds`` (namespace hosts)."""
        hosts = self.place.hosts
        hosts.cut(spoke)
        self.begin()  # the fault starts when the link is down: `ip link set` takes up to ~0.1 s
        self._outage(spoke, True)
        time.sleep(seconds)
        self._outage(spoke, False)
        hosts.restore(spoke)
        self.end()

    def loss_bursts(self, probability: float, *, bursts: int = 3, on_s: float = 2.0,
                    off_s: float = 2.0) -> None:
        """Kernel packet loss on the slave's link (iptables statistic, both ways, its link's
        protocol), switched on for ``on_s`` and off for ``off_s``, ``bursts`` times. The
        reference gets the channel model of that loss on the same windows (``link`` = the
        link's transport: a lost TCP packet is a retransmission, a lost UDP one a lost message)."""
        hosts = self.place.hosts
        windows = []
        self.begin()
        for i in range(bursts):
            hosts.set_loss("slave", probability, direction="both", proto=self.link)
            a = self.now_s()
            time.sleep(on_s)
            hosts.clear_loss("slave")
            windows.append([a, self.now_s()])
            if i < bursts - 1:
                time.sleep(off_s)
        self.end()
        self.align_blackouts = True
        for d in INTO_SLAVE["slave"]:
            self.schedule.model.setdefault(d, {}).update(loss=probability, link=self.link,
                                                         active=windows)

    def rate(self, spoke: str, rate: str, seconds: float) -> None:
        """A ``tbf`` bandwidth limit on ``spoke``'s link for ``seconds`` (the model has no
        bandwidth: the reference is the unimpaired run)."""
        hosts = self.place.hosts
        self.begin()
        hosts.set_rate(spoke, rate)
        time.sleep(seconds)
        hosts.clear_qdisc(spoke)
        self.end()

    def inject(self, kind: str, seconds: float = 3.0) -> dict:
        """Hostile traffic from ``tests/fault_inject.py`` on the router's host; the fault spans
        the injection (the reference: the run without it, which is what the slave must do)."""
        tool = self.place.tool(f"inject-{kind}", [str(TESTS / "fault_inject.py"), kind,
                                                  self.place.tool_endpoint, self.place.domain,
                                                  repr(seconds)])
        start = tool.wait_line(lambda d: d.get("state") == "start", timeout=30)
        done = tool.wait_line(lambda d: d.get("state") == "done", timeout=60 + seconds)
        assert tool.wait(timeout=30) == 0, tool.err.read_text()[-2000:]
        self.t_fault, self.t_end = start["t"], done["t"]
        return done

    # -- the end -----------------------------------------------------------------------------
    def finish(self, case: str, expect, settle_s: float = 5.0) -> dict:
        """Let the system settle, stop it, and return the case's row (:mod:`fault_figures`)."""
        from fault_figures import figures

        time.sleep(settle_s)
        t_stop = time.monotonic()
        alive = self.procs["slave"].proc.poll() is None
        for role in ("master", "tuner", "slave"):
            try:
                self.procs[role].stop(timeout=15)
            except AssertionError:
                alive = False
        time.sleep(0.3)  # the last states reach the observer
        self.monitor.stop(timeout=10)
        self.place.close()
        slaves = [p for p in self.place_procs() if p.role == "slave"]
        return figures(self, case, expect, slaves=slaves, t_stop=t_stop, alive=alive)

    def place_procs(self) -> list[Proc]:
        procs = self.place.cluster.procs if isinstance(self.place, Loopback) else self.place.procs
        return list(procs)

    def close(self) -> None:
        """Leave nothing behind (also after a failed case)."""
        self.place.close()

