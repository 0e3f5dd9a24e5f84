"""Telemetry to Rerun: every process streams into ONE recording (same application and recording id).

The contract:

* One :class:`Telemetry` per process, built from a :class:`TelemetryConfig`, with its own
  ``rr.RecordingStream`` (never the global one) and a file sink (``.rrd``), a gRPC viewer, both,
  or none. Without a sink it is *disabled*: rerun is not even imported and every method is a
  cheap no-op.
* :meth:`Telemetry.scalar` and :meth:`Telemetry.transform` only buffer; call
  :meth:`Telemetry.maybe_flush` every tick (it sends ``flush_hz`` times a second, spread over
  ticks, or hands the buffers to a sender thread with ``background=True``).
* ``t_sim`` is seconds on the shared ``sim_time`` timeline (:data:`TIMELINE`), stored as integer
  nanoseconds (exact to 1 ns on read-back). The processes of one recording use one time base.
* :meth:`Telemetry.close` (idempotent, also at exit) flushes and writes the ``.rrd`` footer; call
  it from ``finally``. Exactly one process of a run sends the :func:`blueprint`.
* Not thread-safe: one owner thread logs, flushes and closes (the node loop).

The modules, one job each: :mod:`~net.telemetry.entities` (the entity tree),
:mod:`~net.telemetry.config` (config, recording ids, per-process files, viewer URLs),
:mod:`~net.telemetry.stream` (:class:`Telemetry`), :mod:`~net.telemetry.arrow` (Arrow
conversion), :mod:`~net.telemetry.view` (the blueprint and the archetypes of static shapes),
:mod:`~net.telemetry.files` (CLI, verify, merge) and :mod:`~net.telemetry.readback` (reading a
recording back). Why it is built this way (costs measured, send modes, what a killed process
leaves) is in ``docs/TELEMETRY.md``.

Example:
    >>> import tempfile, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "run.rrd"
    >>> cfg = TelemetryConfig(recording_id="doc-run", record_path=str(path))
    >>> with Telemetry(cfg, role="slave") as tel:
    ...     for k in range(100):
    ...         tel.scalar(SLAVE_ERROR, k * 1e-3, 0.5 * k)
    ...         _ = tel.maybe_flush(k * 1e-3)
    >>> t, v = read_scalars(path)[SLAVE_ERROR]
    >>> len(t), float(t[-1]), float(v[-1])
    (100, 0.099, 49.5)
    >>> Telemetry(TelemetryConfig(), role="slave").enabled   # no sink: disabled, no-op
    False
"""

from net.telemetry.config import (
    TelemetryConfig,
    TelemetryError,
    check_viewer_url,
    new_recording_id,
    role_path,
)
from net.telemetry.entities import (
    EVENTS,
    GAINS_KD,
    GAINS_KI,
    GAINS_KP,
    LINK_LATENCY_MS,
    LINK_LOSS,
    LINK_STALE_DROPS,
    MASTER_SETPOINT,
    SCALAR_ENTITIES,
    SLAVE_ACTUAL_CARRIAGE,
    SLAVE_ACTUAL_TIP,
    SLAVE_CONTROL,
    SLAVE_DEADLINE_MISSES,
    SLAVE_ERROR,
    SLAVE_SETPOINT_RECEIVED,
    TIMELINE,
    TRANSFORM_ENTITIES,
    TUNER_EPSILON,
    TUNER_LOSS,
    TUNER_REWARD,
    WORLD,
    WORLD_CARRIAGE,
    WORLD_CATHETER,
    WORLD_TIP,
)
from net.telemetry.files import merge_recordings, rerun_cli, verify_recording
from net.telemetry.readback import (
    read_entity_paths,
    read_recording_ids,
    read_scalars,
    read_texts,
    read_transforms,
)
from net.telemetry.stream import Telemetry
from net.telemetry.view import blueprint, send_blueprint

__all__ = [
    "EVENTS",
    "GAINS_KD",
    "GAINS_KI",
    "GAINS_KP",
    "LINK_LATENCY_MS",
    "LINK_LOSS",
    "LINK_STALE_DROPS",
    "MASTER_SETPOINT",
    "SCALAR_ENTITIES",
    "SLAVE_ACTUAL_CARRIAGE",
    "SLAVE_ACTUAL_TIP",
    "SLAVE_CONTROL",
    "SLAVE_DEADLINE_MISSES",
    "SLAVE_ERROR",
    "SLAVE_SETPOINT_RECEIVED",
    "TIMELINE",
    "TRANSFORM_ENTITIES",
    "TUNER_EPSILON",
    "TUNER_LOSS",
    "TUNER_REWARD",
    "WORLD",
    "WORLD_CARRIAGE",
    "WORLD_CATHETER",
    "WORLD_TIP",
    "Telemetry",
    "TelemetryConfig",
    "TelemetryError",
    "blueprint",
    "check_viewer_url",
    "merge_recordings",
    "new_recording_id",
    "read_entity_paths",
    "read_recording_ids",
    "read_scalars",
    "read_texts",
    "read_transforms",
    "rerun_cli",
    "role_path",
    "send_blueprint",
    "verify_recording",
]
