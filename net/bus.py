"""The transport abstraction: a :class:`Bus` to publish and subscribe bytes by key.

Nodes (master, slave, tuner) only ever see a :class:`Bus`. Two implementations:

- :class:`LocalBus`: in one process, synchronous: ``publish`` appends to every matching inbox.
  The lockstep runner uses it on a virtual clock.
- :class:`~net.zenoh_bus.ZenohBus` (in :mod:`net.zenoh_bus`): between processes over
  eclipse-zenoh 1.10 (peer, client or router mode, explicit endpoints, multicast scouting off).

A subscription returns an :class:`Inbox`. Transport callbacks only append to its thread-safe
deque; the node calls :meth:`Inbox.drain` from its own loop with its own clock, which runs the
pending messages through the inbox's :class:`~net.channel.Channel` (the impairment model,
receiver side) and returns what has been delivered by ``now``.

Liveliness (which nodes are up) is part of the interface too: :meth:`Bus.liveliness_token`
declares "I am alive" on a key, :meth:`Bus.watch_liveliness` reports tokens appearing and
disappearing.

Example:
    >>> from net.keys import Keys
    >>> keys = Keys("doc")
    >>> with LocalBus() as bus:
    ...     inbox = bus.subscribe(keys.setpoint)
    ...     bus.publish(keys.setpoint, b"hello")
    ...     inbox.drain(now=0.0)
    [b'hello']
"""

from __future__ import annotations

import math
import threading
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable
from types import TracebackType
from typing import TYPE_CHECKING

from net.channel import Channel
from net.keys import check_key_expr, key_matches

if TYPE_CHECKING:  # zenoh is imported lazily: the lockstep runner never loads it

    pass

__all__ = [
    "Bus",
    "BusClosedError",
    "BusConnectError",
    "Inbox",
    "LivelinessToken",
    "LivelinessWatch",
    "LocalBus",
]

_POLL_S = 0.005


class BusClosedError(RuntimeError):
    """An operation on a bus that has been closed."""


class BusConnectError(ConnectionError):
    """A Zenoh session could not be opened (no router or peer reachable at the endpoints in
    time, or a configuration Zenoh refused); the message names the endpoints and the timeout."""


class Inbox:
    """The receive queue of one subscription.

    ``push`` is the transport side (any thread; it only appends). ``drain`` is the node side
    (one thread): it offers everything pushed so far to the channel and returns what the
    channel releases by receiver time ``now``. A message is offered at its arrival time when the
    transport stamps one (``ZenohBus`` does, on the monotonic clock the real-time nodes run on),
    else at the first drain after it came in (``LocalBus``: in lockstep that is the same tick).
    So an injected delay is measured from the true arrival, not from the next loop tick.
    ``wait`` blocks until something was pushed, for consumers that are not paced.

    The channel is fed only through this inbox (nothing else may ``offer`` to it), so the
    inbox knows when the channel next releases something (:attr:`release_at`). With nothing
    pushed since the last drain (:attr:`arrived` empty) and ``now + horizon < release_at``,
    ``drain(now, horizon)`` returns ``[]`` without touching the channel, which would have
    released nothing and drawn no random number (tested). A node stepping at the control rate
    may make that test itself and skip the call.

    Example:
        >>> from net.channel import Impairments
        >>> inbox = Inbox("k", Channel(Impairments(delay_s=0.1), seed=0))
        >>> inbox.push(b"a")
        >>> inbox.drain(0.0), inbox.drain(0.1)
        ([], [b'a'])
    """

    def __init__(
        self,
        key: str,
        channel: Channel | None = None,
        on_close: Callable[[Inbox], None] | None = None,
    ) -> None:
        self.key = key
        self.channel = channel if channel is not None else Channel.passthrough()
        #: (payload, arrival) pushed and not drained yet: the transport appends, the node
        #: drains; anyone else only tests it for emptiness.
        self.arrived: deque[tuple[bytes, float | None]] = deque()
        #: When the channel next releases something already offered to it (``inf``: it holds
        #: nothing), as of the last drain (set by the node side only).
        self.release_at = _release_time(self.channel)
        self._on_close = on_close
        self._event = threading.Event()
        # Only a consumer that blocks in wait() needs the event: until one does, push and
        # drain skip it (its lock costs more than the rest of an in-process delivery).
        self._waited = False
        self.closed = False

    def push(self, payload: bytes, arrival: float | None = None) -> None:
        """Enqueue one received payload (transport side; thread-safe, O(1)); ``arrival`` is the
        receiver-clock time it came in, if the transport knows it."""
        self.arrived.append((payload, arrival))
        if self._waited:
            self._event.set()

    def wait(self, timeout: float | None = None) -> bool:
        """Block until a payload was pushed since the last drain (or ``timeout`` s passed)."""
        self._waited = True  # before looking: a push from now on sets the event
        if self.arrived:
            return True
        return self._event.wait(timeout)

    def drain(self, now: float, horizon: float = 0.0) -> list[bytes]:
        """Everything delivered by receiver time ``now + horizon`` [s], oldest release first.

        A receiver that drains once per tick of period T passes ``horizon=T/2`` to release each
        message on the tick *nearest* its release time (error within +-T/2) instead of the first
        tick after it (error in [0, T), biased late by T/2 on average).

        Example:
            >>> inbox = Inbox("k")
            >>> inbox.push(b"x"); inbox.drain(5.0), inbox.drain(6.0)
            ([b'x'], [])
        """
        if not horizon >= 0.0:
            raise ValueError(f"horizon = {horizon!r}: expected >= 0 s")
        queue = self.arrived
        if not queue and self.release_at > now + horizon:
            return []  # nothing pushed, nothing due: the channel would release nothing
        channel = self.channel
        if self._waited and self._event.is_set():  # clear() takes a lock: only when set
            self._event.clear()
        while queue:
            payload, arrival = queue.popleft()
            channel.offer(payload, now if arrival is None or arrival > now else arrival)
        out = channel.release(now + horizon)
        self.release_at = _release_time(channel)
        return out

    def close(self) -> None:
        """Stop receiving (undeclares the subscription); idempotent."""
        if self.closed:
            return
        self.closed = True
        if self._on_close is not None:
            self._on_close(self)

    def __repr__(self) -> str:
        return f"Inbox({self.key!r}, queued={len(self.arrived)}, {self.channel.stats()})"


def _release_time(channel: Channel) -> float:
    """When ``channel`` next releases something (``inf``: it holds nothing)."""
    t = channel.next_release()
    return math.inf if t is None else t


class LivelinessToken:
    """A declared "I am alive" token; ``undeclare()`` (idempotent) or use as a context manager.

    Example:
        >>> with LocalBus() as bus, bus.liveliness_token("cathlab/d/slave/alive/s1"):
        ...     pass
    """

    def __init__(self, key: str, undeclare: Callable[[], None]) -> None:
        self.key = key
        self._undeclare: Callable[[], None] | None = undeclare

    def undeclare(self) -> None:
        """Withdraw the token; watchers see it disappear."""
        if self._undeclare is not None:
            undeclare, self._undeclare = self._undeclare, None
            undeclare()

    def __enter__(self) -> LivelinessToken:
        return self

    def __exit__(self, *exc: object) -> None:
        self.undeclare()


class LivelinessWatch:
    """Liveliness changes of the tokens matching a key expression.

    ``drain()`` returns ``(key, alive)`` events in arrival order and updates :attr:`alive`,
    the set of keys currently alive.

    Example:
        >>> bus = LocalBus()
        >>> watch = bus.watch_liveliness("cathlab/d/*/alive/*")
        >>> token = bus.liveliness_token("cathlab/d/slave/alive/s1")
        >>> watch.drain(), watch.alive
        ([('cathlab/d/slave/alive/s1', True)], {'cathlab/d/slave/alive/s1'})
        >>> bus.close()
    """

    def __init__(self, key: str, on_close: Callable[[LivelinessWatch], None] | None = None) -> None:
        self.key = key
        self.alive: set[str] = set()
        self._queue: deque[tuple[str, bool]] = deque()
        self._on_close = on_close
        self.closed = False

    def push(self, key: str, alive: bool) -> None:
        """Enqueue one event (transport side; thread-safe)."""
        self._queue.append((key, alive))

    def drain(self) -> list[tuple[str, bool]]:
        """Events since the last drain, oldest first."""
        out = []
        while self._queue:
            key, alive = self._queue.popleft()
            if alive:
                self.alive.add(key)
            else:
                self.alive.discard(key)
            out.append((key, alive))
        return out

    def close(self) -> None:
        """Stop watching; idempotent."""
        if not self.closed:
            self.closed = True
            if self._on_close is not None:
                self._on_close(self)


class Bus(ABC):
    """Publish / subscribe bytes by key expression. Close it (or use ``with``).

    Example:
        >>> def ping(bus: Bus) -> list[bytes]:
        ...     inbox = bus.subscribe("cathlab/d/master/setpoint")
        ...     bus.publish("cathlab/d/master/setpoint", b"p")
        ...     return inbox.drain(0.0)
        >>> with LocalBus() as bus:
        ...     ping(bus)
        [b'p']
    """

    @abstractmethod
    def publish(self, key: str, payload: bytes) -> None:
        """Send ``payload`` on concrete key ``key``."""

    @abstractmethod
    def subscribe(self, key: str, channel: Channel | None = None) -> Inbox:
        """Receive what is published on keys matching ``key`` through ``channel``
        (``None``: a passthrough channel)."""

    @abstractmethod
    def wait_matching(self, key: str, timeout_s: float = 5.0) -> bool:
        """Block until a subscriber matches ``key`` (True) or ``timeout_s`` passes (False)."""

    @abstractmethod
    def liveliness_token(self, key: str) -> LivelinessToken:
        """Declare that this node is alive on ``key`` until the token or the bus is closed."""

    @abstractmethod
    def watch_liveliness(self, key: str) -> LivelinessWatch:
        """Watch liveliness tokens matching ``key`` (already-alive ones are reported too)."""

    @abstractmethod
    def close(self) -> None:
        """Release everything; idempotent."""

    @property
    @abstractmethod
    def closed(self) -> bool:
        """Whether :meth:`close` has been called."""

    def __enter__(self) -> Bus:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _check_open(self) -> None:
        if self.closed:
            raise BusClosedError(f"{type(self).__name__} is closed: open a new bus")


class LocalBus(Bus):
    """An in-process bus: ``publish`` synchronously appends to every matching inbox.

    Subscriptions may use whole-chunk ``*`` / ``**`` wildcards; publish keys are concrete.

    Example:
        >>> bus = LocalBus()
        >>> everything = bus.subscribe("cathlab/d/**")
        >>> bus.publish("cathlab/d/slave/state", b"s")
        >>> everything.drain(0.0)
        [b's']
        >>> bus.close()
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._inboxes: list[Inbox] = []
        self._routes: dict[str, tuple[Inbox, ...]] = {}  # key -> matching inboxes (a cache)
        self._tokens: dict[int, str] = {}
        self._watches: list[LivelinessWatch] = []
        self._next_token = 0
        self._closed = False

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has been called."""
        return self._closed

    def publish(self, key: str, payload: bytes) -> None:
        """Append ``payload`` to every inbox whose key expression matches ``key``."""
        self._check_open()
        targets = self._routes.get(key)
        if targets is None:  # first publish on this key since the subscriptions changed
            check_key_expr(key, wildcards=False)
            with self._lock:
                targets = self._routes[key] = tuple(i for i in self._inboxes
                                                    if key_matches(i.key, key))
        for inbox in targets:
            inbox.push(payload)

    def subscribe(self, key: str, channel: Channel | None = None) -> Inbox:
        """A new inbox for ``key`` (may contain wildcards)."""
        self._check_open()
        check_key_expr(key)
        inbox = Inbox(key, channel, on_close=self._remove_inbox)
        with self._lock:
            self._inboxes.append(inbox)
            self._routes = {}
        return inbox

    def wait_matching(self, key: str, timeout_s: float = 5.0) -> bool:
        """Whether an inbox matches ``key`` now (a local bus never needs to wait)."""
        self._check_open()
        with self._lock:
            return any(key_matches(i.key, key) for i in self._inboxes)

    def liveliness_token(self, key: str) -> LivelinessToken:
        """Declare ``key`` alive; watchers matching it get ``(key, True)``."""
        self._check_open()
        check_key_expr(key, wildcards=False)
        with self._lock:
            token_id = self._next_token
            self._next_token += 1
            self._tokens[token_id] = key
            watches = [w for w in self._watches if key_matches(w.key, key)]
        for watch in watches:
            watch.push(key, True)
        return LivelinessToken(key, lambda: self._drop_token(token_id))

    def watch_liveliness(self, key: str) -> LivelinessWatch:
        """Watch tokens matching ``key``; currently alive ones are reported first."""
        self._check_open()
        check_key_expr(key)
        watch = LivelinessWatch(key, on_close=self._remove_watch)
        with self._lock:
            self._watches.append(watch)
            for alive in dict.fromkeys(self._tokens.values()):
                if key_matches(key, alive):
                    watch.push(alive, True)
        return watch

    def close(self) -> None:
        """Drop every subscription and token; idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            inboxes, watches = list(self._inboxes), list(self._watches)
            self._inboxes.clear()
            self._routes = {}
            self._watches.clear()
            self._tokens.clear()
        for inbox in inboxes:
            inbox.closed = True
        for watch in watches:
            watch.closed = True

    def _remove_inbox(self, inbox: Inbox) -> None:
        with self._lock:
            if inbox in self._inboxes:
                self._inboxes.remove(inbox)
                self._routes = {}

    def _remove_watch(self, watch: LivelinessWatch) -> None:
        with self._lock:
            if watch in self._watches:
                self._watches.remove(watch)

    def _drop_token(self, token_id: int) -> None:
        with self._lock:
            key = self._tokens.pop(token_id, None)
            if key is None or key in self._tokens.values():
                return
            watches = [w for w in self._watches if key_matches(w.key, key)]
        for watch in watches:
            watch.push(key, False)
