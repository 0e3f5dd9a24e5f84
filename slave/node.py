"""The slave node: the control core behind a bus.

Each ``step(now)`` is one control period: drain the setpoint and gains inboxes (their channel
models release what has "arrived" by ``now`` on this node's clock), apply the newest valid
setpoint, apply valid gains bumplessly, tick the control core, and publish the state at
``state_hz``. Malformed messages are counted and logged (rate-limited) and never stop the loop.

**Sequence guard.** A setpoint is applied only if its ``seq`` is newer than the last one
applied from the same sender; older (reordered or duplicated) ones are dropped and counted in
``stale_drops``. A new sender id (a restarted master) starts a new sequence.

The node knows neither its transport nor its clock: the lockstep runner calls ``step`` with
virtual time over a ``LocalBus``, the real-time process with the monotonic clock over Zenoh.

Example:
    >>> from net import Keys, LocalBus, Setpoint
    >>> from sim import PlantParams
    >>> from slave.core import SlaveCore
    >>> bus, keys = LocalBus(), Keys("doc")
    >>> node = SlaveNode(SlaveCore.build(PlantParams()), bus, keys)
    >>> bus.publish(keys.setpoint, Setpoint(x=1e-4, theta=0.0, seq=1, sender="m", t=0.0).encode())
    >>> node.step(0.0)
    >>> node.core.sp_axial, node.stats["setpoints_applied"]
    (0.0001, 1)
"""

from __future__ import annotations

import logging
import math

from net import Bus, Channel, Keys, ProtocolError, Setpoint, State, Status, decode
from net import Gains as GainsMsg
from slave.core import SlaveCore
from slave.pid import GainError, Gains

log = logging.getLogger("cathlab.slave")


class SlaveNode:
    """Control core + bus I/O + counters. One owner thread calls ``step``."""

    def __init__(
        self,
        core: SlaveCore,
        bus: Bus,
        keys: Keys,
        *,
        sender: str = "slave",
        state_hz: float = 100.0,
        setpoint_channel: Channel | None = None,
        gains_channel: Channel | None = None,
    ) -> None:
        if not (math.isfinite(state_hz) and 0 < state_hz <= core.plant.control_dt ** -1):
            raise ValueError(
                f"state_hz = {state_hz!r}: expected in (0, {1 / core.plant.control_dt:g}] Hz"
            )
        self.core = core
        self.bus = bus
        self.keys = keys
        self.sender = sender
        self.state_every = max(1, int(round(1.0 / (state_hz * core.plant.control_dt))))
        self._sp_inbox = bus.subscribe(keys.setpoint, setpoint_channel)
        self._gains_inbox = bus.subscribe(keys.gains, gains_channel)
        self._seq = 0
        self._last_sp: tuple[str, int] | None = None  # (sender, seq) of the applied setpoint
        self.last_setpoint: Setpoint | None = None
        self.gains_source = "initial"
        self.stats = {
            "setpoints_applied": 0,
            "stale_drops": 0,
            "rejects": 0,
            "gains_applied": 0,
            "gains_rejected": 0,
        }
        #: One-way latency (receiver clock - sender clock, s) of each valid setpoint received.
        self.latencies: list[float] = []
        self._rx: dict[str, tuple[int, int, int]] = {}  # sender -> (first seq, last seq, count)
        self._log_budget = 20

    # -- inputs ----------------------------------------------------------------------------
    def _reject(self, what: str, exc: Exception) -> None:
        self.stats["rejects"] += 1
        if self._log_budget > 0:
            self._log_budget -= 1
            log.warning("rejected %s: %s", what, exc)

    def _on_setpoint(self, payload: bytes, now: float) -> None:
        try:
            msg = decode(payload, Setpoint)
        except ProtocolError as exc:
            self._reject("setpoint", exc)
            return
        self.latencies.append(now - msg.t)
        self._count_received(msg)
        last = self._last_sp
        if last is not None and last[0] == msg.sender and msg.seq <= last[1]:
            self.stats["stale_drops"] += 1
            return
        try:
            self.core.set_setpoint(msg.x, msg.theta)
        except ValueError as exc:  # outside what the core accepts
            self._reject("setpoint", exc)
            return
        self._last_sp = (msg.sender, msg.seq)
        self.last_setpoint = msg
        self.stats["setpoints_applied"] += 1

    def _count_received(self, msg: Setpoint) -> None:
        first, last, n = self._rx.get(msg.sender, (msg.seq, msg.seq, 0))
        self._rx[msg.sender] = (min(first, msg.seq), max(last, msg.seq), n + 1)

    def setpoint_loss(self) -> float:
        """Fraction of the setpoints sent (seq span of each sender) that never arrived
        (duplicates counted once are not subtracted: duplication can make this negative)."""
        sent = sum(last - first + 1 for first, last, _ in self._rx.values())
        got = sum(n for _, _, n in self._rx.values())
        return 1.0 - got / sent if sent else 0.0

    def _on_gains(self, payload: bytes) -> None:
        try:
            msg = decode(payload, GainsMsg)
        except ProtocolError as exc:
            self.stats["gains_rejected"] += 1
            self._reject("gains", exc)
            return
        try:
            self.core.set_gains("axial", Gains(msg.axial.kp, msg.axial.ki, msg.axial.kd))
            if msg.rotation is not None:
                r = msg.rotation
                self.core.set_gains("rotation", Gains(r.kp, r.ki, r.kd))
        except GainError as exc:
            self.stats["gains_rejected"] += 1
            self._reject(f"gains from {msg.source!r}", exc)
            return
        self.gains_source = msg.source
        self.stats["gains_applied"] += 1

    # -- the loop --------------------------------------------------------------------------
    def step(self, now: float) -> None:
        """One control period at time ``now`` (this node's clock, s)."""
        for p in self._sp_inbox.drain(now):
            self._on_setpoint(p, now)
        for p in self._gains_inbox.drain(now):
            self._on_gains(p)
        core = self.core
        core.tick()
        if core.ticks % self.state_every == 0:
            self.bus.publish(self.keys.state, self.state(now).encode())

    def state(self, now: float) -> State:
        """The State message describing the loop now."""
        core = self.core
        plant = core.plant
        pa, pr = core.pid_axial, core.pid_rotation
        self._seq += 1
        ga, gr = pa.gains, pr.gains
        return State(
            x=plant.carriage_position(), xdot=plant.carriage_velocity(),
            theta=plant.rotation_angle(), thetadot=plant.rotation_velocity(),
            ex=core.sp_axial - plant.carriage_position(),
            etheta=core.sp_rotation - plant.rotation_angle(),
            ux=pa.output, utheta=pr.output,
            gains_axial=[ga.kp, ga.ki, ga.kd], gains_rotation=[gr.kp, gr.ki, gr.kd],
            sp_seq=self._last_sp[1] if self._last_sp else -1,
            stale_drops=self.stats["stale_drops"], rejects=self.stats["rejects"],
            sim_t=plant.time, tip_x=plant.tip_position(),
            seq=self._seq, sender=self.sender, t=now,
        )

    def status(self, now: float, rate_hz: float, state: str = "running") -> bytes:
        self._seq += 1
        return Status(role="slave", state=state, rate_hz=rate_hz, seq=self._seq,
                      sender=self.sender, t=now).encode()
