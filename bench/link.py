"""Link benchmark: our bus against raw Zenoh, the injected delay's accuracy, and the slave's
1 kHz deadline record with master, tuner and router running beside it.

1. **Latency.** One-way latency (receiver's monotonic clock minus the send time carried in the
   message; one host, one clock) of (a) raw zenoh pub/sub of the same bytes, with the latency
   taken in the subscriber callback, and (b) our ``ZenohBus`` with ``Setpoint`` messages encoded,
   stamped and queued by our callback (*delivery*: what the slave's channel model counts from),
   and drained and decoded by a thread blocked on the inbox (*hand-off*). Both in the same run,
   alternating rounds, two OS processes each, peer to peer on loopback.
2. **Injected delay.** A real slave process receiving setpoints through a 100 ms constant-delay
   channel, released on its 1 kHz tick: measured latency minus 100 ms.
3. **Deadlines.** The same run: router, slave, tuner and master as processes; the slave's miss
   rate (a tick that finishes after the next period began) and wake-up lateness, after a 1 s
   warm-up. The reference, in the same window: a *floor* process running the same ``Pacer`` at
   1 kHz under the same scheduling with no work at all. What it misses is the machine's (a VM's
   vCPU stalls of several ms), not ours.

    python bench/link.py [--messages N] [--rounds R] [--duration S]
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# -- child roles ---------------------------------------------------------------------------
def raw_rx(port: int, n: int) -> None:
    import zenoh

    lat: list[float] = []

    def on_sample(sample) -> None:
        t_sent = float(bytes(sample.payload).split(b",")[0])
        lat.append(time.monotonic() - t_sent)

    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(cfg) as s:
        sub = s.declare_subscriber("bench/raw", on_sample)
        print("ready", flush=True)
        deadline = time.monotonic() + 60
        while len(lat) < n and time.monotonic() < deadline:
            time.sleep(0.01)
        sub.undeclare()
    print(json.dumps(lat), flush=True)


def raw_tx(port: int, n: int) -> None:
    import zenoh

    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(cfg) as s:
        pub = s.declare_publisher("bench/raw", express=True)
        while not pub.matching_status.matching:
            time.sleep(0.01)
        time.sleep(0.2)
        pad = b"," + b"x" * 60  # about the size of an encoded Setpoint
        for _ in range(n):
            pub.put(repr(time.monotonic()).encode() + pad)
            time.sleep(0.001)
        time.sleep(0.5)


def bus_rx(port: int, n: int) -> None:
    """Two figures per message: *delivery*, the arrival stamp our subscriber callback puts on
    it (what the node's channel model and latency figures count from: the like-for-like of
    raw zenoh's in-callback figure), and *hand-off*, when a consumer thread blocked on
    ``Inbox.wait`` has it decoded (plus a thread wake-up, which paced nodes never wait on)."""
    from net import Keys, Setpoint, ZenohBus, ZenohConfig, decode
    from net.channel import Channel, Impairments

    class Stamped(Channel):  # a pass-through channel that keeps each message's arrival stamp
        def __init__(self) -> None:
            super().__init__(Impairments.none())
            self.arrivals: list[float] = []

        def offer(self, payload: bytes, now: float) -> None:
            self.arrivals.append(now)
            super().offer(payload, now)

    keys = Keys("bench")
    lat: list[float] = []
    handoff: list[float] = []
    ch = Stamped()
    with ZenohBus(ZenohConfig(mode="peer", listen=[f"tcp/127.0.0.1:{port}"])) as bus:
        inbox = bus.subscribe(keys.setpoint, ch)
        print("ready", flush=True)
        deadline = time.monotonic() + 60
        while len(lat) < n and time.monotonic() < deadline:
            inbox.wait(1.0)  # woken by the callback: this measures the transport, not a tick
            for p in inbox.drain(time.monotonic()):
                t_sent = decode(p, Setpoint).t
                handoff.append(time.monotonic() - t_sent)
                lat.append(ch.arrivals[len(lat)] - t_sent)
    print(json.dumps([lat, handoff]), flush=True)


def bus_tx(port: int, n: int) -> None:
    from net import Keys, Setpoint, ZenohBus, ZenohConfig

    keys = Keys("bench")
    with ZenohBus(ZenohConfig(mode="peer", connect=[f"tcp/127.0.0.1:{port}"])) as bus:
        bus.wait_matching(keys.setpoint, timeout_s=30)
        time.sleep(0.2)
        for i in range(n):
            bus.publish(keys.setpoint, Setpoint(x=1e-4, theta=0.0, seq=i + 1, sender="bench",
                                                t=time.monotonic()).encode())
            time.sleep(0.001)
        time.sleep(0.5)


def floor(_port: int, duration_ms: int) -> None:
    """The reference loop: the slave's pacing and scheduling, no work."""
    from cathlab.realtime import Pacer, configure_realtime

    scheduling = configure_realtime()
    pacer = Pacer(0.001)
    end = pacer.t0 + duration_ms / 1000.0
    while pacer.wait() < end:
        pacer.done()
    print(json.dumps({**pacer.stats(), "scheduling": scheduling}), flush=True)


ROLES = {"raw-rx": raw_rx, "raw-tx": raw_tx, "bus-rx": bus_rx, "bus-tx": bus_tx, "floor": floor}


# -- driver --------------------------------------------------------------------------------
def _pair(kind: str, n: int) -> np.ndarray:
    port = free_port()
    me = [sys.executable, __file__, "--role"]
    rx = subprocess.Popen([*me, f"{kind}-rx", "--port", str(port), "--messages", str(n)],
                          stdout=subprocess.PIPE, text=True, cwd=ROOT)
    assert rx.stdout is not None
    assert rx.stdout.readline().strip() == "ready"
    tx = subprocess.Popen([*me, f"{kind}-tx", "--port", str(port), "--messages", str(n)], cwd=ROOT)
    out, _ = rx.communicate(timeout=120)
    tx.wait(timeout=30)
    got = json.loads(out.strip().splitlines()[-1])
    return np.array(got[50:] if kind == "raw" else [g[50:] for g in got])  # skip warm-up


def latency(n: int, rounds: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw zenoh in-callback latency, our bus's delivery and hand-off latencies (s)."""
    raw, ours, handoff = [], [], []
    for _ in range(rounds):
        raw.append(_pair("raw", n))
        d, h = _pair("bus", n)
        ours.append(d)
        handoff.append(h)
    return np.concatenate(raw), np.concatenate(ours), np.concatenate(handoff)


def cluster_run(duration: float, record: bool = False) -> tuple[dict, dict]:
    """Router + slave (100 ms delay) + tuner + master as processes: the slave's summary, and
    the floor loop's statistics over the master's run. With ``record``, every process also
    writes its part of a Rerun recording."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    common = ["--connect", ep, "--domain", f"bench{port}"]
    cathlab = [sys.executable, "-m", "cathlab"]
    paper = str(ROOT / "scenarios" / "paper.toml")
    with tempfile.TemporaryDirectory() as tmp:
        if record:
            common += ["--record", str(Path(tmp) / "bench.rrd"), "--recording-id", "bench-link"]
        router = subprocess.Popen([*cathlab, "router", "--listen", ep], stdout=subprocess.PIPE,
                                  text=True, cwd=ROOT)
        assert router.stdout is not None
        router.stdout.readline()
        slave_out = Path(tmp) / "slave.out"
        slave = subprocess.Popen([*cathlab, "slave", paper, *common, "--delay-ms", "100",
                                  "--warmup", "1.0"], stdout=slave_out.open("w"), cwd=ROOT)
        tuner = subprocess.Popen([*cathlab, "tuner", paper, *common], stdout=subprocess.DEVNULL,
                                 cwd=ROOT)
        master = subprocess.Popen([*cathlab, "master", paper, *common, "--duration",
                                   str(duration)], stdout=subprocess.DEVNULL, cwd=ROOT)
        ref = subprocess.Popen([sys.executable, __file__, "--role", "floor", "--port", "0",
                                "--messages", str(int(duration * 1000))], stdout=subprocess.PIPE,
                               text=True, cwd=ROOT)
        master.wait(timeout=duration + 60)
        ref_out, _ = ref.communicate(timeout=60)
        for p in (tuner, slave, router):
            p.terminate()
            p.wait(timeout=20)
        return (json.loads(slave_out.read_text().strip().splitlines()[-1]),
                json.loads(ref_out.strip().splitlines()[-1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--role", choices=tuple(ROLES))
    ap.add_argument("--port", type=int)
    ap.add_argument("--messages", type=int, default=2000)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--record", action="store_true",
                    help="also measure the slave's deadlines with Rerun recording on")
    args = ap.parse_args()
    if args.role:
        ROLES[args.role](args.port, args.messages)
        return

    raw, ours, handoff = latency(args.messages, args.rounds)
    p = lambda a, q: float(np.percentile(a, q) * 1e6)  # noqa: E731
    print(f"one-way latency, {len(raw)} messages each, same run (us):")
    print(f"  raw zenoh, in its callback          p50 {p(raw, 50):7.1f}  p99 {p(raw, 99):7.1f}")
    print(f"  our bus, delivered to the inbox     p50 {p(ours, 50):7.1f}  p99 {p(ours, 99):7.1f}")
    print(f"  our bus, decoded by a waiting thread p50 {p(handoff, 50):6.1f}  "
          f"p99 {p(handoff, 99):7.1f}")
    s, f = cluster_run(args.duration)
    err = np.array([s["latency_ms_p50"], s["latency_ms_p99"]]) - 100.0
    print(f"injected 100 ms delay, released on the slave's 1 kHz tick: measured p50 "
          f"{s['latency_ms_p50']:.2f} ms, p99 {s['latency_ms_p99']:.2f} ms "
          f"(error p50 {err[0]:+.2f} ms, p99 {err[1]:+.2f} ms)")
    print(f"slave at 1 kHz beside router, tuner, master ({s['ticks']} ticks after warm-up, "
          f"{s['scheduling']}):")
    _deadlines("  slave", s)
    _deadlines("  floor", f)
    if args.record:
        r, rf = cluster_run(args.duration, record=True)
        print(f"same, with Rerun recording on ({r['ticks']} ticks):")
        _deadlines("  slave", r)
        _deadlines("  floor", rf)
    print(f"ratio our/raw p50 latency {p(ours, 50) / p(raw, 50):.2f} (delivery), "
          f"{p(handoff, 50) / p(raw, 50):.2f} (hand-off to a waiting thread)")
    print(f"ratio slave/floor deadline misses {_ratio(s, f):.2f}"
          + (f", with recording {_ratio(r, rf):.2f}" if args.record else ""))


def _deadlines(label: str, st: dict) -> None:
    print(f"{label}: deadline misses {st['miss_rate'] * 100:.3f} %, wake-up lateness p50 "
          f"{st['lateness_us_p50']:.0f} us, p99 {st['lateness_us_p99']:.0f} us, "
          f"max {st['lateness_us_max'] / 1000:.1f} ms")


def _ratio(st: dict, ref: dict) -> float:
    return st["miss_rate"] / max(ref["miss_rate"], 1.0 / max(ref["ticks"], 1))


if __name__ == "__main__":
    main()
