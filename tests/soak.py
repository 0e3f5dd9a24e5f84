"""The soak: every process for a long time, with a moving target, recording, tuner restarts and
link flaps, and what it costs them in memory, deadlines and lost States.

``python tests/soak.py --minutes 30 --out DIR [--json docs/soak.json]`` (``make soak MINUTES=30``);
``tests/test_soak.py`` runs a 2-minute version, and the same plan with a slave that leaks, which
the memory criterion must catch.

The run: router, slave, tuner and master each on its own network-namespace host
(:class:`faults.OnHosts`, the slave's link over TCP), the observer ``tests/soak_monitor.py`` on
the router's host. The slave tracks the fault suite's 0.2 Hz sine (0.5 +- 0.3 mm) at 1 kHz and
sends States at ``state_hz``; the tuner runs the shipped DRL policy; slave, master and each tuner
record to ``.rrd`` files. Every ``tuner_restart_s`` the tuner is stopped (SIGTERM) and a new one
started; every ``flap_every_s`` the link of the master or of the tuner (in turn) goes down for
``flap_s``. The slave's own link is never touched: the States it sends cross an unimpaired link.

What it reports (:func:`figures`), each judged by :data:`CRITERIA`:

* RSS per process, sampled every ``sample_s`` (psutil): the median of the samples just
  after ``warmup_s`` against the median of the last ones. The tuner, restarted, is judged across
  its instances: the last instance's RSS at its end against the first one's at its end (the
  same age), so a leak in what the tuner is handed at start-up shows;
* States received by the observer against the slave's ``states_sent``;
* the slave's deadline misses, miss bursts and longest burst (after its 1 s warm-up);
* each recording's size and ``rerun rrd verify`` (the processes' files have no footer, see
  :class:`cathlab.options.RecordOptions`), and all of them merged into one, with its footer;
* tracking error ``|x - sp|`` per 10 s window (mean and max), early against late;
* every process up to the end and out with status 0 on SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
import uuid
from dataclasses import asdict, dataclass
from pathlib import Path

TESTS = Path(__file__).resolve().parent
sys.path.insert(0, str(TESTS))
sys.path.insert(0, str(TESTS.parent))

from faults import SCENARIO, SETS, OnHosts  # noqa: E402

from procs import ROOT, Proc  # noqa: E402

POLICY = ROOT / "policies" / "paper-drl.pt"
#: Bounds of the criteria (the issue's: RSS growth <= 10 % per process after warm-up, >= 99.9 %
#: of the States sent received on an unimpaired link).
MAX_RSS_GROWTH_PCT = 10.0
MIN_STATES_RECEIVED_PCT = 99.9


@dataclass(frozen=True)
class Plan:
    """What a soak does, and when (seconds of wall time since its processes are up)."""

    minutes: float
    warmup_s: float = 60.0
    tuner_restart_s: float = 60.0
    flap_every_s: float = 45.0
    flap_s: float = 1.0
    state_hz: float | None = None  # None: the scenario's (100 Hz)
    sample_s: float = 2.0
    window_s: float = 10.0

    @property
    def process_s(self) -> float:
        """How long the setpoint table and the master last: the soak plus 2 min of slack for
        start-up and shut-down (they must outlive it)."""
        return self.minutes * 60 + 120

    @classmethod
    def for_minutes(cls, minutes: float, **kw) -> Plan:
        """The default plan of a ``minutes``-long soak: the warm-up is a tenth of it (30 s to
        3 min); a short soak restarts and flaps more often, so it still meets several of each."""
        if not minutes > 0:
            raise ValueError(f"minutes = {minutes!r}: expected > 0")
        short = minutes < 10
        base = {"warmup_s": min(max(0.1 * minutes * 60, 30.0), 180.0),
                "tuner_restart_s": 30.0 if short else 60.0,
                "flap_every_s": 20.0 if short else 45.0}
        return cls(minutes=minutes, **{**base, **kw})


def _rss_kb(pid: int) -> int | None:
    """Resident set size in kB (``None``: the process is gone)."""
    import psutil

    try:
        return psutil.Process(pid).memory_info().rss // 1024
    except psutil.Error:
        return None


class Soak:
    """One soak run in ``workdir`` (see the module docstring); :meth:`run` returns its figures."""

    def __init__(self, workdir: Path, plan: Plan, *, slave_launcher: list[str] | None = None,
                 log=print) -> None:
        self.workdir, self.plan, self.log = workdir, plan, log
        self.slave_launcher = slave_launcher
        self.rss: dict[str, list[tuple[float, int]]] = {}
        self.tuners: list[tuple[str, Proc]] = []
        self.flaps: list[tuple[float, str]] = []
        self.exits: dict[str, int | None] = {}

    def _sets(self) -> list[str]:
        sets = [s for s in SETS if not s.startswith(("setpoints.duration_s", "network.state_hz"))]
        sets.append(f"setpoints.duration_s={self.plan.process_s:g}")
        if self.plan.state_hz is not None:
            sets.append(f"network.state_hz={self.plan.state_hz:g}")
        return [a for s in sets for a in ("--set", s)]

    def _start(self, role: str, name: str) -> Proc:
        extra = {"slave": [],
                 "master": ["--source-origin", repr(self.origin),
                            "--duration", f"{self.plan.process_s:g}"],
                 "tuner": ["--tuner", "drl", "--policy", str(POLICY)]}[role]
        args = [SCENARIO, *self._sets(), "--time-origin", repr(self.origin),
                "--record", str(self.workdir / f"{name}.rrd"), "--recording-id", self.recording_id,
                *extra]
        launcher = self.slave_launcher if role == "slave" else None
        return self.place.start(role, args, name, launcher=launcher)

    def _sample(self, now: float, procs: dict[str, Proc]) -> None:
        for name, p in procs.items():
            kb = _rss_kb(p.proc.pid) if p.proc.poll() is None else None
            if kb is not None:
                self.rss.setdefault(name, []).append((now, kb))

    @staticmethod
    def _wait_tracking(path: Path, timeout: float) -> None:
        """Until the observer has seen a window with States and setpoints (the slave is up and
        the master's target reaches it)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if path.exists():
                for line in path.read_text().splitlines():
                    w = json.loads(line)
                    if w.get("states") and w.get("setpoints"):
                        return
            time.sleep(0.5)
        raise AssertionError("the soak's processes never came up: the observer saw no "
                             "States and setpoints")

    def run(self) -> dict:
        plan, wd = self.plan, self.workdir
        self.origin = time.monotonic()
        self.recording_id = f"soak-{uuid.uuid4().hex[:8]}"
        self.place = place = OnHosts(wd, link="tcp")
        try:
            monitor = place.tool("monitor", [str(TESTS / "soak_monitor.py"), place.tool_endpoint,
                                             place.domain, str(wd / "monitor.jsonl"),
                                             repr(plan.window_s)])
            monitor.wait_line(lambda d: d.get("state") == "ready")
            slave = self._start("slave", "slave")
            master = self._start("master", "master")
            tuner = self._start("tuner", "tuner0")
            self.tuners.append(("tuner0", tuner))
            self._wait_tracking(wd / "monitor.jsonl", timeout=60)
            t0 = time.monotonic()
            end = t0 + plan.minutes * 60
            next_restart, next_flap, next_sample, flip = (t0 + plan.tuner_restart_s,
                                                          t0 + plan.flap_every_s, t0, 0)
            self.log(f"soak: {plan.minutes:g} min from {time.strftime('%H:%M:%S')}")
            while (now := time.monotonic()) < end:
                if now >= next_sample:
                    self._sample(now - t0, {"router": place.router, "slave": slave,
                                            "master": master, "monitor": monitor,
                                            self.tuners[-1][0]: self.tuners[-1][1]})
                    next_sample += plan.sample_s
                    for name, p in (("slave", slave), ("master", master), ("router", place.router)):
                        if p.proc.poll() is not None:
                            raise AssertionError(f"{name} exited during the soak: "
                                                 + p.err.read_text()[-2000:])
                if now >= next_restart:
                    name, old = self.tuners[-1]
                    self.exits[name] = old.stop(timeout=15)
                    new = f"tuner{len(self.tuners)}"
                    self.tuners.append((new, self._start("tuner", new)))
                    next_restart += plan.tuner_restart_s
                if now >= next_flap:
                    spoke = ("master", "tuner")[flip % 2]
                    flip += 1
                    place.hosts.cut(spoke)
                    time.sleep(plan.flap_s)
                    place.hosts.restore(spoke)
                    self.flaps.append((now - t0, spoke))
                    next_flap += plan.flap_every_s
                time.sleep(0.05)
            last, tuner = self.tuners[-1]
            for name, p in (("master", master), (last, tuner), ("slave", slave)):
                self.exits[name] = p.stop(timeout=20)
            time.sleep(0.5)  # the last States reach the observer
            self.exits["monitor"] = monitor.stop(timeout=10)
            summary = slave.result()
        finally:
            place.close()
        with open(wd / "rss.csv", "w") as f:  # every sample, for a look at the trend
            f.write("process,t_s,rss_kb\n")
            f.writelines(f"{n},{t:.1f},{kb}\n" for n, s in self.rss.items() for t, kb in s)
        return figures(self, summary)


def _median(samples: list[tuple[float, int]], lo: float, hi: float) -> float | None:
    v = [kb for t, kb in samples if lo <= t <= hi]
    return statistics.median(v) / 1024 if v else None


def figures(soak: Soak, summary: dict) -> dict:
    """The soak's figures and verdicts (:data:`CRITERIA`) as a JSON-able dict."""
    from net.telemetry import TelemetryError, merge_recordings

    plan, wd = soak.plan, soak.workdir
    span = plan.minutes * 60
    rss = {}
    for name in ("router", "slave", "master", "monitor"):
        s = soak.rss.get(name, [])
        warm = _median(s, plan.warmup_s, plan.warmup_s + 10 * plan.sample_s)
        end = _median(s, span - 10 * plan.sample_s, span + 1)
        rss[name] = _growth(warm, end)
    ends = [soak.rss[n][-1][1] / 1024 for n, _ in soak.tuners if soak.rss.get(n)]
    rss["tuner (first vs last instance)"] = _growth(ends[0] if ends else None,
                                                    ends[-1] if ends else None)
    lines = [json.loads(x) for x in (wd / "monitor.jsonl").read_text().splitlines() if x]
    windows = [d for d in lines if d["k"] == "w"]
    got = next((d["states"] for d in lines if d["k"] == "end"), {}).get(summary.get("id"), 0)
    sent = summary["states_sent"]
    recordings = {}
    parts = sorted(wd.glob("*.*.rrd"))  # the processes' files (no footer: see RecordOptions)
    for p in parts:
        recordings[p.name] = {"mb": p.stat().st_size / 2**20,
                              "verified": _verified(p, soak.log, check_footers=False)}
    t0 = time.perf_counter()
    try:  # and all of them as one recording, with its footer
        merge_recordings(parts, wd / "soak.rrd")
        merged = {"mb": (wd / "soak.rrd").stat().st_size / 2**20,
                  "verified": _verified(wd / "soak.rrd", soak.log, check_footers=True)}
    except (TelemetryError, ValueError, OSError) as e:
        soak.log(f"merge: {e}")
        merged = {"mb": 0.0, "verified": False}
    merged["merge_s"] = time.perf_counter() - t0
    errs = [w["err_mean_mm"] for w in windows if w["err_mean_mm"] is not None]
    third = max(1, len(errs) // 3)
    from cathlab.scenario import load_scenario, resolve_scenario

    state_hz = plan.state_hz or load_scenario(resolve_scenario(SCENARIO)).network.state_hz
    out = {
        "plan": asdict(plan),
        "state_hz": state_hz,
        "rss": rss,
        "states_sent": sent,
        "states_received": got,
        "states_received_pct": 100.0 * got / sent if sent else 0.0,
        "deadline_miss_pct": summary["miss_rate"] * 100,
        "miss_bursts": summary["miss_bursts"],
        "longest_burst_ticks": summary["miss_burst_max"],
        "lateness_us_p99": summary["lateness_us_p99"],
        "recordings": recordings,
        "merged_recording": merged,
        "recording_mb_per_min": sum(r["mb"] for r in recordings.values()) / plan.minutes,
        "tracking_err_mean_mm_first_third": statistics.fmean(errs[:third]) if errs else None,
        "tracking_err_mean_mm_last_third": statistics.fmean(errs[-third:]) if errs else None,
        "tracking_err_max_mm": max((w["err_max_mm"] for w in windows), default=None),
        "nonfinite": sum(w["nonfinite"] for w in windows),
        "tuner_restarts": len(soak.tuners) - 1,
        "link_flaps": len(soak.flaps),
        "exits": soak.exits,
        "slave_events": len(summary.get("events", [])),
    }
    out["failed"] = [name for name, ok in CRITERIA.items() if not ok(out)]
    return out


def _verified(path: Path, log, *, check_footers: bool) -> bool:
    from net.telemetry import TelemetryError, verify_recording

    try:
        verify_recording(path, check_footers=check_footers, timeout_s=600)
        return True
    except TelemetryError as e:
        log(str(e))
        return False


def _growth(warm: float | None, end: float | None) -> dict:
    g = (end / warm - 1) * 100 if warm and end else None
    return {"warm_mb": warm, "end_mb": end, "growth_pct": g}


#: The checks a soak must pass (name -> check of its figures).
CRITERIA = {
    f"RSS growth <= {MAX_RSS_GROWTH_PCT:g} % per process": lambda f: all(
        r["growth_pct"] is not None and r["growth_pct"] <= MAX_RSS_GROWTH_PCT
        for r in f["rss"].values()),
    f"States received >= {MIN_STATES_RECEIVED_PCT:g} % of sent": lambda f: (
        f["states_received_pct"] >= MIN_STATES_RECEIVED_PCT),
    "every recording verifies": lambda f: bool(f["recordings"]) and all(
        r["verified"] for r in f["recordings"].values()) and f["merged_recording"]["verified"],
    "every process ran to the end and exited cleanly": lambda f: all(
        code == 0 for code in f["exits"].values()),
    "no non-finite value on the wire": lambda f: f["nonfinite"] == 0,
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="tests/soak.py", description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--out", type=Path, required=True, help="folder for the run's files")
    ap.add_argument("--json", type=Path, help="also write the figures here (docs/soak.json)")
    a = ap.parse_args(argv)
    if not a.minutes > 0:
        print(f"tests/soak.py: --minutes {a.minutes}: expected > 0", file=sys.stderr)
        return 2
    a.out.mkdir(parents=True, exist_ok=True)
    fig = Soak(a.out, Plan.for_minutes(a.minutes)).run()
    fig = {"minutes": a.minutes, "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
           **fig}
    text = json.dumps(fig, indent=1)
    (a.out / "soak.json").write_text(text)
    if a.json:
        a.json.write_text(text + "\n")
    print(text)
    print("soak: " + ("passed" if not fig["failed"] else "FAILED " + ", ".join(fig["failed"])))
    return 1 if fig["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
