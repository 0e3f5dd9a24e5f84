"""``python tests/fault_inject.py KIND ENDPOINT DOMAIN SECONDS``: hostile traffic for the fault suite.

Run beside the fault monitor (on the router's host), it prints ``{"state": "start", "t": ...}``
when the injection begins and ``{"state": "done", "t": ..., "sent": N}`` when it ends (monotonic
clock). KIND is one of:

* ``replay``: record the master's setpoints (and the tuner's gains) for 2 s, then send them back
  at 10x the master's rate, oldest first, round and round: the master's own stream, duplicated
  and reordered by seconds. Every one is older than what the slave has applied; none may be.
* ``garbage``: 3000 payloads over every key: random bytes, and setpoint maps holding NaN.
* ``rogue-gains``: out-of-bounds gain sets (kp = 50, ki = nan-free but above the bounds) at
  10 Hz, each from a new sender id, so the rate limit (which starts with a sender's second set)
  never sees them: only the gain bounds stand between them and the PID.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import msgpack  # noqa: E402
import numpy as np  # noqa: E402

from net import Gains, Keys, ZenohBus, ZenohConfig  # noqa: E402


def say(**d: object) -> None:
    print(json.dumps(d), flush=True)


def replay(bus: ZenohBus, keys: Keys, seconds: float) -> int:
    sps, gains = bus.subscribe(keys.setpoint), bus.subscribe(keys.gains)
    time.sleep(2.0)
    now = time.monotonic()
    old_sp, old_g = sps.drain(now), gains.drain(now)
    assert old_sp, "no setpoint seen in 2 s: nothing to replay"
    say(state="start", t=time.monotonic(), recorded=len(old_sp))
    n, end = 0, time.monotonic() + seconds
    while time.monotonic() < end:
        bus.publish(keys.setpoint, old_sp[n % len(old_sp)])
        if old_g and n % 100 == 0:
            bus.publish(keys.gains, old_g[(n // 100) % len(old_g)])
        n += 1
        time.sleep(0.001)
    return n


def garbage(bus: ZenohBus, keys: Keys, seconds: float) -> int:
    rng = np.random.default_rng(0)
    targets = [keys.setpoint, keys.gains, keys.command("master"), keys.command("tuner"),
               keys.status("master"), keys.state]
    say(state="start", t=time.monotonic())
    n = 3000
    for i in range(n):
        payload = (bytes(rng.integers(0, 256, rng.integers(0, 80), dtype=np.uint8)) if i % 2
                   else msgpack.packb({"v": 1, "type": "setpoint", "seq": i, "sender": "g",
                                       "t": 0.0, "x": float("nan"), "theta": 0.0}))
        bus.publish(targets[i % len(targets)], payload)
        if i % 50 == 0:
            time.sleep(seconds * 50 / n)
    return n


def rogue_gains(bus: ZenohBus, keys: Keys, seconds: float) -> int:
    say(state="start", t=time.monotonic())
    n, end = 0, time.monotonic() + seconds
    while time.monotonic() < end:
        n += 1
        bus.publish(keys.gains, Gains(axial=[50.0, 20.0, 30.0], source="rogue", seq=1,
                                      sender=f"rogue-{n}", t=time.monotonic()).encode())
        time.sleep(0.1)
    return n


KINDS = {"replay": replay, "garbage": garbage, "rogue-gains": rogue_gains}


def main(kind: str, endpoint: str, domain: str, seconds: str) -> int:
    cfg = ZenohConfig(mode="client", connect=(endpoint,), congestion_control="block")
    with ZenohBus(cfg) as bus:
        keys = Keys(domain)
        bus.wait_matching(keys.setpoint, timeout_s=5.0)
        sent = KINDS[kind](bus, keys, float(seconds))
        say(state="done", t=time.monotonic(), sent=sent)
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:5]))
