"""The simulated slave device: MuJoCo physics behind named accessors, plus the encoder model.

Callers never index ``qpos``: they ask for ``carriage_position()``, ``tip_position()`` and so on.
One control step (``step()``) advances physics by ``n_substeps`` MuJoCo steps; the ratio of the
control period to the physics timestep must be an integer, else construction raises.

On the ``flexible`` variant the catheter is threaded along the vessel and let settle once, at
construction, with the carriage held at the origin; ``reset()`` returns to that settled state,
and ``tip_position()`` is the arc length the tip has advanced along the vessel since then.

Example:
    >>> from sim import Plant, PlantParams
    >>> plant = Plant(PlantParams.for_variant("rigid"), control_dt=1e-3, seed=0)
    >>> plant.apply(axial_force=1.0, rotation_torque=0.0)
    >>> plant.step()
    >>> plant.time
    0.001
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from sim.mjcf import CATHETER, build_mjcf, vessel_path
from sim.params import PlantParams

_NOISE_BLOCK = 4096

#: Settling time of the threaded catheter: after 0.3 s at rest the tip drifts by ~1 um/s (a
#: longer settle barely improves on that and every Plant construction pays for it).
_SETTLE_S = 0.3
#: What the settled state keeps: positions, velocities, motor state, the rod's reference frames.
_REST_STATE = mujoco.mjtState.mjSTATE_PHYSICS | mujoco.mjtState.mjSTATE_WARMSTART


def substeps(control_dt: float, timestep: float) -> int:
    """Physics steps per control step; raises ``ValueError`` unless the ratio is an integer."""
    if not (math.isfinite(control_dt) and control_dt > 0):
        raise ValueError(f"control_dt = {control_dt!r}: expected a finite period > 0 s")
    ratio = control_dt / timestep
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-9 * max(1.0, ratio):
        raise ValueError(
            f"control_dt / timestep = {control_dt!r} / {timestep!r} = {ratio:.6g}: "
            "expected a positive integer (the control period must be a whole number of "
            "physics steps)"
        )
    return n


class Encoder:
    """Quantising, noisy position sensor for one axis (noise is added before the count, as
    vibration is; the reading is a whole number of counts)."""

    def __init__(self, resolution: float, noise_std: float, rng: np.random.Generator) -> None:
        self.resolution = resolution
        self.noise_std = noise_std
        self._rng = rng
        self._noise = np.zeros(0)
        self._i = 0

    def read(self, true_value: float) -> float:
        if self.noise_std > 0.0:
            if self._i >= len(self._noise):
                self._noise = (self._rng.standard_normal(_NOISE_BLOCK) * self.noise_std).tolist()
                self._i = 0
            true_value += self._noise[self._i]
            self._i += 1
        q = self.resolution
        if q > 0.0:
            return round(true_value / q) * q
        return true_value


class Plant:
    """The slave device in MuJoCo with named accessors and a seeded sensor model."""

    def __init__(self, params: PlantParams, control_dt: float = 1e-3, seed: int = 0) -> None:
        self.params = params
        self.control_dt = control_dt
        self.n_substeps = substeps(control_dt, params.timestep)
        self.xml = build_mjcf(params)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        # Read joint state from qpos/qvel: MuJoCo evaluates sensordata *before* integrating, so
        # after mj_step it describes the previous step's state (an extra sample of delay).
        jid = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)  # noqa: E731
        self._q_x = int(m.jnt_qposadr[jid("axial")])
        self._v_x = int(m.jnt_dofadr[jid("axial")])
        self._q_th = int(m.jnt_qposadr[jid("rotation")])
        self._v_th = int(m.jnt_dofadr[jid("rotation")])
        self._q_tip = int(m.jnt_qposadr[jid("tip_slide")]) if params.backlash is not None else -1
        self._qpos = self.data.qpos
        self._qvel = self.data.qvel
        self._ctrl = self.data.ctrl
        self._act = self.data.act
        self._u_x_max = params.axial.force_limit
        self._u_th_max = params.rotation_axis.force_limit
        self._rest_state: np.ndarray | None = None
        #: Motor commands refused because a value was not finite (see :meth:`apply`).
        self.nonfinite_commands = 0
        self._path = None
        if params.flexible is not None:
            self._init_catheter()
        self.seed(seed)
        self.reset()

    def _init_catheter(self) -> None:
        """Thread the catheter along the vessel, let it settle on the walls, keep that state."""
        m, d, f = self.model, self.data, self.params.flexible
        n = int(f.n_vertices)
        path = vessel_path(f)
        bid = lambda i: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{CATHETER}_{i}")  # noqa: E731
        # Vertex bodies are children of the carriage with x, y slides along the world axes (the
        # carriage only translates), so the tip's world position is read from qpos, no kinematics.
        tip = bid(n - 1)
        self._q_tip_xy = int(m.jnt_qposadr[m.body_jntadr[tip]])
        self._tip_body_xy = (float(m.body_pos[tip][0]), float(m.body_pos[tip][1]))
        self._path = path
        mujoco.mj_resetData(m, d)
        spacing = f.length / (n - 1)
        for i in range(2, n):  # 0 and 1 are clamped in the carriage
            b = bid(i)
            q = int(m.jnt_qposadr[m.body_jntadr[b]])
            x, y = path.point(i * spacing)
            d.qpos[q] = x - m.body_pos[b][0]
            d.qpos[q + 1] = y - m.body_pos[b][1]
        mujoco.mj_forward(m, d)
        # The straight rod presses on the walls of the bend; hold the carriage (brake on while
        # the catheter is threaded) until the rod is at rest, then keep that as the rest state.
        for _ in range(round(_SETTLE_S / self.control_dt)):
            self.step()
            d.qpos[self._q_x] = d.qvel[self._v_x] = 0.0
            d.qpos[self._q_th] = d.qvel[self._v_th] = 0.0
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        self._rest_state = np.empty(mujoco.mj_stateSize(m, _REST_STATE))
        mujoco.mj_getState(m, d, self._rest_state, _REST_STATE)
        self._tip_rest = self._catheter_tip_arc()

    # -- lifecycle -------------------------------------------------------------------------
    def seed(self, seed: int) -> None:
        """Reseed the sensor noise (independent streams per axis)."""
        ss = np.random.SeedSequence(seed)
        ra, rr = (np.random.default_rng(s) for s in ss.spawn(2))
        sp = self.params.sensor
        self.axial_encoder = Encoder(sp.axial_resolution, sp.axial_noise_std, ra)
        self.rotation_encoder = Encoder(sp.rotation_resolution, sp.rotation_noise_std, rr)

    def reset(self) -> None:
        """Back to rest at the origin, motors off, time zero (flexible: the settled catheter)."""
        mujoco.mj_resetData(self.model, self.data)
        if self._rest_state is not None:
            mujoco.mj_setState(self.model, self.data, self._rest_state, _REST_STATE)
        mujoco.mj_forward(self.model, self.data)

    # -- commands --------------------------------------------------------------------------
    def apply(self, axial_force: float, rotation_torque: float) -> None:
        """Command both motors (N, N m). Saturates at the actuator limits; a non-finite command
        (NaN, +-inf) drives that motor with 0 and is counted in :attr:`nonfinite_commands` (the
        fault suite reads it: nothing upstream may let one through)."""
        ux, ut = axial_force, rotation_torque
        if ux - ux != 0.0 or ut - ut != 0.0:  # NaN or inf (inf - inf is NaN) without a call
            self.nonfinite_commands += 1
            ux = ux if ux - ux == 0.0 else 0.0
            ut = ut if ut - ut == 0.0 else 0.0
        lim = self._u_x_max
        self._ctrl[0] = lim if ux > lim else (-lim if ux < -lim else ux)
        lim = self._u_th_max
        self._ctrl[1] = lim if ut > lim else (-lim if ut < -lim else ut)

    def step(self) -> None:
        """Advance one control period."""
        if self.n_substeps == 1:
            mujoco.mj_step(self.model, self.data)
        else:
            mujoco.mj_step(self.model, self.data, self.n_substeps)

    # -- named accessors (true state) ------------------------------------------------------
    @property
    def time(self) -> float:
        return round(self.data.time, 12)

    def carriage_position(self) -> float:
        """Axial carriage position, m."""
        return self._qpos.item(self._q_x)

    def carriage_velocity(self) -> float:
        """Axial carriage velocity, m/s."""
        return self._qvel.item(self._v_x)

    def rotation_angle(self) -> float:
        """Rotation of the catheter roller, rad."""
        return self._qpos.item(self._q_th)

    def rotation_velocity(self) -> float:
        """Rotation rate, rad/s."""
        return self._qvel.item(self._v_th)

    def tip_position(self) -> float | None:
        """Catheter tip position (m): on ``backlash`` the tip slide, on ``flexible`` the arc length
        the distal vertex has advanced along the vessel since rest (positive inwards, like the
        carriage); ``None`` where there is no tip."""
        if self._q_tip < 0:
            if self._path is None:
                return None
            return self._catheter_tip_arc() - self._tip_rest
        return self._qpos.item(self._q_tip)

    def _catheter_tip_arc(self) -> float:
        """Arc length (m) along the vessel of the catheter's distal vertex, from qpos."""
        q, i = self._qpos, self._q_tip_xy
        x = q[self._q_x].item() + self._tip_body_xy[0] + q[i].item()
        y = self._tip_body_xy[1] + q[i + 1].item()
        return self._path.arc_length(x, y)

    def motor_forces(self) -> tuple[float, float]:
        """Force/torque the motors deliver now (after the motor lag), N and N m."""
        return float(self._act[0]), float(self._act[1])

    # -- sensors (what the controller sees) ------------------------------------------------
    def measure(self) -> tuple[float, float]:
        """Encoder readings (axial m, rotation rad): quantised, noisy."""
        q = self._qpos
        return (
            self.axial_encoder.read(q[self._q_x].item()),
            self.rotation_encoder.read(q[self._q_th].item()),
        )
