"""``python tests/soak_monitor.py ENDPOINT DOMAIN OUT [WINDOW_S]``: the soak's observer.

Like ``tests/fault_monitor.py`` a Zenoh client of the router at ENDPOINT (on the router's host),
but made to run for hours: instead of a line per message it writes one JSON line per window of
``WINDOW_S`` seconds (default 10) to OUT, so its file and its memory stay small::

    {"k": "w", "r": <monotonic end of the window>, "states": {<slave id>: n}, "err_mean_mm": ...,
     "err_max_mm": ..., "nonfinite": n, "modes": {<mode>: n}, "setpoints": n, "gains": n}

``err`` is ``|x - sp|`` of the States in the window (true position against the slave's applied
target), ``nonfinite`` the payloads on the state, setpoint and gains keys holding a NaN or an
infinity (looked at before the validating decoder, which would refuse them). On SIGTERM it
writes the last, partial window and ``{"k": "end", "states": {<slave id>: total}}``.
It prints ``{"state": "ready"}`` on stdout once subscribed.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fault_monitor import nonfinite, raw_sender  # noqa: E402

from net import Keys, ProtocolError, State, ZenohBus, ZenohConfig, decode  # noqa: E402


def main(endpoint: str, domain: str, out: str, window_s: float = 10.0) -> int:
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    keys = Keys(domain)
    cfg = ZenohConfig(mode="client", connect=(endpoint,), congestion_control="block", lease_s=1.0)
    total: Counter[str] = Counter()
    with ZenohBus(cfg) as bus, open(out, "w") as f:
        subs = {"state": bus.subscribe(keys.state), "setpoint": bus.subscribe(keys.setpoint),
                "gains": bus.subscribe(keys.gains)}
        print(json.dumps({"state": "ready"}), flush=True)

        def fresh() -> dict:
            return {"states": Counter(), "err_sum": 0.0, "err_max": 0.0, "nonfinite": 0,
                    "modes": Counter(), "setpoint": 0, "gains": 0}

        def write(w: dict, now: float) -> None:
            n = sum(w["states"].values())
            f.write(json.dumps({"k": "w", "r": now, "states": dict(w["states"]),
                                "err_mean_mm": w["err_sum"] / n * 1e3 if n else None,
                                "err_max_mm": w["err_max"] * 1e3, "nonfinite": w["nonfinite"],
                                "modes": dict(w["modes"]), "setpoints": w["setpoint"],
                                "gains": w["gains"]}, separators=(",", ":")) + "\n")
            f.flush()

        def take(w: dict, now: float) -> None:
            """Count into window ``w`` what every subscription has delivered by ``now``."""
            for kind, inbox in subs.items():
                for p in inbox.drain(now):
                    if nonfinite(raw_sender(p)[0]):
                        w["nonfinite"] += 1
                    if kind != "state":
                        w[kind] += 1
                        continue
                    try:
                        s = decode(p, State)
                    except ProtocolError:
                        continue
                    w["states"][s.sender] += 1
                    total[s.sender] += 1
                    w["modes"][s.mode] += 1
                    e = abs(s.x - s.sp_x)
                    w["err_sum"] += e
                    w["err_max"] = max(w["err_max"], e)

        w, w_end = fresh(), time.monotonic() + window_s
        while not stop:
            now = time.monotonic()
            take(w, now)
            if now >= w_end:
                write(w, now)
                w, w_end = fresh(), w_end + window_s
            time.sleep(0.002)
        now = time.monotonic()
        take(w, now + 1.0)  # what arrived between the last drain and the signal
        write(w, now)
        f.write(json.dumps({"k": "end", "r": now, "states": dict(total)}) + "\n")
    return 0


if __name__ == "__main__":
    args = sys.argv[1:]
    sys.exit(main(*args[:3], *(float(a) for a in args[3:4])))
