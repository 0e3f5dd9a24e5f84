"""The tuner node: a :class:`tuner.base.Tuner` behind a bus.

It subscribes to the slave's state, collects the axial error of each tuning period (from the
state messages, so at the slave's ``state_hz``), asks the tuner for gains at the end of the
period and publishes them as a :class:`net.Gains` message. The initial gains are published at
the first step (and re-published every ``republish_s`` so a restarted slave picks them up).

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
    """Runs a tuner every ``period_s`` on the state it receives."""

    def __init__(self, tuner: Tuner, bus: Bus, keys: Keys, *, initial: dict[str, Gains],
                 period_s: float = 1.0, sender: str = "tuner", republish_s: float = 1.0,
                 state_channel: Channel | None = None, seed: int | None = None,
                 telemetry: Telemetry | None = None, time_origin: float = 0.0) -> None:
        period = getattr(tuner, "period_s", None) or period_s
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"period_s = {period!r}: expected a finite period > 0 s")
        if abs(period - period_s) > 1e-9:  # e.g. a DRL policy trained on other windows
            log.warning("tuning period: %s runs every %g s (its own period); the configured "
                        "%g s is not used", type(tuner).__name__, period, period_s)
        self.tuner = tuner
        self.bus = bus
        self.keys = keys
        self.sender = sender
        self.period = period
        self.republish_s = republish_s
        self._inbox = bus.subscribe(keys.state, state_channel)
        self.gains = dict(tuner.reset(dict(initial), seed=seed))
        self._seq = 0
        self._next_tune: float | None = None
        self._next_pub: float | None = None
        self._errors: list[float] = []
        self.last_state: State | None = None
        self._decode = Decoder(State, log)
        self.published = 0
        self.telemetry = telemetry if telemetry is not None and telemetry.enabled else None
        self.time_origin = time_origin
        self._reward = RewardParams()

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

    def step(self, now: float) -> None:
        """Take in state; at the end of each tuning period, tune and publish."""
        if self._next_tune is None:
            self._next_tune = now + self.period
            self.publish(now)
        for st in self._decode(self._inbox.drain(now)):
            self.last_state = st
            self._errors.append(st.ex * 1e3)
        if now + 1e-9 >= self._next_tune:
            self._next_tune += self.period
            if self._errors and self.last_state is not None:
                st = self.last_state
                obs = TuningObservation(
                    t=now, setpoint_mm=(st.ex + st.x) * 1e3, errors_mm=np.array(self._errors),
                    gains=dict(self.gains))
                self._errors = []
                new = self.tuner.update(obs)
                self._log(now, obs.errors_mm)
                if new:
                    self.gains.update(new)
                    self.publish(now)
                    return
        if self._next_pub is not None and now >= self._next_pub:
            self.publish(now)
