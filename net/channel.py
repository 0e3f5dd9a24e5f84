"""The network impairment model, applied at the receiver on the receiver's clock.

A :class:`Channel` sits between a transport's inbox and the node that reads it. The transport
hands each payload to :meth:`Channel.offer` with the receiver's current time; the node collects
what the modelled network has delivered by then with :meth:`Channel.release`. Both buses use it,
so the lockstep runner (virtual clock) and the realtime runner (monotonic clock) see one model.

What happens to one offered message, in this order (names as in ``tc netem``):

1. **Outage**: offered at a time inside a window ``[start, end)`` of ``outages`` → dropped.
2. **Gilbert–Elliott loss**: a two-state Markov chain (starts *good*). The message is lost
   with probability ``ge_loss_good`` / ``ge_loss_bad`` according to the current state, then the
   state moves good→bad with ``ge_p_good_to_bad`` or bad→good with ``ge_p_bad_to_good``.
   Stationary loss rate: ``(r*ge_loss_good + p*ge_loss_bad) / (p + r)`` with
   ``p = ge_p_good_to_bad``, ``r = ge_p_bad_to_good``.
3. **Bernoulli loss**: lost with probability ``loss`` (independent of 2).
4. **Delay**: ``delay_s`` plus jitter drawn from ``jitter_dist``:
   ``"uniform"``: ``delay ± jitter`` uniformly; ``"normal"``: ``N(delay, jitter)``;
   ``"pareto"``: ``delay + jitter * Lomax(pareto_shape)`` (one-sided, heavy-tailed; ``delay_s``
   is the floor, ``jitter_s`` the scale, mean extra delay ``jitter / (shape - 1)``).
   Delays are clipped at 0: nothing arrives before it was sent.
   Jitter alone reorders messages (per-message jitter, no head-of-line blocking).
5. **Reorder** (netem semantics): with probability ``reorder`` the message bypasses the delay
   queue (delay 0), so it overtakes messages still in flight. With ``delay_s == jitter_s == 0``
   there is nothing to overtake and ``reorder`` has no effect.
6. **Outage at arrival**: a release time inside an outage window → dropped.
7. **Duplicate**: with probability ``duplicate`` a second copy is scheduled with its own
   independently drawn delay (and reorder decision and arrival-outage check).

Messages are released in release-time order, ties in offer order (stable).

**When** (``active``): windows ``[start, end)`` of the receiver's clock (counted from the
channel's time origin, like ``outages``) in which steps 2-5 and 7 apply; a message offered
outside them passes at once (outages still drop). Empty (the default): always. So a fault
can start and end during a run - loss bursts switched on and off, a delay that goes away -
and its recovery be timed from its end, the same in both runners.

**The link's transport** (``link``) decides what a lost message becomes:

* ``"udp"`` (default): it is gone, as above: a datagram link (Zenoh over UDP) loses the message
  with the packet.
* ``"tcp"``: it is retransmitted, never lost: it arrives ``retransmit_s`` late (the receiver's
  next packets reveal the gap and the sender resends), and each retransmission is lost again
  with probability ``loss``, then waits for the retransmission timeout ``rto_s``, doubled for
  every further loss (exponential backoff). Delivery is in order: no message is released before
  one offered earlier (head-of-line blocking: the messages behind a retransmitted one wait for
  it), so jitter, ``reorder`` and ``duplicate`` have no effect. Outage windows still drop. The
  defaults (``retransmit_s`` 15 ms, ``rto_s`` 220 ms) are calibrated against Linux TCP carrying
  the master's 100 Hz setpoints over Zenoh with 5 % kernel packet loss (``experiments/links.py``,
  docs/NETWORK.md): ``retransmit_s`` scales with the stream's message interval.

Example:
    >>> ch = Channel(Impairments(delay_s=0.1), seed=0)
    >>> ch.offer(b"a", now=0.0)
    >>> ch.release(0.05), ch.release(0.1)
    ([], [b'a'])
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from net.impairments import JITTER_DISTS, LINKS, Impairments

__all__ = ["JITTER_DISTS", "LINKS", "Channel", "Impairments"]

#: A message retransmitted this many times in a row is given up on (dropped), as TCP would
#: eventually abort the connection; at loss <= 0.5 it practically never happens.
MAX_RETRANSMITS = 15


class Channel:
    """A seeded, deterministic impairment channel for one receiving inbox.

    Same ``seed`` and same sequence of ``offer`` / ``release`` calls give the same output.
    With :meth:`Impairments.none` it takes a fast path: ``release`` returns everything offered
    so far, in offer order, whatever ``now`` is.

    Counters: ``offered``, ``dropped_loss``, ``dropped_outage``, ``duplicated``, ``delivered``,
    ``retransmitted`` (``link="tcp"``: messages that were lost at least once and resent).

    Example:
        >>> ch = Channel(Impairments(loss=1.0), seed=1)
        >>> ch.offer(b"x", 0.0); ch.release(1.0), ch.dropped_loss
        ([], 1)
    """

    def __init__(self, impairments: Impairments | None = None, seed: int = 0,
                 time_origin: float = 0.0) -> None:
        if impairments is None:
            impairments = Impairments.none()
        if not isinstance(impairments, Impairments):
            raise TypeError(
                f"Channel(impairments={impairments!r}): expected an Impairments; build one "
                "with Impairments(...) or Impairments.from_mapping(dict)"
            )
        self.impairments = impairments
        #: Receiver-clock time at which the outage windows' t = 0 lies (a process passes the
        #: run's start on the monotonic clock; lockstep runs start at 0).
        self.time_origin = float(time_origin)
        self.seed = seed
        self._rng = np.random.default_rng(seed)
        self._passthrough = impairments.is_none
        self._ready: list[bytes] = []
        self._heap: list[tuple[float, int, bytes]] = []
        self._order = 0
        self._ge_bad = False
        self._stream = impairments.link == "tcp"
        self._last_release = -math.inf
        self.offered = 0
        self.retransmitted = 0
        self.dropped_loss = 0
        self.dropped_outage = 0
        self.duplicated = 0
        self.delivered = 0

    @classmethod
    def passthrough(cls) -> Channel:
        """A channel that delivers everything immediately, in order.

        Example:
            >>> ch = Channel.passthrough()
            >>> ch.offer(b"a", 0.0); ch.offer(b"b", 0.0); ch.release(0.0)
            [b'a', b'b']
        """
        return cls(Impairments.none(), seed=0)

    @property
    def is_passthrough(self) -> bool:
        """Whether this channel takes the zero-overhead path."""
        return self._passthrough

    @property
    def pending(self) -> int:
        """Messages scheduled but not yet released."""
        return len(self._ready) + len(self._heap)

    def next_release(self) -> float | None:
        """The earliest release time still scheduled (``None`` if nothing is; with the
        pass-through fast path, whatever is pending is due at once: ``-inf``).

        Example:
            >>> ch = Channel(Impairments(delay_s=0.1), seed=0)
            >>> ch.offer(b"a", 1.0); ch.next_release()
            1.1
        """
        if self._passthrough:
            return -math.inf if self._ready else None
        return self._heap[0][0] if self._heap else None

    def stats(self) -> dict[str, int]:
        """A snapshot of the counters (plus ``pending``).

        Example:
            >>> Channel.passthrough().stats()["offered"]
            0
        """
        return {
            "offered": self.offered,
            "dropped_loss": self.dropped_loss,
            "dropped_outage": self.dropped_outage,
            "duplicated": self.duplicated,
            "delivered": self.delivered,
            "retransmitted": self.retransmitted,
            "pending": self.pending,
        }

    def offer(self, payload: bytes, now: float) -> None:
        """Hand one received message to the model at receiver time ``now`` [s].

        Example:
            >>> ch = Channel(Impairments(delay_s=0.5), seed=0)
            >>> ch.offer(b"m", now=1.0); ch.pending
            1
        """
        self.offered += 1
        if self._passthrough:
            self._ready.append(payload)
            return
        imp = self.impairments
        if self._in_outage(now):
            self.dropped_outage += 1
            return
        if imp.active and not self._in(imp.active, now):
            self._pass(payload, now)
            return
        rng = self._rng
        lost = False
        if imp.ge_enabled:
            if self._ge_bad:
                lost = rng.random() < imp.ge_loss_bad
                if rng.random() < imp.ge_p_bad_to_good:
                    self._ge_bad = False
            else:
                lost = imp.ge_loss_good > 0.0 and rng.random() < imp.ge_loss_good
                if rng.random() < imp.ge_p_good_to_bad:
                    self._ge_bad = True
        if imp.loss > 0.0 and rng.random() < imp.loss:
            lost = True
        if self._stream:
            self._schedule_in_order(payload, now, lost)
            return
        if lost:
            self.dropped_loss += 1
            return
        self._schedule(payload, now)
        if imp.duplicate > 0.0 and rng.random() < imp.duplicate:
            self.duplicated += 1
            self._schedule(payload, now)

    def release(self, now: float) -> list[bytes]:
        """Messages whose release time is <= ``now``, in release-time order (stable).

        Example:
            >>> ch = Channel(Impairments(delay_s=0.1), seed=0)
            >>> ch.offer(b"a", 0.0); ch.offer(b"b", 0.01)
            >>> ch.release(0.105), ch.release(0.2)
            ([b'a'], [b'b'])
        """
        if self._passthrough:
            out = self._ready
            self._ready = []
            self.delivered += len(out)
            return out
        heap = self._heap
        out = []
        while heap and heap[0][0] <= now:
            out.append(heapq.heappop(heap)[2])
        self.delivered += len(out)
        return out

    def _schedule(self, payload: bytes, now: float) -> None:
        imp = self.impairments
        if imp.reorder > 0.0 and self._rng.random() < imp.reorder:
            delay = 0.0
        else:
            delay = self._sample_delay()
        at = now + delay
        if self._in_outage(at):
            self.dropped_outage += 1
            return
        heapq.heappush(self._heap, (at, self._order, payload))
        self._order += 1

    def _schedule_in_order(self, payload: bytes, now: float, lost: bool) -> None:
        """``link="tcp"``: a lost message is resent (``retransmit_s``, then ``rto_s`` doubling
        per further loss) and nothing overtakes an earlier message."""
        imp = self.impairments
        extra = 0.0
        if lost:
            self.retransmitted += 1
            extra = imp.retransmit_s
            tries = 1
            while imp.loss > 0.0 and self._rng.random() < imp.loss:
                if tries >= MAX_RETRANSMITS:
                    self.dropped_loss += 1
                    return
                extra += imp.rto_s * 2.0 ** (tries - 1)
                tries += 1
        at = max(now + self._sample_delay() + extra, self._last_release)
        if self._in_outage(at):
            self.dropped_outage += 1
            return
        self._last_release = at
        heapq.heappush(self._heap, (at, self._order, payload))
        self._order += 1

    def _pass(self, payload: bytes, now: float) -> None:
        """Outside the active windows: delivered at once (a ``tcp`` link still in order)."""
        at = max(now, self._last_release) if self._stream else now
        if self._stream:
            self._last_release = at
        heapq.heappush(self._heap, (at, self._order, payload))
        self._order += 1

    def _sample_delay(self) -> float:
        imp = self.impairments
        if imp.jitter_s == 0.0:
            return imp.delay_s
        if imp.jitter_dist == "uniform":
            delay = imp.delay_s + self._rng.uniform(-imp.jitter_s, imp.jitter_s)
        elif imp.jitter_dist == "normal":
            delay = self._rng.normal(imp.delay_s, imp.jitter_s)
        else:
            delay = imp.delay_s + imp.jitter_s * self._rng.pareto(imp.pareto_shape)
        return max(0.0, float(delay))

    def _in_outage(self, t: float) -> bool:
        outages = self.impairments.outages
        if not outages:
            return False
        return self._in(outages, t)

    def _in(self, windows: tuple[tuple[float, float], ...], t: float) -> bool:
        t -= self.time_origin  # windows count from the run's start on the receiver clock
        return any(start <= t < end for start, end in windows)
