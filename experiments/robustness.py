"""Robustness to plant change: the same tuners on perturbed plants and on the flexible catheter.

The paper's case for a learning tuner is that a fixed PID "would require retuning" when the
dynamics change. So every tuner is set up **once, on the nominal rigid plant** (Ziegler-Nichols
from a relay test on it, the DRL policy trained on it, fuzzy around its base gains) and then run
unchanged on: mass and damping -50 % / +50 %, Coulomb friction, backlash, and the flexible
catheter through a curved vessel. Each (plant, method, seed) is one lockstep run of the paper's
setpoints; results are paired by seed across methods.

    cathlab robustness [--out results/robustness] [--seeds 3] [--setpoints 20]
                       [--methods fixed,zn,fuzzy,drl] [--policy policies/paper-drl.pt] [--jobs 2]

Writes ``results.csv`` (one row per plant x method x seed), ``table.md`` (mean final error per
plant and method, and each method's ratio to its nominal error) and ``robustness.png``.
"""

from __future__ import annotations

import csv
import json
import multiprocessing as mp
import sys
from pathlib import Path

import numpy as np

from cathlab.scenario import SHIPPED

ROOT = Path(__file__).resolve().parents[1]

#: Plant changes, as scenario overrides of the nominal rigid plant (mass 20 kg, damping 100 N s/m).
PLANTS: dict[str, list[str]] = {
    "nominal": [],
    "mass -50%": ["plant.axial.mass=10.0"],
    "mass +50%": ["plant.axial.mass=30.0"],
    "damping -50%": ["plant.axial.damping=50.0"],
    "damping +50%": ["plant.axial.damping=150.0"],
    "friction": ["plant.variant=friction"],
    "backlash": ["plant.variant=backlash"],
    "flexible": ["plant.variant=flexible"],
}
FIELDS = ["plant", "method", "seed", "n", "final_error_mm_mean", "final_error_mm_std",
          "rms_error_mm", "max_error_mm", "tip_final_error_mm_mean"]


def _nominal_gains(scenario_path: Path, methods: list[str]) -> dict[str, dict]:
    """Gains of the offline tuners, found once on the nominal plant."""
    from cathlab.scenario import load_scenario
    from cathlab.tuners import tune

    nominal = load_scenario(scenario_path)
    out = {}
    if "zn" in methods:
        gains, details = tune(nominal, "zn")
        out["zn"] = {"axial": list(gains["axial"].as_tuple()), "details": details}
    return out


def _cell(job: tuple) -> dict:
    """One lockstep run (in a worker process)."""
    import torch

    torch.set_num_threads(1)
    from cathlab.lockstep import run_lockstep
    from cathlab.scenario import load_scenario
    from cathlab.tuners import TunedGains, build_tuner
    from slave import Gains

    scenario_path, plant, overrides, method, seed, setpoints, nominal, policy = job
    sets = [f"seed={seed}", f"setpoints.count={setpoints}", *overrides]
    sc = load_scenario(scenario_path, overrides=sets)
    if method == "zn":
        g = Gains(*nominal["zn"]["axial"])
        tuner = TunedGains("zn", {"axial": g, "rotation": sc.controller.rotation})
    elif method == "drl":
        tuner = build_tuner("drl", sc, policy=Path(policy))
    else:
        tuner = build_tuner(method, sc)
    s = run_lockstep(sc, tuner=tuner, seed=seed).summary()
    fe = s["final_error_mm"]
    return {"plant": plant, "method": method, "seed": seed, "n": s["n_setpoints"],
            "final_error_mm_mean": fe["mean"], "final_error_mm_std": fe["std"],
            "rms_error_mm": s["rms_error_mm"], "max_error_mm": s["max_error_mm"],
            "tip_final_error_mm_mean": s.get("tip", {}).get("final_error_mm", {}).get("mean", "")}


def robustness(out: Path, *, seeds: int = 3, setpoints: int = 20,
               methods: tuple[str, ...] = ("fixed", "zn", "fuzzy", "drl"),
               policy: Path = ROOT / "policies" / "paper-drl.pt",
               plants: tuple[str, ...] = tuple(PLANTS), jobs: int = 2,
               scenario: Path = SHIPPED / "paper.toml",
               flexible_setpoints: int | None = 10) -> Path:
    """Run the grid and write its files; returns ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    methods = list(methods)
    if "drl" in methods and not Path(policy).is_file():
        print(f"note: drl skipped: no policy file {policy}", file=sys.stderr)
        methods.remove("drl")
    unknown = [p for p in plants if p not in PLANTS]
    if unknown:
        raise ValueError(f"plants {unknown}: expected some of {', '.join(PLANTS)}")
    nominal = _nominal_gains(scenario, methods)
    jobs_list = []
    for plant in plants:
        n = flexible_setpoints if plant == "flexible" and flexible_setpoints else setpoints
        for method in methods:
            for seed in range(seeds):
                jobs_list.append((str(scenario), plant, PLANTS[plant], method, seed, n, nominal,
                                  str(policy)))
    if jobs > 1:
        with mp.get_context("spawn").Pool(jobs) as pool:
            rows = pool.map(_cell, jobs_list)
    else:
        rows = [_cell(j) for j in jobs_list]
    rows.sort(key=lambda r: (list(PLANTS).index(r["plant"]), methods.index(r["method"]), r["seed"]))
    with (out / "results.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
    (out / "meta.json").write_text(json.dumps({
        "kind": "robustness", "seeds": seeds, "setpoints": setpoints,
        "flexible_setpoints": flexible_setpoints, "methods": methods, "plants": list(plants),
        "policy": str(policy), "nominal_gains": nominal}, indent=2))
    write_table(out, rows, methods, list(plants))
    plot(out, rows, methods, list(plants))
    return out


def _mean(rows: list[dict], plant: str, method: str) -> float:
    v = [float(r["final_error_mm_mean"]) for r in rows
         if r["plant"] == plant and r["method"] == method]
    return float(np.mean(v)) if v else float("nan")


def write_table(out: Path, rows: list[dict], methods: list[str], plants: list[str]) -> None:
    head = "| plant | " + " | ".join(methods) + " | best |"
    lines = ["Mean final error (mm) per plant and tuner, every tuner set up once on the nominal "
             "plant; in brackets the ratio to that tuner's nominal error.", "", head,
             "|" + "---|" * (len(methods) + 2)]
    for plant in plants:
        cells, best = [], None
        for m in methods:
            v = _mean(rows, plant, m)
            ratio = v / _mean(rows, "nominal", m) if "nominal" in plants else float("nan")
            cells.append(f"{v:.4f} ({ratio:.2f}x)")
            if best is None or v < best[1]:
                best = (m, v)
        lines.append(f"| {plant} | " + " | ".join(cells) + f" | {best[0]} |")
    (out / "table.md").write_text("\n".join(lines) + "\n")


def plot(out: Path, rows: list[dict], methods: list[str], plants: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 4.2))
    width = 0.8 / max(1, len(methods))
    x = np.arange(len(plants))
    for i, m in enumerate(methods):
        ax.bar(x + i * width, [_mean(rows, p, m) for p in plants], width, label=m)
    ax.set_xticks(x + width * (len(methods) - 1) / 2, plants, rotation=15)
    ax.set_yscale("log")
    ax.set_ylabel("mean final error (mm)")
    ax.set_title("Tuners set up on the nominal plant, run on changed plants")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "robustness.png", dpi=110)
    plt.close(fig)


if __name__ == "__main__":  # ``python -m experiments.robustness``: a shim onto the command line
    from cathlab.cli import main as cathlab_main

    sys.exit(cathlab_main(["robustness", *sys.argv[1:]]))
