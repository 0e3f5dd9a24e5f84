"""The slave's control core: one ``tick()`` reads the encoders, runs both PIDs, applies the
motor commands and steps the physics.

The core knows neither its transport nor its clock: a node (lockstep runner, real-time process,
Gymnasium env) feeds it setpoints and gains and calls ``tick()`` once per control period.

The output computed from the samples of tick k is applied at tick k+1 (``control_delay_ticks``,
default 1): the computation delay of a real drive, which together with the motor lag gives the
loop its finite ultimate gain.

Example:
    >>> from sim import Plant, PlantParams
    >>> core = SlaveCore.build(PlantParams.for_variant("rigid"), gain_bounds=GainBounds(0.01, 10.0))
    >>> core.set_setpoint(1e-4, 0.0)          # 0.1 mm, 0 rad
    >>> for _ in range(1000):
    ...     core.tick()
    >>> 0.05e-3 < core.plant.carriage_position() < 0.2e-3
    True
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim import Plant, PlantParams
from slave.pid import BASE_GAINS, D_SCALE, GainBounds, Gains, Pid

#: Controller units: the axial PID works in millimetres, the rotation PID in degrees.
AXIAL_ERROR_SCALE = 1000.0
ROTATION_ERROR_SCALE = 180.0 / math.pi

AXES = ("axial", "rotation")


@dataclass(frozen=True)
class ControllerConfig:
    """How the slave controls: rate, gains per axis, bounds, D-scale, filter, delay."""

    rate_hz: float = 1000.0
    axial: Gains = BASE_GAINS
    rotation: Gains = BASE_GAINS
    gain_bounds: GainBounds = GainBounds(0.01, 10.0)
    d_scale: float = D_SCALE
    d_filter_tau: float = 5e-3
    control_delay_ticks: int = 1

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 20000.0):
            raise ValueError(f"controller.rate_hz = {self.rate_hz!r}: expected in [1, 20000] Hz")
        if self.control_delay_ticks not in (0, 1):
            raise ValueError(
                f"controller.control_delay_ticks = {self.control_delay_ticks!r}: expected 0 or 1"
            )

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz


class SlaveCore:
    """PID loop around the plant. Not thread-safe: one owner calls ``tick``."""

    def __init__(self, plant: Plant, pid_axial: Pid, pid_rotation: Pid, delay_ticks: int = 1):
        if abs(pid_axial.dt - plant.control_dt) > 1e-12 or abs(pid_rotation.dt - plant.control_dt) > 1e-12:
            raise ValueError(
                f"PID dt {pid_axial.dt!r} / {pid_rotation.dt!r} differs from the plant's control "
                f"period {plant.control_dt!r}"
            )
        self.plant = plant
        self.pid_axial = pid_axial
        self.pid_rotation = pid_rotation
        self.delay_ticks = delay_ticks
        self.sp_axial = 0.0
        self.sp_rotation = 0.0
        self.ticks = 0
        self._pending = (0.0, 0.0)
        self.last_measurement = (0.0, 0.0)
        #: Multiplies the motor commands: 1 normally, ramped to 0 by a safety stop.
        self.output_scale = 1.0
        self._feedback = None  # networked-loop channels (set_loop_channels)
        self._command = None
        self._fb_latest = (0.0, 0.0)
        self._cmd_latest = (0.0, 0.0)

    @classmethod
    def build(
        cls,
        plant_params: PlantParams,
        config: ControllerConfig | None = None,
        *,
        seed: int = 0,
        gain_bounds: GainBounds | None = None,
    ) -> SlaveCore:
        """A core with a fresh plant and both PIDs from a controller config."""
        cfg = config or ControllerConfig()
        if gain_bounds is not None:
            cfg = ControllerConfig(**{**cfg.__dict__, "gain_bounds": gain_bounds})
        plant = Plant(plant_params, control_dt=cfg.dt, seed=seed)
        common = dict(dt=cfg.dt, bounds=cfg.gain_bounds, d_scale=cfg.d_scale,
                      d_filter_tau=cfg.d_filter_tau)
        pa = Pid(cfg.axial, u_limit=plant_params.axial.force_limit,
                 error_scale=AXIAL_ERROR_SCALE, **common)
        pr = Pid(cfg.rotation, u_limit=plant_params.rotation_axis.force_limit,
                 error_scale=ROTATION_ERROR_SCALE, **common)
        return cls(plant, pa, pr, delay_ticks=cfg.control_delay_ticks)

    # -- inputs ----------------------------------------------------------------------------
    def set_setpoint(self, axial: float, rotation: float) -> None:
        """Target carriage position (m) and roller angle (rad); non-finite values are refused."""
        if not (math.isfinite(axial) and math.isfinite(rotation)):
            raise ValueError(f"setpoint ({axial!r}, {rotation!r}): expected finite m and rad")
        self.sp_axial = axial
        self.sp_rotation = rotation

    def set_gains(self, axis: str, gains: Gains) -> None:
        """Bumpless live gain change on one axis; raises ``GainError`` and keeps the old set."""
        self.pid(axis).set_gains(gains)

    def pid(self, axis: str) -> Pid:
        if axis == "axial":
            return self.pid_axial
        if axis == "rotation":
            return self.pid_rotation
        raise ValueError(f"axis {axis!r}: expected one of {', '.join(AXES)}")

    def set_loop_channels(self, feedback, command) -> None:
        """Put the network *inside* the loop (the master-side PID of the systems the paper cites):
        each measurement crosses ``feedback`` (slave -> master) before the PID sees it and each
        command crosses ``command`` (master -> slave) before the motor gets it; the PID uses the
        newest measurement that has arrived and the motor holds the newest command (a lost or
        late sample holds the previous one). Channels are :class:`net.Channel` models run on the
        core's own tick clock; ``None`` leaves that path direct.
        """
        self._feedback = feedback
        self._command = command

    def reset(self) -> None:
        """Plant to rest, controllers cleared, setpoints zero (gains kept)."""
        self.plant.reset()
        self.pid_axial.reset()
        self.pid_rotation.reset()
        self.sp_axial = self.sp_rotation = 0.0
        self._pending = (0.0, 0.0)
        self._fb_latest = self._cmd_latest = (0.0, 0.0)
        self.ticks = 0

    # -- the loop --------------------------------------------------------------------------
    def tick(self) -> None:
        """One control period: sense, control, actuate, step physics."""
        plant = self.plant
        x, th = plant.measure()
        self.last_measurement = (x, th)
        fb = self._feedback
        if fb is not None:
            now = self.ticks * plant.control_dt
            fb.offer((x, th), now)
            for sample in fb.release(now):
                self._fb_latest = sample
            x, th = self._fb_latest
        ux = self.pid_axial.update(self.sp_axial, x)
        ut = self.pid_rotation.update(self.sp_rotation, th)
        scale = self.output_scale
        if scale != 1.0:
            ux *= scale
            ut *= scale
        cmd = self._command
        if cmd is not None:
            now = self.ticks * plant.control_dt
            cmd.offer((ux, ut), now)
            for sample in cmd.release(now):
                self._cmd_latest = sample
            ux, ut = self._cmd_latest
        if self.delay_ticks:
            px, pt = self._pending
            plant.apply(px, pt)
            self._pending = (ux, ut)
        else:
            plant.apply(ux, ut)
        plant.step()
        self.ticks += 1
