"""Figures for the README, made from real runs: ``cathlab figures [OUT_DIR]``.

``lockstep_paper.png``: the paper scenario (first 12 setpoints) with the paper's base gains on
the rigid and the backlash plants - setpoint, carriage and tip position, and the error.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from cathlab.lockstep import run_lockstep  # noqa: E402
from cathlab.scenario import SHIPPED, load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def lockstep_paper(out: Path) -> Path:
    runs = {
        v: run_lockstep(load_scenario(SHIPPED / "paper.toml",
                                      overrides=["setpoints.count=12", f"plant.variant={v}"]))
        for v in ("rigid", "backlash")
    }
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 5.2), sharex=True,
                                   gridspec_kw={"height_ratios": [2, 1]})
    r = runs["rigid"]
    ax1.step(r.t, r.setpoint * 1e3, where="post", color="k", lw=1.2, label="setpoint")
    ax1.plot(r.t, r.carriage * 1e3, color="tab:blue", lw=1, label="carriage (rigid)")
    b = runs["backlash"]
    ax1.plot(b.t, b.tip * 1e3, color="tab:orange", lw=1, label="catheter tip (backlash)")
    ax1.set_ylabel("position (mm)")
    ax1.legend(loc="upper right", fontsize=8, ncol=3)
    ax1.set_title("Paper setpoints ~ N(0.1, 0.05) mm, each held 1 s; base gains (1.2, 1.0, 0.01)")
    ax2.plot(r.t, (r.setpoint - r.carriage) * 1e3, color="tab:blue", lw=1, label="rigid")
    ax2.plot(b.t, (b.setpoint - b.tip) * 1e3, color="tab:orange", lw=1, label="backlash tip")
    ax2.axhline(0, color="k", lw=0.5)
    ax2.set_ylabel("error (mm)")
    ax2.set_xlabel("time (s)")
    ax2.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    path = out / "lockstep_paper.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


if __name__ == "__main__":  # ``python -m experiments.figures``: a shim onto the command line
    from cathlab.cli import main as cathlab_main

    sys.exit(cathlab_main(["figures", *sys.argv[1:]]))
