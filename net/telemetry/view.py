"""What the viewer shows: the default layout (:func:`blueprint`, :func:`send_blueprint`) and the
rerun archetype of each generic static shape :meth:`Telemetry.log_shapes` draws
(:func:`shape_archetype`).

A shape is a plain mapping, whatever produced it (``sim.viz.geom_shapes`` turns a MuJoCo model
into such mappings): ``kind`` and ``rgba`` (0..1), an orientation ``quat_xyzw`` and sizes in
metres, in the frame of the entity it is logged under:

* ``box``: ``pos`` its centre, ``half_size`` (x, y, z);
* ``cylinder``: ``pos`` its centre, ``radius``, ``half_length`` along its local z;
* ``capsule``: ``start`` the centre of its first end cap, from which its axis runs
  ``2 * half_length`` along its local +z; ``radius``;
* ``sphere``: ``pos`` its centre, ``radius``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from net.telemetry.entities import (
    EVENTS,
    MASTER_SETPOINT,
    SLAVE_CONTROL,
    SLAVE_DEADLINE_MISSES,
    SLAVE_ERROR,
    SLAVE_SETPOINT_RECEIVED,
    TIMELINE,
    WORLD,
)

if TYPE_CHECKING:  # rerun is imported lazily: `import net` must stay cheap
    import rerun as rr
    import rerun.blueprint as rrb

    from net.telemetry.stream import Telemetry


def blueprint(*, collapse_panels: bool = False) -> rrb.Blueprint:
    """The default layout: time series on the left, the 3D device on the right.

    Panels: axial position (master/setpoint, slave/setpoint_received, slave/actual/**), error,
    control force, gains, tuner, link; a 3D view of ``world/**``; the event log. The time panel
    follows the newest ``sim_time``. ``collapse_panels`` hides the side panels (screenshots).

    Example:
        >>> type(blueprint()).__name__
        'Blueprint'
    """
    import rerun.blueprint as rrb

    series = rrb.Vertical(
        rrb.TimeSeriesView(name="Axial position (mm)", origin="/",
                           contents=[MASTER_SETPOINT, SLAVE_SETPOINT_RECEIVED, "slave/actual/**"]),
        rrb.TimeSeriesView(name="Error (mm)", origin="/", contents=[SLAVE_ERROR]),
        rrb.TimeSeriesView(name="Control (N)", origin="/", contents=[SLAVE_CONTROL]),
        rrb.TimeSeriesView(name="Gains", origin="/", contents=["gains/**"]),
        rrb.TimeSeriesView(name="Tuner", origin="/", contents=["tuner/**"]),
        rrb.TimeSeriesView(name="Link", origin="/",
                           contents=["link/**", SLAVE_DEADLINE_MISSES]),
        row_shares=[3, 2, 1, 2, 1, 1],
    )
    right = rrb.Vertical(
        rrb.Spatial3DView(name="Device", origin=WORLD),
        rrb.TextLogView(name="Events", origin=EVENTS),
        row_shares=[3, 1],
    )
    return rrb.Blueprint(rrb.Horizontal(series, right, column_shares=[3, 2]),
                         rrb.TimePanel(timeline=TIMELINE, play_state="following",
                                       state="collapsed" if collapse_panels else None),
                         collapse_panels=collapse_panels)


def send_blueprint(target: rr.RecordingStream | Telemetry, *, collapse_panels: bool = False) -> None:
    """Make :func:`blueprint` the active and default layout of ``target``'s recording."""
    from net.telemetry.stream import Telemetry  # here: stream imports this module

    rec = target.recording if isinstance(target, Telemetry) else target
    if rec is not None:
        rec.send_blueprint(blueprint(collapse_panels=collapse_panels), make_active=True,
                           make_default=True)


def shape_archetype(rr: Any, s: Mapping[str, Any]) -> Any:
    """The rerun archetype of one generic shape (see the module docstring), or ``None`` for a
    kind not drawn."""
    kind = s.get("kind")
    pos = [tuple(s.get("pos", (0.0, 0.0, 0.0)))]
    quat = tuple(s.get("quat_xyzw", (0.0, 0.0, 0.0, 1.0)))
    color = [tuple(s.get("rgba", (0.7, 0.7, 0.7, 1.0)))]
    if kind == "box":
        return rr.Boxes3D(half_sizes=[tuple(s["half_size"])], centers=pos, quaternions=[quat],
                          colors=color, fill_mode="solid")
    if kind == "cylinder":
        return rr.Cylinders3D(lengths=[2.0 * s["half_length"]], radii=[s["radius"]], centers=pos,
                              quaternions=[quat], colors=color, fill_mode="solid")
    if kind == "capsule":
        return rr.Capsules3D(lengths=[2.0 * s["half_length"]], radii=[s["radius"]],
                             translations=[tuple(s["start"])], quaternions=[quat], colors=color,
                             fill_mode="solid")
    if kind == "sphere":
        return rr.Ellipsoids3D(half_sizes=[(s["radius"],) * 3], centers=pos, colors=color,
                               fill_mode="solid")
    return None
