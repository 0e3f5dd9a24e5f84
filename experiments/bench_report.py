"""The benchmark's table, profiles and verdicts, computed from its ``results.csv`` alone.

Statistics are seed-level, as RL practice asks (Agarwal et al. 2021, the ``rliable`` library):

* per condition and method: the interquartile mean (IQM) of the runs' scored final errors,
  with a stratified-bootstrap 95 % CI; for a learned method the runs are its training seeds x
  evaluation seeds, each training seed one policy;
* normalised scores per run: ``ZN's error / the run's`` and ``the oracle's error / the run's``
  on the same condition and evaluation seed (> 1: better than ZN; 1: as good as the best
  fixed PID); per family, the IQM of the normalised scores over its conditions (runs x tasks)
  with stratified-bootstrap CIs;
* verdicts per family, from the training-seed level: a learned method meets the goal on a
  family when its IQM error is <= ZN's and <= 1.5 x the oracle's on every condition of it,
  and is stable (max error < 2 mm) in every run; the oracle there is the better (by IQM) of
  ``oracle`` (DE on IAE) and ``oracle-final`` (DE on the scored final error, seeded with the
  action grid) where the folder has both: the best fixed PID found;
* performance profiles of the oracle-normalised score (fraction of runs above tau).

Example:
    >>> rows = [{"condition": "nominal", "family": "nominal", "method": m, "train_seed": "0",
    ...          "eval_seed": "1", "final_error_mm": str(e), "max_error_mm": "0.1",
    ...          "unstable": "0", "kp": "1", "ki": "1", "kd": "1"}
    ...         for m, e in (("zn", 0.01), ("oracle", 0.002), ("drl", 0.003))]
    >>> v = verdicts(rows)
    >>> v["drl"]["nominal"]["meets"]
    True
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from experiments.conditions import FAMILIES, FAMILY_OF

#: The goal of issue 14: IQM <= ZN's and <= this many times the oracle's.
ORACLE_FACTOR = 1.5
#: The tuned (not learned) methods: one run per evaluation seed, training seed 0.
FIXED = ("fixed", "zn", "fuzzy", "oracle", "oracle-final", "oracle-nominal")
#: The per-condition best fixed PIDs a verdict takes the better of.
ORACLES = ("oracle", "oracle-final")
BOOTSTRAP_REPS = 2000


def _f(row: dict[str, Any], k: str) -> float:
    return float(row[k])


def iqm(x: np.ndarray) -> float:
    """Interquartile mean (the mean of the middle 50 %, rliable's definition).

    Example:
        >>> iqm(np.array([1.0, 2.0, 3.0, 100.0]))
        2.5
    """
    from rliable import metrics

    return float(metrics.aggregate_iqm(np.asarray(x, dtype=float)))


@contextmanager
def _global_rng(seed: int) -> Iterator[None]:
    """numpy's global RNG seeded with ``seed`` inside, restored after. rliable 1.2's
    ``StratifiedBootstrap.update_indices`` draws with ``np.random.choice`` and ignores the
    ``random_state`` it is given, so without this a CI changes from call to call."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def iqm_ci(runs_by_task: np.ndarray, seed: int = 0) -> tuple[float, float, float]:
    """IQM and its stratified-bootstrap 95 % CI of a ``(runs, tasks)`` score matrix; the same
    scores and ``seed`` give the same CI."""
    from rliable import library as rly
    from rliable import metrics

    m = np.asarray(runs_by_task, dtype=float)
    if m.ndim == 1:
        m = m[:, None]
    if m.shape[0] < 2:
        v = iqm(m.ravel())
        return v, v, v
    with _global_rng(seed):
        point, ci = rly.get_interval_estimates(
            {"x": m}, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=BOOTSTRAP_REPS,
            random_state=np.random.RandomState(seed))
    return float(point["x"][0]), float(ci["x"][0][0]), float(ci["x"][1][0])


def _by(rows: list[dict[str, Any]]) -> dict[str, dict[str, list[dict[str, Any]]]]:
    out: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        out[r["condition"]][r["method"]].append(r)
    return out


def _baseline(cells: dict[str, list], method: str) -> dict[str, float]:
    """eval seed -> the baseline method's error on this condition."""
    return {r["eval_seed"]: _f(r, "final_error_mm") for r in cells.get(method, [])}


def normalised(rows: list[dict[str, Any]], against: str) -> dict[str, dict[str, np.ndarray]]:
    """method -> condition -> per-training-seed mean of ``against``'s error / the run's."""
    out: dict[str, dict[str, np.ndarray]] = defaultdict(dict)
    for cond, cells in _by(rows).items():
        base = _baseline(cells, against)
        for method, runs in cells.items():
            per_seed: dict[str, list[float]] = defaultdict(list)
            for r in runs:
                b, e = base.get(r["eval_seed"]), _f(r, "final_error_mm")
                if b is not None and e > 0:
                    per_seed[r["train_seed"]].append(b / e)
            if per_seed:
                out[method][cond] = np.array([np.mean(v) for _, v in sorted(per_seed.items())])
    return out


def verdicts(rows: list[dict[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    """Per learned (or any) method and family: whether the goal is met, with the figures."""
    by = _by(rows)
    out: dict[str, dict[str, dict[str, Any]]] = defaultdict(dict)
    methods = sorted({r["method"] for r in rows} - {"zn", *ORACLES})
    for method in methods:
        for fam, conds in FAMILIES.items():
            checks = []
            for c in conds:
                cells = by.get(c)
                if not cells or method not in cells:
                    continue
                e = np.array([_f(r, "final_error_mm") for r in cells[method]])
                zn = np.array([_f(r, "final_error_mm") for r in cells.get("zn", [])])
                orcs = [iqm(a) for a in (np.array([_f(r, "final_error_mm") for r in cells.get(o, [])])
                                         for o in ORACLES) if a.size]
                stable = not any(map(_unstable, cells[method]))
                m_iqm = iqm(e)
                checks.append({
                    "condition": c, "iqm_mm": m_iqm,
                    "zn_mm": iqm(zn) if zn.size else math.nan,
                    "oracle_mm": min(orcs) if orcs else math.nan, "stable": stable,
                    "seeds": len({r["train_seed"] for r in cells[method]}),
                })
            if not checks:
                continue
            meets = all(ch["stable"] and ch["iqm_mm"] <= ch["zn_mm"]
                        and ch["iqm_mm"] <= ORACLE_FACTOR * ch["oracle_mm"] for ch in checks)
            out[method][fam] = {"meets": meets, "conditions": checks}
    return out


def _fmt(x: float) -> str:
    if not math.isfinite(x):
        return "-"
    return f"{x:.2e}" if abs(x) < 1e-3 else f"{x:.4f}"


def _unstable(row: dict[str, Any]) -> bool:
    """Whether a results row's run left 2 mm (the CSV's ``"1"``, or a bool in memory)."""
    return row["unstable"] in ("1", "True", True)


def _counts(runs: list[dict[str, Any]]) -> tuple[int, int, int, int]:
    """``(runs past 2 mm, runs, training seeds with one, training seeds)`` of ``runs``."""
    bad = [r for r in runs if _unstable(r)]
    return (len(bad), len(runs), len({r["train_seed"] for r in bad}),
            len({r["train_seed"] for r in runs}))


def unstable_counts(rows: list[dict[str, Any]]) -> dict[str, dict[str, tuple[int, int, int, int]]]:
    """Per condition and method: ``(runs past 2 mm, runs, training seeds with one, training
    seeds)``. A rate needs the counts: the table's ``!`` says only that one run left 2 mm."""
    return {c: {m: _counts(runs) for m, runs in cells.items()} for c, cells in _by(rows).items()}


def _condition_table(by: dict[str, dict[str, list[dict[str, Any]]]], methods: list[str],
                     cell: Any) -> list[str]:
    """A markdown table, one row per condition of ``by`` (in family order) and one column per
    method: ``cell(method, runs)``, or blank where the method has no runs there."""
    lines = ["| family | condition | " + " | ".join(methods) + " |",
             "|---|---|" + "---|" * len(methods)]
    for fam, conds in FAMILIES.items():
        for c in conds:
            if c in by:
                cells = [cell(m, by[c][m]) if by[c].get(m) else "" for m in methods]
                lines.append(f"| {fam} | {c} | " + " | ".join(cells) + " |")
    return lines


def _iqm_cell(method: str, runs: list[dict[str, Any]]) -> str:
    point, lo, hi = iqm_ci(np.array([_f(r, "final_error_mm") for r in runs]))
    return f"{_fmt(point)} [{_fmt(lo)}, {_fmt(hi)}]{'!' if any(map(_unstable, runs)) else ''}"


def _unstable_cell(method: str, runs: list[dict[str, Any]]) -> str:
    k, n, ks, ns = _counts(runs)
    return f"{k}/{n}" + ("" if method in FIXED else f" ({ks}/{ns})")


def table_md(rows: list[dict[str, Any]]) -> str:
    """The benchmark's markdown table (see the module docstring)."""
    by = _by(rows)
    order = ["fixed", "fuzzy", "zn", "oracle", "oracle-final", "oracle-nominal"]
    # the fixed methods in that order, then the learned ones by name: the same columns whatever
    # the order of the rows (or of a set's iteration)
    methods = sorted({r["method"] for r in rows},
                     key=lambda m: (order.index(m) if m in order else len(order), m))
    lines = ["# Benchmark", "",
             "Scored final error (mm) per condition: IQM [95 % stratified-bootstrap CI] over "
             "runs (training seeds x evaluation seeds); `!` marks a condition where some run was "
             "unstable (max error > 2 mm).", "", *_condition_table(by, methods, _iqm_cell)]
    lines += ["", "Runs past 2 mm per condition: unstable runs / runs, and for a learned method "
              "the training seeds with one / its training seeds.", "",
              *_condition_table(by, methods, _unstable_cell)]
    lines += ["", "Normalised scores per family: IQM [95 % CI] of ZN's error / the method's "
              "(> 1 beats ZN) and of the oracle's error / the method's (1: as good as the "
              "IAE-tuned fixed PID), over the family's conditions x training seeds.", "",
              "| method | family | vs ZN | vs oracle |", "|---|---|---|---|"]
    vz, vo = normalised(rows, "zn"), normalised(rows, "oracle")
    for m in methods:
        for fam, conds in FAMILIES.items():
            cols = []
            for norm in (vz, vo):
                mats = [norm.get(m, {}).get(c) for c in conds]
                mats = [x for x in mats if x is not None]
                if not mats:
                    cols.append("")
                    continue
                n = min(len(x) for x in mats)
                point, lo, hi = iqm_ci(np.stack([x[:n] for x in mats], axis=1))
                cols.append(f"{point:.3f} [{lo:.3f}, {hi:.3f}]")
            if any(cols):
                lines.append(f"| {m} | {fam} | {cols[0]} | {cols[1]} |")
    v = verdicts(rows)
    lines += ["", f"Verdicts: IQM <= ZN and <= {ORACLE_FACTOR:g} x the oracle on every condition "
              "of the family (the better of oracle and oracle-final where both ran), every run "
              "stable.", "", "| method | family | verdict | worst |",
              "|---|---|---|---|"]
    for m, fams in v.items():
        if m in ("fixed",):
            continue
        for fam, d in fams.items():
            worst = max(d["conditions"], key=lambda ch: ch["iqm_mm"] / max(
                min(ch["zn_mm"], ORACLE_FACTOR * ch["oracle_mm"]), 1e-12))
            ratio = worst["iqm_mm"] / max(min(worst["zn_mm"], ORACLE_FACTOR * worst["oracle_mm"]),
                                          1e-12)
            lines.append(f"| {m} | {fam} | {'met' if d['meets'] else 'missed'} | "
                         f"{worst['condition']}: {ratio:.2f} x the goal"
                         f"{'' if worst['stable'] else ', unstable run(s)'} |")
    return "\n".join(lines) + "\n"


def seed_table(rows: list[dict[str, Any]], against: str = "zn") -> list[dict[str, Any]]:
    """Per learned method and training seed (one policy): over the suite's conditions, the
    geometric mean of its error over ``against``'s (< 1 beats it; each condition's error the
    mean over evaluation seeds), the conditions it beats and those it ties (the same error to
    the last digit: the same gains on a slave-side condition, say), whether every run was
    stable, and the worst max error."""
    by = _by(rows)
    learned = sorted({r["method"] for r in rows} - set(FIXED))
    out = []
    for m in learned:
        seeds = sorted({r["train_seed"] for r in rows if r["method"] == m}, key=int)
        for ts in seeds:
            logs, wins, ties, n, stable, worst = [], 0, 0, 0, True, 0.0
            for cells in by.values():
                runs = [r for r in cells.get(m, []) if r["train_seed"] == ts]
                base = [_f(r, "final_error_mm") for r in cells.get(against, [])]
                if not runs or not base:
                    continue
                e = float(np.mean([_f(r, "final_error_mm") for r in runs]))
                b = float(np.mean(base))
                n += 1
                wins += e < b
                ties += e == b
                logs.append(math.log(max(e, 1e-9) / max(b, 1e-9)))
                stable &= not any(map(_unstable, runs))
                worst = max(worst, max(_f(r, "max_error_mm") for r in runs))
            if n:
                out.append({"method": m, "train_seed": int(ts), "conditions": n, "wins": wins,
                            "ties": ties,
                            "geo_ratio": math.exp(float(np.mean(logs))), "stable": stable,
                            "max_error_mm": worst})
    return out


def paired(rows: list[dict[str, Any]], method: str, against: str = "zn",
           seed: int = 0) -> dict[str, Any] | None:
    """``method`` against ``against``, paired across conditions x training seeds (each pair a
    condition and one policy, its error the mean over evaluation seeds; never setpoints):
    geometric-mean ratio with a 95 % bootstrap CI over the pairs, the Wilcoxon signed-rank
    test of the log ratios, and the pairs it wins, ties (equal errors) and loses. Against a
    fixed method the baseline is its mean over evaluation seeds; against another learned
    method, policy k meets that method's policy k (the same training seed, so the same teacher
    draws), and seeds only one of them has are left out. ``None`` without pairs."""
    from scipy.stats import wilcoxon

    def seed_of(train_seed: str) -> str:  # a fixed baseline has one error per condition
        return "" if against in FIXED else train_seed

    by = _by(rows)
    logs = []
    for cells in by.values():
        if not cells.get(against):
            continue
        base: dict[str, list[float]] = defaultdict(list)
        for r in cells[against]:
            base[seed_of(r["train_seed"])].append(_f(r, "final_error_mm"))
        per: dict[str, list[float]] = defaultdict(list)
        for r in cells.get(method, []):
            per[r["train_seed"]].append(_f(r, "final_error_mm"))
        for ts, v in per.items():
            b = base.get(seed_of(ts))
            if b:
                logs.append(math.log(max(float(np.mean(v)), 1e-9) / max(float(np.mean(b)), 1e-9)))
    if not logs:
        return None
    d = np.array(logs)
    rng = np.random.default_rng(seed)
    boots = np.exp(rng.choice(d, (BOOTSTRAP_REPS, d.size)).mean(axis=1))
    p = float(wilcoxon(d).pvalue) if d.size >= 6 and np.any(d != 0) else math.nan
    return {"method": method, "against": against, "pairs": int(d.size),
            "geo_ratio": math.exp(float(d.mean())), "ci": (float(np.percentile(boots, 2.5)),
                                                           float(np.percentile(boots, 97.5))),
            "wilcoxon_p": p, "wins": int(np.sum(d < 0)), "ties": int(np.sum(d == 0)),
            "losses": int(np.sum(d > 0))}


def gain_table(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Whether a method ends at different gains on different conditions: per method (ZN and
    the oracle first, then the learned ones) and training seed, the final axial gains per
    condition (its lowest evaluation seed's run) and how many distinct gain sets (4 significant
    digits) its runs ended at. A policy that drives every condition to one corner has 1."""
    def gains(r: dict[str, Any]) -> tuple[float, float, float]:
        return (_f(r, "kp"), _f(r, "ki"), _f(r, "kd"))

    methods = [m for m in ("zn", *ORACLES) if any(r["method"] == m for r in rows)]
    methods += sorted({r["method"] for r in rows} - set(FIXED))
    out = []
    for m in methods:
        mine = [r for r in rows if r["method"] == m]
        for ts in sorted({r["train_seed"] for r in mine}, key=int):
            runs = [r for r in mine if r["train_seed"] == ts]
            first: dict[str, dict[str, Any]] = {}
            for r in runs:
                c = r["condition"]
                if c not in first or int(r["eval_seed"]) < int(first[c]["eval_seed"]):
                    first[c] = r
            distinct = {tuple(float(f"{g:.4g}") for g in gains(r)) for r in runs}
            out.append({"method": m, "train_seed": int(ts), "runs": len(runs),
                        "distinct": len(distinct),
                        "gains": {c: gains(r) for c, r in first.items()}})
    return out


def report_lines(folder: Path, rel: str) -> list[str]:
    """The benchmark's section of ``cathlab report``: every verdict recomputed from
    ``folder/results.csv``."""
    import csv

    with (Path(folder) / "results.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    lines = [f"## Adaptive DRL-PID benchmark ({rel})", "",
             "Recomputed from its results.csv. Per family: IQM error <= re-autotuned ZN and <= "
             f"{ORACLE_FACTOR:g} x the per-condition oracle on every condition (the better of "
             "oracle and oracle-final where both ran), every run stable (max error < 2 mm).", "",
             "| method | family | verdict | conditions (IQM mm vs ZN, oracle) |",
             "|---|---|---|---|"]
    for m, fams in verdicts(rows).items():
        if m in FIXED and m != "oracle-nominal":  # the non-adaptive bar is judged too
            continue
        for fam, d in fams.items():
            cells = "; ".join(f"{ch['condition']} {_fmt(ch['iqm_mm'])} vs {_fmt(ch['zn_mm'])}, "
                              f"{_fmt(ch['oracle_mm'])}{'' if ch['stable'] else ' UNSTABLE'}"
                              for ch in d["conditions"])
            lines.append(f"| {m} | {fam} | **{'met' if d['meets'] else 'missed'}** | {cells} |")
    lines += ["", "Paired across conditions x training seeds (one pair per condition and policy; "
              "its error the mean over evaluation seeds): geometric-mean error ratio [95 % "
              "bootstrap CI], Wilcoxon signed-rank p, pairs better / equal / worse.", "",
              "| method | against | pairs | ratio | 95 % CI | p | better / equal / worse |",
              "|---|---|---|---|---|---|---|"]
    learned = sorted({r["method"] for r in rows} - set(FIXED))
    for m in learned:
        for against in ("zn", "fuzzy", "oracle", "oracle-final", "oracle-nominal"):
            pr = paired(rows, m, against)
            if pr:
                lines.append(f"| {m} | {against} | {pr['pairs']} | {pr['geo_ratio']:.3f} | "
                             f"[{pr['ci'][0]:.3f}, {pr['ci'][1]:.3f}] | {pr['wilcoxon_p']:.2g} | "
                             f"{pr['wins']} / {pr['ties']} / {pr['losses']} |")
    lines += ["", "Per training seed, over the suite's conditions: geometric-mean error ratio to "
              "ZN, conditions won (and tied), stability.", "",
              "| method | training seed | ratio to ZN | won (tied) | stable everywhere | worst max error "
              "(mm) |", "|---|---|---|---|---|---|"]
    for r in seed_table(rows):
        lines.append(f"| {r['method']} | {r['train_seed']} | {r['geo_ratio']:.3f} | "
                     f"{r['wins']}/{r['conditions']} ({r['ties']}) | "
                     f"{'yes' if r['stable'] else '**no**'} | "
                     f"{r['max_error_mm']:.3f} |")
    table = gain_table(rows)
    if table:
        order = {c: i for i, c in enumerate(FAMILY_OF)}
        conds = sorted(dict.fromkeys(c for t in table for c in t["gains"]),
                       key=lambda c: order.get(c, len(order)))
        cols = [f"{t['method']} s{t['train_seed']}" if t["method"] in learned else t["method"]
                for t in table]
        lines += ["", "Final axial gains (kp, ki, kd) per condition, from each method's first "
                  "evaluation seed: a policy that adapts ends at different gains on different "
                  "conditions; the last row counts the distinct gain sets its runs ended at.", "",
                  "| condition | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
        for c in conds:
            cells = [", ".join(f"{g:.3g}" for g in t["gains"][c]) if c in t["gains"] else "-"
                     for t in table]
            lines.append(f"| {c} | " + " | ".join(cells) + " |")
        lines.append("| distinct / runs | " + " | ".join(f"{t['distinct']} / {t['runs']}"
                                                        for t in table) + " |")
    return lines


def find_benchmarks(root: Path) -> list[Path]:
    """Benchmark output folders under ``root`` (2 levels deep): a results.csv with a
    ``family`` and a ``train_seed`` column."""
    folders = [root, *sorted(p for p in root.glob("*") if p.is_dir()),
               *sorted(p for p in root.glob("*/*") if p.is_dir())]
    out = []
    for f in folders:
        res = f / "results.csv"
        if res.is_file():
            with res.open() as fh:
                header = fh.readline().strip().split(",")
            if "family" in header and "train_seed" in header:
                out.append(f)
    return out


def profiles_png(rows: list[dict[str, Any]], path: Path) -> Path:
    """Performance profiles of the oracle-normalised score (runs x conditions)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import library as rly

    vo = normalised(rows, "oracle")
    conds = [c for c in FAMILY_OF if all(c in vo.get(m, {}) for m in vo)]
    score = {}
    for m, per in vo.items():
        if m == "oracle" or not conds:
            continue
        n = min(len(per[c]) for c in conds)
        score[m] = np.stack([per[c][:n] for c in conds], axis=1)
    taus = np.linspace(0.0, 1.5, 61)
    fig, ax = plt.subplots(figsize=(6.4, 4.2), layout="constrained")
    if score:
        with _global_rng(0):
            dist, cis = rly.create_performance_profile(score, taus)
        colors = plt.get_cmap("tab10").colors  # ten colours, then the next line style
        for i, m in enumerate(score):
            c, ls = colors[i % 10], ("-", "--", ":")[i // 10 % 3]
            ax.plot(taus, dist[m], label=m, color=c, linestyle=ls)
            ax.fill_between(taus, cis[m][0], cis[m][1], alpha=0.15, color=c)
    ax.set(xlabel="tau: oracle's error / the method's (1 = the best fixed PID)",
           ylabel="fraction of runs with score > tau", title="Performance profiles (all conditions)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_outputs(rows: list[dict[str, Any]], out: Path) -> Path:
    """``table.md`` and ``profiles.png`` into ``out``; returns the table's path."""
    from tuner.files import atomic_write

    path = Path(out) / "table.md"
    with atomic_write(path) as fh:
        fh.write(table_md(rows))
    profiles_png(rows, Path(out) / "profiles.png")
    return path
