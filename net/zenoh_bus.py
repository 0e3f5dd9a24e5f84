"""The :class:`ZenohBus`: a :class:`~net.bus.Bus` between processes over eclipse-zenoh 1.10
(peer, client or router mode, explicit endpoints, multicast scouting off), and its
:class:`ZenohConfig`.

``zenoh`` itself is imported only when a bus is opened, so importing this module (as
``net`` does) costs nothing for the lockstep runner. The semantics every bus shares (inboxes
drained on the node's clock through its channel, liveliness tokens and watches) are in
:mod:`net.bus`.
"""

from __future__ import annotations

import json
import re
import threading
import time
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from net.bus import (
    _POLL_S,
    Bus,
    BusConnectError,
    Inbox,
    LivelinessToken,
    LivelinessWatch,
)
from net.channel import Channel
from net.keys import check_key_expr

if TYPE_CHECKING:
    import zenoh

    from net.security import SecurityConfig

__all__ = ["ZenohBus", "ZenohConfig"]

_MODES = ("peer", "client", "router")
_CONGESTION = ("drop", "block")
_ENDPOINT_RE = re.compile(r"[a-z][a-z0-9-]*/\S+")


def _endpoints(name: str, value: Any) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, Sequence):
        raise ValueError(
            f"ZenohConfig.{name} = {value!r}: expected a list of endpoints like 'tcp/127.0.0.1:7447'"
        )
    for endpoint in value:
        if not isinstance(endpoint, str) or not _ENDPOINT_RE.fullmatch(endpoint):
            raise ValueError(
                f"ZenohConfig.{name} entry {endpoint!r}: expected '<protocol>/<address>', "
                "e.g. 'tcp/127.0.0.1:7447'"
            )
    return tuple(value)


@dataclass(frozen=True, kw_only=True)
class ZenohConfig:
    """How a :class:`ZenohBus` joins the network.

    ``mode`` is ``"peer"``, ``"client"`` or ``"router"``. ``listen`` / ``connect`` are explicit
    endpoint lists (empty ``listen`` = listen nowhere, unlike Zenoh's all-interfaces default);
    ``router`` is an optional router endpoint added to ``connect``. Multicast scouting is off
    unless ``multicast_scouting``. Opening waits up to ``connect_timeout_s`` for the endpoints
    (a node may start before its router) and fails after that; once connected, a lost router
    is reconnected in the background (a restarted router is picked up). ``lease_s``
    sets ``transport/link/tx/lease`` (how fast a hung peer is declared gone; 'Zenoh's default is
    10 s). ``express`` sends each put without batching (lower latency). ``congestion_control`` is
    ``"drop"`` (default: a control loop must never block on a congested link, a late setpoint is
    worthless) or ``"block"`` (the publisher waits instead; nothing is lost to congestion, e.g.
    for recordings and tests). ``tx_queue_batches`` (1..16, default 16; Zenoh's own default is
    2) is the depth of each link's transmit queue for data messages: a put that finds it full
    waits 1 ms (Zenoh's ``wait_before_drop``), then is dropped under ``"drop"``. Zenoh drops the
    *new* message, so a shallow queue buys no freshness; it only loses what a stalled host
    queued. The price of a deep one: that backlog arrives late rather than never, so latency
    tails measured across a stall grow (receivers judge staleness by each message's ``t``).
    Measured in the 2-minute soak under emulated CPU steal (2 of every 14 ms on both cores),
    States received on an unimpaired link: 93.3, 93.5 and 97.4 % with 2 batches, 99.95, 99.98
    and 100 % with 16 (``tests/test_soak.py`` judges >= 99.9 %).
    ``security`` (a :class:`net.security.SecurityConfig`, default none) adds TLS files,
    user/password and access-control rules.

    Example:
        >>> cfg = ZenohConfig(mode="peer", listen=["tcp/127.0.0.1:7447"])
        >>> import json; json.loads(cfg.to_zenoh().get_json("scouting/multicast/enabled"))
        False
    """

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    router: str | None = None
    multicast_scouting: bool = False
    lease_s: float | None = None
    connect_timeout_s: float = 10.0
    express: bool = True
    congestion_control: str = "drop"
    tx_queue_batches: int = 16
    security: SecurityConfig | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.connect_timeout_s, (int, float)) and 0 <= self.connect_timeout_s <= 3600):
            raise ValueError(
                f"ZenohConfig.connect_timeout_s = {self.connect_timeout_s!r}: expected [0, 3600] s"
            )
        if self.congestion_control not in _CONGESTION:
            raise ValueError(
                f"ZenohConfig.congestion_control = {self.congestion_control!r}: expected 'drop' or 'block'"
            )
        q = self.tx_queue_batches
        if isinstance(q, bool) or not isinstance(q, int) or not 1 <= q <= 16:
            raise ValueError(f"ZenohConfig.tx_queue_batches = {q!r}: expected an integer in [1, 16]")
        if self.mode not in _MODES:
            raise ValueError(
                f"ZenohConfig.mode = {self.mode!r}: expected one of " + ", ".join(repr(m) for m in _MODES)
            )
        object.__setattr__(self, "listen", _endpoints("listen", self.listen))
        object.__setattr__(self, "connect", _endpoints("connect", self.connect))
        if self.router is not None:
            _endpoints("router", [self.router])
        if self.mode == "client" and not self.endpoints:
            raise ValueError(
                "ZenohConfig.connect = (): a client needs a router endpoint in `connect` or `router`"
            )
        if self.mode == "router" and not self.listen:
            raise ValueError(
                "ZenohConfig.listen = (): a router must listen on at least one endpoint, "
                "e.g. listen=['tcp/127.0.0.1:7447']"
            )
        if self.lease_s is not None and not (
            isinstance(self.lease_s, (int, float))
            and not isinstance(self.lease_s, bool)
            and 0.1 <= self.lease_s <= 3600
        ):
            raise ValueError(f"ZenohConfig.lease_s = {self.lease_s!r}: expected None or [0.1, 3600] s")

    @property
    def endpoints(self) -> tuple[str, ...]:
        """Everything to connect to: ``connect`` plus ``router`` if set."""
        return self.connect + ((self.router,) if self.router else ())

    def to_zenoh(self) -> zenoh.Config:
        """Build the ``zenoh.Config`` (via ``insert_json5``).

        Example:
            >>> ZenohConfig(connect=["tcp/127.0.0.1:7447"]).to_zenoh().get_json("mode")
            '"peer"'
        """
        import zenoh

        config = zenoh.Config()
        config.insert_json5("mode", json.dumps(self.mode))
        config.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        config.insert_json5("connect/endpoints", json.dumps(list(self.endpoints)))
        config.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        if self.lease_s is not None:
            config.insert_json5("transport/link/tx/lease", json.dumps(round(self.lease_s * 1e3)))
        # Wait up to connect_timeout_s for the endpoints at open (processes may start before
        # their router); exit_on_failure false keeps a connected session retrying when its
        # router dies, so a restarted router is picked up again.
        timeout_ms = round(self.connect_timeout_s * 1e3)
        config.insert_json5("connect/timeout_ms", json.dumps({"client": timeout_ms, "peer": timeout_ms}))
        config.insert_json5("connect/exit_on_failure", json.dumps({"client": False, "peer": False}))
        config.insert_json5("transport/link/tx/queue/size/data", json.dumps(self.tx_queue_batches))
        if self.security is not None:
            self.security.apply(config, self.mode)
        return config


def _close_if_alive(ref: weakref.ref[ZenohBus]) -> None:
    bus = ref()
    if bus is not None:
        bus.close()


def _open_failure(config: ZenohConfig, exc: Exception) -> str:
    why = str(exc).split(" at /", 1)[0].strip()  # drop the Rust source location
    if "Unable to connect" in why and config.endpoints:
        where = ", ".join(config.endpoints)
        hint = "is `cathlab router` (or the peer) running and listening there"
        if config.security is not None:
            hint += ", and does it accept this process's TLS certificate and credentials"
        return (f"cannot reach {where} within {config.connect_timeout_s:g} s (Zenoh {config.mode} "
                f"mode): {hint}? ({why})")
    return f"cannot open a Zenoh session ({config.mode} mode): {why}"


class ZenohBus(Bus):
    """A bus over one eclipse-zenoh session.

    Publishers are declared lazily per key and kept. Subscriber callbacks only copy the payload
    into the inbox. Always close it (``with ZenohBus(cfg) as bus:``): a callback subscriber
    otherwise keeps the interpreter alive. As a safety net the session is also closed when the
    interpreter shuts down. Never fork a process after opening one (use ``spawn``).

    Example:
        >>> cfg = ZenohConfig(mode="peer")  # no endpoints: talks only to itself
        >>> with ZenohBus(cfg) as bus:
        ...     inbox = bus.subscribe("cathlab/doc/slave/state")
        ...     bus.wait_matching("cathlab/doc/slave/state")
        ...     bus.publish("cathlab/doc/slave/state", b"s")
        ...     time.sleep(0.05)
        ...     inbox.drain(0.0)
        True
        [b's']
    """

    def __init__(self, config: ZenohConfig) -> None:
        import zenoh

        if not isinstance(config, ZenohConfig):
            raise TypeError(f"ZenohBus(config={config!r}): expected a ZenohConfig")
        self._zenoh = zenoh
        self.config = config
        self._lock = threading.Lock()
        self._closed = False
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._subscribers: dict[int, Any] = {}
        self._tokens: list[Any] = []
        try:
            self._session = zenoh.open(config.to_zenoh())
        except zenoh.ZError as exc:
            raise BusConnectError(_open_failure(config, exc)) from None
        # Zenoh runs Python callbacks on a non-daemon thread, which would block interpreter
        # exit; closing the session first (before threads are joined) releases it.
        register = getattr(threading, "_register_atexit", None)
        if register is not None:
            try:
                register(_close_if_alive, weakref.ref(self))
            except RuntimeError:  # interpreter already shutting down
                pass

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has been called."""
        return self._closed

    @property
    def session(self) -> zenoh.Session:
        """The underlying ``zenoh.Session`` (for diagnostics; prefer the Bus methods)."""
        return self._session

    def _publisher(self, key: str) -> zenoh.Publisher:
        publisher = self._publishers.get(key)
        if publisher is None:
            with self._lock:
                self._check_open()
                publisher = self._publishers.get(key)
                if publisher is None:
                    check_key_expr(key, wildcards=False)
                    congestion = self._zenoh.CongestionControl.DROP
                    if self.config.congestion_control == "block":
                        congestion = self._zenoh.CongestionControl.BLOCK
                    publisher = self._session.declare_publisher(
                        key, express=self.config.express, congestion_control=congestion
                    )
                    self._publishers[key] = publisher
        return publisher

    def publish(self, key: str, payload: bytes) -> None:
        """Put ``payload`` on ``key`` (publisher declared on first use)."""
        self._check_open()
        self._publisher(key).put(payload)

    def subscribe(self, key: str, channel: Channel | None = None) -> Inbox:
        """Declare a callback subscriber on ``key`` feeding a new inbox."""
        self._check_open()
        check_key_expr(key)
        inbox = Inbox(key, channel, on_close=self._undeclare_inbox)
        push = inbox.push
        clock = time.monotonic

        def on_sample(sample: zenoh.Sample) -> None:
            push(sample.payload.to_bytes(), clock())

        with self._lock:
            self._check_open()
            self._subscribers[id(inbox)] = self._session.declare_subscriber(key, on_sample)
        return inbox

    def wait_matching(self, key: str, timeout_s: float = 5.0) -> bool:
        """Poll ``publisher.matching_status.matching`` for ``key`` until True or timeout."""
        publisher = self._publisher(key)
        deadline = time.monotonic() + timeout_s
        while True:
            if publisher.matching_status.matching:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(_POLL_S)

    def liveliness_token(self, key: str) -> LivelinessToken:
        """Declare a Zenoh liveliness token on ``key``; undeclared at close at the latest."""
        self._check_open()
        check_key_expr(key, wildcards=False)
        with self._lock:
            token = self._session.liveliness().declare_token(key)
            self._tokens.append(token)

        def undeclare() -> None:
            with self._lock:
                if token in self._tokens:
                    self._tokens.remove(token)
            if not self._closed:
                token.undeclare()

        return LivelinessToken(key, undeclare)

    def watch_liveliness(self, key: str) -> LivelinessWatch:
        """Subscribe to liveliness changes on ``key`` (with history: current tokens too)."""
        self._check_open()
        check_key_expr(key)
        watch = LivelinessWatch(key, on_close=self._undeclare_inbox)
        put_kind = self._zenoh.SampleKind.PUT
        push = watch.push

        def on_sample(sample: zenoh.Sample) -> None:
            push(str(sample.key_expr), sample.kind == put_kind)

        with self._lock:
            self._check_open()
            self._subscribers[id(watch)] = self._session.liveliness().declare_subscriber(
                key, on_sample, history=True
            )
        return watch

    def _undeclare_inbox(self, inbox: Inbox | LivelinessWatch) -> None:
        with self._lock:
            subscriber = self._subscribers.pop(id(inbox), None)
        if subscriber is not None and not self._closed:
            subscriber.undeclare()

    def close(self) -> None:
        """Undeclare everything and close the session; idempotent, never raises ZError."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            entities = [*self._tokens, *self._subscribers.values(), *self._publishers.values()]
            self._tokens.clear()
            self._subscribers.clear()
            self._publishers.clear()
        for entity in entities:
            try:
                entity.undeclare()
            except self._zenoh.ZError:  # already gone with a dying session
                pass
        self._session.close()
