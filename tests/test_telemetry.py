"""Telemetry to Rerun (net.telemetry, sim.viz): buffered round trip, one recording across
processes, clean ends (normal / SIGINT / SIGTERM / atexit) that pass ``rerun rrd verify``, what a
SIGKILL leaves, bad configs, the disabled no-op, and the per-tick overhead (printed, never
asserted). No viewer is ever spawned; the gRPC test talks to a ``rerun --save`` server bound to
127.0.0.1 (no window, no renderer)."""

from __future__ import annotations

import math
import multiprocessing as mp
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cathlab.viewer import start_group, stop_group
from net.telemetry import (
    GAINS_KP,
    MASTER_SETPOINT,
    SLAVE_ACTUAL_CARRIAGE,
    SLAVE_CONTROL,
    SLAVE_ERROR,
    SLAVE_SETPOINT_RECEIVED,
    WORLD_CARRIAGE,
    Telemetry,
    TelemetryConfig,
    TelemetryError,
    blueprint,
    merge_recordings,
    read_entity_paths,
    read_recording_ids,
    read_scalars,
    read_texts,
    read_transforms,
    rerun_cli,
    role_path,
    verify_recording,
)

TIMEOUT_S = 30.0


def _ns(t: np.ndarray) -> np.ndarray:
    return np.rint(np.asarray(t) * 1e9).astype(np.int64)


# -- round trip ----------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["batch", "columns", "background"])
def test_buffered_round_trip_is_exact(tmp_path: Path, mode: str) -> None:
    path = tmp_path / "run.rrd"
    rng = np.random.default_rng(0)
    n = 1234
    t = np.arange(n) * 1e-3 + 0.1 + 0.2          # times that are not "round" in binary
    sp = rng.normal(0.1, 0.05, n)
    x = sp + rng.normal(0.0, 1e-3, n)
    cfg = TelemetryConfig(recording_id="rt", record_path=str(path),
                          send_mode="columns" if mode == "columns" else "batch",
                          background=mode == "background")
    tel = Telemetry(cfg, role="slave")
    sends = 0
    for k in range(n):
        tel.scalar(SLAVE_SETPOINT_RECEIVED, t[k], sp[k])
        tel.scalar(SLAVE_ACTUAL_CARRIAGE, t[k], x[k])
        tel.scalar(SLAVE_ERROR, t[k], sp[k] - x[k])
        if k % 10 == 0:                           # another rate: its own send group
            tel.scalar(GAINS_KP, t[k], 1.2 + k)
        if k % 33 == 0:
            tel.transform(WORLD_CARRIAGE, t[k], (x[k], 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
        sends += tel.maybe_flush(t[k])
    tel.text("events/slave", 0.5, "gains changed", level="WARN")
    tel.close()
    assert (sends == 0) if mode == "background" else (sends > 0), "who sends: owner or thread"
    assert tel.stats["errors"] == 0
    assert tel.stats["samples"] == 3 * n + len(range(0, n, 10)) + len(range(0, n, 33))

    verify_recording(path)
    assert read_recording_ids(path) == ["rt"]
    got = read_scalars(path)
    assert set(got) == {SLAVE_SETPOINT_RECEIVED, SLAVE_ACTUAL_CARRIAGE, SLAVE_ERROR, GAINS_KP}
    for entity, values in ((SLAVE_SETPOINT_RECEIVED, sp), (SLAVE_ACTUAL_CARRIAGE, x)):
        ts, vs = got[entity]
        assert len(ts) == n
        assert np.array_equal(_ns(ts), _ns(t)), "times must survive to the nanosecond"
        assert np.array_equal(vs, values), "float64 values must survive bit for bit"
    _, e = got[SLAVE_ERROR]
    assert np.array_equal(got[SLAVE_SETPOINT_RECEIVED][1] - got[SLAVE_ACTUAL_CARRIAGE][1], e)
    tk, vk = got[GAINS_KP]
    assert np.array_equal(vk, 1.2 + np.arange(0, n, 10))
    assert np.array_equal(_ns(tk), _ns(t[::10]))
    tt, pos, quat = read_transforms(path)[WORLD_CARRIAGE]
    assert len(tt) == len(range(0, n, 33))
    np.testing.assert_allclose(pos[:, 0], x[::33], rtol=1e-6)   # float32 in rerun
    np.testing.assert_array_equal(quat, np.tile([0.0, 0.0, 0.0, 1.0], (len(tt), 1)))
    assert read_texts(path) == {"events/slave": [(0.5, "gains changed")]}


def test_maybe_flush_spreads_the_sends_and_groups_series_of_equal_times(tmp_path: Path) -> None:
    cfg = TelemetryConfig(recording_id="spread", record_path=str(tmp_path / "s.rrd"),
                          flush_hz=25.0, max_sends_per_call=1, max_batch_series=4)
    paths = [f"slave/s{i}" for i in range(10)]    # 10 series sharing times: 3 batches of <= 4
    per_call = []
    with Telemetry(cfg, role="slave") as tel:
        for k in range(1000):
            for p in paths:
                tel.scalar(p, k * 1e-3, float(k))
            per_call.append(tel.maybe_flush(k * 1e-3))
        assert max(per_call) == 1, "one maybe_flush call must make at most max_sends_per_call sends"
        flushes = tel.stats["flushes"]
        assert flushes == 24                      # 25 Hz over 1 s, the first at t = 40 ms
        assert sum(per_call) == 3 * flushes
    got = read_scalars(tmp_path / "s.rrd")
    assert {p: len(got[p][0]) for p in paths} == dict.fromkeys(paths, 1000)


def test_a_deadline_defers_sends_but_never_for_longer_than_a_flush_period(tmp_path: Path) -> None:
    clock = [0.0]
    cfg = TelemetryConfig(record_path=str(tmp_path / "d.rrd"), flush_hz=10.0)
    with Telemetry(cfg, role="slave", clock=lambda: clock[0]) as tel:
        sent_at = []
        for k in range(1000):                       # 1 kHz, 1 s
            now = k * 1e-3
            tel.scalar(SLAVE_ERROR, now, float(k))
            # 0.1 ms left in the tick, except on every 25th tick (10 ms: room for any send).
            clock[0] = now - 9e-3 if k % 25 == 0 else now + 0.9e-3
            if tel.maybe_flush(now, deadline=now + 1e-3):
                sent_at.append(k)
        assert tel.stats["deferred"] > 0
        assert all(k % 25 == 0 for k in sent_at), "sends start only where the tick has room"
        clock[0] = 0.0
    assert len(read_scalars(tmp_path / "d.rrd")[SLAVE_ERROR][0]) == 1000
    # No room at all: each flush is forced once it has been pending for a whole period.
    clock2 = [0.0]
    with Telemetry(TelemetryConfig(record_path=str(tmp_path / "e.rrd"), flush_hz=10.0),
                   role="slave", clock=lambda: clock2[0]) as tel:
        for k in range(1000):
            now = k * 1e-3
            tel.scalar(SLAVE_ERROR, now, float(k))
            clock2[0] = now + 1e-3                  # already at the deadline
            tel.maybe_flush(now, deadline=now + 1e-3)
        assert tel.stats["sends"] >= tel.stats["flushes"] - 1
    assert len(read_scalars(tmp_path / "e.rrd")[SLAVE_ERROR][0]) == 1000


def test_close_is_idempotent_and_later_calls_are_no_ops(tmp_path: Path) -> None:
    path = tmp_path / "c.rrd"
    tel = Telemetry(TelemetryConfig(record_path=str(path)), role="slave")
    tel.scalar(SLAVE_ERROR, 0.0, 1.0)
    tel.close()
    tel.close()
    tel.scalar(SLAVE_ERROR, 1.0, 2.0)
    assert tel.maybe_flush(5.0) == 0 and tel.flush() == 0 and not tel.enabled
    verify_recording(path)
    assert len(read_scalars(path)[SLAVE_ERROR][0]) == 1


# -- disabled ------------------------------------------------------------------------------
def test_disabled_telemetry_is_a_no_op_and_never_imports_rerun() -> None:
    code = (
        "import sys\n"
        "from net.telemetry import Telemetry, TelemetryConfig\n"
        "tel = Telemetry(TelemetryConfig(), role='slave', send_blueprint=True)\n"
        "for k in range(1000):\n"
        "    tel.scalar('slave/error', k * 1e-3, 0.0)\n"
        "    tel.transform('world/carriage', k * 1e-3, (0, 0, 0), (0, 0, 0, 1))\n"
        "    tel.maybe_flush(k * 1e-3)\n"
        "tel.text('events/slave', 0.0, 'x'); tel.log_shapes([{'kind': 'box'}]); tel.close()\n"
        "assert not tel.enabled and tel.recording is None and tel.stats['samples'] == 0\n"
        "print('rerun' in sys.modules, 'pyarrow' in sys.modules)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=TIMEOUT_S)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["False", "False"], "disabled telemetry must not load rerun"


# -- bad configs ---------------------------------------------------------------------------
@pytest.mark.parametrize(("kwargs", "match"), [
    ({"flush_hz": -1.0}, r"flush_hz = -1.0: expected a finite rate in \(0, 1000\] Hz"),
    ({"flush_hz": 0.0}, "flush_hz = 0.0"),
    ({"flush_hz": math.nan}, "flush_hz = nan"),
    ({"max_sends_per_call": -1}, "max_sends_per_call = -1"),
    ({"max_batch_series": 0}, "max_batch_series = 0"),
    ({"send_mode": "fast"}, "send_mode = 'fast'"),
    ({"application_id": ""}, "application_id = ''"),
    ({"recording_id": ""}, "recording_id = ''"),
    ({"record_path": "out.txt"}, r"record_path = 'out.txt': expected a file path ending in .rrd"),
    ({"viewer_url": "http://127.0.0.1:9876/proxy"}, "viewer_url = 'http://127.0.0.1:9876/proxy'"),
    ({"viewer_url": "rerun+http://127.0.0.1:9876"}, "expected rerun://, rerun"),
    ({"viewer_url": "rerun+http://127.0.0.1:9876/other"}, "viewer_url"),
    ({"viewer_url": "localhost:9876"}, "viewer_url = 'localhost:9876'"),
])
def test_bad_config_values_raise_naming_the_value(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        TelemetryConfig(**kwargs)


def test_bad_role_raises() -> None:
    with pytest.raises(ValueError, match="role = ''"):
        Telemetry(TelemetryConfig(), role="")


def test_record_path_in_a_missing_directory_is_created(tmp_path: Path) -> None:
    path = tmp_path / "a" / "b" / "run.rrd"
    with Telemetry(TelemetryConfig(record_path=str(path)), role="slave") as tel:
        tel.scalar(SLAVE_ERROR, 0.0, 0.0)
    verify_recording(path)


def test_record_path_that_cannot_be_created_names_the_path(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    bad = blocker / "run.rrd"
    with pytest.raises(TelemetryError, match=str(bad)):
        Telemetry(TelemetryConfig(record_path=str(bad)), role="slave")
    (tmp_path / "dir.rrd").mkdir()
    with pytest.raises(TelemetryError, match="is a directory"):
        Telemetry(TelemetryConfig(record_path=str(tmp_path / "dir.rrd")), role="slave")


def test_role_paths() -> None:
    assert role_path("out/run.rrd", "slave") == Path("out/run.slave.rrd")
    assert TelemetryConfig(record_path="run.rrd").for_role("master").record_path == "run.master.rrd"
    assert TelemetryConfig().for_role("master").record_path is None


# -- one recording across processes --------------------------------------------------------
def _log_role(role: str, record_path: str, recording_id: str, n: int) -> None:
    """Child (spawned): logs its own entities into its own file of the shared recording."""
    cfg = TelemetryConfig(recording_id=recording_id, record_path=record_path).for_role(role)
    entity = MASTER_SETPOINT if role == "master" else SLAVE_ACTUAL_CARRIAGE
    with Telemetry(cfg, role=role, send_blueprint=(role == "slave")) as tel:
        for k in range(n):
            tel.scalar(entity, k * 1e-3, float(k))
            tel.maybe_flush(k * 1e-3)


def test_two_processes_one_recording_merged(tmp_path: Path) -> None:
    ctx = mp.get_context("spawn")
    base, rid = tmp_path / "run.rrd", "shared-recording"
    counts = {"slave": 700, "master": 300}
    procs = [ctx.Process(target=_log_role, args=(role, str(base), rid, n), name=role)
             for role, n in counts.items()]
    try:
        for p in procs:
            p.start()
        for p in procs:
            p.join(timeout=TIMEOUT_S)
    finally:
        for p in procs:
            if p.is_alive():
                p.kill()
                p.join(5)
    assert [p.exitcode for p in procs] == [0, 0]
    files = [role_path(base, role) for role in counts]
    for f in files:
        verify_recording(f)
        assert read_recording_ids(f) == [rid]

    for method in ("cli", "sdk"):
        out = merge_recordings(files, tmp_path / f"merged_{method}.rrd", method=method)
        verify_recording(out)
        assert read_recording_ids(out) == [rid], "one recording id after the merge"
        got = read_scalars(out)
        assert len(got[MASTER_SETPOINT][0]) == counts["master"]
        assert len(got[SLAVE_ACTUAL_CARRIAGE][0]) == counts["slave"]
    from rerun.chunk import RrdReader

    assert RrdReader(str(tmp_path / "merged_cli.rrd")).blueprints(), "the CLI merge keeps the blueprint"


def test_merge_refuses_different_recordings_unless_told(tmp_path: Path) -> None:
    files = []
    for i in range(2):
        f = tmp_path / f"r{i}.rrd"
        with Telemetry(TelemetryConfig(recording_id=f"id{i}", record_path=str(f)), f"p{i}") as tel:
            tel.scalar(f"p{i}/x", 0.0, 1.0)
        files.append(f)
    with pytest.raises(ValueError, match="different recordings"):
        merge_recordings(files, tmp_path / "m.rrd")
    out = merge_recordings(files, tmp_path / "m.rrd", recording_id="joined")
    verify_recording(out)
    assert read_recording_ids(out) == ["joined"]
    assert read_entity_paths(out) == {"p0/x", "p1/x"}
    with pytest.raises(ValueError, match="also an input"):
        merge_recordings(files, files[0])


# -- clean ends ----------------------------------------------------------------------------
CHILD = """
import sys, time
from cathlab.realtime import StopFlag
from net.telemetry import Telemetry, TelemetryConfig

path, mode = sys.argv[1], sys.argv[2]
stop = StopFlag()                       # SIGINT / SIGTERM -> flag, as the node processes do
tel = Telemetry(TelemetryConfig(recording_id="sig", record_path=path), role="slave")
n, t0 = 0, time.monotonic()
try:
    while not stop:
        t = time.monotonic() - t0
        tel.scalar("slave/error", t, float(n))
        tel.scalar("slave/control", t, -float(n))
        n += 1
        tel.maybe_flush(t)
        if n == 200:
            print("ready", flush=True)
        if mode == "exit" and n == 500:
            break
        time.sleep(0.0005)
finally:
    print(n, flush=True)
    if mode != "exit":                  # "exit": leave the file to the atexit fallback
        tel.close()
"""


def _start_child(tmp_path: Path, path: Path, mode: str) -> subprocess.Popen[str]:
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    proc = subprocess.Popen([sys.executable, str(script), str(path), mode],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline().strip()
    assert line == "ready", f"child did not start: {line!r} {proc.stderr.read() if proc.stderr else ''}"
    return proc


@pytest.mark.parametrize("how", ["exit", "SIGINT", "SIGTERM"])
def test_recording_of_an_ended_child_passes_rrd_verify(tmp_path: Path, how: str) -> None:
    path = tmp_path / f"{how}.rrd"
    proc = _start_child(tmp_path, path, how)
    if how != "exit":
        time.sleep(0.3)
        proc.send_signal(getattr(signal, how))
    out, err = proc.communicate(timeout=TIMEOUT_S)
    assert proc.returncode == 0, err
    n = int(out.split()[-1])
    verify_recording(path)                                # footer present
    got = read_scalars(path)
    assert len(got["slave/error"][0]) == n, "every buffered sample is flushed at close"
    assert np.array_equal(got["slave/control"][1], -got["slave/error"][1])


def test_sigkill_leaves_a_readable_file_without_footer(tmp_path: Path) -> None:
    """SIGKILL: no handler, no ``finally``, no atexit -> the file has no footer (``rrd verify``
    fails), but what the batcher had written is readable, and merging repairs the file."""
    path = tmp_path / "killed.rrd"
    proc = _start_child(tmp_path, path, "SIGKILL")
    time.sleep(0.6)
    proc.kill()
    proc.communicate(timeout=TIMEOUT_S)
    assert proc.returncode == -signal.SIGKILL
    with pytest.raises(TelemetryError, match="verify"):
        verify_recording(path)
    verify_recording(path, check_footers=False)
    n = len(read_scalars(path)["slave/error"][0])
    assert n > 0, "the chunks written before the kill are readable"
    repaired = merge_recordings([path], tmp_path / "repaired.rrd")
    verify_recording(repaired)
    assert len(read_scalars(repaired)["slave/error"][0]) == n


# -- gRPC viewer sink ----------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_viewer_url_streams_to_a_grpc_server_and_file_at_once(tmp_path: Path) -> None:
    port = _free_port()
    served = tmp_path / "served.rrd"
    # `rerun --save`: a gRPC server that writes what it receives; no viewer, bound to loopback.
    server = start_group([rerun_cli(), "--save", str(served), "--bind", "127.0.0.1",
                          "--port", str(port)], stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.05)
        cfg = TelemetryConfig(recording_id="grpc", record_path=str(tmp_path / "local.rrd"),
                              viewer_url=f"rerun+http://127.0.0.1:{port}/proxy")
        with Telemetry(cfg, role="slave") as tel:
            assert tel.viewer_connected
            for k in range(250):
                tel.scalar(SLAVE_ERROR, k * 1e-3, float(k))
    finally:
        time.sleep(0.3)
        server.send_signal(signal.SIGINT)  # `--save` writes its footer on SIGINT
        try:
            server.wait(timeout=10)
        finally:
            stop_group(server)
    verify_recording(tmp_path / "local.rrd")
    for f in (served, tmp_path / "local.rrd"):
        assert read_recording_ids(f) == ["grpc"]
        assert len(read_scalars(f)[SLAVE_ERROR][0]) == 250


def test_an_unreachable_viewer_is_skipped_with_a_warning(tmp_path: Path,
                                                         caplog: pytest.LogCaptureFixture) -> None:
    url = f"rerun+http://127.0.0.1:{_free_port()}/proxy"     # nothing listens there
    t0 = time.monotonic()
    with caplog.at_level("WARNING", logger="cathlab.telemetry"):
        with Telemetry(TelemetryConfig(record_path=str(tmp_path / "f.rrd"), viewer_url=url),
                       role="slave") as tel:
            tel.scalar(SLAVE_ERROR, 0.0, 1.0)
            assert tel.enabled and not tel.viewer_connected
        alone = Telemetry(TelemetryConfig(viewer_url=url), role="slave")
    assert not alone.enabled, "a viewer-only telemetry without viewer is disabled"
    assert time.monotonic() - t0 < 4.0, "rerun's ~5 s connection wait must be avoided"
    assert "no viewer listening" in caplog.text and url in caplog.text
    verify_recording(tmp_path / "f.rrd")


# -- blueprint and 3D ----------------------------------------------------------------------
def test_blueprint_and_device_geometry(tmp_path: Path) -> None:
    from sim import Plant, PlantParams
    from sim.viz import PoseReader, geom_shapes

    assert type(blueprint(collapse_panels=True)).__name__ == "Blueprint"
    plant = Plant(PlantParams.for_variant("backlash"))
    reader = PoseReader(plant.model)
    path = tmp_path / "3d.rrd"
    with Telemetry(TelemetryConfig(record_path=str(path)), "slave", send_blueprint=True) as tel:
        assert tel.log_shapes(geom_shapes(plant.model)) == 4
        for _ in range(60):
            plant.apply(1.0, 0.01)
            plant.step()
            for entity, (pos, quat) in reader.poses(plant.data).items():
                tel.transform(f"world/{entity}", plant.time, pos, quat)
    from rerun.chunk import RrdReader

    assert RrdReader(str(path)).blueprints()
    paths = read_entity_paths(path, static=True)
    assert {"world/rail", "world/carriage/geom0", "world/catheter/geom0", "world/tip/geom0"} <= paths
    poses = read_transforms(path)
    assert set(poses) == {"world/carriage", "world/catheter", "world/tip"}
    t, pos, quat = poses["world/tip"]
    assert len(t) == 60
    np.testing.assert_allclose(pos[-1], plant.data.xpos[reader.entities["tip"]], atol=1e-6)
    _, _, q = poses["world/catheter"]
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
    assert abs(q[-1, 0]) > 0, "the roller turned about x"


def test_a_mujoco_capsule_is_drawn_between_the_ends_mujoco_gives_it(tmp_path: Path) -> None:
    """MuJoCo centres a capsule on its pos; the recorded capsule must span the same segment."""
    import mujoco
    from rerun.chunk import RrdReader
    from scipy.spatial.transform import Rotation

    from sim import Plant, PlantParams
    from sim.viz import geom_shapes

    model = Plant(PlantParams.for_variant("backlash")).model
    g = next(i for i in range(model.ngeom) if model.geom_type[i] == mujoco.mjtGeom.mjGEOM_CAPSULE)
    axis = np.zeros(9)
    mujoco.mju_quat2Mat(axis, model.geom_quat[g])
    half = model.geom_size[g][1] * axis.reshape(3, 3)[:, 2]
    expected = sorted([tuple(model.geom_pos[g] - half), tuple(model.geom_pos[g] + half)])
    path = tmp_path / "capsule.rrd"
    with Telemetry(TelemetryConfig(record_path=str(path)), "slave") as tel:
        assert tel.log_shapes(geom_shapes(model)) == 4
    reader = RrdReader(str(path))
    chunks = [c for c in reader.stream(store=reader.recordings()[0])
              if c.is_static and c.entity_path == "/world/tip/geom0"]
    rb = chunks[0].to_record_batch()
    start = np.array(rb.column("Capsules3D:translations").to_pylist()[0][0])
    quat = rb.column("Capsules3D:quaternions").to_pylist()[0][0]
    length = rb.column("Capsules3D:lengths").to_pylist()[0][0]
    end = start + Rotation.from_quat(quat).apply([0.0, 0.0, length])
    drawn = sorted([tuple(start), tuple(end)])
    np.testing.assert_allclose(drawn, expected, atol=1e-6)
    assert np.linalg.norm(np.subtract(*expected)) > 0.01, "a capsule of real length"


# -- overhead (printed, never asserted) ----------------------------------------------------
def test_overhead_per_tick_is_printed(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    n, dt = 20000, 1e-3
    paths = [MASTER_SETPOINT, SLAVE_SETPOINT_RECEIVED, SLAVE_ACTUAL_CARRIAGE, SLAVE_ERROR,
             SLAVE_CONTROL, GAINS_KP]

    def bare() -> float:
        t0 = time.perf_counter()
        for k in range(n):
            t = k * dt
            x = 0.1 * (1.0 - math.exp(-t))
            _ = (0.1, 0.1, x, 0.1 - x, 1.2 * (0.1 - x), 1.2)
        return (time.perf_counter() - t0) / n

    def logged(tel: Telemetry) -> float:
        sc, mf = tel.scalar, tel.maybe_flush
        p0, p1, p2, p3, p4, p5 = paths
        t0 = time.perf_counter()
        for k in range(n):
            t = k * dt
            x = 0.1 * (1.0 - math.exp(-t))
            sc(p0, t, 0.1)
            sc(p1, t, 0.1)
            sc(p2, t, x)
            sc(p3, t, 0.1 - x)
            sc(p4, t, 1.2 * (0.1 - x))
            sc(p5, t, 1.2)
            mf(t)
        return (time.perf_counter() - t0) / n

    base = bare()
    off = logged(Telemetry(TelemetryConfig(), "slave"))
    lines = []
    for label, background in (("inline", False), ("background", True)):
        path = tmp_path / f"bench_{label}.rrd"
        tel = Telemetry(TelemetryConfig(record_path=str(path), background=background), "slave")
        on = logged(tel)
        tel.close()
        st = dict(tel.stats)
        flush_ms = st["send_s_total"] / max(st["flushes"], 1) * 1e3
        lines.append(f"{label}: {on * 1e6:.2f} us/tick on the owner thread "
                     f"(+{(on - base) * 1e6:.2f} us, x{on / base:.0f}); {st['flushes']:.0f} "
                     f"flushes of {flush_ms:.2f} ms, longest send {st['send_s_max'] * 1e3:.2f} ms")
        assert len(read_scalars(path)[SLAVE_ERROR][0]) == n
    with capsys.disabled():
        print(f"\n[telemetry overhead, 6 series at 1 kHz sim time, tight loop] bare "
              f"{base * 1e6:.2f} us/tick, disabled {off * 1e6:.2f} us/tick; " + "; ".join(lines))
