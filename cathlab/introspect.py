"""Live introspection of a running deployment over Zenoh, as ``ros2 node list``, ``ros2 topic
echo`` and ``ros2 topic hz`` are for ROS 2: ``cathlab nodes``, ``cathlab echo KEY``,
``cathlab hz KEY``.

* :func:`list_nodes` reads the liveliness tokens every node declares
  (``cathlab/<domain>/<role>/alive/<id>``; a killed node's token disappears at once, a hung one's
  after the lease) and the slave's heartbeats for its mode.
* :func:`echo` decodes every message on a key with the wire decoder (so a malformed message is
  shown as rejected, with the decoder's reason) and prints it in millimetres.
* :func:`hz` prints the arrival rate and the one-way latency (arrival minus the sender's send
  time: meaningful when sender and listener share a host, hence a monotonic clock).

Keys: a full key expression (``cathlab/lab1/slave/state``), one relative to the domain
(``slave/state``), or an alias: ``state``, ``setpoint``, ``gains``, ``status``, ``command``.

Example:
    >>> resolve_key("state", "lab1")
    'cathlab/lab1/slave/state'
    >>> resolve_key("cathlab/*/tuner/gains", "lab1")
    'cathlab/*/tuner/gains'
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, TextIO

import numpy as np

from cathlab.errors import UsageError
from net import ZenohBus, ZenohConfig, check_key_expr
from net.keys import PREFIX
from net.protocol import AxisGains, Gains, Message, ProtocolError, Setpoint, State, Status, decode

#: Short names for the keys a user watches most.
ALIASES = {"setpoint": "master/setpoint", "state": "slave/state", "gains": "tuner/gains",
           "status": "*/status", "command": "*/command"}
#: A latency beyond this is not a one-host latency: the sender's clock is another machine's.
_MAX_LATENCY_S = 3600.0


def resolve_key(key: str, domain: str) -> str:
    """The key expression ``key`` names (see the module docstring); a :class:`UsageError`
    for a malformed one."""
    full = key if key.startswith(f"{PREFIX}/") else f"{PREFIX}/{domain}/{ALIASES.get(key, key)}"
    try:
        return check_key_expr(full)
    except ValueError as exc:
        raise UsageError(f"KEY {key!r}: {exc}; expected e.g. state, slave/state or "
                         f"cathlab/<domain>/slave/state") from None


class _Listener:
    """A raw subscriber keeping (key, payload, arrival on the monotonic clock); the Zenoh
    callback only appends (a slow callback would stall the session)."""

    def __init__(self, bus: ZenohBus, key: str) -> None:
        self.samples: deque[tuple[str, bytes, float]] = deque()
        self.event = threading.Event()
        samples, event, clock = self.samples, self.event, time.monotonic

        def on_sample(sample: Any) -> None:
            samples.append((str(sample.key_expr), sample.payload.to_bytes(), clock()))
            event.set()

        self._sub = bus.session.declare_subscriber(key, on_sample)

    def take(self, timeout_s: float) -> list[tuple[str, bytes, float]]:
        self.event.wait(timeout_s)
        self.event.clear()
        out = []
        while self.samples:
            out.append(self.samples.popleft())
        return out


@dataclass(frozen=True)
class Node:
    """One live node: its domain, role, id and (the slave's) last heartbeat."""

    domain: str
    role: str
    id: str
    state: str | None = None
    rate_hz: float | None = None


def list_nodes(config: ZenohConfig, domain: str = "*", wait_s: float = 1.2) -> list[Node]:
    """The nodes whose liveliness tokens are alive in ``domain`` (``*``: every domain),
    listened to for ``wait_s`` seconds (heartbeats come once a second)."""
    with ZenohBus(config) as bus:
        watch = bus.watch_liveliness(f"{PREFIX}/{domain}/*/alive/*")
        status = _Listener(bus, f"{PREFIX}/{domain}/*/status")
        alive: dict[str, bool] = {}
        beats: dict[str, Status] = {}
        deadline = time.monotonic() + wait_s
        while (left := deadline - time.monotonic()) > 0:
            for _key, payload, _t in status.take(min(left, 0.1)):
                try:
                    st = decode(payload, Status)
                except ProtocolError:
                    continue
                beats[st.sender] = st
        for key, up in watch.drain():
            alive[key] = up
    nodes = []
    for key, up in sorted(alive.items()):
        if not up:
            continue
        _, dom, role, _, sender = key.split("/", 4)
        beat = beats.get(sender)
        nodes.append(Node(dom, role, sender, beat.state if beat else None,
                          beat.rate_hz if beat else None))
    return nodes


def format_nodes(nodes: list[Node]) -> str:
    """A table of :func:`list_nodes` (one line when there are none)."""
    if not nodes:
        return "no live nodes"
    rows = [("DOMAIN", "ROLE", "ID", "STATE")]
    for n in nodes:
        beat = f"{n.state} ({n.rate_hz:.0f} Hz loop)" if n.state is not None else "-"
        rows.append((n.domain, n.role, n.id, beat))
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r[:3], widths, strict=True)) + "  " + r[3]
                     for r in rows)


def _gains(g: AxisGains | None) -> str:
    return "-" if g is None else f"kp={g.kp:.4g} ki={g.ki:.4g} kd={g.kd:.4g}"


def describe(msg: Message) -> str:
    """One human line for a decoded message (positions in mm, angles in degrees).

    Example:
        >>> describe(Setpoint(x=1e-4, theta=0.0, seq=7, sender="master-1", t=2.5))
        'setpoint seq=7 sender=master-1 t=2.500 s  x=0.1000 mm theta=0.00 deg'
    """
    head = f"{msg.TYPE} seq={msg.seq} sender={msg.sender} t={msg.t:.3f} s"
    if isinstance(msg, Setpoint):
        body = f"x={msg.x * 1e3:.4f} mm theta={math.degrees(msg.theta):.2f} deg"
    elif isinstance(msg, State):
        body = (f"x={msg.x * 1e3:.4f} mm error={msg.ex * 1e3:+.4f} mm u={msg.ux:+.4f} N "
                f"mode={msg.mode} gains {_gains(msg.gains_axial)}")
    elif isinstance(msg, Gains):
        body = f"axial {_gains(msg.axial)} source={msg.source}"
    elif isinstance(msg, Status):
        body = f"role={msg.role} state={msg.state} rate={msg.rate_hz:.1f} Hz" + (
            f" note={msg.note!r}" if msg.note else "")
    else:
        body = " ".join(f"{k}={v}" for k, v in asdict(msg).items()
                        if k not in ("seq", "sender", "t"))
    return f"{head}  {body}"


def _as_json(key: str, msg: Message | None, error: str | None) -> str:
    if msg is None:
        return json.dumps({"key": key, "rejected": error})
    d = asdict(msg)
    d["type"] = msg.TYPE
    return json.dumps({"key": key, **d})


def echo(config: ZenohConfig, key: str, *, count: int | None = None,
         timeout_s: float | None = None, as_json: bool = False, out: TextIO,
         stop: Callable[[], bool] = lambda: False) -> int:
    """Print each message on ``key`` until ``count`` were printed, ``stop()`` or ``timeout_s``
    without any; return how many were printed."""
    printed = 0
    with ZenohBus(config) as bus:
        listener = _Listener(bus, key)
        last = time.monotonic()
        while not stop() and (count is None or printed < count):
            batch = listener.take(0.1)
            now = time.monotonic()
            if not batch:
                if timeout_s is not None and now - last > timeout_s:
                    break
                continue
            last = now
            for k, payload, _arrival in batch:
                try:
                    msg, error = decode(payload), None
                except ProtocolError as exc:
                    msg, error = None, str(exc)
                if as_json:
                    line = _as_json(k, msg, error)
                elif msg is None:
                    line = f"{k}: rejected ({len(payload)} bytes): {error}"
                else:
                    line = f"{k}: {describe(msg)}" if "*" in key else describe(msg)
                print(line, file=out, flush=True)
                printed += 1
                if count is not None and printed >= count:
                    break
    return printed


@dataclass
class Rate:
    """The figures of one window of :func:`hz`."""

    messages: int
    window_s: float
    rate_hz: float
    period_ms_mean: float
    period_ms_std: float
    period_ms_max: float
    latency_ms_p50: float | None
    latency_ms_p99: float | None
    rejected: int
    senders: int

    def line(self) -> str:
        lat = ("latency n/a (sender on another host?)" if self.latency_ms_p50 is None else
               f"latency p50 {self.latency_ms_p50:.2f} ms p99 {self.latency_ms_p99:.2f} ms")
        return (f"rate {self.rate_hz:8.1f} Hz  n={self.messages} in {self.window_s:.2f} s  "
                f"period mean {self.period_ms_mean:.2f} ms std {self.period_ms_std:.2f} ms "
                f"max {self.period_ms_max:.2f} ms  {lat}  senders {self.senders}"
                + (f"  rejected {self.rejected}" if self.rejected else ""))


def rate_of(arrivals: list[float], latencies: list[float], window_s: float, rejected: int = 0,
            senders: int = 0) -> Rate:
    """The :class:`Rate` of arrival times (s) and one-way latencies (s) seen in ``window_s``.

    Example:
        >>> r = rate_of([0.0, 0.01, 0.02, 0.03], [1e-4] * 4, 0.04)
        >>> round(r.rate_hz), round(r.period_ms_mean, 3), r.latency_ms_p50
        (100, 10.0, 0.1)
    """
    t = np.asarray(arrivals, dtype=float)
    periods = np.diff(t) * 1e3 if len(t) > 1 else np.zeros(1)
    # The rate over the span the messages cover (n - 1 periods), as ros2 topic hz reports it.
    rate = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else 0.0
    lat = np.asarray([x for x in latencies if abs(x) < _MAX_LATENCY_S], dtype=float) * 1e3
    return Rate(len(t), window_s, rate, float(periods.mean()), float(periods.std()),
                float(periods.max()),
                float(np.percentile(lat, 50)) if len(lat) else None,
                float(np.percentile(lat, 99)) if len(lat) else None, rejected, senders)


def hz(config: ZenohConfig, key: str, *, every_s: float = 1.0, duration_s: float | None = None,
       out: TextIO, stop: Callable[[], bool] = lambda: False,
       emit: Callable[[Rate], None] | None = None) -> Rate:
    """Print a :class:`Rate` line for every ``every_s`` window until ``stop()`` or
    ``duration_s``; return the figures over the whole run."""
    all_t: list[float] = []
    all_lat: list[float] = []
    senders: set[str] = set()
    rejected_total = 0
    with ZenohBus(config) as bus:
        listener = _Listener(bus, key)
        t0 = window_start = time.monotonic()
        win_t: list[float] = []
        win_lat: list[float] = []
        rejected = 0
        while not stop():
            now = time.monotonic()
            if duration_s is not None and now - t0 >= duration_s:
                break
            for _k, payload, arrival in listener.take(0.05):
                try:
                    msg = decode(payload)
                except ProtocolError:
                    rejected += 1
                    continue
                senders.add(msg.sender)
                win_t.append(arrival)
                win_lat.append(arrival - msg.t)
            now = time.monotonic()
            if now - window_start >= every_s:
                rate = rate_of(win_t, win_lat, now - window_start, rejected, len(senders))
                (emit or (lambda r: print(r.line(), file=out, flush=True)))(rate)
                all_t += win_t
                all_lat += win_lat
                rejected_total += rejected
                win_t, win_lat, rejected, window_start = [], [], 0, now
        all_t += win_t
        all_lat += win_lat
        rejected_total += rejected
    return rate_of(all_t, all_lat, time.monotonic() - t0, rejected_total, len(senders))


__all__ = ["ALIASES", "Node", "Rate", "describe", "echo", "format_nodes", "hz", "list_nodes",
           "rate_of", "resolve_key"]
