"""The slave device when the PID runs beside the master: sense, actuate, step the physics.

In the master-side topology (``network.topology = "master"``) the control loop closes across
the network: a :class:`~slave.node.SlaveNode` with a :class:`~slave.drive.RemoteDrive` runs the
PID on the operator's side, and this node (role ``device``) runs the plant at the robot. Each
``step(now)``, one control period:

1. sample the encoders and publish a :class:`~net.loop.Measurement` (with the simulator's
   ground truth, for the controller's State);
2. take the newest :class:`~net.loop.Actuation` that has arrived through the command channel
   (older, reordered ones are dropped; a lost or late command leaves the previous one in force);
3. apply it to the motors and step the physics.

The runners step the device first in each instant, so the command it applies at tick k is the
controller's output from tick k-1: with no impairment the networked loop has the same one-tick
computation delay as the local one and gives the same trajectory, bit for bit (tested).

**Command watchdog.** With no valid command for ``watchdog_s`` the motors are commanded to zero
(a drive that has lost its controller must not keep pushing) until commands come back.

Example:
    >>> from net import Actuation, Keys, LocalBus
    >>> from sim import Plant, PlantParams
    >>> bus, keys = LocalBus(), Keys("doc")
    >>> samples = bus.subscribe(keys.measurement)
    >>> dev = DeviceNode(Plant(PlantParams()), bus, keys)
    >>> bus.publish(keys.actuation, Actuation(ux=1.0, utheta=0.0, seq=1, sender="c", t=0.0).encode())
    >>> dev.step(0.0); dev.step(0.001)
    >>> len(samples.drain(0.001)), dev.plant.motor_forces()[0] > 0
    (2, True)
"""

from __future__ import annotations

import logging
import math
from typing import Any

from net import Actuation, Bus, Channel, Decoder, Keys, Measurement
from sim import Plant

log = logging.getLogger("cathlab.device")


class DeviceNode:
    """The plant behind a bus: measurements out, actuations in (role ``device``)."""

    role = "device"

    def __init__(self, plant: Plant, bus: Bus, keys: Keys, *, sender: str = "device",
                 command_channel: Channel | None = None, watchdog_s: float = 0.5) -> None:
        if not (math.isfinite(watchdog_s) and watchdog_s > 0):
            raise ValueError(f"watchdog_s = {watchdog_s!r}: expected a time > 0 s")
        self.plant = plant
        self.bus = bus
        self.keys = keys
        self.sender = sender
        self.period = plant.control_dt
        self.watchdog_s = watchdog_s
        self._inbox = bus.subscribe(keys.actuation, command_channel)
        self._decode = Decoder(Actuation, log)
        self._horizon = 0.5 * plant.control_dt
        self._cmd = (0.0, 0.0)
        self._cmd_key: tuple[str, int] | None = None
        self._last_cmd_t: float | None = None
        self._seq = 0
        self.stats = {"commands": 0, "stale_commands": 0, "watchdog_stops": 0}
        self._stopped = False

    def step(self, now: float) -> None:
        plant = self.plant
        x, th = plant.measure()
        self._seq += 1
        self.bus.publish(self.keys.measurement, Measurement.make(
            x=x, theta=th, x_true=plant.carriage_position(), xdot=plant.carriage_velocity(),
            theta_true=plant.rotation_angle(), thetadot=plant.rotation_velocity(),
            tip_x=plant.tip_position(), sim_t=plant.time, seq=self._seq, sender=self.sender,
            t=now).encode())
        for cmd in self._decode(self._inbox.drain(now, self._horizon)):
            key = self._cmd_key
            if key is not None and key[0] == cmd.sender and cmd.seq <= key[1]:
                self.stats["stale_commands"] += 1
                continue
            self._cmd_key = (cmd.sender, cmd.seq)
            self._cmd = (cmd.ux, cmd.utheta)
            self._last_cmd_t = now
            self.stats["commands"] += 1
        last = self._last_cmd_t
        if last is not None and now - last > self.watchdog_s:
            if not self._stopped:
                self._stopped = True
                self.stats["watchdog_stops"] += 1
                log.warning("no command for %.3g s: motors off", self.watchdog_s)
            self._cmd = (0.0, 0.0)
        else:
            self._stopped = False
        plant.apply(*self._cmd)
        plant.step()

    @property
    def rejects(self) -> int:
        return self._decode.rejects

    def summary(self) -> dict[str, Any]:
        return {**self.stats, "rejects": self.rejects, "measurements": self._seq,
                "nonfinite_commands": self.plant.nonfinite_commands}
