"""World poses and shapes of the slave device, for a 3D view (Rerun's ``world/**``).

Nothing here draws: it turns a MuJoCo model/data pair into plain numbers that a viewer layer
(:mod:`net.telemetry`) can log. Bodies are found by name, never by index:

========================  ==============  =================================================
entity (under ``world/``)  MJCF body       what it is
========================  ==============  =================================================
``carriage``              ``carriage``    the axial carriage (slides along x)
``catheter``              ``roller``      the roller and catheter shaft (rotates about x)
``tip``                   ``tip``         the lumped catheter tip (``backlash`` variant only)
========================  ==============  =================================================

Poses are world poses (``data.xpos``, ``data.xquat``), so every entity is a direct child of
``world`` even though the roller is a child body of the carriage in the MJCF. Quaternions are
returned **x, y, z, w** (Rerun's order; MuJoCo stores w, x, y, z).

Example:
    >>> from sim import Plant, PlantParams
    >>> plant = Plant(PlantParams.for_variant("backlash"))
    >>> reader = PoseReader(plant.model)
    >>> sorted(reader.entities)
    ['carriage', 'catheter', 'tip']
    >>> reader.poses(plant.data)["tip"]
    ((0.2, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    >>> [s["entity"] for s in geom_shapes(plant.model)]
    ['rail', 'carriage/geom0', 'catheter/geom0', 'tip/geom0']
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

#: Entity name (under ``world/``) -> MJCF body name.
BODY_ENTITIES: dict[str, str] = {"carriage": "carriage", "catheter": "roller", "tip": "tip"}

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

_KINDS = {
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
}


def _xyzw(wxyz: Any) -> Quat:
    return (float(wxyz[1]), float(wxyz[2]), float(wxyz[3]), float(wxyz[0]))


class PoseReader:
    """Looks the device's bodies up once; ``poses(data)`` then reads their world poses.

    Bodies absent from the model (the tip on the rigid plant) are left out.
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        self.entities: dict[str, int] = {}
        for entity, body in BODY_ENTITIES.items():
            bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
            if bid >= 0:
                self.entities[entity] = int(bid)

    def poses(self, data: mujoco.MjData) -> dict[str, tuple[Vec3, Quat]]:
        """``{entity: ((x, y, z) m, (qx, qy, qz, qw))}`` of every known body, world frame."""
        xpos, xquat = data.xpos, data.xquat
        out = {}
        for entity, bid in self.entities.items():
            p = xpos[bid]
            out[entity] = ((float(p[0]), float(p[1]), float(p[2])), _xyzw(xquat[bid]))
        return out


def body_poses(model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, tuple[Vec3, Quat]]:
    """One-shot :meth:`PoseReader.poses` (looks the bodies up each call; use a reader in loops).

    Example:
        >>> from sim import Plant, PlantParams
        >>> plant = Plant(PlantParams.for_variant("rigid"))
        >>> body_poses(plant.model, plant.data)["carriage"]
        ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    """
    return PoseReader(model).poses(data)


def geom_shapes(model: mujoco.MjModel) -> list[dict[str, Any]]:
    """The device's box / capsule / cylinder / sphere geoms as plain dicts, for a static log.

    Each dict has ``entity`` (relative to ``world/``: ``rail`` for a world geom named rail,
    ``<body entity>/geom<k>`` for a body's k-th geom, drawn in that body's frame), ``kind``,
    ``pos`` (m, in the parent frame), ``quat_xyzw``, ``rgba`` (0..1) and the kind's sizes:
    ``half_size`` (box), ``radius`` and ``half_length`` (capsule, cylinder: along local z,
    centred on ``pos``), ``radius`` (sphere). Other geom types are skipped. A capsule also has
    ``start``, the centre of its -z end cap (m, parent frame): MuJoCo centres a capsule on its
    position, a viewer's capsule starts at one end and runs ``2 * half_length`` along +z (the
    generic shapes :meth:`net.telemetry.Telemetry.log_shapes` draws).

    Example:
        >>> from sim import Plant, PlantParams
        >>> rail = geom_shapes(Plant(PlantParams.for_variant("rigid")).model)[0]
        >>> rail["kind"], rail["half_size"], rail["pos"]
        ('box', (0.2, 0.01, 0.005), (0.0, 0.0, -0.02))
    """
    body_entity = {}
    for entity, body in BODY_ENTITIES.items():
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
        if bid >= 0:
            body_entity[int(bid)] = entity
    counts: dict[int, int] = {}
    shapes = []
    for g in range(model.ngeom):
        kind = _KINDS.get(int(model.geom_type[g]))
        bid = int(model.geom_bodyid[g])
        if kind is None or (bid != 0 and bid not in body_entity):
            continue
        if bid == 0:
            entity = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"
        else:
            k = counts.get(bid, 0)
            counts[bid] = k + 1
            entity = f"{body_entity[bid]}/geom{k}"
        size = model.geom_size[g]
        shape: dict[str, Any] = {
            "entity": entity,
            "kind": kind,
            "pos": tuple(float(v) for v in model.geom_pos[g]),
            "quat_xyzw": _xyzw(model.geom_quat[g]),
            "rgba": tuple(float(v) for v in model.geom_rgba[g]),
        }
        if kind == "box":
            shape["half_size"] = (float(size[0]), float(size[1]), float(size[2]))
        elif kind == "sphere":
            shape["radius"] = float(size[0])
        else:
            shape["radius"] = float(size[0])
            shape["half_length"] = float(size[1])
        if kind == "capsule":
            half_axis = np.zeros(3)
            mujoco.mju_rotVecQuat(half_axis, np.array([0.0, 0.0, size[1]]), model.geom_quat[g])
            start = model.geom_pos[g] - half_axis
            shape["start"] = (float(start[0]), float(start[1]), float(start[2]))
        shapes.append(shape)
    return shapes


__all__ = ["BODY_ENTITIES", "PoseReader", "body_poses", "geom_shapes"]
