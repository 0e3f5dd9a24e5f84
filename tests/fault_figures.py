"""The figures of one fault case, and the suite's pass criteria (one place for both).

From the observer's lines (``tests/fault_monitor.py``), the slaves' exit summaries and the
lockstep reference under the case's schedule (:mod:`reference`), :func:`figures` returns the
case's row. Every figure comes from something observed, never from an assumption:

* **detect (s)**: fault start to the first real sign of it, of the kind the case names (an event
  the slave announced, a liveliness token gone, a slave counter rising in its State, a gap in
  the State stream); ``nan`` if none came.
* **vs ref (mm)**: the largest distance after the fault start between the real carriage and the
  reference's (*before*: the same over the 1.5 s before, the two runs' agreement); where a
  process was restarted, that reference restarts it when the real one was back (its loop began,
  or its first setpoint came), not at the command, where a master or the router was paused, it
  resumes it when the real slave applied a setpoint again (a session paused past its lease is
  re-established first), and for a kernel fault the channel model
  cannot follow (iptables loss, which can drop a Zenoh UDP session for seconds) it runs
  unimpaired but for the setpoint blackouts the real slave saw (no new setpoint applied for
  :data:`BLACKOUT_S`) as outages; **fault effect (mm)**: how far the fault
  moved the reference from the unfaulted reference (what a moving target lets a fault show).
* **recover (s)**: from the fault's **end** (the restart command, the link back up, the last
  burst off) until the carriage is within :data:`BAND_MM` (plus the lag allowance) of the
  reference for the rest of the run (``nan``: not by the end). The reference's node or link is
  back at that end, so a real process's start-up, a session's reconnection and the catching up
  count; **start-up (s)**: restart command to the restarted process being back, which the bound
  on *recover* does not count (a Python process's start is the machine's speed, not the
  slave's behaviour).
* **loop lag (s)**: the longest the slave's loop fell behind its plant clock (a CPU stall, then
  the pacer's back-to-back catching up, in which every tick sees the newest setpoint), outside
  the fault and the second after it (two after a fault of the slave itself), so it measures
  the machine's stalls and a loop that blocked during the fault earns nothing; **lag allowance
  (mm)**: the target's top speed times that lag, what such a stall can put between the carriage
  and the reference (which has no CPU to lose). It widens the *vs ref* bound and the recovery
  band; a few micrometres on an idle machine, 0.04 mm for the 109 ms stalls CI once had.
* **non-finite**: values seen, by source: on the wire from the system's own nodes, injected by
  the test, and motor commands the plant refused (from the slaves' summaries; unknown if one is
  missing).
* **limits**: samples outside the envelope of the target and the references +- :data:`MARGIN_MM`
  (and of the rest position 0, where the slave stopped or restarted: the carriage goes there).
* **stale applied**: times the applied setpoint seq of a sender went back (a sender silent for
  :data:`slave.node.RESTART_SILENCE_S` may restart its sequence).
* **gains out of bounds**: States whose axial gains lie outside the slave's gain bounds.

:data:`CRITERIA` are the checks every case must pass; :func:`failed` names the ones a row fails.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from reference import Schedule, reference

from slave.node import RESTART_SILENCE_S

#: Recovered: within this distance of the reference's carriage (the two runs agree to about a
#: micrometre before a fault on an idle machine).
BAND_MM = 0.02
#: Within limits: inside the target's and the reference's envelope widened by this much.
MARGIN_MM = 0.05
#: A setpoint blackout at the slave: no new setpoint applied for longer than this (30 of the
#: master's 100 Hz setpoints in a row; well below the 0.5 s watchdog).
BLACKOUT_S = 0.3


@dataclass(frozen=True)
class Expect:
    """What a case requires beyond the common criteria.

    ``detect``: the sign that must come, ``("event", text)`` (a slave event containing text),
    ``("gone", role)`` (its liveliness token disappears), ``("counter", field)`` (a State
    counter of the observer's lines rises: ``rj`` rejects, ``sd`` stale drops, ``sl`` setpoint
    loss), ``("gap", seconds)`` (no State for that long) or ``("any", [sign, ...])`` (the
    first of those signs), within ``detect_within_s``;
    ``excursion_mm`` bounds *vs ref*; ``modes`` the slave must go through, ``never`` ones it must
    not enter, ``events`` texts its announced events must include.
    """

    detect: tuple[str, object] | None = None
    detect_within_s: float = math.inf
    recover_within_s: float | None = 5.0  # None: measured and reported, not bounded
    excursion_mm: float | None = None
    modes: tuple[str, ...] = ()
    never: tuple[str, ...] = ()
    events: tuple[str, ...] = ()


def read_monitor(path: Path) -> dict[str, list[dict]]:
    """The observer's lines by kind (a line cut short by a kill is skipped)."""
    out: dict[str, list[dict]] = {k: [] for k in "specln"}
    if not path.exists():
        return out
    for line in path.read_text().splitlines():
        try:
            d = json.loads(line)
        except json.JSONDecodeError:
            continue
        out.setdefault(d["k"], []).append(d)
    return out


def _scenario():
    from faults import SCENARIO, SETS

    from cathlab.scenario import load_scenario, resolve_scenario

    return load_scenario(resolve_scenario(SCENARIO), overrides=SETS)


def _detect(kind: str, arg, obs: dict, events: list, tf: float) -> float:
    if kind == "any":  # the first of several signs
        times = [_detect(*sign, obs, events, tf) for sign in arg]
        return min((t for t in times if not math.isnan(t)), default=math.nan)
    if kind == "event":
        return next((t - tf for t, e in events if t >= tf and arg in e), math.nan)
    if kind == "gone":
        return next((d["r"] - tf for d in obs["l"]
                     if d["r"] >= tf and d["role"] == arg and not d["alive"]), math.nan)
    states = obs["s"]
    if kind == "counter":
        base = max((s[arg] or 0.0 for s in states if s["r"] < tf), default=0.0)
        return next((s["r"] - tf for s in states if s["r"] >= tf and (s[arg] or 0.0) > base),
                    math.nan)
    if kind == "gap":
        r = sorted(s["r"] for s in states)
        for a, b in zip(r, r[1:], strict=False):
            if b >= tf and b - a > arg and a + arg >= tf:
                return a + arg - tf
        return math.nan
    raise ValueError(f"detect kind {kind!r}: expected event, gone, counter, gap or any")


def _stale(states: list[dict]) -> int:
    """Applied setpoint seqs that went back, per (slave, setpoint sender)."""
    best: dict[tuple, tuple[int, float]] = {}  # -> (highest seq, source time it was reached)
    n = 0
    for s in states:
        if s["q"] < 0:
            continue
        key = (s["id"], s["ss"])
        q, t = best.get(key, (-1, -math.inf))
        if s["q"] < q and s["t"] - t < RESTART_SILENCE_S:
            n += 1
        elif s["q"] > q or s["t"] - t >= RESTART_SILENCE_S:
            best[key] = (s["q"], s["t"])
    return n


def _recover(tau: np.ndarray, dist_mm: np.ndarray, te: float, band_mm: float = BAND_MM
             ) -> float:
    after = tau >= te
    if not after.any() or tau[after].max() < te + 1.0:
        return math.nan  # too little seen after the fault to say
    bad = after & ~(dist_mm < band_mm)  # NaN (no reference) counts as out of band
    if not bad.any():
        return 0.0
    last = tau[bad].max()
    later = tau[after & (tau > last)]
    if not len(later) or later.max() - last < 0.5:
        return math.nan  # still out of band at the end
    return float(later.min() - te)


def _modes(events: list, tf: float) -> str:
    modes = ["running"]
    for t, e in events:
        if t >= tf and " -> " in e:
            modes.append(e.split(" -> ")[1].split(":")[0])
    return " -> ".join(modes)


def figures(run, case: str, expect: Expect, *, slaves: list, t_stop: float, alive: bool) -> dict:
    """The row of a finished :class:`faults.FaultRun` (see the module docstring)."""
    obs = read_monitor(run.workdir / "monitor.jsonl")
    origin, tf = run.origin, run.t_fault
    assert tf is not None, "the case never marked its fault"
    te = run.t_end or tf
    summaries = [_result(p) for p in slaves if p not in run.killed]
    known = [s for s in summaries if s is not None]
    states = sorted((s for s in obs["s"] if s["r"] <= t_stop), key=lambda s: s["t"])
    assert states, "the observer saw no State at all"
    # each sample on its plant's clock: sim time since the slave's loop began (the least
    # lagged sample's t - sim_t), so a CPU stall of the slave shows as deadline misses, not as
    # a carriage displaced in time; the reference uses the same clock
    began: dict[str, float] = {}
    for s in states:
        began[s["id"]] = min(began.get(s["id"], math.inf), s["t"] - s["st"])
    tau = np.array([began[s["id"]] + s["st"] for s in states]) - origin
    order = np.argsort(tau, kind="stable")
    states = [states[i] for i in order]
    tau = tau[order]
    x = np.array([s["x"] for s in states])
    sc = _scenario()
    until = float(tau.max()) + 0.1
    # the real slave had no setpoint until the master's first one arrived: nor has the reference
    masters = {d["key"].split("/")[4] for d in obs["l"] if d["role"] == "master"}
    first = min((d["r"] for d in obs["p"] if d["id"] in masters), default=origin) - origin
    start = {"master_to_slave": [(0.0, first)]} if first > 0 else {}
    sched = run.schedule
    faulted = Schedule(outages=_merge(start, sched.outages), model=sched.model, down=sched.down,
                       stalls=sched.stalls)
    ref, clean = reference(sc, faulted, until), reference(sc, Schedule(outages=start), until)
    # recovery: against the reference whose node is back at the restart command
    dist = np.abs(x - ref.at(tau)) * 1e3
    # vs ref and the limits: against the one whose restarted node is back when the real one was
    back = _down_until_back(sched.down, began, obs, masters, origin)
    tf_s, te_s = tf - origin, te - origin
    gaps = _blackouts(states, tau, tf_s)
    if run.align_blackouts:  # a kernel fault the model cannot follow: what really got through
        aligned = reference(sc, replace(faulted, down=back, model={}, outages=_merge(
            faulted.outages, {"master_to_slave": gaps})), until)
    else:
        # a paused master or router: its setpoints flowed again when the slave applied one
        held = replace(faulted, down=back, stalls=_ended_when_applied(faulted.stalls, "master",
                                                                     gaps),
                       outages=_ended_when_applied(faulted.outages, "master_to_slave", gaps))
        aligned = reference(sc, held, until) if held != faulted else ref
    dist_al = np.abs(x - aligned.at(tau)) * 1e3
    target = sc.source(sc.seed).axial_at(tau)
    # what the reference cannot model: the slave's loop falling behind its plant clock (CPU
    # stalls; the pacer then runs the missed ticks back to back, each seeing the newest
    # setpoint), worth at most the target's speed times that lag. Measured outside the fault
    # (and 1 s after; 2 s after a fault of the slave itself), so it is the machine's stalls:
    # a slave whose loop blocked during the fault earns no allowance for it
    quiet = [(tf_s, te_s + 1.0)] + [(a, b + 2.0) for w in (sched.down, sched.stalls)
                                    for a, b in w.get("slave", [])]
    lag_s = _loop_lag(_lag(states, tau, origin), tau, first, quiet)
    allowance = _target_speed_mm_s(sc, until) * lag_s
    startup = max([b1 - b0 for role in back for (_, b0), (_, b1) in
                   zip(sched.down[role], back[role], strict=True)], default=0.0)
    before, after = (tau >= tf_s - 1.5) & (tau < tf_s), tau >= tf_s
    # what the slaves did: their own event logs; a killed one's through the observer
    ids = {s.get("id") for s in known}
    events = sorted([(t, e) for s in known for t, e in s.get("events", [])]
                    + [(d["r"], d["note"]) for d in obs["e"] if d["id"] not in ids])
    events = [(t, e) for t, e in events if t <= t_stop]
    system = {d["key"].split("/")[4] for d in obs["l"]} | {s["id"] for s in states}
    wire = [d for d in obs["n"] if d["r"] <= t_stop]
    actuator = (sum(s["nonfinite_commands"] for s in known)
                if len(known) == len(summaries) and all(s.get("nonfinite_commands") is not None
                                                        for s in known) else None)
    grid = slice(max(0, int((tf_s - 2.0) / ref.dt)), None)  # the reference's own samples
    win = tau >= tf_s - 2.0
    did = _modes(events, tf)
    # a stopped slave lets go of the carriage (the spring returns it towards rest at 0), and a
    # restarted one starts there: then the rest position is inside the envelope too
    rest = [0.0] if "stopped" in did or run.restarted.get("slave") else []
    env = np.concatenate([target[win], ref.x[grid], aligned.x[grid], rest])
    lo, hi = np.nanmin(env) - MARGIN_MM * 1e-3, np.nanmax(env) + MARGIN_MM * 1e-3
    k0 = int(round(tf_s / ref.dt))
    b = sc.controller.gain_bounds
    sent = sum(s.get("states_sent", 0) for s in known)
    got = sum(1 for st in obs["s"] if st["id"] in ids)  # to the end: the last are counted too
    row = {
        "case": case,
        "place": run.place.name,
        "slave did": did,
        "detect (s)": (_detect(*expect.detect, obs, events, tf) if expect.detect else math.nan),
        "vs ref before (mm)": _nanmax(dist_al[before]),
        "vs ref (mm)": _nanmax(dist_al[after]),
        "fault effect (mm)": _nanmax(np.abs(ref.x[k0:] - clean.x[k0:]) * 1e3),
        "recover (s)": _recover(tau, dist, te_s, BAND_MM + allowance),
        "start-up (s)": startup,
        "loop lag (s)": lag_s,
        "lag allowance (mm)": allowance,
        "nonfinite system": sum(1 for d in wire if d["id"] in system),
        "nonfinite injected": sum(1 for d in wire if d["id"] not in system),
        "nonfinite actuator": actuator,
        "outside limits": int(((x[win] < lo) | (x[win] > hi)).sum()),
        "stale applied": _stale(states),
        "gains out of bounds": sum(1 for s in states
                                   if not all(b.lo - 1e-12 <= g <= b.hi + 1e-12 for g in s["g"])),
        "deadline misses (%)": max((s["miss_rate"] * 100 for s in known), default=math.nan),
        "miss bursts": max((s.get("miss_bursts", 0) for s in known), default=0),
        "longest burst (ticks)": max((s.get("miss_burst_max", 0) for s in known), default=0),
        "states lost (%)": (1.0 - got / sent) * 100 if sent else math.nan,
        "slave alive": alive and bool(known) and summaries[-1] is not None,
        "events": [e for t, e in events if t >= tf][:6],
        "all events": [e for t, e in events if t >= tf],
        "summaries": known,
    }
    row["failed"] = failed(row, expect)
    return row


def _down_until_back(down: dict[str, list], began: dict[str, float], obs: dict,
                     masters: set[str], origin: float) -> dict[str, list]:
    """The schedule's down windows, each ended when the restarted process was really back (a
    process start takes a second or two after the restart command): a slave when its new
    loop began, a master at its first setpoint seen on the wire. A reference on these windows
    restarts its node at the same moment, so *vs ref* compares like with like; *recover* is
    measured against the reference on the commanded windows, start-up included."""
    starts = {"slave": sorted(t - origin for t in began.values()),
              "master": sorted(d["r"] - origin for d in obs["p"] if d["id"] in masters)}
    out: dict[str, list] = {}
    for role, windows in down.items():
        out[role] = []
        for a, b in windows:
            back = next((t for t in starts.get(role, []) if t >= b), b)
            out[role].append((a, max(b, back)))
    return out


def _ended_when_applied(windows: dict[str, list], key: str, blackouts: list
                        ) -> dict[str, list]:
    """``windows`` with those of ``key`` (windows that kept setpoints from the slave: a paused
    master, a paused or dead router) each ended where the real slave applied a setpoint again,
    if that was later: at the end of the setpoint blackout covering the commanded end (a
    session re-established after a pause longer than its lease, a process catching up)."""
    if key not in windows:
        return windows
    out = []
    for a, b in windows[key]:
        b1 = max((t1 for t0, t1 in blackouts if t0 <= b < t1), default=b)
        out.append((a, max(b, b1)))
    return {**windows, key: out}


def _lag(states: list[dict], tau: np.ndarray, origin: float) -> np.ndarray:
    """Each sample's loop lag (s): how long after its plant time the slave sent it, above the
    least such delay of that slave (0 while the loop keeps its deadlines; after a stall of the
    loop the stall's length, falling as the pacer catches up)."""
    return np.array([s["t"] for s in states]) - origin - tau


def _loop_lag(lag: np.ndarray, tau: np.ndarray, since: float, excluded: list) -> float:
    """The longest loop lag (s) from plant time ``since`` on, outside the ``excluded`` windows
    (0 where no sample is left)."""
    keep = tau >= since
    for a, b in excluded:
        keep &= ~((tau >= a) & (tau < b))
    return float(lag[keep].max()) if keep.any() else 0.0


def _target_speed_mm_s(sc, until_s: float) -> float:
    """The moving target's largest speed (mm/s) over the run."""
    t = np.arange(0.0, until_s, 0.001)
    x = sc.source(sc.seed).axial_at(t)
    return float(np.max(np.abs(np.diff(x))) / 0.001 * 1e3) if len(t) > 1 else 0.0


def _blackouts(states: list[dict], tau: np.ndarray, tf_s: float,
               longer_than_s: float = BLACKOUT_S) -> list[tuple[float, float]]:
    """Windows after ``tf_s`` (source time) in which a slave applied no new setpoint for
    longer than ``longer_than_s``: from the sample where its applied seq last advanced to the
    first where it advanced again (``states`` sorted as ``tau``, the samples' plant clock)."""
    out = []
    last: dict[str, tuple[int, float]] = {}  # slave -> (seq, tau where it was first seen)
    for s, t in zip(states, tau, strict=True):
        q0, t0 = last.get(s["id"], (None, None))
        if q0 is None or s["q"] != q0:
            if q0 is not None and t - t0 > longer_than_s and t > tf_s:
                out.append((max(t0, tf_s), float(t)))
            last[s["id"]] = (s["q"], float(t))
    return out


def _merge(a: dict[str, list], b: dict[str, list]) -> dict[str, list]:
    return {k: [*a.get(k, []), *b.get(k, [])] for k in {*a, *b}}


def _result(p) -> dict | None:
    try:
        return p.result()
    except AssertionError:  # no summary: it crashed
        return None


def _nanmax(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(a.max()) if len(a) else math.nan


def _finite_ok(r: dict) -> bool:
    return r["nonfinite system"] == 0 and r["nonfinite actuator"] == 0


#: The checks every case must pass (name -> check of a row against its :class:`Expect`).
CRITERIA = {
    "slave alive": lambda r, ex: r["slave alive"],
    "no non-finite value": lambda r, ex: _finite_ok(r),
    "within limits": lambda r, ex: r["outside limits"] == 0,
    "no stale setpoint applied": lambda r, ex: r["stale applied"] == 0,
    "gains within bounds": lambda r, ex: r["gains out of bounds"] == 0,
    "detected in time": lambda r, ex: ex.detect is None or r["detect (s)"] <= ex.detect_within_s,
    "recovered in time": lambda r, ex: (ex.recover_within_s is None
                                        or r["recover (s)"] - r.get("start-up (s)", 0.0)
                                        <= ex.recover_within_s),
    "close to the reference": lambda r, ex: (ex.excursion_mm is None
                                             or r["vs ref (mm)"] - r.get("lag allowance (mm)", 0.0)
                                             <= ex.excursion_mm),
    "safety reaction": lambda r, ex: (all(m in r["slave did"] for m in ex.modes)
                                      and not any(m in r["slave did"] for m in ex.never)
                                      and all(any(e in n for n in r["all events"])
                                              for e in ex.events)),
}


def failed(row: dict, expect: Expect) -> list[str]:
    """The names of the :data:`CRITERIA` that ``row`` fails (a NaN figure fails its bound)."""
    return [name for name, ok in CRITERIA.items() if not ok(row, expect)]
