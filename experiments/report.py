"""``cathlab report DIR``: what our runs say about each of the paper's claims, from the CSVs.

Reads the outputs of :mod:`experiments.reproduce` and :mod:`experiments.sweep` found in DIR and
writes ``DIR/report.md`` (plots embedded by relative path). Layout of DIR: an output folder is
recognised by its ``meta.json`` (``"kind": "reproduce"`` or ``"sweep"``), or failing that by
the header of its ``results.csv``; DIR itself and its subfolders up to two levels deep are
searched, e.g.::

    DIR/
      reproduce/   results.csv errors.csv table.md fig5.png training.csv meta.json
      sweep/       results.csv errors.csv error_vs_delay_slave.png ... meta.json
      sweep-zenoh/ results.csv ...            (optional: zenoh cells, compared with lockstep)
      training.json                           (optional: a DRL training curve, see below)

At most one reproduction is used (the first in sorted path order); every sweep folder's rows
are pooled.

The claims and how each is judged (verdict: confirmed / refuted / inconclusive):

1. **The error table** (DRL 0.003 vs ZN 0.012 vs fuzzy 0.015 mm: DRL beats both). Paired per
   setpoint (trial k uses seed k for every method, so the setpoints match): the mean difference
   DRL - other, its 95 % cluster-bootstrap CI (resampling trials), the Wilcoxon signed-rank test
   on the per-setpoint differences and the trials won. Confirmed when DRL is significantly lower
   than both, refuted when it is significantly higher than either.
2. **Convergence in 20 episodes.** From the DRL training curve (``training.csv`` written by the
   reproduction from the policy's metadata, or a ``training.json`` in DIR: a list of per-episode
   dicts with ``mean_last10_final_error_mm`` / ``final_error_mm`` and ``terminated``, or
   ``{"metrics": [...]}``; failing both, the training metrics in the policy file the
   reproduction named, or ``policies/paper-drl.pt``, read with ``tuner.drl``'s ``load_policy``;
   JSON and policy curves are converted to ``DIR/training.csv`` first). The curve has settled
   at episode E when the trailing 5-episode rolling median of the per-episode error stays within
   2 x the final level (median of the last 5 episodes) from E on. Confirmed when E <= 20 with 5
   settled episodes in the run, learning visible (final level below the first episode's) and no
   unstable episode after E; refuted when the paper's 20-episode budget was used and the curve
   had not settled by then; inconclusive otherwise (or when there is no curve).
3. **Robustness under communication issues** ("DRL stays good where classical methods fail").
   From the lockstep sweep rows: per topology and network condition, a classical method (zn,
   fuzzy) *fails* when at least half of its seeds go unstable (max error > 2 mm). At each such
   (condition, method), DRL *stays good* when fewer than half of its seeds are unstable and it is
   significantly better than that method (paired per setpoint, cluster bootstrap over seeds,
   Wilcoxon). Confirmed when DRL stays good at every failure, refuted when at none, inconclusive
   when at some, or when no classical method failed within the grid.

Every number in report.md comes from the CSVs (or is one of the paper's numbers or the report's
constants in :data:`REPORT_CONSTANTS`); the tests parse the report and check this.
"""

from __future__ import annotations

import csv
import json
import math
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from experiments import stats as st
from experiments.provenance import shipped_note, shipped_source_of_curve
from experiments.reproduce import (
    DEFAULT_POLICY,
    LABELS,
    METHODS,
    PAPER,
    TRAINING_FIELDS,
    pooled,
    resolve_path,
    training_rows,
    training_rows_from,
    write_csv_atomic,
)
from experiments.sweep_plot import CI_METHOD, condition_means

#: Episodes the paper's training took (claim 2).
PAPER_EPISODES = 20
#: Numbers the report prints that are not measured: the paper's figures, the claim numbers, the
#: statistical settings. Anything else in report.md is computed from the CSVs.
REPORT_CONSTANTS = (0.003, 0.0058, 0.012, 0.009, 0.015, 0.011, 0.1, 0.05, 1, 2, 3, 5, 10, 20, 95,
                    100, st.ALPHA, st.CONFIDENCE * 100, st.UNSTABLE_MM, st.CONV_WINDOW,
                    st.CONV_FACTOR, PAPER_EPISODES, st.MIN_CI_GROUPS)
CLASSICAL = ("zn", "fuzzy")


def fmt(x: float) -> str:
    """A measured number (4 significant digits); NaN as n/a."""
    return "n/a" if not math.isfinite(x) else f"{x:.4g}"


def fmt_p(p: float) -> str:
    """A p-value (3 significant digits)."""
    return "n/a" if not math.isfinite(p) else f"{p:.3g}"


def fmt_axis(x: str | float) -> str:
    """An axis value from the CSV (``100.0`` -> ``100``)."""
    return f"{float(x):g}"


def bold(v: str) -> str:
    """Markdown bold (how verdicts are printed)."""
    return f"**{v}**"


# -- finding the inputs ------------------------------------------------------------------
def read_csv(path: Path) -> list[dict[str, str]]:
    """All rows of a CSV as dicts of strings."""
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def _kind(folder: Path) -> str | None:
    meta = folder / "meta.json"
    if meta.is_file():
        try:
            k = json.loads(meta.read_text()).get("kind")
            if k in ("reproduce", "sweep"):
                return k
        except (json.JSONDecodeError, OSError, AttributeError):
            pass
    res = folder / "results.csv"
    if res.is_file():
        with res.open() as fh:
            header = fh.readline().strip().split(",")
        if "trial" in header:
            return "reproduce"
        if "transport" in header:
            return "sweep"
    return None


def find_outputs(root: Path) -> tuple[Path | None, list[Path]]:
    """(the reproduction folder or None, the sweep folders) under ``root`` (2 levels deep)."""
    folders = [root] + sorted(p for p in root.glob("*") if p.is_dir()) + \
        sorted(p for p in root.glob("*/*") if p.is_dir())
    repro, sweeps = None, []
    for f in folders:
        k = _kind(f)
        if k == "reproduce" and repro is None:
            repro = f
        elif k == "sweep":
            sweeps.append(f)
    return repro, sweeps


def _meta(folder: Path | None) -> dict:
    try:
        return json.loads((folder / "meta.json").read_text()) if folder else {}
    except (OSError, json.JSONDecodeError):
        return {}


def _rel(root: Path, p: Path) -> str:
    return os.path.relpath(p, root)


# -- claim 1 ----------------------------------------------------------------------------
@dataclass
class Comparison:
    """One paired comparison A vs B and its verdict for the claim "A is lower"."""

    a: str
    b: str
    result: st.PairedResult
    verdict: str


def paired_by(errors: list[dict[str, str]], a: str, b: str, group: str,
              where: dict[str, str] | None = None) -> tuple[list[float], list[float], list[str]]:
    """Final errors of methods ``a`` and ``b`` paired by (``group``, setpoint), sorted, with the
    group label of each pair; ``where`` restricts to rows whose fields equal the given values."""
    def pick(m: str) -> dict[tuple[str, int], float]:
        out = {}
        for e in errors:
            if e["method"] != m or any(e.get(k) != v for k, v in (where or {}).items()):
                continue
            out[(e[group], int(e["setpoint"]))] = float(e["final_error_mm"])
        return out

    xa, xb = pick(a), pick(b)
    keys = sorted(set(xa) & set(xb), key=lambda k: (float(k[0]), k[1]))
    return [xa[k] for k in keys], [xb[k] for k in keys], [k[0] for k in keys]


def compare(errors: list[dict[str, str]], a: str, b: str, group: str,
            where: dict[str, str] | None = None) -> Comparison | None:
    """Paired comparison of ``a`` vs ``b`` (see :func:`paired_by`); ``None`` without pairs."""
    xa, xb, g = paired_by(errors, a, b, group, where)
    if not xa:
        return None
    r = st.paired_comparison(xa, xb, groups=g, seed=0)
    return Comparison(a, b, r, st.verdict(r))


def comparison_table(comps: Sequence[Comparison], group_name: str, with_verdict: bool = True) -> str:
    """Markdown table of paired comparisons."""
    head = (f"| comparison | pairs | {group_name} | mean A (mm) | mean B (mm) | mean A − B (mm) | "
            f"95 % CI of A − B | Wilcoxon p | {group_name} won by A |"
            + (" verdict |" if with_verdict else ""))
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for c in comps:
        r = c.result
        lines.append(f"| {c.a} vs {c.b} | {r.n} | {r.n_groups} | {fmt(r.mean_a)} | {fmt(r.mean_b)} | "
                     f"{fmt(r.mean_diff)} | [{fmt(r.ci_lo)}, {fmt(r.ci_hi)}] | {fmt_p(r.p_value)} | "
                     f"{r.groups_won} of {r.n_groups} |" + (f" {c.verdict} |" if with_verdict else ""))
    return "\n".join(lines)


def few_groups_note(n_groups: Sequence[int], what: str) -> list[str]:
    """A warning line when an interval rests on fewer than ``st.MIN_CI_GROUPS`` groups."""
    few = min(n_groups, default=st.MIN_CI_GROUPS)
    if few >= st.MIN_CI_GROUPS:
        return []
    return [f"⚠ Only {few} {what} behind some intervals above, fewer than {st.MIN_CI_GROUPS}: "
            "those CIs are indicative at best (one gives a zero-width interval); run more "
            f"{what} for a CI worth reading.", ""]


def claim1(root: Path, repro: Path | None) -> tuple[str, list[str]]:
    """Verdict and markdown lines of claim 1."""
    lines = ["## Claim (1): the error table", "",
             "The paper: DRL 0.003 ± 0.0058 mm, Ziegler-Nichols 0.012 ± 0.009 mm, fuzzy 0.015 ± 0.011 mm "
             "(mean ± std of the final error, 10 trials of 100 setpoints ~ N(0.1, 0.05) mm): DRL beats "
             "both.", ""]
    if repro is None:
        lines += ["No reproduction output found.", "", f"Verdict: {bold(st.INCONCLUSIVE)} (nothing to "
                  "judge from)."]
        return st.INCONCLUSIVE, lines
    rows, errors = read_csv(repro / "results.csv"), read_csv(repro / "errors.csv")
    methods = [m for m in METHODS if any(r["method"] == m for r in rows)]
    trials = sorted({int(r["trial"]) for r in rows})
    n_sp = sorted({int(r["n"]) for r in rows})
    lines += [f"Ours (`{_rel(root, repro)}`): {len(trials)} trials (seeds {trials[0]} to {trials[-1]}) "
              f"of {'/'.join(str(n) for n in n_sp)} setpoints per method.", "",
              "| method | final error (mm), mean ± std | RMS (mm) | max final error (mm) | setpoints | "
              "paper: final error (mm), mean ± std |", "|---|---|---|---|---|---|"]
    for m in methods:
        p = pooled(rows, errors, m)
        paper = f"{PAPER[m][0]} ± {PAPER[m][1]}" if m in PAPER else "not reported"
        lines.append(f"| {m} ({LABELS[m]}) | {fmt(p['mean'])} ± {fmt(p['std'])} | {fmt(p['rms'])} | "
                     f"{fmt(p['max'])} | {p['n']} | {paper} |")
    lines.append("")
    if (repro / "fig5.png").is_file():
        lines += [f"![analogue of the paper's Fig. 5]({_rel(root, repro / 'fig5.png')})", ""]
    meta = _meta(repro)
    for note in meta.get("notes", []):
        lines += [f"Note from the run: `{note}`", ""]
    if "drl" not in methods:
        lines += [f"Verdict: {bold(st.INCONCLUSIVE)}: DRL was not run, so it cannot be compared."]
        return st.INCONCLUSIVE, lines
    comps = [c for c in (compare(errors, "drl", b, "trial") for b in CLASSICAL if b in methods) if c]
    context = [c for c in (compare(errors, "drl", b, "trial") for b in ("fixed", "optimal")
                           if b in methods) if c]
    lines += ["Paired per setpoint (same seed, same setpoints), A − B < 0 means DRL is better:", "",
              comparison_table(comps, "trials"), "",
              *few_groups_note([c.result.n_groups for c in comps + context], "trials")]
    if context:
        lines += ["For context (not part of the claim):", "", comparison_table(context, "trials", False), ""]
    missing = [b for b in CLASSICAL if b not in methods]
    v = st.combine([c.verdict for c in comps]) if not missing else (
        st.REFUTED if any(c.verdict == st.REFUTED for c in comps) else st.INCONCLUSIVE)
    parts = [f"DRL − {c.b} = {fmt(c.result.mean_diff)} mm, 95 % CI [{fmt(c.result.ci_lo)}, "
             f"{fmt(c.result.ci_hi)}], p = {fmt_p(c.result.p_value)} ({c.verdict})" for c in comps]
    why = "; ".join(parts) + (f"; not run: {', '.join(missing)}" if missing else "")
    lines += [f"Verdict: {bold(v)}: {why}."]
    return v, lines


# -- claim 2 ----------------------------------------------------------------------------
def training_source(root: Path, repro: Path | None) -> tuple[Path | None, str]:
    """The training curve CSV and where it came from (a JSON or policy curve is converted
    to ``root/training.csv``), or ``None`` and why there is none."""
    for folder in [f for f in (repro, root) if f is not None]:
        if (folder / "training.csv").is_file():
            return folder / "training.csv", "as found"
    for folder in [f for f in (root, repro) if f is not None]:
        j = folder / "training.json"
        if j.is_file():
            try:
                doc = json.loads(j.read_text())
            except (OSError, json.JSONDecodeError) as exc:
                return None, f"{j.name} is not readable JSON ({exc})"
            eps = doc.get("metrics", doc.get("episodes")) if isinstance(doc, dict) else doc
            rows = training_rows_from(eps or [])
            if not rows:
                return None, f"{j.name} holds no per-episode metrics"
            return (write_csv_atomic(root / "training.csv", TRAINING_FIELDS, rows),
                    f"converted from `{_rel(root, j)}`")
    named = _meta(repro).get("arguments", {}).get("policy") if repro is not None else None
    for cand in dict.fromkeys(p for p in (named, str(DEFAULT_POLICY)) if p):
        policy = resolve_path(cand)
        if policy.is_file():
            rows = training_rows(policy)
            if rows:
                return (write_csv_atomic(root / "training.csv", TRAINING_FIELDS, rows),
                        f"read from the metadata of policy file `{cand}`")
    return None, ("no training curve: no training.csv or training.json here, and no policy file "
                  "with training metrics")


def claim2(root: Path, repro: Path | None) -> tuple[str, list[str]]:
    """Verdict and markdown lines of claim 2 (training convergence)."""
    lines = ["## Claim (2): training converges in 20 episodes", "",
             "The paper: \"the learning process converged in 20 episodes with an intra-episodic "
             "learning iteration of 100 step units\".", ""]
    path, why = training_source(root, repro)
    if path is None:
        lines += [f"Verdict: {bold(st.INCONCLUSIVE)}: {why}."]
        return st.INCONCLUSIVE, lines
    rows = read_csv(path)
    shipped = shipped_source_of_curve(rows)
    y = [float(r["mean_last10_final_error_mm"]) for r in rows]
    term = [r["terminated"] in ("1", "True", "true") for r in rows]
    c = st.convergence(y, term)
    lines += [f"Curve: `{_rel(root, path)}` ({why}), {c.episodes} episodes; per episode the mean "
              "final error "
              "of its last ten tuning windows (mm):", "",
              "| episode | " + " | ".join(r["episode"] for r in rows) + " |",
              "|---|" + "---|" * len(rows),
              "| error (mm) | " + " | ".join(fmt(v) for v in y) + " |",
              "| unstable | " + " | ".join("yes" if t else "" for t in term) + " |", "",
              f"Criterion: settled from the first episode whose trailing {st.CONV_WINDOW}-episode rolling "
              f"median stays within {st.CONV_FACTOR:g} × the final level (median of the last "
              f"{st.CONV_WINDOW} episodes) to the end.", ""]
    learned = c.final_level < c.first_level
    room = c.episode is not None and c.episode <= c.episodes - st.CONV_WINDOW + 1
    facts = (f"final level {fmt(c.final_level)} mm (first episode {fmt(c.first_level)} mm); settled "
             f"from episode {c.episode} of {c.episodes}; {c.unstable_after} unstable episode(s) from "
             "then on")
    if room and learned and c.episode <= PAPER_EPISODES and c.unstable_after == 0:
        v, why = st.CONFIRMED, facts
    elif room and learned and c.episode <= PAPER_EPISODES:
        v, why = st.INCONCLUSIVE, facts + ": the error settled, but training is not stable after it"
    elif c.episodes >= PAPER_EPISODES and not (room and c.episode <= PAPER_EPISODES):
        v, why = st.REFUTED, facts + ": not settled within the paper's budget"
    else:
        v, why = st.INCONCLUSIVE, facts + (": no learning visible" if not learned else
                                           ": too few episodes to tell")
    if shipped is not None:
        lines += [shipped_note(shipped), ""]
    lines += [f"Verdict: {bold(v)}: {why}."]
    return v, lines


# -- claim 3 ----------------------------------------------------------------------------
@dataclass
class Failure:
    """A classical method failing at one condition, and how DRL did there."""

    topology: str
    condition: tuple[str, str, str]
    method: str
    unstable: int
    n: int
    drl_unstable: int | None
    drl_n: int | None
    comparison: Comparison | None
    drl_good: bool = field(default=False)


def claim3(root: Path, sweeps: list[Path]) -> tuple[str, list[str]]:
    """Verdict and markdown lines of claim 3 (robustness to the network)."""
    lines = ["## Claim (3): robustness under communication issues", "",
             "The paper: the DRL-PID \"can be applied in the presence of communication issues where both "
             "classical and conventional methods fail\".", ""]
    rows, errors = [], []
    for s in sweeps:
        rows += [r for r in read_csv(s / "results.csv") if r["transport"] == "lockstep"]
        if (s / "errors.csv").is_file():
            errors += [e for e in read_csv(s / "errors.csv") if e["transport"] == "lockstep"]
    if not rows:
        lines += [f"Verdict: {bold(st.INCONCLUSIVE)}: no lockstep sweep output found."]
        return st.INCONCLUSIVE, lines
    cond = condition_means(rows)
    methods = [m for m in METHODS if any(r["method"] == m for r in rows)]
    lines += [f"Sweep rows: {len(rows)} (from {', '.join(f'`{_rel(root, s)}`' for s in sweeps)}); "
              f"methods {', '.join(methods)}. A run is unstable when its max error exceeds "
              f"{st.UNSTABLE_MM:g} mm; a method fails at a condition when at least half of its seeds "
              "are unstable.", ""]
    for s in sweeps:
        for note in _meta(s).get("notes", []):
            lines += [f"Note from the sweep: `{note}`", ""]
    failures: list[Failure] = []
    for topo in [t for t in ("slave", "master") if any(k[1] == t for k in cond)]:
        lines += [f"### Topology `{topo}`", ""]
        for s in sweeps:
            img = s / f"error_vs_delay_{topo}.png"
            if img.is_file():
                lines += [f"![final error vs delay, topology {topo}]({_rel(root, img)})", ""]
        conds = sorted({k[3:6] for k in cond if k[1] == topo}, key=lambda c: tuple(map(float, c)))
        head = "| delay (ms) | jitter (ms) | loss | " + " | ".join(
            f"{m}: mean final error (mm) [95 % CI], unstable" for m in methods) + " |"
        lines += [f"Intervals: {CI_METHOD}.", "", head, "|" + "---|" * (3 + len(methods))]
        for c in conds:
            cells = []
            for m in methods:
                d = cond.get(("lockstep", topo, m, *c))
                cells.append("" if d is None else f"{fmt(d['mean'])} [{fmt(d['lo'])}, {fmt(d['hi'])}], "
                             f"{d['unstable']} of {d['n']}")
            lines.append(f"| {fmt_axis(c[0])} | {fmt_axis(c[1])} | {fmt_axis(c[2])} | "
                         + " | ".join(cells) + " |")
        lines.append("")
        lines += few_groups_note([d["n"] for k, d in cond.items() if k[1] == topo], "seeds")
        if "drl" not in methods:
            continue
        comps_rows = []
        for c in conds:
            where = {"topology": topo, "delay_ms": c[0], "jitter_ms": c[1], "loss": c[2]}
            for b in [m for m in CLASSICAL if m in methods]:
                comp = compare(errors, "drl", b, "seed", where)
                if comp is not None:
                    comps_rows.append((c, comp))
                dc = cond.get(("lockstep", topo, b, *c))
                dd = cond.get(("lockstep", topo, "drl", *c))
                if dc is not None and dc["unstable"] * 2 >= dc["n"]:
                    f = Failure(topo, c, b, dc["unstable"], dc["n"], dd and dd["unstable"], dd and dd["n"],
                                comp)
                    f.drl_good = (dd is not None and dd["unstable"] * 2 < dd["n"] and comp is not None
                                  and comp.verdict == st.CONFIRMED)
                    failures.append(f)
        if comps_rows:
            head = ("| delay (ms) | jitter (ms) | loss | comparison | pairs | seeds | "
                    "mean DRL − other (mm) | 95 % CI | Wilcoxon p | seeds won by DRL | DRL better? |")
            lines += ["Paired per setpoint (same seed, same setpoints; cluster bootstrap over seeds):", "",
                      head, "|" + "---|" * 11]
            for c, comp in comps_rows:
                r = comp.result
                lines.append(f"| {fmt_axis(c[0])} | {fmt_axis(c[1])} | {fmt_axis(c[2])} | "
                             f"drl vs {comp.b} | {r.n} | {r.n_groups} | {fmt(r.mean_diff)} | "
                             f"[{fmt(r.ci_lo)}, {fmt(r.ci_hi)}] | "
                             f"{fmt_p(r.p_value)} | {r.groups_won} of {r.n_groups} | {comp.verdict} |")
            lines.append("")
    if "drl" not in methods:
        v, why = st.INCONCLUSIVE, "DRL is not in the sweep"
    elif not any(m in methods for m in CLASSICAL):
        v, why = st.INCONCLUSIVE, "neither zn nor fuzzy is in the sweep"
    elif not failures:
        v, why = (st.INCONCLUSIVE,
                  "no classical method failed anywhere in the grid, so the claim is not tested")
    else:
        good = [f for f in failures if f.drl_good]
        v = st.CONFIRMED if len(good) == len(failures) else st.REFUTED if not good else st.INCONCLUSIVE
        lines += ["Where a classical method fails:", "",
                  "| topology | delay (ms) | jitter (ms) | loss | failing method | its unstable seeds | "
                  "DRL unstable seeds | mean DRL − method (mm) | Wilcoxon p | DRL stays good? |",
                  "|" + "---|" * 10]
        for f in failures:
            r = f.comparison.result if f.comparison else None
            lines.append(f"| {f.topology} | {fmt_axis(f.condition[0])} | {fmt_axis(f.condition[1])} | "
                         f"{fmt_axis(f.condition[2])} | {f.method} | {f.unstable} of {f.n} | "
                         + ("not run" if f.drl_n is None else f"{f.drl_unstable} of {f.drl_n}") + " | "
                         + (f"{fmt(r.mean_diff)} | {fmt_p(r.p_value)}" if r else "n/a | n/a") + " | "
                         + ("yes" if f.drl_good else "no") + " |")
        lines.append("")
        n_drl_bad = sum(1 for f in failures if f.drl_n is not None and f.drl_unstable * 2 >= f.drl_n)
        why = (f"DRL stays good at {len(good)} of {len(failures)} (condition, method) pairs where a "
               f"classical method fails; at {n_drl_bad} of them DRL fails too")
    lines += [f"Verdict: {bold(v)}: {why}."]
    return v, lines


def transport_check(root: Path, sweeps: list[Path]) -> list[str]:
    """Zenoh cells beside the same lockstep cells, if any sweep has both."""
    rows = [r for s in sweeps for r in read_csv(s / "results.csv")]
    lock = {tuple(r[k] for k in ("topology", "method", "delay_ms", "jitter_ms", "loss", "seed")): r
            for r in rows if r["transport"] == "lockstep"}
    pairs = []
    for r in rows:
        if r["transport"] != "zenoh":
            continue
        k = tuple(r[f] for f in ("topology", "method", "delay_ms", "jitter_ms", "loss", "seed"))
        if k in lock:
            pairs.append((k, lock[k], r))
    if not pairs:
        return []
    lines = ["## Transport check: real processes over Zenoh vs lockstep", "",
             "| topology | method | delay (ms) | seed | lockstep RMS (mm) | zenoh RMS (mm) | lockstep final "
             "error (mm) | zenoh final error (mm) |", "|---|---|---|---|---|---|---|---|"]
    for k, a, b in pairs:
        lines.append(f"| {k[0]} | {k[1]} | {fmt_axis(k[2])} | {k[5]} | {fmt(float(a['rms_mm']))} | "
                     f"{fmt(float(b['rms_mm']))} | {fmt(float(a['final_mean_mm']))} | "
                     f"{fmt(float(b['final_mean_mm']))} |")
    return lines + [""]


def report(dir: Path) -> Path:
    """Write ``DIR/report.md`` from the outputs found in DIR; return its path."""
    root = Path(dir)
    if not root.is_dir():
        raise ValueError(f"report: {root} is not a folder")
    repro, sweeps = find_outputs(root)
    from experiments.bench_report import find_benchmarks, report_lines

    benches = find_benchmarks(root)
    if repro is None and not sweeps and not benches:
        raise ValueError(f"report: no reproduce, sweep or benchmark output under {root} "
                         "(expected a folder with meta.json and results.csv)")
    bench = [line for b in benches for line in ["", *report_lines(b, _rel(root, b))]]
    if repro is None and not sweeps:
        path = root / "report.md"
        path.write_text("\n".join(["# cathlab: the adaptive DRL-PID benchmark", *bench]) + "\n")
        return path
    v1, l1 = claim1(root, repro)
    v2, l2 = claim2(root, repro)
    v3, l3 = claim3(root, sweeps)
    shipped = any(line.startswith("**From a shipped artefact**") for line in l2)
    v2_cell = bold(v2) + (" (from a shipped artefact, not this run)" if shipped else "")
    lines = ["# cathlab: what our runs say about the paper's claims", "",
             "Omisore et al., DRL-PID for a robotic catheter system. Every number below is computed from "
             "the CSVs in this folder (the paper's numbers are quoted as printed). Statistics: paired "
             "differences, Wilcoxon signed-rank test (two-sided, α = 0.05) and 95 % percentile bootstrap "
             "CIs of the mean difference, resampling whole trials / seeds.", "",
             "| claim | verdict |", "|---|---|",
             f"| (1) DRL's final error is below Ziegler-Nichols' and fuzzy's (0.003 vs 0.012 vs 0.015 mm) | "
             f"{bold(v1)} |",
             f"| (2) training converges in 20 episodes | {v2_cell} |",
             f"| (3) DRL stays good under communication issues where classical methods fail | {bold(v3)} |",
             "", *l1, "", *l2, "", *l3, "", *transport_check(root, sweeps), *bench]
    path = root / "report.md"
    path.write_text("\n".join(lines).rstrip() + "\n")
    return path


if __name__ == "__main__":  # ``python -m experiments.report``: a shim onto the command line
    from cathlab.cli import main as cathlab_main

    sys.exit(cathlab_main(["report", *sys.argv[1:]]))
