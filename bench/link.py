"""Link benchmark: our bus against raw Zenoh, the injected delay's accuracy, and the slave's
1 kHz deadline record with master, tuner and router running beside it.

1. **Latency.** One-way latency (receiver's monotonic clock minus the send time carried in the
   message; one host, one clock) of (a) raw zenoh pub/sub of the same bytes, with the latency
   taken in the subscriber callback, and (b) our ``ZenohBus`` with ``Setpoint`` messages encoded,
   queued by the callback, drained and decoded by the receiver's own loop. Both in the same run,
   alternating rounds, two OS processes each, peer to peer on loopback.
2. **Injected delay.** A real slave process receiving setpoints through a 100 ms constant-delay
   channel, released on its 1 kHz tick: measured latency minus 100 ms.
3. **Deadlines.** The same run: router, slave, tuner and master as processes; the slave's miss
   rate (a tick that finishes after the next period began) and wake-up lateness, after a 1 s
   warm-up.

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
    from net import Keys, Setpoint, ZenohBus, ZenohConfig, decode

    keys = Keys("bench")
    lat: list[float] = []
    with ZenohBus(ZenohConfig(mode="peer", listen=[f"tcp/127.0.0.1:{port}"])) as bus:
        inbox = bus.subscribe(keys.setpoint)
        print("ready", flush=True)
        deadline = time.monotonic() + 60
        while len(lat) < n and time.monotonic() < deadline:
            inbox.wait(1.0)  # woken by the callback: this measures the transport, not a tick
            for p in inbox.drain(time.monotonic()):
                lat.append(time.monotonic() - decode(p, Setpoint).t)
    print(json.dumps(lat), flush=True)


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


ROLES = {"raw-rx": raw_rx, "raw-tx": raw_tx, "bus-rx": bus_rx, "bus-tx": bus_tx}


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
    return np.array(json.loads(out.strip().splitlines()[-1])[50:])  # skip connection warm-up


def latency(n: int, rounds: int) -> tuple[np.ndarray, np.ndarray]:
    raw, ours = [], []
    for _ in range(rounds):
        raw.append(_pair("raw", n))
        ours.append(_pair("bus", n))
    return np.concatenate(raw), np.concatenate(ours)


def cluster_run(duration: float, record: bool = False) -> dict:
    """Router + slave (100 ms delay) + tuner + master as processes; the slave's summary.
    With ``record``, every process also writes its part of a Rerun recording."""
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
        master.wait(timeout=duration + 60)
        for p in (tuner, slave, router):
            p.terminate()
            p.wait(timeout=20)
        return json.loads(slave_out.read_text().strip().splitlines()[-1])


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

    raw, ours = latency(args.messages, args.rounds)
    p = lambda a, q: float(np.percentile(a, q) * 1e6)  # noqa: E731
    print(f"one-way latency, {len(raw)} messages each, same run (us):")
    print(f"  raw zenoh   p50 {p(raw, 50):7.1f}  p99 {p(raw, 99):7.1f}")
    print(f"  our bus     p50 {p(ours, 50):7.1f}  p99 {p(ours, 99):7.1f}")
    s = cluster_run(args.duration)
    err = np.array([s["latency_ms_p50"], s["latency_ms_p99"]]) - 100.0
    print(f"injected 100 ms delay, released on the slave's 1 kHz tick: measured p50 "
          f"{s['latency_ms_p50']:.2f} ms, p99 {s['latency_ms_p99']:.2f} ms "
          f"(error p50 {err[0]:+.2f} ms, p99 {err[1]:+.2f} ms)")
    print(f"slave at 1 kHz beside router, tuner, master ({s['ticks']} ticks after warm-up): "
          f"deadline misses {s['miss_rate'] * 100:.3f} %, wake-up lateness p50 "
          f"{s['lateness_us_p50']:.0f} us, p99 {s['lateness_us_p99']:.0f} us")
    if args.record:
        r = cluster_run(args.duration, record=True)
        print(f"same, with Rerun recording on ({r['ticks']} ticks): deadline misses "
              f"{r['miss_rate'] * 100:.3f} %, wake-up lateness p50 {r['lateness_us_p50']:.0f} us, "
              f"p99 {r['lateness_us_p99']:.0f} us")
    print(f"ratio our/raw p50 latency {p(ours, 50) / p(raw, 50):.2f}")


if __name__ == "__main__":
    main()
