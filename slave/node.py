"""The slave node: the control core behind a bus.

Each ``step(now)`` is one control period: drain the setpoint and gains inboxes (their channel
models release what has "arrived" by ``now`` on this node's clock, rounded to the nearest tick:
a message due within half a period of ``now`` goes out on this tick), apply the newest valid
setpoint, apply valid gains bumplessly, tick the control core, and publish the state at
``state_hz``. Malformed messages are counted and logged (rate-limited) and never stop the loop.

**Sequence guard.** A setpoint is applied only if its ``seq`` is newer than the last one
applied from the same sender; older (reordered or duplicated) ones are dropped and counted in
``stale_drops``. The last applied seq is kept per sender, for the :data:`MAX_SENDERS` most
recently heard senders (a bounded map: the oldest is forgotten first). A new sender id (a
restarted master with a new id) starts a new sequence; a sender that comes back under the same
id after :data:`RESTART_SILENCE_S` of silence with a lower seq is taken as restarted and its
new sequence is accepted. (So the guard assumes reordering spans less than that second: an
old message overtaken by a whole second of newer ones would be applied again.)

**Safety** (:mod:`slave.safety`): a setpoint watchdog (hold, then a controlled stop), soft
position and velocity limits, e-stop / reset commands on ``cathlab/<d>/*/command``, a rate limit
on gain changes, and a fallback gain set when the tuner is gone. The mode is reported in every
State message.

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
from collections import OrderedDict

import numpy as np

from net import (
    AxisGains,
    Bus,
    Channel,
    Command,
    Keys,
    LivelinessWatch,
    ProtocolError,
    Setpoint,
    State,
    Status,
    decode,
)
from net import Gains as GainsMsg
from net import telemetry as tm
from net.telemetry import Telemetry
from slave.core import SlaveCore
from slave.pid import GainError, Gains, Pid
from slave.safety import SafetyConfig, Supervisor

log = logging.getLogger("cathlab.slave")

#: Senders whose last applied setpoint seq is remembered (least recently heard forgotten first).
MAX_SENDERS = 64
#: A sender silent this long (s) that comes back with a lower seq has restarted.
RESTART_SILENCE_S = 1.0


class SequenceGuard:
    """Per-sender "newest seq applied" with the restart policy of the module docstring.

    Example:
        >>> g = SequenceGuard()
        >>> [g.accept("m", s, now=0.0) for s in (5, 7, 6)]
        [True, True, False]
        >>> g.accept("other", 10**9, now=0.0), g.accept("m", 4, now=0.1)
        (True, False)
        >>> g.accept("m", 1, now=5.0)        # silent for 4.9 s: a restarted master
        True
    """

    def __init__(self, max_senders: int = MAX_SENDERS, restart_silence_s: float = RESTART_SILENCE_S
                 ) -> None:
        if max_senders < 1:
            raise ValueError(f"max_senders = {max_senders!r}: expected >= 1")
        self.max_senders = max_senders
        self.restart_silence_s = restart_silence_s
        self._last: OrderedDict[str, tuple[int, float]] = OrderedDict()  # sender -> (seq, heard)

    def accept(self, sender: str, seq: int, now: float) -> bool:
        """Whether a setpoint ``seq`` from ``sender`` heard at ``now`` is newer than the last
        one applied from it (and, if so, remember it)."""
        last = self._last.get(sender)
        fresh = (last is None or seq > last[0]
                 or now - last[1] >= self.restart_silence_s)
        if last is not None:
            self._last.move_to_end(sender)
        if fresh:
            self._last[sender] = (seq, now)
            if len(self._last) > self.max_senders:
                self._last.popitem(last=False)
        else:
            self._last[sender] = (last[0], now)
        return fresh

    def __len__(self) -> int:
        return len(self._last)


class SlaveNode:
    """Control core + bus I/O + counters (role ``slave``; a :class:`net.node.Node`)."""

    role = "slave"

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
        safety: SafetyConfig | None = None,
        tuner_watch: LivelinessWatch | None = None,
        telemetry: Telemetry | None = None,
        time_origin: float = 0.0,
        pose_hz: float = 30.0,
        status_hz: float = 1.0,
    ) -> None:
        dt = core.control_dt
        if not (math.isfinite(state_hz) and 0 < state_hz <= 1.0 / dt):
            raise ValueError(f"state_hz = {state_hz!r}: expected in (0, {1 / dt:g}] Hz")
        self.core = core
        self.bus = bus
        self.keys = keys
        self.sender = sender
        self.period = dt
        self.state_every = max(1, int(round(1.0 / (state_hz * dt))))
        self.status_every = max(1, int(round(1.0 / (status_hz * dt))))
        # Release each delayed message on the control tick nearest its release time.
        self._horizon = 0.5 * dt
        self._sp_inbox = bus.subscribe(keys.setpoint, setpoint_channel)
        self._gains_inbox = bus.subscribe(keys.gains, gains_channel)
        self._cmd_inbox = bus.subscribe(keys.command("*"))
        self.telemetry = telemetry if telemetry is not None and telemetry.enabled else None
        self.time_origin = time_origin
        self.pose_every = max(1, int(round(1.0 / (pose_hz * dt))))
        self._poses = None
        if self.telemetry is not None and core.has_plant:
            from sim.viz import PoseReader, geom_shapes

            self._poses = PoseReader(core.plant.model)
            self.telemetry.log_shapes(geom_shapes(core.plant.model))
        self.supervisor = Supervisor(safety)
        self._velocity = core.drive.carriage_velocity
        self._remote = not core.has_plant
        self._tuner_watch = tuner_watch
        #: The operator's target (m, rad): the newest valid setpoint after the soft-limit clamp.
        self._commanded = (0.0, 0.0)
        #: The mode as of the end of the last step (a change since is announced).
        self._mode = "waiting"
        self._fallback = False
        self._tuner_seen = False
        self._seq = 0
        self._guard = SequenceGuard()
        self._last_sp: tuple[str, int] | None = None  # (sender, seq) of the applied setpoint
        self.last_setpoint: Setpoint | None = None
        self.gains_source = "initial"
        self.stats = {
            "setpoints_applied": 0,
            "stale_drops": 0,
            "rejects": 0,
            "gains_applied": 0,
            "gains_rejected": 0,
            "commands": 0,
            "fallbacks": 0,
            "states_sent": 0,
        }
        #: One-way latency (receiver clock - sender clock, s) of each valid setpoint received.
        self.latencies: list[float] = []
        self._rx: dict[str, tuple[int, int, int]] = {}  # sender -> (first seq, last seq, count)
        self._rx_span = self._rx_got = 0  # sums over _rx of (last - first + 1) and of count
        # The State's gains, rebuilt only when a PID's gain_changes counter moves.
        self._state_gains: tuple[int, int, AxisGains, AxisGains] | None = None
        self._log_budget = 20
        #: (time, what) of every safety event announced: mode changes, tuner lost / back.
        self.events: list[tuple[float, str]] = []

    @property
    def mode(self) -> str:
        """The safety mode decided at the last step (``waiting``, ``running``, ``hold``, ...)."""
        return self._mode

    @property
    def target(self) -> tuple[float, float]:
        """What the loop tracks now (m, rad): the operator's target, or a safety hold."""
        return self.core.sp_axial, self.core.sp_rotation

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
        if not self._guard.accept(msg.sender, msg.seq, now):
            self.stats["stale_drops"] += 1
            return
        self._commanded = (self.supervisor.clamp(msg.x), msg.theta)
        self.supervisor.on_setpoint(now)
        self._last_sp = (msg.sender, msg.seq)
        self.last_setpoint = msg
        self.stats["setpoints_applied"] += 1

    def _count_received(self, msg: Setpoint) -> None:
        seq = msg.seq
        old = self._rx.get(msg.sender)
        first, last, n = (seq, seq, 0) if old is None else old
        new = (min(first, seq), max(last, seq), n + 1)
        self._rx[msg.sender] = new
        # the sums setpoint_loss needs, kept as each sender's span grows (exact: ints)
        self._rx_span += new[1] - new[0] + 1 - (0 if old is None else old[1] - old[0] + 1)
        self._rx_got += 1

    def setpoint_loss(self) -> float:
        """Fraction of the setpoints sent (seq span of each sender) that never arrived
        (duplicates counted once are not subtracted: duplication can make this negative)."""
        sent = self._rx_span
        return 1.0 - self._rx_got / sent if sent else 0.0

    def _on_gains(self, payload: bytes, now: float) -> None:
        try:
            msg = decode(payload, GainsMsg)
        except ProtocolError as exc:
            self.stats["gains_rejected"] += 1
            self._reject("gains", exc)
            return
        core, sup = self.core, self.supervisor
        sup.on_gains_seen(now)
        new = {"axial": Gains(msg.axial.kp, msg.axial.ki, msg.axial.kd)}
        if msg.rotation is not None:
            r = msg.rotation
            new["rotation"] = Gains(r.kp, r.ki, r.kd)
        changed = {a: g for a, g in new.items() if g != core.pid(a).gains}
        for axis in new.keys() - changed.keys():  # an unchanged set still starts the clock
            sup.first_gains(f"{msg.sender}/{axis}", now)
        try:
            for axis, g in changed.items():
                core.pid(axis).bounds.check(g)
            for axis, g in changed.items():
                why = sup.gains_ok(core.pid(axis).gains, g, now, f"{msg.sender}/{axis}")
                if why is not None:
                    raise GainError(why)
        except GainError as exc:  # refused: the last good gains stay in force
            self.stats["gains_rejected"] += 1
            self._reject(f"gains from {msg.source!r}", exc)
            return
        for axis, g in changed.items():
            core.set_gains(axis, g)
        if self._fallback:
            self._announce(now, f"tuner back: gains from {msg.source!r}")
        self._fallback = False
        self.gains_source = msg.source
        self.stats["gains_applied"] += 1

    def _on_command(self, payload: bytes, now: float) -> None:
        try:
            msg = decode(payload, Command)
        except ProtocolError as exc:
            self._reject("command", exc)
            return
        self.stats["commands"] += 1
        log.warning("command %s from %s (%s)", msg.command, msg.sender, msg.reason or "-")
        self.supervisor.on_command(msg.command, now, msg.reason or msg.sender,
                                   position=self.core.last_measurement)

    def _check_tuner(self, now: float) -> None:
        sup = self.supervisor
        watch = self._tuner_watch
        if watch is not None:
            watch.drain()
            alive = bool(watch.alive)
            self._tuner_seen = self._tuner_seen or alive
            sup.tuner_alive = alive or not self._tuner_seen  # never seen: nothing was lost
        if not self._fallback and sup.tuner_lost(now):
            self._fallback = True
            self.stats["fallbacks"] += 1
            safe = sup.config.safe_gains
            if safe is not None:
                self.core.set_gains("axial", safe)
            self.gains_source = "fallback"
            what = "safe gains applied" if safe else "keeping the last good gains"
            log.warning("tuner lost: %s", what)
            self._announce(now, f"tuner lost: {what}")

    # -- the loop --------------------------------------------------------------------------
    def step(self, now: float) -> None:
        """One control period at time ``now`` (this node's clock, s).

        An inbox with nothing arrived and nothing due by ``now`` (+ the half-tick horizon) is
        not drained: by the :class:`~net.bus.Inbox` contract that drain returns nothing and
        changes nothing (nearly every tick: setpoints come every 10 ms, gains and commands
        rarely)."""
        h = self._horizon
        due = now + h
        inbox = self._sp_inbox
        if inbox.arrived or inbox.release_at <= due:
            for p in inbox.drain(now, h):
                self._on_setpoint(p, now)
        inbox = self._gains_inbox
        if inbox.arrived or inbox.release_at <= due:
            for p in inbox.drain(now, h):
                self._on_gains(p, now)
        inbox = self._cmd_inbox
        if inbox.arrived or inbox.release_at <= now:
            for p in inbox.drain(now):
                self._on_command(p, now)
        core = self.core
        ticks = core.ticks
        if ticks % 100 == 0:
            self._check_tuner(now)
        x, theta = core.last_measurement
        d = self.supervisor.update(now, x=x, v=self._velocity(), theta=theta)
        if d.mode != self._mode:
            event = f"{self._mode} -> {d.mode}: {self.supervisor.reason}"
            if self.telemetry is not None:
                self.telemetry.text(f"{tm.EVENTS}/slave", now - self.time_origin, event)
            if d.mode == "running" and self._mode in ("stopped", "estop"):
                core.pid_axial.reset()  # no windup carried over from the stop
                core.pid_rotation.reset()
            self._mode = d.mode
            self._announce(now, event)
        tx, tth = self._commanded if d.hold_at is None else d.hold_at
        if tx != core.sp_axial or tth != core.sp_rotation:
            core.set_setpoint(tx, tth)
        core.output_scale = d.output_scale
        if self._remote:
            core.drive.now = now
        core.tick()
        ticks += 1
        if ticks % self.state_every == 0:
            st = self.state(now)
            self.bus.publish(self.keys.state, st.encode())
            self.stats["states_sent"] += 1
            if self.telemetry is not None:
                self._log(st, now)
        if ticks % self.status_every == 0:
            self.bus.publish(self.keys.status("slave"), self.status(now, 1.0 / self.period))
        tel = self.telemetry
        if tel is not None:
            if self._poses is not None and ticks % self.pose_every == 0:
                t = now - self.time_origin
                for entity, (pos, quat) in self._poses.poses(core.plant.data).items():
                    tel.transform(f"{tm.WORLD}/{entity}", t, pos, quat)
            tel.maybe_flush(now)

    def _log(self, st: State, now: float) -> None:
        """The state sample on the recording (mm where a person reads)."""
        tel, t = self.telemetry, now - self.time_origin
        tel.scalar(tm.SLAVE_SETPOINT_RECEIVED, t, st.sp_x * 1e3)
        tel.scalar(tm.SLAVE_ACTUAL_CARRIAGE, t, st.x * 1e3)
        tel.scalar(tm.SLAVE_ERROR, t, st.ex * 1e3)
        tel.scalar(tm.SLAVE_CONTROL, t, st.ux)
        if st.tip_x is not None:
            tel.scalar(tm.SLAVE_ACTUAL_TIP, t, st.tip_x * 1e3)
        g = st.gains_axial
        tel.scalar(tm.GAINS_KP, t, g.kp)
        tel.scalar(tm.GAINS_KI, t, g.ki)
        tel.scalar(tm.GAINS_KD, t, g.kd)
        tel.scalar(tm.LINK_STALE_DROPS, t, float(st.stale_drops))
        tel.scalar(tm.LINK_LOSS, t, st.sp_loss)
        if self.latencies:
            tel.scalar(tm.LINK_LATENCY_MS, t, self.latencies[-1] * 1e3)

    def state(self, now: float) -> State:
        """The State message describing the loop now."""
        core = self.core
        truth = core.drive.truth()
        pa, pr = core.pid_axial, core.pid_rotation
        self._seq += 1
        ga, gr = self._gains_now(pa, pr)
        sx, sth = core.sp_axial, core.sp_rotation
        return State.make(
            x=truth.x, xdot=truth.xdot, theta=truth.theta, thetadot=truth.thetadot,
            ex=sx - truth.x, etheta=sth - truth.theta,
            ux=pa.output * core.output_scale, utheta=pr.output * core.output_scale,
            gains_axial=ga, gains_rotation=gr,
            sp_seq=self._last_sp[1] if self._last_sp else -1,
            sp_sender=self._last_sp[0] if self._last_sp else None,
            stale_drops=self.stats["stale_drops"], rejects=self.stats["rejects"],
            sim_t=truth.sim_t, tip_x=truth.tip_x, mode=self._mode,
            sp_loss=min(1.0, max(0.0, self.setpoint_loss())), sp_x=sx, sp_theta=sth,
            x_t=truth.sample_t, seq=self._seq, sender=self.sender, t=now,
        )

    def _gains_now(self, pa: Pid, pr: Pid) -> tuple[AxisGains, AxisGains]:
        """The gains in effect as the State carries them; built again only after a gain
        change (each PID counts its changes), else the immutable pair of the last State."""
        cached = self._state_gains
        if cached is None or cached[0] != pa.gain_changes or cached[1] != pr.gain_changes:
            ga, gr = pa.gains, pr.gains
            cached = self._state_gains = (
                pa.gain_changes, pr.gain_changes,
                AxisGains(kp=ga.kp, ki=ga.ki, kd=ga.kd), AxisGains(kp=gr.kp, ki=gr.ki, kd=gr.kd))
        return cached[2], cached[3]

    def status(self, now: float, rate_hz: float, state: str | None = None,
               note: str | None = None) -> bytes:
        """A Status heartbeat (the mode as its state; ``note`` carries a safety event)."""
        self._seq += 1
        return Status(role="slave", state=state or self._mode, rate_hz=rate_hz,
                      seq=self._seq, sender=self.sender, t=now,
                      note=note[:256] if note else None).encode()

    def _announce(self, now: float, note: str) -> None:
        """Publish a safety event at once (operators and the fault suite watch for them) and
        keep it in :attr:`events` (the process reports them on exit: a broken link loses the
        published copy)."""
        self.events.append((now, note))
        self.bus.publish(self.keys.status("slave"), self.status(now, 1.0 / self.period, note=note))

    def summary(self) -> dict:
        """Counters, setpoint latency percentiles, gains and safety events of the run."""
        lat = np.array(self.latencies) if self.latencies else np.zeros(1)
        return {
            **self.stats,
            "setpoint_loss": self.setpoint_loss(),
            **{f"latency_ms_p{q}": float(np.percentile(lat, q) * 1e3) for q in (25, 50, 75, 99)},
            "latency_ms_max": float(lat.max() * 1e3),
            "latency_ms_std": float(lat.std() * 1e3),
            "gains_source": self.gains_source,
            "events": [[t, e] for t, e in self.events[-200:]],
            "gains_axial": list(self.core.pid_axial.gains.as_tuple()),
            "mode": self._mode,
            # motor commands the plant refused as non-finite (None: the plant is elsewhere)
            "nonfinite_commands": (self.core.plant.nonfinite_commands if self.core.has_plant
                                   else None),
        }
