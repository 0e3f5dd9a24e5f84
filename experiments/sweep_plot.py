"""The sweep's statistics and plots: per-condition means over seeds with bootstrap CIs, and
``error_vs_delay_<topology>.png`` on one shared y scale."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from experiments.grid import TOPOLOGIES, norm_key
from experiments.reproduce import METHODS
from experiments.stats import MIN_CI_GROUPS, UNSTABLE_MM, bootstrap_mean_ci

#: How the sweep's intervals are made (said on every plot and in the report).
CI_METHOD = "95 % percentile bootstrap CI over seeds (never below zero for an error)"


def condition_means(rows: list[dict[str, str]]) -> dict[tuple, dict[str, Any]]:
    """Per (transport, topology, method, delay, jitter, loss): the per-seed mean final errors,
    their mean and its 95 % percentile bootstrap CI over seeds (:data:`CI_METHOD`: resampled
    means of non-negative errors stay within the data, so the interval never goes below zero,
    as a t-interval of a skewed error does), and the unstable count."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        k = norm_key(r)
        groups.setdefault(k[:6], []).append(r)
    out = {}
    for k, rs in groups.items():
        rs = sorted(rs, key=lambda r: int(r["seed"]))
        vals = [float(r["final_mean_mm"]) for r in rs]
        m = float(np.mean(vals))
        lo, hi = bootstrap_mean_ci(vals, seed=0)
        out[k] = {"seeds": [int(r["seed"]) for r in rs], "values": vals, "mean": m, "lo": lo,
                  "hi": hi, "unstable": sum(int(r["unstable"]) for r in rs), "n": len(rs)}
    return out


def _shared_limits(cond: dict[tuple, dict[str, Any]]) -> tuple[bool, tuple[float, float]]:
    """One y scale for every topology's figure (log when the means span > 100x), so the two
    topologies can be compared by eye."""
    allv = [v for d in cond.values() for v in (d["mean"], d["lo"], d["hi"]) if v > 0]
    if not allv:
        return False, (0.0, 1.0)
    lo, hi = min(allv), max(allv)
    logy = max(d["mean"] for d in cond.values()) / max(min(d["mean"] for d in cond.values()
                                                          if d["mean"] > 0), 1e-300) > 100
    if logy:
        return True, (lo / 1.5, hi * 1.5)
    return False, (0.0, hi * 1.08)


def plot_error_vs_delay(rows: list[dict[str, str]], out: Path) -> list[Path]:
    """``error_vs_delay_<topology>.png``: mean final error vs delay per method (one panel per
    jitter x loss), with :data:`CI_METHOD` intervals; hollow markers where most seeds went
    unstable. Every topology's figure has the same y scale and limits."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cond = condition_means(rows)
    logy, ylim = _shared_limits(cond)
    delays = sorted({float(k[3]) for k in cond})
    pad = 0.04 * (delays[-1] - delays[0] or 1.0) if delays else 1.0
    n_min = min((d["n"] for d in cond.values()), default=0)
    paths = []
    for topo in sorted({k[1] for k in cond}, key=lambda t: TOPOLOGIES.index(t) if t in TOPOLOGIES else 9):
        keys = [k for k in cond if k[1] == topo]
        panels = sorted({(float(k[4]), float(k[5])) for k in keys})
        fig, axes = plt.subplots(1, len(panels), figsize=(6.5 * len(panels), 4.5), squeeze=False)
        series = sorted({(k[0], k[2]) for k in keys},
                        key=lambda s: (s[0], METHODS.index(s[1]) if s[1] in METHODS else 9))
        for ax, (jit, loss) in zip(axes[0], panels, strict=True):
            for i, (tr, m) in enumerate(series):
                ks = sorted((k for k in keys if k[0] == tr and k[2] == m and float(k[4]) == jit
                             and float(k[5]) == loss), key=lambda k: float(k[3]))
                if not ks:
                    continue
                x = np.array([float(k[3]) for k in ks])
                y = np.array([cond[k]["mean"] for k in ks])
                lo = np.array([cond[k]["lo"] for k in ks])
                hi = np.array([cond[k]["hi"] for k in ks])
                color = f"C{METHODS.index(m) if m in METHODS else i}"
                label = m if tr == "lockstep" else f"{m} ({tr})"
                ax.errorbar(x, y, yerr=[y - lo, hi - y], fmt="-" if tr == "lockstep" else ":",
                            color=color, capsize=3, label=label)
                bad = np.array([cond[k]["unstable"] * 2 > cond[k]["n"] for k in ks])
                ax.plot(x[~bad], y[~bad], "o", color=color, ms=5)
                ax.plot(x[bad], y[bad], "o", mfc="none", color=color, ms=7)
            if logy:
                ax.set_yscale("log")
            ax.set_ylim(*ylim)
            if delays:
                ax.set_xlim(delays[0] - pad, delays[-1] + pad)
            ax.set_xlabel("one-way delay (ms)")
            ax.set_ylabel("mean final error (mm)")
            ax.set_title(f"topology {topo}: jitter {jit:g} ms, loss {loss:g}")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
        import textwrap

        few = (f" Only {n_min} seed(s) per point: the CI is indicative (fewer than "
               f"{MIN_CI_GROUPS})." if n_min < MIN_CI_GROUPS else "")
        text = (f"Final error vs delay: mean over seeds; bars: {CI_METHOD}.{few} Hollow: most "
                f"seeds unstable (max error > {UNSTABLE_MM:g} mm). Same y scale for every topology.")
        fig.suptitle(textwrap.fill(text, width=int(95 * len(panels))), fontsize=8)
        fig.tight_layout()
        p = out / f"error_vs_delay_{topo}.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    return paths
