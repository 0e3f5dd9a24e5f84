"""The identified loop's certificate: our argument-principle count against python-control.

The live DRL tuner with ``--identify`` asks :class:`tuner.loopmodel.LoopModel` at every decision
which of its 55 actions leave gains the identified loop holds stable (twice: with the loop gain
x1 and x ``gain_margin``). On a 100 ms loop each way the model has ~205 samples of dead time, a
closed loop of ~212 states. This bench times, in the same run, for the same gain sets on the same
model:

* **ours**: :meth:`LoopModel.unstable_roots` (the characteristic polynomial's winding on the unit
  circle, vectorised over gain sets);
* **reference**: python-control, the loop built in state space (PID, plant, a shift register for
  the delay), closed with ``feedback`` and its eigenvalues counted outside the unit circle.

It prints both times, the ratio (reference / ours: how many times faster ours is) and whether
the counts agree on every set.

    python bench/loopmodel.py [--dead-ms 205] [--repeats 3]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dead-ms", type=float, default=205.0, help="dead time of the model (ms)")
    p.add_argument("--repeats", type=int, default=3, help="timing repeats (best is kept)")
    a = p.parse_args(argv)

    from loop_reference import python_control_unstable

    from sim import AxisParams
    from tuner.actions import GRID
    from tuner.loopmodel import LoopModel

    model = LoopModel(AxisParams(), int(round(a.dead_ms)), 1.0)
    sets = np.array(GRID)

    def best(fn) -> tuple[float, object]:
        out, times = None, []
        for _ in range(a.repeats):
            t = time.perf_counter()
            out = fn()
            times.append(time.perf_counter() - t)
        return min(times), out

    t_ours, ours = best(lambda: model.unstable_roots(sets))
    t_ref, ref = best(lambda: np.array([python_control_unstable(model, tuple(g)) for g in sets]))
    agree = bool(np.array_equal(ours, ref))
    print(f"{len(sets)} gain sets, {model.dead_samples} samples of dead time "
          f"(a closed loop of order {model.order})")
    print(f"ours (argument principle):   {t_ours * 1e3:8.1f} ms  ({t_ours / len(sets) * 1e3:.2f} ms a set)")
    print(f"python-control (eigenvalues): {t_ref * 1e3:8.1f} ms  ({t_ref / len(sets) * 1e3:.2f} ms a set)")
    print(f"ratio reference / ours: {t_ref / t_ours:.1f}   counts agree on every set: {agree}"
          f"   (stable sets: {int(np.sum(ours == 0))})")
    return 0 if agree else 1


if __name__ == "__main__":
    raise SystemExit(main())
