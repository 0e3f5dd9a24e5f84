"""The master node: samples a setpoint source and publishes setpoints; watches the slave's state.

``step(now)`` publishes a :class:`net.Setpoint` whenever a publishing period has passed (time is
measured from the node's start ``t0``), and drains the state inbox to keep the operator-side
view: the last state, and the one-way latency of each state message.

Example:
    >>> from net import Keys, LocalBus
    >>> from master.setpoints import make_source
    >>> bus, keys = LocalBus(), Keys("doc")
    >>> inbox = bus.subscribe(keys.setpoint)
    >>> m = MasterNode(make_source({"kind": "constant", "value_mm": 1.0}), bus, keys)
    >>> m.step(0.0); m.step(0.001)
    >>> len(inbox.drain(0.001))     # 100 Hz: one setpoint so far
    1
"""

from __future__ import annotations

import logging
import math

import numpy as np

from master.setpoints import SetpointSource
from net import Bus, Channel, Decoder, Keys, Setpoint, State
from net import telemetry as tm
from net.telemetry import Telemetry

log = logging.getLogger("cathlab.master")


class MasterNode:
    """Operator side (role ``master``). ``t0`` is the clock reading that counts as the source's
    time zero; the node is stepped every publishing period."""

    role = "master"

    def __init__(self, source: SetpointSource, bus: Bus, keys: Keys, *, sender: str = "master",
                 publish_hz: float = 100.0, t0: float = 0.0,
                 state_channel: Channel | None = None,
                 telemetry: Telemetry | None = None, time_origin: float = 0.0) -> None:
        if not (math.isfinite(publish_hz) and 0 < publish_hz <= 10000):
            raise ValueError(f"publish_hz = {publish_hz!r}: expected in (0, 10000] Hz")
        self.source = source
        self.bus = bus
        self.keys = keys
        self.sender = sender
        self.period = 1.0 / publish_hz
        self.t0 = t0
        self._next = t0
        self._seq = 0
        self._state_inbox = bus.subscribe(keys.state, state_channel)
        self.last_state: State | None = None
        self.state_latencies: list[float] = []
        self._decode = Decoder(State, log)
        self.current = source.value(0.0)
        self.telemetry = telemetry if telemetry is not None and telemetry.enabled else None
        self.time_origin = time_origin

    @property
    def rejects(self) -> int:
        """Malformed State messages received (counted, logged, skipped)."""
        return self._decode.rejects

    def step(self, now: float) -> None:
        """Publish a setpoint if one is due; take in the slave's state."""
        if now + 1e-9 >= self._next:
            # Absolute schedule: the n-th setpoint goes at t0 + n * period, never drifting.
            n = math.floor((now - self.t0) / self.period + 1e-9)
            self._next = self.t0 + (n + 1) * self.period
            self.current = self.source.value(now - self.t0)
            self._seq += 1
            x, th = self.current
            self.bus.publish(self.keys.setpoint,
                             Setpoint.make(x=x, theta=th, seq=self._seq, sender=self.sender,
                                           t=now).encode())
            if self.telemetry is not None:
                self.telemetry.scalar(tm.MASTER_SETPOINT, now - self.time_origin, x * 1e3)
                self.telemetry.maybe_flush(now)
        for st in self._decode(self._state_inbox.drain(now, 0.5 * self.period)):
            self.last_state = st
            self.state_latencies.append(now - st.t)

    @property
    def sent(self) -> int:
        """Setpoints published so far."""
        return self._seq

    def summary(self) -> dict:
        lat = np.array(self.state_latencies) if self.state_latencies else np.zeros(1)
        return {"setpoints_sent": self._seq, "states_received": len(self.state_latencies),
                "rejects": self.rejects,
                "state_latency_ms_p50": float(np.percentile(lat, 50) * 1e3)}
