"""The fault-injection harness: a real router, slave, tuner and master, a fault, and the figures.

One :class:`FaultRun` starts the four processes on loopback, holds the carriage at a constant
target, watches the slave's state and safety events from a separate Zenoh session, injects one
fault, and reports what the slave did: the modes it went through, the largest excursion from
the target, the time to detect the fault and to recover, the deadline-miss rate, and checks that
hold for every case (no crash, no NaN, position within limits, no stale setpoint applied).
"""

from __future__ import annotations

import os
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from net import State, Status, decode
from procs import ROOT, Cluster

SCENARIO = str(ROOT / "scenarios" / "constant.toml")
TARGET_MM = 0.5
# Gains near the optimal fixed PID (settles in ~1 s), so excursions measure the fault, not the
# ringing of the paper's base gains.
COMMON = ["--set", "setpoints.value_mm=0.5", "--set", "setpoints.duration_s=600",
          "--set", "network.state_hz=200", "--set", "controller.axial.kp=1.0",
          "--set", "controller.axial.ki=0.11", "--set", "controller.axial.kd=1.0"]

#: Rows of the report, filled by the tests, written by conftest when asked to.
REPORT: list[dict] = []


@dataclass
class Observed:
    states: list[tuple[float, State]] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)
    alive: list[tuple[float, str, bool]] = field(default_factory=list)
    rejects: int = 0


class Monitor(threading.Thread):
    """Collects states, safety events and liveliness changes with receive times."""

    def __init__(self, cluster: Cluster) -> None:
        super().__init__(daemon=True)
        self.cluster = cluster
        self.obs = Observed()
        self.stop_flag = threading.Event()
        self.ready = threading.Event()

    def run(self) -> None:
        keys = self.cluster.keys()
        with self.cluster.bus() as bus:
            states = bus.subscribe(keys.state)
            status = bus.subscribe(keys.status("slave"))
            watch = bus.watch_liveliness(keys.liveliness("*", "*"))
            self.ready.set()
            while not self.stop_flag.is_set():
                now = time.monotonic()
                for p in states.drain(now):
                    try:
                        self.obs.states.append((now, decode(p, State)))
                    except ValueError:
                        self.obs.rejects += 1
                for p in status.drain(now):
                    try:
                        st = decode(p, Status)
                    except ValueError:
                        continue
                    if st.note:
                        self.obs.events.append((now, st.note))
                for key, alive in watch.drain():
                    self.obs.alive.append((now, key.split("/")[2], alive))
                time.sleep(0.002)


class FaultRun:
    """Router + slave + tuner + master, one fault, the figures."""

    def __init__(self, workdir: Path, *, slave_args: list[str] = (), master_args: list[str] = (),
                 outage: tuple[float, float] | None = None):
        self.cluster = Cluster(workdir)
        self.t0 = time.monotonic()
        self.slave_args = [*COMMON, *slave_args]
        if outage is not None:  # master->slave outage window, seconds after t0
            self.slave_args += ["--set", f"network.master_to_slave.outages=[[{outage[0]}, "
                                f"{outage[1]}]]", "--time-origin", repr(self.t0)]
        self.master_args = [*COMMON, *master_args]
        self.monitor = Monitor(self.cluster)
        self.monitor.start()
        assert self.monitor.ready.wait(30)
        self.slave = self.start("slave")
        self.tuner = self.start("tuner")
        self.master = self.start("master")
        self.t_fault: float | None = None
        self.t_recover_from: float | None = None
        self.restarted: dict[str, int] = {}

    def start(self, role: str, name: str | None = None):
        args = {"slave": self.slave_args, "master": self.master_args}.get(role, COMMON)
        return self.cluster.start(role, [SCENARIO, *args], name=name)

    def proc(self, role: str):
        return {"slave": self.slave, "tuner": self.tuner, "master": self.master,
                "router": self.cluster.router}[role]

    def wait_running(self, timeout: float = 40.0) -> None:
        """Until the slave has tracked the target within 0.01 mm for a whole second."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            now = time.monotonic()
            recent = [s for t, s in self.monitor.obs.states if t > now - 1.0]
            if (len(recent) > 100 and all(s.mode == "running" for s in recent)
                    and all(abs(s.x * 1e3 - TARGET_MM) < 0.01 for s in recent)):
                return
            time.sleep(0.05)
        raise AssertionError("the system never reached its target; slave stderr:\n"
                             + self.slave.err.read_text()[-2000:])

    # -- faults ----------------------------------------------------------------------------
    def mark_fault(self) -> None:
        self.t_fault = time.monotonic()

    def kill(self, role: str) -> None:
        self.mark_fault()
        p = self.proc(role).proc
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=10)

    def restart(self, role: str) -> None:
        self.t_recover_from = time.monotonic()
        n = self.restarted.get(role, 0) + 1
        self.restarted[role] = n
        if role == "router":
            old = self.cluster.router
            self.cluster.procs.remove(old)
            self.cluster.router = self.cluster.start("router", ["--listen", self.cluster.endpoint],
                                                     name=f"router{n}")
        else:
            setattr(self, role, self.start(role, name=f"{role}{n}"))

    def pause(self, role: str, seconds: float) -> None:
        self.mark_fault()
        p = self.proc(role).proc
        os.kill(p.pid, signal.SIGSTOP)
        time.sleep(seconds)
        self.t_recover_from = time.monotonic()
        os.kill(p.pid, signal.SIGCONT)

    # -- figures ---------------------------------------------------------------------------
    def finish(self, case: str, settle_s: float = 5.0) -> dict:
        time.sleep(settle_s)
        t_end = time.monotonic()  # events after this are the orderly shutdown, not the fault
        alive_at_end = {r: self.proc(r).proc.poll() is None for r in ("slave", "tuner", "master")}
        self.monitor.stop_flag.set()
        self.monitor.join(timeout=10)
        slave_summary = None
        for p in [self.master, self.tuner, self.slave]:
            p.stop()
        slave_summary = self.slave.result()
        self.cluster.close()
        obs = self.monitor.obs
        tf = self.t_fault
        assert tf is not None
        after = [(t, s) for t, s in obs.states if t >= tf]
        xs = np.array([s.x for _, s in obs.states])
        # What the slave did, from its own event log (a dead router also cuts the monitor off);
        # a slave that was itself killed reports through its successor and the monitor.
        events = [(t, e) for t, e in slave_summary.get("events", []) if tf <= t <= t_end]
        if "slave" in self.restarted:
            events = [(t, e) for t, e in obs.events if tf <= t <= t_end]
        obs.events = events
        modes = ["running"]
        for _, e in events:
            if " -> " in e:
                modes.append(e.split(" -> ")[1].split(":")[0])
        excursion = max((abs(s.x * 1e3 - TARGET_MM) for _, s in after), default=float("nan"))
        detect = self._detect_time(case, obs, tf)
        recover = self._recover_time(obs, self.t_recover_from or tf)
        # stale setpoints never applied: the applied seq never goes back for one sender
        seqs: dict[tuple[str, str | None], int] = {}
        stale_applied = 0
        for _, s in obs.states:  # per (slave, master) pair the applied seq never goes back
            key = (s.sender, s.sp_sender)
            if s.sp_seq >= 0 and s.sp_seq < seqs.get(key, -1):
                stale_applied += 1
            seqs[key] = max(seqs.get(key, -1), s.sp_seq)
        row = {
            "case": case,
            "slave did": " -> ".join(modes),
            "max excursion (mm)": excursion,
            "detect (s)": detect,
            "recover (s)": recover,
            "deadline misses (%)": slave_summary["miss_rate"] * 100,
            "slave alive": alive_at_end["slave"] or "slave" in self.restarted,
            # every state the slave sent decoded (decoding refuses non-finite values) and
            # carried finite positions and motor commands
            "finite": bool(np.isfinite(xs).all())
            and all(np.isfinite(s.ux) and np.isfinite(s.utheta) for _, s in obs.states),
            "within limits": bool(np.abs(xs).max() <= 0.1 * 1.05) if len(xs) else False,
            "stale applied": stale_applied,
            "events": [e for t, e in obs.events if t >= tf][:6],
        }
        REPORT.append(row)
        return row

    def _detect_time(self, case: str, obs: Observed, tf: float) -> float:
        role = case.split()[-1] if case.split()[-1] in ("master", "tuner", "slave", "router") else ""
        if role == "slave":
            for t, r, alive in obs.alive:
                if t >= tf and r == "slave" and not alive:
                    return t - tf
            # No liveliness event seen (it can be lost when the router drops the dead link's
            # declarations in a burst): the state stream's silence is the other signal a master
            # or tuner has. Detected when no state came for 10 state periods.
            last = max((t for t, _ in obs.states if t <= tf + 0.5), default=None)
            return float("nan") if last is None else max(last + 0.05 - tf, 0.0)
        keywords = {"tuner": "tuner lost"}.get(role, "watchdog")
        for t, e in obs.events:
            if t >= tf and keywords in e:
                return t - tf
        for t, s in obs.states:  # a state after the fault already showing the reaction
            if t >= tf and s.mode in ("hold", "stopped"):
                return t - tf
        return float("nan")

    def _recover_time(self, obs: Observed, t0: float) -> float:
        for t, s in obs.states:
            if t >= t0 and s.mode == "running" and abs(s.x * 1e3 - TARGET_MM) < 0.02:
                return t - t0
        return float("nan")


def write_report(path: Path, rows: list[dict]) -> None:
    """RELIABILITY.md: generated from the fault suite's rows, never typed by hand."""
    cols = ["case", "slave did", "max excursion (mm)", "detect (s)", "recover (s)",
            "deadline misses (%)", "finite", "within limits", "stale applied"]

    def fmt(v):
        if isinstance(v, float):
            return "-" if not np.isfinite(v) else f"{v:.3f}"
        if isinstance(v, bool):
            return "yes" if v else "NO"
        return str(v)

    lines = [
        "# Reliability",
        "",
        "Generated by `make reliability` (the fault-injection suite, `tests/test_faults.py`) on "
        f"{time.strftime('%Y-%m-%d %H:%M', time.gmtime())} UTC; do not edit by hand.",
        "",
        "Each case runs a real router, slave, tuner and master on loopback, holds the carriage at "
        f"{TARGET_MM} mm, injects the fault and watches the slave from another Zenoh session. "
        "*detect*: fault to the slave's reaction (setpoint watchdog, tuner fallback) or, for the "
        "slave itself, to its liveliness token disappearing; *recover*: restart (or end of the "
        "fault) to tracking the target again within 0.02 mm. *max excursion*: largest distance "
        "from the target after the fault (a killed slave restarts its simulated plant at rest at "
        "0, hence 0.5 mm there). *deadline misses*: the slave's 1 kHz loop over the whole case "
        "(a SIGSTOPped slave misses every tick of its pause, then catches up). Safety settings: "
        "watchdog 0.5 s, controlled stop 2 s later, Zenoh lease 1 s, tuner timeout 3 s.",
        "",
        "| " + " | ".join(cols) + " |",
        "|" + "---|" * len(cols),
    ]
    for r in rows:
        lines.append("| " + " | ".join(fmt(r[c]) for c in cols) + " |")
    lines += ["", "Safety events seen per case (first few):", ""]
    for r in rows:
        lines.append(f"- **{r['case']}**: " + ("; ".join(r["events"]) or "none"))
    path.write_text("\n".join(lines) + "\n")
