"""A picture of a Rerun recording: the viewer's own screenshot, or a matplotlib fallback.

``cathlab recording-plot [OUT_PNG] [--from FILE.rrd]`` records a short synthetic run (the slave's
control core on the backlash plant, the paper's Gaussian setpoints, a 100 ms master->slave
delay, one live gain change) with :class:`net.telemetry.Telemetry`, exactly as a node logs,
then renders it to ``OUT_PNG`` (default ``docs/img/rerun_demo.png``):

* :func:`screenshot_recording` runs the viewer headless (``rerun FILE --headless
  --screenshot-to PNG``, gRPC bound to 127.0.0.1). It needs a Vulkan driver; on Debian
  ``mesa-vulkan-drivers`` (lavapipe, CPU) is enough. Never call it from tests.
* :func:`plot_recording` draws setpoint / actual / error / gains from the recording's data
  with matplotlib: no GPU, used when the screenshot is not possible.

Example:
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> rrd = demo_recording(d / "demo.rrd", seconds=0.5)
    >>> plot_recording(rrd, d / "demo.png").is_file()
    True
"""

from __future__ import annotations

import logging
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cathlab.viewer import start_group, stop_group
from master.setpoints import make_source
from net.telemetry import (
    GAINS_KD,
    GAINS_KI,
    GAINS_KP,
    LINK_LATENCY_MS,
    MASTER_SETPOINT,
    SLAVE_ACTUAL_CARRIAGE,
    SLAVE_ACTUAL_TIP,
    SLAVE_CONTROL,
    SLAVE_ERROR,
    SLAVE_SETPOINT_RECEIVED,
    Telemetry,
    TelemetryConfig,
    read_scalars,
    rerun_cli,
)
from sim import PlantParams
from sim.viz import PoseReader, geom_shapes
from slave import Gains, SlaveCore

ROOT = Path(__file__).resolve().parents[1]
log = logging.getLogger("cathlab.experiments")


def demo_recording(path: str | os.PathLike[str], *, seconds: float = 4.0, delay_s: float = 0.1,
                   seed: int = 1, collapse_panels: bool = True) -> Path:
    """Record a short slave run to ``path`` (.rrd) with the full entity tree and blueprint
    (side panels collapsed by default: the recording is made to be pictured).

    Example:
        >>> import tempfile, pathlib
        >>> p = demo_recording(pathlib.Path(tempfile.mkdtemp()) / "d.rrd", seconds=0.2)
        >>> len(read_scalars(p)["slave/error"][0])
        200
    """
    core = SlaveCore.build(PlantParams.for_variant("backlash"), seed=seed)
    plant, pid = core.plant, core.pid_axial
    source = make_source({"kind": "gaussian", "count": 8, "hold_s": 0.5}, seed=seed)
    poses = PoseReader(plant.model)
    dt = plant.control_dt
    pose_every = max(1, round(1.0 / (30.0 * dt)))
    cfg = TelemetryConfig(recording_id=f"demo-{seed}", record_path=str(path))
    with Telemetry(cfg, role="slave") as tel:
        tel.send_blueprint(collapse_panels=collapse_panels)
        tel.log_shapes(geom_shapes(plant.model))
        for k in range(int(round(seconds / dt))):
            t = k * dt
            sp_master = source.value(t)[0]
            sp = source.value(max(0.0, t - delay_s))[0]
            core.set_setpoint(sp, 0.0)
            if k == int(0.5 * seconds / dt):
                core.set_gains("axial", Gains(0.8, 0.6, 0.05))
                tel.text("events/slave", t, "gains (0.8, 0.6, 0.05) from tuner")
            core.tick()
            x, tip = plant.carriage_position(), plant.tip_position()
            g = pid.gains
            tel.scalar(MASTER_SETPOINT, t, sp_master * 1e3)
            tel.scalar(SLAVE_SETPOINT_RECEIVED, t, sp * 1e3)
            tel.scalar(SLAVE_ACTUAL_CARRIAGE, t, x * 1e3)
            if tip is not None:
                tel.scalar(SLAVE_ACTUAL_TIP, t, tip * 1e3)
            tel.scalar(SLAVE_ERROR, t, (sp - x) * 1e3)
            tel.scalar(SLAVE_CONTROL, t, pid.output)
            tel.scalar(GAINS_KP, t, g.kp)
            tel.scalar(GAINS_KI, t, g.ki)
            tel.scalar(GAINS_KD, t, g.kd)
            tel.scalar(LINK_LATENCY_MS, t, delay_s * 1e3)
            if k % pose_every == 0:
                for entity, (pos, quat) in poses.poses(plant.data).items():
                    tel.transform(f"world/{entity}", t, pos, quat)
            tel.maybe_flush(t)
    return Path(path)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _run(args: list[str], timeout_s: float) -> None:
    r = subprocess.run(args, capture_output=True, text=True, timeout=timeout_s, check=False)
    if r.returncode != 0:
        tail = "\n".join((r.stdout + r.stderr).strip().splitlines()[-8:])
        raise RuntimeError(f"{' '.join(args[1:3])} failed (exit {r.returncode}):\n{tail}")


def _screenshot_when_loaded(rrd: Path, out: Path, window_size: str, timeout_s: float) -> None:
    """Headless viewer on 127.0.0.1 + ``rerun.experimental.ViewerClient``: wait until the
    viewer reports nothing left loading, then ask it for the screenshot."""
    from rerun.experimental import ViewerClient

    port = _free_port()
    # A process group of its own, stopped whole: nothing of the viewer outlives this call.
    viewer = start_group([rerun_cli(), str(rrd), "--headless", "--bind", "127.0.0.1",
                          "--port", str(port), "--window-size", window_size,
                          "--hide-welcome-screen"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + timeout_s
        client, last = None, None
        while time.monotonic() < deadline:
            if viewer.poll() is not None:
                err = viewer.stderr.read() if viewer.stderr else ""
                raise RuntimeError("the headless viewer exited (exit "
                                   f"{viewer.returncode}):\n" + "\n".join(err.splitlines()[-8:]))
            try:
                client = client or ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
                state = client.get_state()
                if state.recordings and not state.loading:
                    break
            except Exception as exc:  # not up yet
                last = exc
            time.sleep(0.25)
        else:
            raise RuntimeError(f"the viewer did not finish loading {rrd} in {timeout_s} s: {last}")
        time.sleep(8.0)  # lay out and draw what has arrived; the start-up notices fade
        client.save_screenshot(str(out))
        deadline = time.monotonic() + 10
        while not out.is_file() and time.monotonic() < deadline:
            time.sleep(0.1)
    finally:
        stop_group(viewer, grace_s=10)


def screenshot_recording(rrd: str | os.PathLike[str], png: str | os.PathLike[str], *,
                         window_size: str = "1600x1000", timeout_s: float = 120.0) -> Path:
    """The Rerun viewer's own picture of ``rrd``, headless (needs Vulkan, e.g. lavapipe).

    The recording is compacted first (``rerun rrd optimize``: a few large chunks load at
    once), shown by a headless viewer bound to 127.0.0.1, and captured once the viewer reports
    it has loaded everything. If that control API fails, ``rerun FILE --headless
    --screenshot-to`` is tried (it captures after a fixed few frames, so on a slow machine
    possibly before the data is drawn). Raises ``RuntimeError`` when neither works.
    """
    out = Path(png)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as d:
        compact = Path(d) / "compact.rrd"
        _run([rerun_cli(), "rrd", "optimize", str(rrd), "-o", str(compact)], timeout_s)
        try:
            _screenshot_when_loaded(compact, out, window_size, timeout_s)
        except Exception as exc:  # the control API is experimental: fall back to the flag
            log.warning("viewer-client screenshot failed (%s); trying --screenshot-to", exc)
            _run([rerun_cli(), str(compact), "--headless", "--screenshot-to", str(out),
                  "--window-size", window_size, "--bind", "127.0.0.1", "--port", "auto",
                  "--hide-welcome-screen"], timeout_s)
    if not out.is_file():
        raise RuntimeError(f"the viewer exited without writing {out}")
    return out


def plot_recording(rrd: str | os.PathLike[str], png: str | os.PathLike[str]) -> Path:
    """Matplotlib fallback: setpoints and positions, error, gains of a recording (mm, s)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = read_scalars(rrd)
    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True,
                             gridspec_kw={"height_ratios": [3, 2, 1.4]})
    panels = [
        ("position (mm)", [MASTER_SETPOINT, SLAVE_SETPOINT_RECEIVED, SLAVE_ACTUAL_CARRIAGE,
                           SLAVE_ACTUAL_TIP]),
        ("error (mm)", [SLAVE_ERROR]),
        ("gains: kp N/mm, ki N/(mm s), kd N s/mm", [GAINS_KP, GAINS_KI, GAINS_KD]),
    ]
    for ax, (label, entities) in zip(axes, panels, strict=True):
        for entity in entities:
            if entity in data:
                t, v = data[entity]
                ax.plot(t, v, lw=1.0, label=entity,
                        ls="--" if entity == MASTER_SETPOINT else "-")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("sim_time (s)")
    fig.suptitle(f"{Path(rrd).name} (matplotlib fallback of the Rerun recording)", fontsize=9)
    fig.tight_layout()
    out = Path(png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def picture(out: Path, *, source: Path | None = None) -> str:
    """Picture ``source`` (a recording, e.g. one made by ``cathlab demo --record``; ``None``: a
    short synthetic one) to ``out``: the viewer's screenshot where it can run, else the
    matplotlib fallback. Returns a line saying which."""
    with tempfile.TemporaryDirectory() as d:
        rrd = source if source is not None else demo_recording(Path(d) / "demo.rrd")
        try:
            screenshot_recording(rrd, out)
            return f"{out}: Rerun viewer screenshot"
        except (RuntimeError, subprocess.TimeoutExpired) as exc:
            plot_recording(rrd, out)
            return f"{out}: matplotlib fallback ({exc})"


if __name__ == "__main__":  # ``python -m experiments.recording_plot``: a shim onto the command line
    from cathlab.cli import main as cathlab_main

    sys.exit(cathlab_main(["recording-plot", *sys.argv[1:]]))
