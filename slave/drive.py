"""The slave's drive: where the PID's measurements come from and where its outputs go.

:class:`~slave.core.SlaveCore` runs the PID every control tick against a *drive*:

* :class:`LocalDrive` - the MuJoCo plant in the same process (the card's topology: the PID
  runs on the slave). The output computed from the samples of tick k is applied at tick k+1
  (``delay_ticks=1``, the computation delay of a real drive) or at once (``0``).
* :class:`RemoteDrive` - the plant is on the other side of the network (the PID runs beside the
  master): ``measure()`` returns the newest :class:`~net.loop.Measurement` that has arrived
  through the feedback channel, ``apply()`` publishes an :class:`~net.loop.Actuation`; a
  :class:`~slave.device.DeviceNode` at the robot runs the plant.

Both give the same :class:`Truth` (the simulator's ground truth of the last sample) for the
slave's State message, so the metrics are taken the same way in both topologies.

Example:
    >>> from sim import Plant, PlantParams
    >>> drive = LocalDrive(Plant(PlantParams()), delay_ticks=1)
    >>> drive.measure(), drive.truth().x
    ((0.0, 0.0), 0.0)
"""

from __future__ import annotations

import logging
from typing import NamedTuple

from net import Actuation, Bus, Channel, Decoder, Keys, Measurement
from sim import Plant

log = logging.getLogger("cathlab.slave")


class Truth(NamedTuple):
    """The simulator's ground truth of one sample (SI), at device simulation time ``sim_t``;
    ``sample_t`` is when it was taken on the sender's clock (``None``: now)."""

    x: float
    xdot: float
    theta: float
    thetadot: float
    tip_x: float | None
    sim_t: float
    sample_t: float | None = None


class LocalDrive:
    """The plant in this process, with the drive's computation delay (0 or 1 tick)."""

    def __init__(self, plant: Plant, delay_ticks: int = 1) -> None:
        if delay_ticks not in (0, 1):
            raise ValueError(f"delay_ticks = {delay_ticks!r}: expected 0 or 1")
        self.plant = plant
        self.delay_ticks = delay_ticks
        self._pending = (0.0, 0.0)
        # the per-tick calls go straight to the plant (this runs at the control rate)
        #: Encoder readings (m, rad) now.
        self.measure = plant.measure
        #: True carriage velocity (m/s), for the safety supervisor's limit.
        self.carriage_velocity = plant.carriage_velocity
        #: Advance the physics one control period.
        self.step = plant.step
        if not delay_ticks:
            self.apply = plant.apply

    @property
    def control_dt(self) -> float:
        return self.plant.control_dt

    def apply(self, ux: float, ut: float) -> None:
        """Command the motors; with ``delay_ticks=1`` the previous tick's command goes out."""
        px, pt = self._pending
        self.plant.apply(px, pt)
        self._pending = (ux, ut)

    def truth(self) -> Truth:
        p = self.plant
        return Truth(p.carriage_position(), p.carriage_velocity(), p.rotation_angle(),
                     p.rotation_velocity(), p.tip_position(), p.time)

    def reset(self) -> None:
        self.plant.reset()
        self._pending = (0.0, 0.0)


class RemoteDrive:
    """The plant across the network: measurements in through ``feedback`` (the
    slave -> master direction's channel), commands out on the actuation key.

    The newest measurement (by the device's ``seq``) is held until a newer one arrives, so a
    late or lost sample leaves the PID working on the previous one, as a real networked loop
    does. ``now`` is set by the owning node before each tick (the drive has no clock).
    """

    def __init__(self, bus: Bus, keys: Keys, *, control_dt: float, sender: str = "controller",
                 feedback: Channel | None = None) -> None:
        self.bus = bus
        self.keys = keys
        self.control_dt = control_dt
        self.sender = sender
        self.now = 0.0
        self.plant = None
        self._inbox = bus.subscribe(keys.measurement, feedback)
        self._decode = Decoder(Measurement, log)
        self._last: Measurement | None = None
        self._seq = 0
        self.received = 0

    @property
    def rejects(self) -> int:
        return self._decode.rejects

    def measure(self) -> tuple[float, float]:
        for m in self._decode(self._inbox.drain(self.now, 0.5 * self.control_dt)):
            self.received += 1
            if self._last is None or m.seq > self._last.seq or m.sender != self._last.sender:
                self._last = m
        m = self._last
        return (0.0, 0.0) if m is None else (m.x, m.theta)

    def carriage_velocity(self) -> float:
        """The newest sample's carriage velocity (m/s; 0 before the first)."""
        return 0.0 if self._last is None else self._last.xdot

    def apply(self, ux: float, ut: float) -> None:
        self._seq += 1
        self.bus.publish(self.keys.actuation, Actuation.make(ux=ux, utheta=ut, seq=self._seq,
                                                             sender=self.sender, t=self.now).encode())

    def step(self) -> None:
        """Nothing to advance here: the device node steps the physics."""

    def truth(self) -> Truth:
        m = self._last
        if m is None:
            return Truth(0.0, 0.0, 0.0, 0.0, None, 0.0, self.now)
        return Truth(m.x_true, m.xdot, m.theta_true, m.thetadot, m.tip_x, m.sim_t, m.t)

    def reset(self) -> None:
        self._last = None
