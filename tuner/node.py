"""The tuner node: a :class:`tuner.base.Tuner` behind a bus.

It subscribes to the slave's state, collects the axial error of each tuning period (from the
state messages, so at the slave's ``state_hz``), asks the tuner for gains at the end of every
period and publishes them as a :class:`net.Gains` message. The initial gains are published at
the first step (and re-published every ``republish_s`` so a restarted slave picks them up).

The observation handed to the tuner (:class:`~tuner.base.TuningObservation`): the axial errors
``ex`` (mm: the slave's target minus the carriage) of the states received in the period, the
setpoint the slave was tracking and the gains it reported in effect (both from the newest of
those states). A period in which no state arrived (a partitioned or badly delayed state feed)
gives an empty ``errors_mm`` and the setpoint and gains of the newest state seen before; the
tuner is consulted all the same.

The node is stepped every ``step_s`` (a :class:`net.node.Node` with that period); tuning
decisions fall on the absolute schedule ``t0 + k * period``. :meth:`observe` returns the
observation of the decision due now before the node acts on it, which is how the Gymnasium env
puts its agent in the tuner's slot.

Example:
    >>> from net import Keys, LocalBus
    >>> from slave import BASE_GAINS
    >>> from tuner.base import make_tuner
    >>> bus, keys = LocalBus(), Keys("doc")
    >>> inbox = bus.subscribe(keys.gains)
    >>> node = TunerNode(make_tuner("fixed"), bus, keys, initial={"axial": BASE_GAINS})
    >>> node.step(0.0)
    >>> len(inbox.drain(0.0))
    1
"""

from __future__ import annotations

import logging
import math

import numpy as np

from net import Bus, Channel, Decoder, Keys, State
from net import Gains as GainsMsg
from net import telemetry as tm
from net.telemetry import Telemetry
from slave.pid import Gains
from tuner.base import Tuner, TuningObservation
from tuner.features import RewardParams

log = logging.getLogger("cathlab.tuner")


class TunerNode:
    """Runs a tuner every tuning period on the state it receives (role ``tuner``)."""

    role = "tuner"

    def __init__(self, tuner: Tuner, bus: Bus, keys: Keys, *, initial: dict[str, Gains],
                 period_s: float = 1.0, step_s: float = 0.005, sender: str = "tuner",
                 republish_s: float = 1.0, state_channel: Channel | None = None,
                 seed: int | None = None, telemetry: Telemetry | None = None,
                 time_origin: float = 0.0, loop: bool = False) -> None:
        tune = getattr(tuner, "period_s", None) or period_s
        if not (math.isfinite(tune) and tune > 0):
            raise ValueError(f"period_s = {tune!r}: expected a finite period > 0 s")
        if not (math.isfinite(step_s) and 0 < step_s):
            raise ValueError(f"step_s = {step_s!r}: expected a finite step > 0 s")
        if abs(tune - period_s) > 1e-9:  # e.g. a DRL policy trained on other windows
            log.warning("tuning period: %s runs every %g s (its own period); the configured "
                        "%g s is not used", type(tuner).__name__, tune, period_s)
        self.tuner = tuner
        #: The PID sits beside the master (the scenario's topology): carried in every
        #: observation, and given to the tuner (:attr:`Tuner.loop`) before its first pick.
        self.loop = tuner.loop = bool(loop)
        self.bus = bus
        self.keys = keys
        self.sender = sender
        self.tune_period = tune
        self.period = min(step_s, tune)
        self.republish_s = republish_s
        self._inbox = bus.subscribe(keys.state, state_channel)
        self._initial = dict(initial)
        self._seed = seed
        self.gains: dict[str, Gains] = dict(initial)
        self._seq = 0
        self._next_tune: float | None = None
        self._next_pub: float | None = None
        self._errors: list[float] = []
        self._ages: list[float] = []  # receive time - send time of the period's states
        self._lags: list[float] = []  # send time - sample time of the measurement they report
        self._sim_t: list[float] = []
        self._state_dt: float | None = None  # the slave's state period, as seen here
        self.last_state: State | None = None
        self._decode = Decoder(State, log)
        self._pending: tuple[float, TuningObservation] | None = None
        self.published = 0
        self.decisions = 0
        self.telemetry = telemetry if telemetry is not None and telemetry.enabled else None
        self.time_origin = time_origin
        self._reward = RewardParams()
        #: The tuner's stability shield (:mod:`tuner.shield`), if it has one: checked on every
        #: state received, between decisions.
        self.shield = getattr(tuner, "shield", None)
        self._fresh: list[State] = []
        self._shield_t = -math.inf

    def publish(self, now: float) -> None:
        ga = self.gains["axial"]
        gr = self.gains.get("rotation")
        self._seq += 1
        msg = GainsMsg(axial=list(ga.as_tuple()), rotation=list(gr.as_tuple()) if gr else None,
                       source=getattr(self.tuner, "name", "tuner")[:32], seq=self._seq,
                       sender=self.sender, t=now)
        self.bus.publish(self.keys.gains, msg.encode())
        self.published += 1
        self._next_pub = now + self.republish_s

    def _log(self, now: float, errors_mm: np.ndarray) -> None:
        """The period's reward (the paper's Eq. 8-9, for every tuner, so they can be compared)
        and, for a learning tuner, its epsilon and loss."""
        tel = self.telemetry
        if tel is None:
            return
        t = now - self.time_origin
        info = dict(getattr(self.tuner, "last_info", None) or {})
        if len(errors_mm):
            info.setdefault("reward", self._reward.reward(errors_mm)[0])
        for key, entity in (("reward", tm.TUNER_REWARD), ("epsilon", tm.TUNER_EPSILON),
                            ("loss", tm.TUNER_LOSS)):
            v = info.get(key)
            if isinstance(v, (int, float)) and math.isfinite(v):
                tel.scalar(entity, t, float(v))
        tel.maybe_flush(now)

    @property
    def rejects(self) -> int:
        """Malformed State messages received (counted, logged, skipped)."""
        return self._decode.rejects

    @property
    def next_decision(self) -> float | None:
        """When the next tuning decision is due (``None`` before the first step)."""
        return self._next_tune

    def _take_in(self, now: float) -> None:
        # a delayed state is released on the step nearest its arrival, as the slave does
        for st in self._decode(self._inbox.drain(now, 0.5 * self.period)):
            self.last_state = st
            if self.shield is not None:
                self._fresh.append(st)
            self._errors.append(st.ex * 1e3)
            self._ages.append(now - st.t)
            self._lags.append(st.t - st.sample_t)
            self._sim_t.append(st.sim_t)

    def observe(self, now: float) -> TuningObservation | None:
        """The observation the tuner will be handed at ``now`` if a decision is due then
        (else ``None``), without acting on it."""
        if self._next_tune is None or now + 1e-9 < self._next_tune:
            return None
        if self._pending is not None and self._pending[0] == now:
            return self._pending[1]
        self._take_in(now)
        st = self.last_state
        gains = dict(self.gains)
        setpoint_mm = 0.0
        if st is not None:
            setpoint_mm = (st.sp_x if st.sp_x is not None else st.ex + st.x) * 1e3
            a, r = st.gains_axial, st.gains_rotation
            gains = {"axial": Gains(a.kp, a.ki, a.kd), "rotation": Gains(r.kp, r.ki, r.kd)}
        latency, loss = self._link_figures()
        lag = float(np.mean(self._lags)) if self._lags else 0.0
        obs = TuningObservation(t=now, setpoint_mm=setpoint_mm,
                                errors_mm=np.array(self._errors, dtype=np.float64), gains=gains,
                                latency_s=latency, state_loss=loss, loop_latency_s=lag,
                                loop=self.loop)
        self._pending = (now, obs)
        return obs

    def _link_figures(self) -> tuple[float, float]:
        """(mean state age, fraction of expected states missing) of the period so far."""
        if len(self._sim_t) >= 2:
            gaps = np.diff(np.sort(np.asarray(self._sim_t)))
            gaps = gaps[gaps > 0]
            if gaps.size:
                dt = float(np.min(gaps))
                self._state_dt = dt if self._state_dt is None else min(self._state_dt, dt)
        latency = float(np.mean(self._ages)) if self._ages else 0.0
        if self._state_dt is None:
            return latency, 0.0
        expected = max(1, round(self.tune_period / self._state_dt))
        return latency, max(0.0, 1.0 - len(self._errors) / expected)

    def step(self, now: float) -> None:
        """Take in state; at the end of each tuning period, tune and publish; between
        decisions, let the shield (if any) cut diverging gains."""
        if self._next_tune is None:
            self.gains = dict(self.tuner.reset(dict(self._initial), seed=self._seed))
            self._next_tune = now + self.tune_period
            if self.shield is not None:
                self.shield.reset()
                self.shield.hold(now)
            self.publish(now)
        obs = self.observe(now)
        published = False
        if obs is None:
            self._take_in(now)
        else:
            self._pending = None
            self._errors = []
            self._ages = []
            self._lags = []
            self._sim_t = []
            self._next_tune += self.tune_period
            self.decisions += 1
            new = self.tuner.update(obs)
            self._log(now, obs.errors_mm)
            if new and self.shield is not None and "axial" in new:
                capped = self.shield.limit(new["axial"])
                if capped != new["axial"]:  # under the ceiling a trip left
                    new = {**new, "axial": capped}
                    notify = getattr(self.tuner, "shielded", None)
                    if notify is not None:
                        notify(capped)
            if new and self.shield is not None and any(
                    self.gains.get(k) != g for k, g in new.items()):
                self.shield.hold(now)
            if new:
                self.gains.update(new)
                self.publish(now)
                published = True
        if self._fresh:
            published = self._shield(now) or published
        if not published and self._next_pub is not None and now >= self._next_pub:
            self.publish(now)

    def _shield(self, now: float) -> bool:
        """Run the shield over the states received since the last step; True if it tripped
        (and published backed-off gains)."""
        fresh, self._fresh = self._fresh, []
        tripped = None
        for st in fresh:
            if st.sim_t <= self._shield_t:
                continue  # a late, older sample: the shield follows the loop in sample order
            self._shield_t = st.sim_t
            sp = (st.sp_x if st.sp_x is not None else st.ex + st.x) * 1e3
            g = self.shield.check(t=now, error_mm=st.ex * 1e3, setpoint_mm=sp,
                                  gains=(tripped or self.gains)["axial"],
                                  until_decision=self._next_tune - now)
            if g is not None:
                tripped = {**self.gains, "axial": g}
        if tripped is None:
            return False
        self.gains = tripped
        notify = getattr(self.tuner, "shielded", None)
        if notify is not None:
            notify(tripped["axial"])
        log.info("shield: the loop is diverging; gains backed off to %s", tripped["axial"])
        self.publish(now)
        return True

    def summary(self) -> dict:
        return {"tuner": getattr(self.tuner, "name", "tuner"), "gains_published": self.published,
                "decisions": self.decisions, "rejects": self.rejects,
                "shield_trips": self.shield.trips if self.shield is not None else 0,
                "gains_axial": list(self.gains["axial"].as_tuple())}
