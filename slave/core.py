"""The slave's control core: one ``tick()`` reads the encoders, runs both PIDs, applies the
motor commands and steps the physics, through a drive (:mod:`slave.drive`).

The core knows neither its transport nor its clock: the slave node feeds it setpoints and gains
and calls ``tick()`` once per control period.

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
from dataclasses import dataclass, field, replace

from sim import Plant, PlantParams
from sim.params import check_fields, spec
from slave.drive import LocalDrive, RemoteDrive
from slave.pid import BASE_GAINS, D_SCALE, GainBounds, Gains, Pid

#: Controller units: the axial PID works in millimetres, the rotation PID in degrees.
AXIAL_ERROR_SCALE = 1000.0
ROTATION_ERROR_SCALE = 180.0 / math.pi

AXES = ("axial", "rotation")


@dataclass(frozen=True)
class ControllerConfig:
    """How the slave controls: rate, gains per axis, bounds, D-scale, filter, delay. Each
    number's range, unit and reason is declared once, here (the scenario's ``[controller]``
    table reads them)."""

    PREFIX = "controller"
    rate_hz: float = spec(1000.0, 1.0, 20000.0, "Hz", "control rate of the slave's PID loop")
    axial: Gains = field(default=BASE_GAINS, metadata={
        "doc": "the axial PID's start gains (the paper's base gains 1.2, 1.0, 0.01)"})
    rotation: Gains = field(default=BASE_GAINS, metadata={
        "doc": "the rotation PID's start gains (it works in degrees)",
        "units": {"kp": "N m/deg", "ki": "N m/(deg s)", "kd": "N m s/deg"}})
    gain_bounds: GainBounds = field(default=GainBounds(0.01, 10.0), metadata={
        "doc": "gains the slave accepts from a tuner (it refuses any other set, whole)"})
    d_scale: float = spec(D_SCALE, 0.0, 10.0, "", "the paper's D-term scale (Eq. 3: 0.1)")
    d_filter_tau: float = spec(5e-3, 0.0, 1.0, "s", "first-order filter of the derivative")
    control_delay_ticks: int = spec(1, 0, 1, "ticks", "output of tick k applied at tick k+1 "
                                    "(a real drive's computation delay)", integer=True)

    def __post_init__(self) -> None:
        check_fields(self)

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz


class SlaveCore:
    """The PID loop around a drive. Not thread-safe: one owner calls ``tick``.

    ``drive`` is a :class:`~slave.drive.LocalDrive` (the plant in this process, built by
    :meth:`build`) or a :class:`~slave.drive.RemoteDrive` (the plant across the network).
    """

    def __init__(self, drive: LocalDrive | RemoteDrive, pid_axial: Pid, pid_rotation: Pid) -> None:
        dt = drive.control_dt
        if abs(pid_axial.dt - dt) > 1e-12 or abs(pid_rotation.dt - dt) > 1e-12:
            raise ValueError(
                f"PID dt {pid_axial.dt!r} / {pid_rotation.dt!r} differs from the drive's control "
                f"period {dt!r}"
            )
        self.drive = drive
        self.pid_axial = pid_axial
        self.pid_rotation = pid_rotation
        self.control_dt = dt
        self.sp_axial = 0.0
        self.sp_rotation = 0.0
        self.ticks = 0
        self.last_measurement = (0.0, 0.0)
        #: Multiplies the motor commands: 1 normally, ramped to 0 by a safety stop.
        self.output_scale = 1.0

    @classmethod
    def build(
        cls,
        plant_params: PlantParams,
        config: ControllerConfig | None = None,
        *,
        seed: int = 0,
        gain_bounds: GainBounds | None = None,
        drive: RemoteDrive | None = None,
    ) -> SlaveCore:
        """A core with both PIDs from a controller config, around a fresh plant (or around
        ``drive``, a plant on the other side of the network)."""
        cfg = config or ControllerConfig()
        if gain_bounds is not None:
            cfg = replace(cfg, gain_bounds=gain_bounds)
        if drive is None:
            drive = LocalDrive(Plant(plant_params, control_dt=cfg.dt, seed=seed),
                               delay_ticks=cfg.control_delay_ticks)
        pa, pr = make_pids(plant_params, cfg)
        return cls(drive, pa, pr)

    @property
    def plant(self) -> Plant:
        """The plant, when it is in this process (a :class:`LocalDrive`)."""
        plant = self.drive.plant
        if plant is None:
            raise AttributeError("this core's plant is across the network (a RemoteDrive)")
        return plant

    @property
    def has_plant(self) -> bool:
        return self.drive.plant is not None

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

    def gains(self) -> dict[str, Gains]:
        """The gains in effect, per axis."""
        return {a: self.pid(a).gains for a in AXES}

    def reset(self) -> None:
        """Plant to rest, controllers cleared, setpoints zero (gains kept)."""
        self.drive.reset()
        self.pid_axial.reset()
        self.pid_rotation.reset()
        self.sp_axial = self.sp_rotation = 0.0
        self.ticks = 0

    # -- the loop --------------------------------------------------------------------------
    def tick(self) -> None:
        """One control period: sense, control, actuate, step physics."""
        drive = self.drive
        x, th = drive.measure()
        self.last_measurement = (x, th)
        ux = self.pid_axial.update(self.sp_axial, x)
        ut = self.pid_rotation.update(self.sp_rotation, th)
        scale = self.output_scale
        if scale != 1.0:
            ux *= scale
            ut *= scale
        drive.apply(ux, ut)
        drive.step()
        self.ticks += 1


def make_pids(plant_params: PlantParams, cfg: ControllerConfig) -> tuple[Pid, Pid]:
    """The axial and rotation PIDs of a controller config for a plant's force limits."""
    common = dict(dt=cfg.dt, bounds=cfg.gain_bounds, d_scale=cfg.d_scale,
                  d_filter_tau=cfg.d_filter_tau)
    pa = Pid(cfg.axial, u_limit=plant_params.axial.force_limit,
             error_scale=AXIAL_ERROR_SCALE, **common)
    pr = Pid(cfg.rotation, u_limit=plant_params.rotation_axis.force_limit,
             error_scale=ROTATION_ERROR_SCALE, **common)
    return pa, pr
