"""MJCF of the slave device, generated from :class:`sim.params.PlantParams`.

The model is deliberately small: an axial carriage on a slide joint (Eq. 1: mass, joint damping,
joint stiffness), a rotation hinge on the carriage, one force/torque actuator per axis with
first-order motor dynamics (``dyntype="filter"``), and position/velocity sensors. The ``backlash``
variant adds a catheter-tip body on its own slide, linked to the carriage by a fixed tendon whose
spring has a dead band (two-valued ``springlength``): inside the band the tip is only held by
wall friction, outside it the shaft pushes it along.

The ``flexible`` variant clamps a flexible catheter in the carriage: a 1D ``flexcomp`` rod
(discrete elastic rod bending, inextensible edges, in-plane ``dof="2d"`` vertices) that runs
through a vessel of static walls, straight and then bent (:class:`VesselPath`). It is the only
variant with contacts; it uses the ``discrete`` integrator, which MuJoCo requires for 1D rod
elasticity (``implicitfast`` does not support it) and which keeps the stiff rod stable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim.params import AxisParams, FlexibleParams, PlantParams

#: Dry friction as a near-hard constraint: MuJoCo's default soft friction lets a carriage held
#: by 0.1 N creep ~5 um in 2 s under half the breakaway force, five encoder counts.
_HARD_FRICTION = 'solreffriction="0.002 1" solimpfriction="0.99 0.999 0.001"'


#: Carriage-frame x of the catheter's clamped proximal end: the front face of the carriage box.
CATHETER_X0 = 0.03
#: Name of the catheter flexcomp; its vertex bodies are ``catheter_<i>`` (0 and 1 are clamped).
CATHETER = "catheter"
#: Half-thickness of the vessel walls: thick enough that the tip cannot tunnel through one.
_WALL_HALF_THICKNESS = 3e-3
#: Half-height of the walls (the rod moves in the x-y plane; this is only what a viewer draws).
_WALL_HALF_HEIGHT = 4e-3
#: Length of one box of the bend's outer wall. Its joints sit R (1 - cos(dphi / 2)) outside the
#: lumen, 40 um here; tiling the inner wall too with 10 mm boxes (joints 0.15 mm into the lumen,
#: a third of the play) snagged the rod and tripled the tip's offset after a push-pull cycle.
#: 5 mm is within ~5 um of the finest tiling tried on a 1 mm PID ramp.
_WALL_SEGMENT = 0.005
#: Near-rigid wall contacts and inextensible catheter edges. MuJoCo scales constraint stiffness
#: by the effective mass, and a catheter vertex weighs ~70 mg, so the defaults (0.02 s) let the
#: tip sink ~1 mm into a wall and the shaft shorten ~10 mm under 1 N. The discrete integrator
#: keeps rows this stiff stable; the time constants stay >= 2 physics steps.
_CONTACT_SOL = 'solref="0.002 1" solimp="0.99 0.999 0.001"'
_EDGE_SOL = 'solref="0.001 1" solimp="0.99 0.999 0.001"'
#: Friction-to-normal impedance ratio of the elliptic cones: soft friction rows let the rod creep
#: along the walls under a held load, so the lag it stores decays. In a 4 mm lumen the tip crept
#: ~50 um/s at 1, ~35 um/s at 10 and ~2 um/s at 100 (in the default 3 mm lumen 10 and 100 agree;
#: 100 costs ~20 % in speed and keeps wider lumens honest).
_IMPRATIO = 100.0
#: Poisson's ratio of the polymer; it only sets torsion, which the planar rod does not have.
_POISSON = 0.4


@dataclass(frozen=True)
class VesselPath:
    """Centreline of the vessel (world x-y plane, carriage at rest): straight along +x from the
    catheter's clamped end at ``x0``, then a bend of ``radius`` turning towards +y about the
    centre ``(x_bend, radius)`` over ``angle``. Arc length is measured from ``x0``.

    Example:
        >>> path = VesselPath(x0=0.0, x_bend=0.1, radius=0.05, angle=math.pi)
        >>> [round(v, 6) for v in path.point(0.1 + 0.05 * math.pi / 2)]  # 90 degrees in
        [0.15, 0.05]
        >>> round(path.arc_length(0.151, 0.05), 6)  # 1 mm outside the centreline, same place
        0.17854
    """

    x0: float
    x_bend: float
    radius: float
    angle: float

    def point(self, s: float) -> tuple[float, float]:
        """Centreline point at arc length ``s`` (m); beyond the bend the arc continues."""
        straight = self.x_bend - self.x0
        if s <= straight:
            return (self.x0 + s, 0.0)
        phi = (s - straight) / self.radius
        r = self.radius
        return (self.x_bend + r * math.sin(phi), r - r * math.cos(phi))

    def arc_length(self, x: float, y: float) -> float:
        """Arc length (m) of the centreline point nearest to ``(x, y)`` (a point in the lumen)."""
        r = self.radius
        if x <= self.x_bend and y < r:
            return x - self.x0
        phi = math.atan2(x - self.x_bend, r - y)
        if phi < -0.5 * math.pi:  # past 180 degrees: atan2 wrapped
            phi += 2.0 * math.pi
        return self.x_bend - self.x0 + r * phi


def vessel_path(f: FlexibleParams) -> VesselPath:
    """The vessel centreline of the ``flexible`` variant (the catheter lies on it at rest)."""
    return VesselPath(x0=CATHETER_X0, x_bend=CATHETER_X0 + f.straight_length,
                      radius=f.bend_radius, angle=f.bend_angle)


def _vessel_walls(f: FlexibleParams) -> str:
    """Static walls: a box each side of the straight run; in the bend, one cylinder for the inner
    wall (smooth, convex) and a polygon of boxes for the outer one (concave, so it is tiled)."""
    path = vessel_path(f)
    wt, h, r = _WALL_HALF_THICKNESS, _WALL_HALF_HEIGHT, f.bend_radius
    off = f.lumen_radius + wt
    attrs = (f'contype="0" conaffinity="2" condim="3" friction="{f.wall_friction!r} 0.005 0.0001" '
             f'{_CONTACT_SOL} rgba="0.8 0.3 0.3 0.25"')
    # The straight run starts one element past the clamp, so the carriage can back off.
    x_in = path.x0 + f.length / (f.n_vertices - 1)
    cx, hx = 0.5 * (x_in + path.x_bend), 0.5 * (path.x_bend - x_in)
    walls = [
        f'<geom name="vessel_straight_{side}" type="box" pos="{cx!r} {sign * off!r} 0" '
        f'size="{hx!r} {wt!r} {h!r}" {attrs}/>'
        for side, sign in (("left", 1), ("right", -1))
    ]
    walls.append(f'<geom name="vessel_inner" type="cylinder" pos="{path.x_bend!r} {r!r} 0" '
                 f'size="{r - f.lumen_radius!r} {h!r}" {attrs}/>')
    face = r + f.lumen_radius
    n_seg = max(4, math.ceil(face * f.bend_angle / _WALL_SEGMENT))
    dphi = f.bend_angle / n_seg
    # Each box's lumen-side face is tangent to the wall at its middle; 2 % longer so that
    # neighbours overlap.
    half = 1.02 * face * math.tan(0.5 * dphi)
    for k in range(n_seg):
        phi = (k + 0.5) * dphi
        x = path.x_bend + (face + wt) * math.sin(phi)
        y = r - (face + wt) * math.cos(phi)
        walls.append(
            f'<geom name="vessel_outer_{k}" type="box" pos="{x!r} {y!r} 0" '
            f'size="{half!r} {wt!r} {h!r}" euler="0 0 {phi!r}" {attrs}/>'
        )
    return "\n    ".join(walls)


def _catheter(f: FlexibleParams) -> str:
    """The catheter flexcomp, a child of the carriage with its first edge clamped to it."""
    n = int(f.n_vertices)
    spacing = f.length / (n - 1)
    return f"""
      <flexcomp name="{CATHETER}" type="grid" dim="1" dof="2d" count="{n} 1 1"
                spacing="{spacing!r} 1 1" pos="{CATHETER_X0 + 0.5 * f.length!r} 0 0"
                radius="{0.5 * f.diameter!r}" mass="{f.mass!r}" rgba="0.9 0.6 0.2 1">
        <elasticity young="{f.young!r}" poisson="{_POISSON!r}" damping="{f.damping!r}"/>
        <edge equality="true" {_EDGE_SOL}/>
        <contact contype="2" conaffinity="0" condim="3" selfcollide="none"
                 friction="{f.wall_friction!r} 0.005 0.0001" {_CONTACT_SOL}/>
        <pin id="0 1"/>
      </flexcomp>"""


def _joint_attrs(a: AxisParams) -> str:
    return (
        f'damping="{a.damping!r}" stiffness="{a.stiffness!r}" springref="0" '
        f'frictionloss="{a.frictionloss!r}" armature="0" {_HARD_FRICTION}'
    )


def build_mjcf(p: PlantParams) -> str:
    """Return the MJCF XML string of the plant described by ``p``."""
    ax, rot = p.axial, p.rotation_axis
    tip_body = ""
    tendon = ""
    tip_sensor = ""
    if p.backlash is not None:
        b = p.backlash
        tip_body = f"""
    <body name="tip" pos="0.2 0 0">
      <joint name="tip_slide" type="slide" axis="1 0 0" damping="{b.tip_damping!r}"
             frictionloss="{b.tip_frictionloss!r}" limited="false" {_HARD_FRICTION}/>
      <inertial pos="0 0 0" mass="{b.tip_mass!r}" diaginertia="1e-6 1e-6 1e-6"/>
      <geom type="capsule" fromto="0 0 0 0.08 0 0" size="0.002" rgba="0.9 0.6 0.2 1"
            contype="0" conaffinity="0"/>
    </body>"""
        tendon = f"""
  <tendon>
    <fixed name="shaft" stiffness="{b.link_stiffness!r}"
           springlength="{-b.half_width_m!r} {b.half_width_m!r}">
      <joint joint="tip_slide" coef="1"/>
      <joint joint="axial" coef="-1"/>
    </fixed>
  </tendon>"""
        tip_sensor = '\n    <jointpos name="tip_pos" joint="tip_slide"/>'
    option = f"""<option timestep="{p.timestep!r}" integrator="implicitfast" gravity="0 0 0">
    <flag contact="disable"/>
  </option>"""
    walls = catheter = ""
    if p.flexible is not None:
        # Contacts on (the walls); Newton is the solver MuJoCo supports for flex under discrete.
        # Elliptic cones with hard friction rows (impratio, see _IMPRATIO).
        option = (f'<option timestep="{p.timestep!r}" integrator="discrete" solver="Newton" '
                  f'cone="elliptic" impratio="{_IMPRATIO!r}" gravity="0 0 0"/>')
        walls = "\n    " + _vessel_walls(p.flexible)
        catheter = _catheter(p.flexible)
    # Inertia of the rotating part about the hinge axis: the rotation axis' "mass" is its inertia.
    i_rot = rot.mass
    return f"""<mujoco model="cathlab_slave_{p.variant}">
  <compiler angle="radian" autolimits="true"/>
  {option}
  <worldbody>
    <geom name="rail" type="box" size="0.2 0.01 0.005" pos="0 0 -0.02" rgba="0.5 0.5 0.55 1"
          contype="0" conaffinity="0"/>{walls}
    <body name="carriage">
      <joint name="axial" type="slide" axis="1 0 0" {_joint_attrs(ax)}
             range="{-ax.travel!r} {ax.travel!r}" limited="true"/>
      <inertial pos="0 0 0" mass="{ax.mass!r}" diaginertia="1e-3 1e-3 1e-3"/>
      <geom type="box" size="0.03 0.02 0.01" rgba="0.2 0.4 0.8 1" contype="0" conaffinity="0"/>
      <body name="roller">
        <joint name="rotation" type="hinge" axis="1 0 0" {_joint_attrs(rot)}
               range="{-rot.travel!r} {rot.travel!r}" limited="true"/>
        <inertial pos="0 0 0" mass="0.01" diaginertia="{i_rot!r} {i_rot!r} {i_rot!r}"/>
        <geom type="cylinder" fromto="0 0 0 0.2 0 0" size="0.002" rgba="0.8 0.8 0.8 1"
              contype="0" conaffinity="0"/>
      </body>{catheter}
    </body>{tip_body}
  </worldbody>{tendon}
  <actuator>
    <general name="axial_motor" joint="axial" dyntype="filter" dynprm="{ax.motor_tau!r}"
             gaintype="fixed" gainprm="1" biastype="none"
             ctrlrange="{-ax.force_limit!r} {ax.force_limit!r}"
             forcerange="{-ax.force_limit!r} {ax.force_limit!r}"/>
    <general name="rotation_motor" joint="rotation" dyntype="filter" dynprm="{rot.motor_tau!r}"
             gaintype="fixed" gainprm="1" biastype="none"
             ctrlrange="{-rot.force_limit!r} {rot.force_limit!r}"
             forcerange="{-rot.force_limit!r} {rot.force_limit!r}"/>
  </actuator>
  <sensor>
    <jointpos name="axial_pos" joint="axial"/>
    <jointvel name="axial_vel" joint="axial"/>
    <jointpos name="rotation_pos" joint="rotation"/>
    <jointvel name="rotation_vel" joint="rotation"/>{tip_sensor}
  </sensor>
</mujoco>
"""
