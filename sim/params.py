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

The ``flexible`` variant keeps the carriage, motor and Eq. 1 numbers of the rigid plant and
pushes a flexible catheter (a MuJoCo ``flexcomp`` rod, :class:`FlexibleParams`) through a curved
vessel with wall friction; it runs at a finer physics step than the other variants.

Example:
    >>> from sim.params import PlantParams
    >>> p = PlantParams.for_variant("backlash")
    >>> p.backlash.half_width_m
    2.5e-05
    >>> PlantParams.for_variant("flexible").flexible.n_vertices
    16
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

#: Variants selectable by name.
VARIANTS = ("rigid", "friction", "backlash", "flexible")

#: Factor that maps an axial quantity per millimetre onto the rotation axis per degree.
MM_TO_DEG = (180.0 / math.pi) / 1000.0


def spec(default: float, lo: float, hi: float, unit: str, why: str, *, lo_open: bool = False,
         integer: bool = False):
    """A dataclass field carrying its allowed range, unit and rationale (read by the validator,
    the scenario loader and ``cathlab params``: the one place a parameter's range is written)."""
    return field(
        default=default,
        metadata={"range": (lo, hi), "lo_open": lo_open, "unit": unit, "doc": why,
                  "integer": integer},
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
class FlexibleParams:
    """A flexible catheter pushed by the carriage through a curved vessel (``flexible`` variant).

    The catheter is clamped in the carriage, runs straight for ``straight_length`` and then
    follows a planar bend of ``bend_radius`` over ``bend_angle`` inside a lumen of half-width
    ``lumen_radius``. It is straight when unloaded, so inside the bend it presses on the walls
    and their friction makes the tip lag the carriage: the hysteresis of a real catheter.
    """

    length: float = spec(
        0.3, 0.0, 2.0, "m", lo_open=True,
        why="catheter from the drive to the tip; a patient's working length is ~1 m, 0.3 m keeps "
        "the rod small while still spanning the straight run and the bend",
    )
    n_vertices: float = spec(
        16, 3, 64, "count",
        why="vertices of the rod (an integer): 15 elements of 20 mm resolve the bend's curvature "
        "with the tip's contact points; cost grows linearly with it",
    )
    diameter: float = spec(
        2e-3, 0.0, 0.01, "m", lo_open=True,
        why="6 Fr (2 mm) outer diameter, a common diagnostic / guiding catheter size",
    )
    young: float = spec(
        1e8, 0.0, 1e11, "Pa", lo_open=True,
        why="effective Young's modulus of the polymer shaft, 100 MPa: between Pebax 40D and 55D "
        "(braided shafts sit here); flexural rigidity E pi d^4/64 ~ 8e-5 N m^2",
    )
    mass: float = spec(
        1e-3, 0.0, 1.0, "kg", lo_open=True,
        why="2 mm x 0.3 m of polymer (~1100 kg/m^3) with saline in its lumen, about 1 g",
    )
    damping: float = spec(
        5e-4, 0.0, 0.1, "s",
        why="Rayleigh (stiffness-proportional) damping of the polymer and the blood around it: "
        "damping ratio ~0.25 on the rod's fastest bending modes (~1e3 rad/s), none on the "
        "~1 Hz loop; 10x more over-damps the rod in contact into slow (~1 s) creep",
    )
    wall_friction: float = spec(
        0.15, 0.0, 2.0, "",
        why="Coulomb friction coefficient of catheter on vessel wall: ~0.05 for hydrophilic coatings, "
        "0.1-0.4 for uncoated polymer on endothelium",
    )
    lumen_radius: float = spec(
        1.5e-3, 0.0, 0.05, "m", lo_open=True,
        why="half-width of the vessel lumen, a 3 mm (coronary-sized) vessel: 0.5 mm of play each "
        "side of a 6 Fr catheter, which it takes up by snaking before the tip moves (~0.1 mm of "
        "lost motion at the carriage)",
    )
    bend_radius: float = spec(
        0.08, 0.0, 1.0, "m", lo_open=True,
        why="radius of the vessel's bend; the aortic arch is ~0.04 m, the iliac-aortic path "
        "is gentler, 0.08 m sits between",
    )
    bend_angle: float = spec(
        math.pi, 0.0, 1.5 * math.pi, "rad", lo_open=True,
        why="the bend turns 180 degrees like the aortic arch; the tip starts ~110 degrees in, "
        "with room to advance",
    )
    straight_length: float = spec(
        0.15, 0.0, 2.0, "m", lo_open=True,
        why="catheter between the drive and the start of the bend (introducer sheath and the "
        "straight femoral-iliac run); the rest of the catheter lies in the bend",
    )

    def __post_init__(self) -> None:
        check_fields(self)
        if self.n_vertices != int(self.n_vertices):
            raise ValueError(
                f"FlexibleParams.n_vertices = {self.n_vertices!r}: expected an integer in [3, 64]"
            )
        if not self.straight_length < self.length:
            raise ValueError(
                f"FlexibleParams.straight_length = {self.straight_length!r}: expected < length = "
                f"{self.length!r} m (the catheter's tip must reach into the bend)"
            )
        if not self.diameter / 2 < self.lumen_radius:
            raise ValueError(
                f"FlexibleParams.lumen_radius = {self.lumen_radius!r}: expected > diameter / 2 = "
                f"{self.diameter / 2!r} m (the catheter must fit in the vessel)"
            )
        if not self.lumen_radius < 0.5 * self.bend_radius:
            raise ValueError(
                f"FlexibleParams.bend_radius = {self.bend_radius!r}: expected > 2 * lumen_radius = "
                f"{2 * self.lumen_radius!r} m (the bend's inner wall must not fold over)"
            )
        min_angle = (self.length - self.straight_length) / (0.95 * self.bend_radius)
        if not self.bend_angle > min_angle:
            raise ValueError(
                f"FlexibleParams.bend_angle = {self.bend_angle!r}: expected > {min_angle:.4g} rad "
                "= (length - straight_length) / (0.95 bend_radius), so that the catheter in the "
                "bend stays inside the vessel with room to advance"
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
    """The whole slave device: axes, optional backlash tip or flexible catheter, sensors, step."""

    variant: str = field(default="rigid", metadata={
        "unit": "", "doc": "the device: rigid, friction (Coulomb friction on the carriage), "
        "backlash (a dead band between carriage and tip) or flexible (a catheter in a bent vessel)"})
    axial: AxisParams = field(default_factory=AxisParams)
    rotation: AxisParams | None = field(default=None, metadata={
        "doc": "rotation axis (default: the axial model mapped mm -> degree)"})
    backlash: BacklashParams | None = None
    sensor: SensorParams = field(default_factory=SensorParams)
    timestep: float = spec(
        1e-3, 0.0, 0.01, "s", lo_open=True,
        why="physics step; the slowest plant pole is ~0.5 s and the fastest (backlash link) "
        "~200 rad/s, so 1 ms is accurate with implicit damping (flexible: 0.25 ms, for the "
        "catheter's stick-slip on the vessel walls)",
    )
    flexible: FlexibleParams | None = None

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(
                f"plant.variant = {self.variant!r}: expected one of {', '.join(VARIANTS)}"
            )
        if (self.flexible is not None) != (self.variant == "flexible"):
            raise ValueError(
                f"plant.flexible = {self.flexible!r}: expected catheter parameters exactly when "
                f"plant.variant = \"flexible\" (got variant {self.variant!r}); build it with "
                "PlantParams.for_variant(\"flexible\")"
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
        if name == "flexible":
            overrides.setdefault("flexible", FlexibleParams())
            # Stick-slip on the walls is step-sensitive: on a 1 mm PID ramp the tip at 0.25 ms
            # agrees with 0.125 ms to ~3 um, at 0.5 or 1 ms it is ~25 um off. 4 steps per tick.
            overrides.setdefault("timestep", 2.5e-4)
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
        integer = f.metadata.get("integer", False)
        ok = (
            isinstance(value, int if integer else (int, float))
            and not isinstance(value, bool)
            and math.isfinite(value)
            and (value > lo if lo_open else value >= lo)
            and value <= hi
        )
        if not ok:
            bracket = "(" if lo_open else "["
            kind = "an integer" if integer else "a finite number"
            raise ValueError(
                f"{getattr(obj, 'PREFIX', type(obj).__name__)}.{f.name} = {value!r}: expected "
                f"{kind} in {bracket}{lo:g}, {hi:g}] {unit}".rstrip()
            )
