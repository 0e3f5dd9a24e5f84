"""Sweep throughput: cells per second with a pool of ``--jobs`` workers against one cell in-process.

``python bench/sweep.py [--jobs 2] [--cells 12] [--setpoints 20]``. All cells are alike
(base gains, slave topology, different delays and seeds) so they cost the same. It measures

* the single-cell time: one cell run in this process (after a warm-up cell),
* the sweep: ``--cells`` cells through :func:`experiments.sweep.sweep` with ``--jobs`` spawned
  workers (start-up of the workers included: it is what a sweep pays),

and prints the parallel efficiency = (cells / s) / (jobs / single-cell time) on the last line
(end to end, for ``2 x --cells`` cells), with the steady-state efficiency above it (from the
difference between a sweep of ``--cells`` and one of ``2 x --cells`` cells, which cancels the
workers' start-up and the plots).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from experiments.reproduce import MethodSpec, RunTask, resolve_path, run_task  # noqa: E402
from experiments.sweep import Grid, network_overrides, sweep  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the efficiency ratio last."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--cells", type=int, default=12, help="cells of the smaller sweep (default 12)")
    p.add_argument("--setpoints", type=int, default=20)
    args = p.parse_args(argv)
    scen = str(resolve_path("scenarios/paper.toml", what="scenario"))

    def grid(cells: int) -> Grid:
        delays = (0.0, 50.0, 100.0)
        seeds = tuple(range(max(1, -(-cells // len(delays)))))
        return Grid(name="bench", scenario=scen, delay_ms=delays, methods=("fixed",), seeds=seeds,
                    topologies=("slave",), setpoints=args.setpoints)

    def timed_sweep(g: Grid) -> tuple[int, float]:
        with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
            t0 = time.perf_counter()
            sweep(g, Path(tmp), jobs=args.jobs, resume=False, progress=False, say=lambda _m: None)
            return len(g.cells()), time.perf_counter() - t0

    task = RunTask(scen, tuple(grid(1).base_overrides() + network_overrides("slave", 50.0, 0.0, 0.0)),
                   MethodSpec("fixed"), seed=0)
    run_task(task)  # warm-up: imports, MuJoCo model compile
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        run_task(task)
        times.append(time.perf_counter() - t0)
    single = min(times)
    ideal = args.jobs / single
    n1, w1 = timed_sweep(grid(args.cells))
    n2, w2 = timed_sweep(grid(2 * args.cells))
    steady = (n2 - n1) / (w2 - w1)
    print(f"single cell ({args.setpoints} setpoints, in-process)  {single:.3f} s  "
          f"({1 / single:.2f} cells/s; ideal with jobs={args.jobs}: {ideal:.2f} cells/s)")
    print(f"sweep of {n2} cells, jobs={args.jobs}  {w2:.2f} s; of {n1} cells {w1:.2f} s")
    print(f"steady state (difference of the two, no start-up / plots): {steady:.2f} cells/s, "
          f"efficiency {steady / ideal:.3f}")
    rate = n2 / w2
    print(f"end to end: {rate:.2f} cells/s; parallel efficiency (cells/s / (jobs / single-cell time)) "
          f"{rate / ideal:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
