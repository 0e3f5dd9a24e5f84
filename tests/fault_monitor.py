"""``python tests/fault_monitor.py ENDPOINT DOMAIN OUT``: the fault suite's independent observer.

A Zenoh client of the router at ENDPOINT (on the router's own host when the nodes run on
network-namespace hosts, so a fault on a node's link does not blind it) that writes one JSON line
per thing it sees to OUT, each with ``r``, its receive time on the monotonic clock (one clock for
every process and namespace of the machine):

* ``{"k": "s", ...}`` a State: the slave's send time ``t`` and simulation time ``st``, its id,
  the true position ``x``, the
  target ``sp``, the mode, the applied setpoint's ``q`` (seq) and ``ss`` (sender), the axial gains
  ``g`` and the counters ``rj`` (rejects), ``sd`` (stale drops), ``sl`` (setpoint loss);
* ``{"k": "p", ...}`` a setpoint seen on the wire (sender, seq, x);
* ``{"k": "e", ...}`` a safety event announced by the slave (``note``);
* ``{"k": "l", ...}`` a liveliness token appearing or disappearing (``role``, ``alive``);
* ``{"k": "n", ...}`` a payload on a state, setpoint or gains key holding a non-finite number,
  with its sender as the raw message names it (the validating decoder would refuse it, so it is
  looked at before decoding: the suite counts non-finite values by source from these lines).

It prints ``{"state": "ready"}`` on stdout once subscribed and runs until SIGTERM.
"""

from __future__ import annotations

import json
import math
import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import msgpack  # noqa: E402

from net import Keys, ProtocolError, Setpoint, State, Status, ZenohBus, ZenohConfig, decode  # noqa: E402


def nonfinite(obj: object) -> bool:
    """Whether a decoded msgpack value holds a NaN or an infinity anywhere."""
    if isinstance(obj, float):
        return not math.isfinite(obj)
    if isinstance(obj, dict):
        return any(nonfinite(v) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return any(nonfinite(v) for v in obj)
    return False


def raw_sender(payload: bytes) -> tuple[object, str]:
    """The raw message (or ``None``) and the sender it names (``"?"`` if none)."""
    try:
        raw = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception:  # noqa: BLE001 - garbage is expected here; it has no sender
        return None, "?"
    sender = raw.get("sender") if isinstance(raw, dict) else None
    return raw, sender if isinstance(sender, str) else "?"


def main(endpoint: str, domain: str, out: str) -> int:
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    keys = Keys(domain)
    cfg = ZenohConfig(mode="client", connect=(endpoint,), congestion_control="block", lease_s=1.0)
    with ZenohBus(cfg) as bus, open(out, "w") as f:
        subs = {"state": bus.subscribe(keys.state), "setpoint": bus.subscribe(keys.setpoint),
                "gains": bus.subscribe(keys.gains), "status": bus.subscribe(keys.status("slave"))}
        watch = bus.watch_liveliness(keys.liveliness("*", "*"))
        print(json.dumps({"state": "ready"}), flush=True)

        def put(**d: object) -> None:
            f.write(json.dumps(d, separators=(",", ":")) + "\n")

        while not stop:
            now = time.monotonic()
            for kind, inbox in subs.items():
                for p in inbox.drain(now):
                    raw, sender = raw_sender(p)
                    if kind != "status" and nonfinite(raw):
                        put(k="n", r=now, key=kind, id=sender)
                    try:
                        if kind == "state":
                            s = decode(p, State)
                            put(k="s", r=now, t=s.t, st=s.sim_t, id=s.sender, x=s.x,
                                sp=s.sp_x, m=s.mode,
                                q=s.sp_seq, ss=s.sp_sender, g=list(s.gains_axial.as_list()),
                                rj=s.rejects, sd=s.stale_drops, sl=s.sp_loss)
                        elif kind == "setpoint":
                            sp = decode(p, Setpoint)
                            put(k="p", r=now, id=sp.sender, q=sp.seq, x=sp.x)
                        elif kind == "status":
                            st = decode(p, Status)
                            if st.note:
                                put(k="e", r=now, id=st.sender, note=st.note)
                    except ProtocolError:
                        pass  # garbage (counted above when it held a non-finite number)
            for key, alive in watch.drain():
                put(k="l", r=now, role=key.split("/")[2], key=key, alive=alive)
            f.flush()
            time.sleep(0.002)
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:4]))
