"""MJCF of the slave device, generated from :class:`sim.params.PlantParams`.

The model is deliberately small: an axial carriage on a slide joint (Eq. 1: mass, joint damping,
joint stiffness), a rotation hinge on the carriage, one force/torque actuator per axis with
first-order motor dynamics (``dyntype="filter"``), and position/velocity sensors. The ``backlash``
variant adds a catheter-tip body on its own slide, linked to the carriage by a fixed tendon whose
spring has a dead band (two-valued ``springlength``): inside the band the tip is only held by
wall friction, outside it the shaft pushes it along.
"""

from __future__ import annotations

from sim.params import AxisParams, PlantParams

#: Dry friction as a near-hard constraint: MuJoCo's default soft friction lets a carriage held
#: by 0.1 N creep ~5 um in 2 s under half the breakaway force, five encoder counts.
_HARD_FRICTION = 'solreffriction="0.002 1" solimpfriction="0.99 0.999 0.001"'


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
    # Inertia of the rotating part about the hinge axis: the rotation axis' "mass" is its inertia.
    i_rot = rot.mass
    return f"""<mujoco model="cathlab_slave_{p.variant}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{p.timestep!r}" integrator="implicitfast" gravity="0 0 0">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <geom name="rail" type="box" size="0.2 0.01 0.005" pos="0 0 -0.02" rgba="0.5 0.5 0.55 1"
          contype="0" conaffinity="0"/>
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
      </body>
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
