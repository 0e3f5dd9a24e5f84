"""RELIABILITY.md, generated from the rows of the fault suites, the broken slaves and the soak.

The suites append their rows to :data:`REPORT` (the real slave) and :data:`BROKEN` (the broken
slaves); at the end of a session run by ``make reliability`` (``CATHLAB_RELIABILITY_REPORT`` set)
``tests/conftest.py`` calls :func:`write_report`, which adds the figures of the last soak from
:data:`SOAK_FIGURES` (written by ``make soak``). Never typed by hand.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

from fault_figures import BAND_MM, CRITERIA, MARGIN_MM

#: Rows of the real slave's cases, and of the broken slaves' (see the module docstring).
REPORT: list[dict] = []
BROKEN: list[dict] = []
SOAK_FIGURES = Path(__file__).resolve().parents[1] / "docs" / "soak.json"

COLS = ["case", "place", "slave did", "detect (s)", "vs ref before (mm)", "vs ref (mm)",
        "fault effect (mm)", "recover (s)", "start-up (s)", "loop lag (s)",
        "lag allowance (mm)", "non-finite", "outside limits", "stale applied",
        "gains out of bounds", "deadline misses (%)", "miss bursts (longest)",
        "states lost (%)", "passed"]


def _cell(row: dict, col: str) -> str:
    if col == "non-finite":
        act = row["nonfinite actuator"]
        return (f"{row['nonfinite system']} / {row['nonfinite injected']} / "
                f"{'?' if act is None else act}")
    if col == "miss bursts (longest)":
        return f"{row['miss bursts']} ({row['longest burst (ticks)']})"
    if col == "passed":
        return "yes" if not row["failed"] else "NO: " + ", ".join(row["failed"])
    v = row[col]
    if isinstance(v, float):
        return "-" if not math.isfinite(v) else (f"{v:.4f}" if "mm" in col else f"{v:.3f}")
    return str(v)


def show(row: dict) -> str:
    """The row as the test output shows it (one ``name: value`` per column)."""
    return "\n".join(f"  {c}: {_cell(row, c)}" for c in COLS)


def _table(rows: list[dict], cols: list[str]) -> list[str]:
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    out += ["| " + " | ".join(_cell(r, c).replace("|", "/") for c in cols) + " |" for r in rows]
    return out


def _soak(path: Path) -> list[str]:
    if not path.exists():
        return ["No soak figures yet: run `make soak MINUTES=30`."]
    s = json.loads(path.read_text())
    p = s["plan"]
    verdict = ("Every criterion passed" if not s["failed"]
               else "FAILED: " + ", ".join(s["failed"]))
    lines = [f"`make soak MINUTES={s['minutes']:g}` on {s['date']} (`tests/soak.py`; a 2-minute "
             "version runs in `make test`): router, slave, tuner and master on network-namespace "
             f"hosts, the slave at 1 kHz recording every tick, States at "
             f"{s['state_hz']:g} Hz, a 0.2 Hz sine target, the DRL "
             f"tuner restarted every {p['tuner_restart_s']:g} s ({s['tuner_restarts']} restarts), "
             f"the master's or the tuner's link cut for {p['flap_s']:g} s every "
             f"{p['flap_every_s']:g} s ({s['link_flaps']} flaps). {verdict}."
             + (f" Note: {s['note']}." if s.get("note") else ""), "",
             f"| process | RSS after the {p['warmup_s']:g} s warm-up (MB) | RSS at the end (MB) "
             "| growth (%) |", "|---|---|---|---|"]
    for name, r in s["rss"].items():
        cells = [f"{r[k]:.1f}" if r[k] is not None else "-" for k in ("warm_mb", "end_mb")]
        g = f"{r['growth_pct']:+.2f}" if r["growth_pct"] is not None else "-"
        lines.append(f"| {name} | {cells[0]} | {cells[1]} | {g} |")
    rec = s["recordings"]
    figures = {
        "States received / sent (unimpaired slave link)":
            f"{s['states_received']} / {s['states_sent']} ({s['states_received_pct']:.3f} %)",
        "slave deadline misses": f"{s['deadline_miss_pct']:.3f} % in {s['miss_bursts']} bursts, "
                                 f"longest {s['longest_burst_ticks']} ticks",
        "slave wake-up lateness p99": f"{s['lateness_us_p99']:.0f} us",
        "recordings": f"{len(rec)} files, {sum(r['mb'] for r in rec.values()):.1f} MB "
                      f"({s['recording_mb_per_min']:.1f} MB/min); `rerun rrd verify`: "
                      f"{sum(r['verified'] for r in rec.values())} of {len(rec)} pass",
        "all merged into one (`rerun rrd merge`), with its footer":
            f"{s['merged_recording']['mb']:.1f} MB in {s['merged_recording']['merge_s']:.1f} s, "
            "verifies" + ("" if s["merged_recording"]["verified"] else ": NO"),
        "tracking error, mean per 10 s window, first third / last third":
            f"{s['tracking_err_mean_mm_first_third']:.4f} / "
            f"{s['tracking_err_mean_mm_last_third']:.4f} mm",
        "non-finite values on the wire": str(s["nonfinite"]),
        "exit statuses": ", ".join(f"{k} {v}" for k, v in s["exits"].items()
                                   if not k.startswith("tuner")) + ", every tuner "
                         + ("0" if all(v == 0 for k, v in s["exits"].items() if k.startswith("tuner"))
                            else "not 0"),
    }
    lines += ["", "| figure | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in figures.items()]
    return lines


def write_report(path: Path, rows: list[dict], broken: list[dict],
                 soak: Path = SOAK_FIGURES) -> None:
    """Write RELIABILITY.md (see the module docstring)."""
    crit = ", ".join(f"*{c}*" for c in CRITERIA)
    lines = [
        "# Reliability",
        "",
        "Generated by `make reliability` (`tests/test_faults.py`, `tests/test_faults_hosts.py`, "
        f"`tests/test_broken_slaves.py`) on {time.strftime('%Y-%m-%d %H:%M', time.gmtime())} "
        "UTC" + (", with the figures of the last `make soak`" if Path(soak).is_file() else "")
        + "; do not edit by hand.",
        "",
        "Each case runs a real router, slave, tuner and master (on loopback, or each on its own "
        "network-namespace host with real links) while the carriage tracks a moving target "
        "(0.5 +- 0.3 mm, 0.2 Hz sine), injects one fault, and watches the slave from an "
        "independent Zenoh session on the router's host. Beside it, the same scenario runs on "
        "the lockstep runner under the same impairment schedule (the same seeded channel "
        "model, the same outage, stall or restart windows; a kernel loss burst as the channel "
        "model of that loss on the same windows): the **reference**. Definitions "
        "(`tests/fault_figures.py`):",
        "",
        "- *detect*: fault start to the first real sign of it that the case names: an event "
        "the slave announced (setpoint watchdog, tuner lost), its liveliness token gone, a "
        "counter in its State rising (rejects, stale drops, setpoint loss), or a 50 ms gap in "
        "the State stream; `-` where the case names none.",
        "- *vs ref*: largest distance between the real and the reference carriage after the "
        "fault start; *vs ref before*: the same over the 1.5 s before (how closely the two "
        "runs agree); *fault effect*: how far the fault moved the reference from the "
        "unfaulted reference (what the fault does to an ideal slave). For *vs ref* a "
        "restarted process is back in the reference when the real one was (its loop began, its "
        "first setpoint came), and a paused master or router when the real slave applied a "
        "setpoint again (a session longer paused than its lease is re-established first).",
        f"- *recover*: from the **end** of the fault (restart command, link back up, last "
        f"burst off) until the carriage stays within {BAND_MM} mm (plus the lag allowance) of "
        "the reference for the rest of the run; the reference's node or link is back at that "
        "end, so process start-up, reconnection and catching up count. *start-up*: from the "
        "restart command until the restarted process was back; the bound on *recover* applies "
        "to the time after it (how fast a Python process starts is the machine's, not the "
        "slave's).",
        "- *loop lag*: the longest the slave's loop fell behind its plant clock (a CPU stall; "
        "the pacer then runs the missed ticks back to back, each seeing the newest setpoint), "
        "outside the fault and the second after it (two after a fault of the slave itself), so "
        "it is the machine's stalls and a loop that blocked in the fault earns nothing; *lag "
        "allowance*: the target's top speed times that lag, what such a stall can move the "
        "carriage from the reference, which has no CPU. It is added to the bounds on *vs ref* "
        "and to the recovery band; on an idle machine it is a few micrometres.",
        "- *non-finite*: values seen, by source: from the system's nodes on the wire / injected "
        "by the test / motor commands the plant refused (`?`: a slave's summary is missing).",
        f"- *outside limits*: samples outside the target's and the reference's envelope +- "
        f"{MARGIN_MM} mm. *stale applied*: times a sender's applied setpoint seq went back. "
        "*gains out of bounds*: States with axial gains outside the slave's bounds.",
        "- *deadline misses*: the slave's 1 kHz loop after its 1 s warm-up; a burst is a run of "
        "consecutive misses (longest in ticks). *states lost*: States the slave sent that the "
        "observer never received.",
        f"- *passed*: every criterion: {crit}.",
        "",
        "Safety settings: watchdog 0.5 s, controlled stop 2 s later, Zenoh lease 1 s, tuner "
        "timeout 3 s, gain bounds [0.01, 10].",
        "",
        *_table(rows, COLS),
        "",
        "## Recovery, from the end of each fault",
        "",
        *_table(rows, ["case", "place", "recover (s)", "start-up (s)", "fault effect (mm)",
                       "vs ref (mm)", "lag allowance (mm)"]),
        "",
        "## The checks catch a broken slave",
        "",
        "The same cases, run on slaves broken on purpose (`tests/broken_slave.py`, test-only "
        "monkeypatching; nothing of it ships): each must fail the criterion meant to catch its "
        "breakage.",
        "",
        "| broken slave | case | must fail | failed | figures |",
        "|---|---|---|---|---|",
    ]
    for b in broken:
        r = b["row"]
        figs = (f"stale applied {r['stale applied']}, non-finite {_cell(r, 'non-finite')}, "
                f"detect {_cell(r, 'detect (s)')} s, gains out of bounds "
                f"{r['gains out of bounds']}, vs ref {_cell(r, 'vs ref (mm)')} mm")
        lines.append(f"| {b['broken']} | {r['case']} | {b['criterion']} | "
                     f"{', '.join(r['failed'])} | {figs} |")
    lines += ["", "## Soak", "", *_soak(soak), "", "## Safety events per case (first few)", ""]
    for r in rows:
        lines.append(f"- **{r['case']}** ({r['place']}): " + ("; ".join(r["events"]) or "none"))
    path.write_text("\n".join(lines) + "\n")
