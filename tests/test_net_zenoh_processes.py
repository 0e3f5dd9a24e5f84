"""ZenohBus between two separate OS processes (spawned, never forked) on loopback."""

from __future__ import annotations

import multiprocessing as mp
import socket
import subprocess
import sys
import time
import uuid
from typing import Any

N_MESSAGES = 200
TIMEOUT_S = 20.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def listener(port: int, domain: str, results: Any, got_all: Any) -> None:
    """Slave side: listens, subscribes to setpoints, holds a liveliness token."""
    from net import Keys, Setpoint, ZenohBus, ZenohConfig, decode

    keys = Keys(domain)
    cfg = ZenohConfig(mode="peer", listen=[f"tcp/127.0.0.1:{port}"])
    with ZenohBus(cfg) as bus:
        inbox = bus.subscribe(keys.setpoint)
        bus.liveliness_token(keys.liveliness("slave", "s1"))
        seqs: list[int] = []
        deadline = time.monotonic() + TIMEOUT_S
        while len(seqs) < N_MESSAGES and time.monotonic() < deadline:
            seqs += [decode(p, Setpoint).seq for p in inbox.drain(time.monotonic())]
            time.sleep(0.001)
        results.put(("listener", seqs))
        got_all.set()
    # leaving the `with` closes the session: the connector must see the token go away


def connector(port: int, domain: str, results: Any, got_all: Any) -> None:
    """Master side: connects, waits for a matching subscriber, publishes setpoints."""
    from net import Keys, Setpoint, ZenohBus, ZenohConfig

    keys = Keys(domain)
    # "block": this test checks the plumbing (nothing lost, order kept) even on a loaded CI
    # machine; with the default "drop", Zenoh sheds messages when its tx queue is starved.
    cfg = ZenohConfig(mode="peer", connect=[f"tcp/127.0.0.1:{port}"], congestion_control="block")
    with ZenohBus(cfg) as bus:
        watch = bus.watch_liveliness(keys.liveliness("slave", "*"))
        matched = bus.wait_matching(keys.setpoint, timeout_s=TIMEOUT_S)
        if matched:
            for seq in range(N_MESSAGES):
                sp = Setpoint(x=1e-4, theta=0.0, seq=seq, sender="master", t=time.monotonic())
                bus.publish(keys.setpoint, sp.encode())
                time.sleep(0.0002)
        got_all.wait(TIMEOUT_S)
        events: list[tuple[str, bool]] = []
        deadline = time.monotonic() + 5.0
        while (events[-1:] != [(keys.liveliness("slave", "s1"), False)]) and (time.monotonic() < deadline):
            events += watch.drain()
            time.sleep(0.002)
        results.put(("connector", matched, events))


def test_two_processes_over_loopback() -> None:
    ctx = mp.get_context("spawn")
    port, domain = free_port(), f"t{uuid.uuid4().hex[:12]}"
    results, got_all = ctx.Queue(), ctx.Event()
    procs = [
        ctx.Process(target=fn, args=(port, domain, results, got_all), name=fn.__name__)
        for fn in (listener, connector)
    ]
    try:
        for p in procs:
            p.start()
        reports = {}
        for _ in procs:
            report = results.get(timeout=TIMEOUT_S + 10)
            reports[report[0]] = report[1:]
        for p in procs:
            p.join(timeout=10)
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
                p.join(timeout=5)
        leftover = [p.name for p in procs if p.is_alive()]
        for p in procs:
            if p.is_alive():
                p.kill()
                p.join(timeout=5)
    assert not leftover, f"processes left behind: {leftover}"
    assert [p.exitcode for p in procs] == [0, 0]

    (seqs,) = reports["listener"]
    matched, events = reports["connector"]
    assert matched, "the publisher never matched the remote subscriber"
    assert seqs == list(range(N_MESSAGES)), "messages lost or reordered over one TCP link"
    alive_key = f"cathlab/{domain}/slave/alive/s1"
    assert (alive_key, True) in events, events
    assert events[-1] == (alive_key, False), events


FORGETFUL = """
from net import ZenohBus, ZenohConfig
bus = ZenohBus(ZenohConfig())
bus.subscribe("cathlab/forgetful/slave/state")
bus.watch_liveliness("cathlab/forgetful/**")
print("bye")
"""


def test_interpreter_exits_even_if_the_bus_is_never_closed() -> None:
    # A callback subscriber keeps Python alive unless the session is closed; ZenohBus closes
    # it at interpreter shutdown as a safety net.
    done = subprocess.run([sys.executable, "-c", FORGETFUL], capture_output=True, text=True, timeout=20)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "bye"
