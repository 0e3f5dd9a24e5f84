"""Every physical parameter of the simulated slave device, with its unit and why it is plausible.

This is the one place where the plant's numbers live. All values are SI (m, kg, s, N, rad).
The numbers are chosen so that the paper's controller numbers mean something on this plant:

* the PID works on the axial error in millimetres and outputs a force in newtons, so its gains
  are in the paper's units (kp in N/mm, ki in N/(mm s), kd in N s/mm before the 0.1 D-scale);
* with those units the paper's base gains (kp, ki, kd) = (1.2, 1.0, 0.01) are stable on the rigid
  plant but far from optimal (about 70 % overshoot on a step), the best fixed PID within the
  paper's gain bounds [1e-2, 1.0] sits at their upper edge for kp and kd (about (1.0, 0.11, 1.0)),
  and the Ziegler-Nichols gains (Ku ~ 2.4 N/mm, Pu ~ 0.63 s) are near those bounds
  (kp ~ 1.4, ki ~ 4.3, kd ~ 1.1);
* the motor lag and the one-sample control delay give the loop a finite ultimate gain, which is
  what makes Ziegler-Nichols well defined.

The rotation axis is the axial model mapped millimetre -> degree (inertia, damping and stiffness
scaled by (180/pi)/1000, torque limit numerically equal), so that the same gain set gives the same
normalised response on both axes, as the paper's single pair of gain bounds implies.

Example:
    >>> from sim.params import PlantParams
    >>> p = PlantParams.for_variant("backlash")
    >>> p.backlash.half_width_m
    2.5e-05
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

#: Variants selectable by name. ``flexible`` arrives with the experiments issue.
VARIANTS = ("rigid", "friction", "backlash")

#: Factor that maps an axial quantity per millimetre onto the rotation axis per degree.
MM_TO_DEG = (180.0 / math.pi) / 1000.0


def spec(default: float, lo: float, hi: float, unit: str, why: str, *, lo_open: bool = False):
    """A dataclass field carrying its allowed range, unit and rationale (read by the validator)."""
    return field(
        default=default,
        metadata={"range": (lo, hi), "lo_open": lo_open, "unit": unit, "doc": why},
    )


@dataclass(frozen=True)
class AxisParams:
    """One driven axis: Eq. 1 of the paper (u = m x'' + c x' + k x) plus a first-order motor."""

    mass: float = spec(
        20.0, 0.0, 1e4, "kg", lo_open=True,
        why="effective mass at the carriage: a 2e-6 kg m^2 rotor seen through a 2 mm lead "
        "screw reflects ~20 kg; the carriage itself is ~0.3 kg",
    )
    damping: float = spec(
        100.0, 0.0, 1e5, "N s/m",
        why="back-EMF damping of a small DC drive through the lead screw "
        "(Kt^2/R (2 pi/lead)^2 = 1e-5 * 9.9e6 ~ 100 N s/m)",
    )
    stiffness: float = spec(
        50.0, 0.0, 1e6, "N/m",
        why="elastic restoring force of the catheter in its introducer sheath, 0.05 N/mm",
    )
    motor_tau: float = spec(
        0.05, 0.0, 1.0, "s", lo_open=True,
        why="first-order lag of the motor driver's voltage loop; with the sample delay it "
        "sets the ultimate gain",
    )
    force_limit: float = spec(
        5.0, 0.0, 1e3, "N", lo_open=True,
        why="maximum push force; catheter delivery forces are a few newtons",
    )
    travel: float = spec(
        0.15, 0.0, 10.0, "m", lo_open=True,
        why="stroke of the carriage on its rail (+- travel)",
    )
    frictionloss: float = spec(
        0.0, 0.0, 1e3, "N",
        why="Coulomb friction of carriage and catheter in the sheath (0 on the rigid plant)",
    )


@dataclass(frozen=True)
class BacklashParams:
    """The catheter tip linked to the carriage through a dead band: the hysteresis of the paper."""

    half_width_m: float = spec(
        2.5e-5, 0.0, 0.01, "m",
        why="+-25 um of free play between drive rollers and catheter: a quarter of the paper's "
        "0.1 mm mean setpoint, so it matters",
    )
    tip_mass: float = spec(0.05, 0.0, 10.0, "kg", lo_open=True, why="distal catheter segment")
    link_stiffness: float = spec(
        2000.0, 0.0, 1e7, "N/m", lo_open=True,
        why="axial stiffness of the catheter shaft outside the dead band (2 N/mm)",
    )
    tip_damping: float = spec(
        5.0, 0.0, 1e4, "N s/m", why="blood and vessel-wall viscous drag on the tip",
    )
    tip_frictionloss: float = spec(
        0.02, 0.0, 100.0, "N", why="vessel-wall Coulomb friction that holds the tip in the dead band",
    )


@dataclass(frozen=True)
class SensorParams:
    """Encoder model: quantisation then additive Gaussian noise, seeded."""

    axial_resolution: float = spec(
        1e-6, 0.0, 1e-3, "m", why="1 um counts: a 2 mm lead screw with a 500-line quadrature encoder",
    )
    axial_noise_std: float = spec(
        2e-7, 0.0, 1e-3, "m", why="electrical noise and rail vibration, a fifth of a count",
    )
    rotation_resolution: float = spec(
        math.radians(0.01), 0.0, 0.1, "rad", why="0.01 degree counts on the rotation encoder",
    )
    rotation_noise_std: float = spec(
        math.radians(0.002), 0.0, 0.1, "rad", why="a fifth of a rotation count",
    )


@dataclass(frozen=True)
class PlantParams:
    """The whole slave device: axes, optional backlash tip, sensors, integration step."""

    variant: str = "rigid"
    axial: AxisParams = field(default_factory=AxisParams)
    rotation: AxisParams | None = None
    backlash: BacklashParams | None = None
    sensor: SensorParams = field(default_factory=SensorParams)
    timestep: float = spec(
        1e-3, 0.0, 0.01, "s", lo_open=True,
        why="physics step; the slowest plant pole is ~0.5 s and the fastest (backlash link) "
        "~200 rad/s, so 1 ms is accurate with implicit damping",
    )

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(
                f"plant.variant = {self.variant!r}: expected one of {', '.join(VARIANTS)}"
            )
        check_fields(self)

    @property
    def rotation_axis(self) -> AxisParams:
        """The rotation hinge: explicit, or the axial dynamics mapped mm -> degree."""
        if self.rotation is not None:
            return self.rotation
        a = self.axial
        return AxisParams(
            mass=a.mass * MM_TO_DEG,
            damping=a.damping * MM_TO_DEG,
            stiffness=a.stiffness * MM_TO_DEG,
            motor_tau=a.motor_tau,
            force_limit=a.force_limit,
            travel=4 * math.pi,
            frictionloss=a.frictionloss * MM_TO_DEG,
        )

    @classmethod
    def for_variant(cls, name: str, **overrides) -> PlantParams:
        """Default parameters of a named variant, with optional field overrides."""
        if name not in VARIANTS:
            raise ValueError(f"plant variant {name!r}: expected one of {', '.join(VARIANTS)}")
        axial = overrides.pop("axial", None) or AxisParams()
        backlash = overrides.pop("backlash", None)
        if name == "friction" and axial.frictionloss == 0.0:
            axial = replace(axial, frictionloss=0.1)
        if name == "backlash" and backlash is None:
            backlash = BacklashParams()
        return cls(variant=name, axial=axial, backlash=backlash, **overrides)


def check_fields(obj: object) -> None:
    """Check every ``spec`` field of a dataclass (recursively) against its declared range."""
    from dataclasses import fields, is_dataclass

    for f in fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        if is_dataclass(value):
            check_fields(value)
            continue
        rng = f.metadata.get("range")
        if rng is None:
            continue
        lo, hi = rng
        lo_open = f.metadata.get("lo_open", False)
        unit = f.metadata.get("unit", "")
        ok = (
            isinstance(value, (int, float))
            and not isinstance(value, bool)
            and math.isfinite(value)
            and (value > lo if lo_open else value >= lo)
            and value <= hi
        )
        if not ok:
            bracket = "(" if lo_open else "["
            raise ValueError(
                f"{type(obj).__name__}.{f.name} = {value!r}: expected a finite number in "
                f"{bracket}{lo:g}, {hi:g}] {unit}"
            )
