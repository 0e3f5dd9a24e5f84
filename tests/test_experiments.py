"""The experiment layer: reproduction, sweeps (resume, zenoh cells), statistics and the report.

The report's rule "no number is invented" is tested by parsing every number out of report.md
and checking it against values recomputed here, independently, from the CSVs.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as sps

from cathlab.cli import main as cathlab_main
from cathlab.lockstep import run_lockstep
from cathlab.scenario import load_scenario
from cathlab.tuners import build_tuner, tune
from experiments import report as rp
from experiments import reproduce as rep
from experiments import stats as st
from experiments import sweep as sw

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper.toml"


def read(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


# -- fixtures: one tiny reproduction and one small sweep, shared ------------------------
@pytest.fixture(scope="module")
def repro_dir(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("repro") / "reproduce"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rep.reproduce(trials=2, setpoints=3, out=out, methods=("drl", "fixed", "zn", "fuzzy", "optimal"),
                      policy=out.parent / "no-such-policy.pt", jobs=2, optimal_maxiter=1,
                      optimal_popsize=2, progress=False)
    return out, buf.getvalue()


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sweep") / "sweep"
    sw.sweep("small", out, jobs=2, progress=False, say=lambda _m: None)
    return out


# -- statistics -------------------------------------------------------------------------
def test_paired_comparison_matches_scipy() -> None:
    rng = np.random.default_rng(3)
    a = rng.gamma(2.0, 0.003, 60)
    b = a + rng.normal(0.002, 0.002, 60)
    groups = np.repeat(np.arange(6), 10)
    r = st.paired_comparison(a, b, groups=groups, seed=0)
    assert r.p_value == pytest.approx(sps.wilcoxon(a - b).pvalue, rel=1e-12)
    assert r.mean_diff == pytest.approx(float(np.mean(a - b)))
    assert r.ci_lo < r.mean_diff < r.ci_hi
    assert st.paired_comparison(a, b, groups=groups, seed=0) == r  # deterministic
    assert st.verdict(r) == st.CONFIRMED
    assert st.verdict(st.paired_comparison(b, a, groups=groups)) == st.REFUTED
    same = st.paired_comparison(a, a)
    assert same.p_value == 1.0 and st.verdict(same) == st.INCONCLUSIVE


def test_t_ci_and_convergence() -> None:
    m, lo, hi = st.t_ci([1.0, 2.0, 4.0])
    half = sps.t.ppf(0.975, 2) * np.std([1.0, 2.0, 4.0], ddof=1) / math.sqrt(3)
    assert (lo, hi) == pytest.approx((m - half, m + half))
    c = st.convergence([0.03, 0.02, 0.01, 0.003, 0.003, 0.003, 0.003, 0.003, 0.9, 0.003],
                       [False] * 8 + [True, False])
    assert c.episode == 6 and c.unstable_after == 1


# -- reproduce --------------------------------------------------------------------------
def test_reproduce_tiny_writes_files_and_its_table_equals_direct_runs(repro_dir) -> None:
    out, printed = repro_dir
    for f in ("results.csv", "errors.csv", "table.md", "fig5.png", "meta.json"):
        assert (out / f).is_file(), f
    meta = json.loads((out / "meta.json").read_text())
    assert meta["methods_run"] == ["zn", "fuzzy", "fixed", "optimal"]
    assert any("drl skipped" in n for n in meta["notes"]) and "drl skipped" in printed
    assert meta["tuned"]["optimal"]["training_seed"] == 1000

    base = load_scenario(PAPER, overrides=["setpoints.count=3"])
    zn_gains, _ = tune(base, "zn")
    assert meta["tuned"]["zn"]["gains_axial"] == list(zn_gains["axial"].as_tuple())
    rows = read(out / "results.csv")
    table = (out / "table.md").read_text()
    for m in ("fixed", "zn", "fuzzy", "optimal"):
        ov = rep.gain_overrides(meta["tuned"][m]["gains_axial"]) if m in ("zn", "optimal") else []
        scen = base.with_overrides(ov)
        fe, rms = [], []
        for k in (0, 1):
            tuner = build_tuner("fuzzy" if m == "fuzzy" else "fixed", scen)
            r = run_lockstep(scen, tuner=tuner, seed=k)
            got = next(x for x in rows if x["method"] == m and x["trial"] == str(k))
            assert float(got["final_mean_mm"]) == r.metrics.final_errors_mm().mean()
            assert float(got["rms_mm"]) == r.metrics.rms_error_mm
            fe += r.metrics.final_errors_mm().tolist()
            rms.append(r.metrics.rms_error_mm)
        fe = np.array(fe)
        line = next(ln for ln in table.splitlines() if ln.startswith(f"| {m} "))
        want = (f"{rep.fmt(fe.mean())} ± {rep.fmt(fe.std())} | {rep.fmt(math.sqrt(np.mean(np.square(rms))))}"
                f" | {rep.fmt(fe.max())} | 6 |")
        assert want in line, (m, line, want)
    assert "0.012 ± 0.009" in table and "not reported" in table
    errors = read(out / "errors.csv")
    assert len(errors) == 4 * 2 * 3
    # paired: the same setpoints for every method within a trial
    sp = {(e["trial"], e["setpoint"]): e["setpoint_mm"] for e in errors if e["method"] == "fixed"}
    assert all(sp[(e["trial"], e["setpoint"])] == e["setpoint_mm"] for e in errors)


# -- sweep ------------------------------------------------------------------------------
def test_sweep_small_writes_csv_and_plots(sweep_dir: Path) -> None:
    rows = read(sweep_dir / "results.csv")
    assert len(rows) == 2 * 2 * 2 * 2
    assert {r["topology"] for r in rows} == {"slave", "master"}
    for r in rows:
        assert r["unstable"] == str(int(float(r["max_error_mm"]) > 2.0))
    # the loop closed across 100 ms goes unstable; the slave-side PID does not
    assert all(r["unstable"] == "1" for r in rows if r["topology"] == "master" and r["delay_ms"] == "100.0")
    assert all(r["unstable"] == "0" for r in rows if r["topology"] == "slave")
    assert len(read(sweep_dir / "errors.csv")) == len(rows) * 5
    for topo in ("slave", "master"):
        assert (sweep_dir / f"error_vs_delay_{topo}.png").stat().st_size > 5000


def test_sweep_resume_after_interruption_gives_the_same_csv(sweep_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "again"
    shutil.copytree(sweep_dir, out)
    lines = (out / "results.csv").read_text().splitlines()
    keep = 1 + (len(lines) - 1) // 2
    # drop the last half and leave a half-written row, as a crash mid-write would
    (out / "results.csv").write_text("\n".join(lines[:keep]) + "\n" + lines[keep][:25])
    sw.sweep("small", out, jobs=2, progress=False, say=lambda _m: None)
    assert (out / "results.csv").read_bytes() == (sweep_dir / "results.csv").read_bytes()
    assert (out / "errors.csv").read_bytes() == (sweep_dir / "errors.csv").read_bytes()
    meta = json.loads((out / "meta.json").read_text())
    assert meta["cells_run"] == len(lines) - keep


def test_sweep_filters_records_and_runs_drl(tmp_path: Path) -> None:
    if rep.drl_unavailable(ROOT / rep.DEFAULT_POLICY):
        pytest.skip("no usable DRL policy")
    grid = tmp_path / "g.toml"
    grid.write_text('scenario = "paper"\nsetpoints = 3\ndelay_ms = [0, 50]\nmethods = ["drl", "fixed"]\n'
                    'seeds = [0]\n')
    sw.sweep(grid, tmp_path / "o", jobs=1, progress=False, only=["delay_ms=50"],
             record_cells=["method=fixed"], say=lambda _m: None)
    rows = read(tmp_path / "o" / "results.csv")
    assert sorted((r["method"], r["delay_ms"]) for r in rows) == [("drl", "50.0"), ("fixed", "50.0")]
    assert [p.name for p in (tmp_path / "o" / "recordings").iterdir()] == [
        "lockstep-slave-fixed-d50-j0-l0-s0.rrd"]


def test_bad_grid_and_missing_ray_fail_clearly(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('delay_ms = [0]\nmethods = ["magic"]\n')
    assert cathlab_main(["sweep", "--grid", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "methods" in capsys.readouterr().err
    try:
        import ray  # noqa: F401
    except ImportError:
        assert cathlab_main(["sweep", "--grid", "small", "--out", str(tmp_path / "r"), "--ray", "auto",
                        "--no-progress"]) == 2
        assert "pip install ray" in capsys.readouterr().err


@pytest.mark.slow
def test_zenoh_cell_agrees_with_lockstep(tmp_path: Path) -> None:
    grid = tmp_path / "z.toml"
    grid.write_text('scenario = "constant"\ndelay_ms = [100]\nmethods = ["fixed"]\nseeds = [0]\n')
    lock = read(sw.sweep(grid, tmp_path / "lock", jobs=1, progress=False, say=lambda _m: None))
    zen = read(sw.sweep(grid, tmp_path / "zen", transport="zenoh", progress=False, say=lambda _m: None))
    assert len(lock) == len(zen) == 1 and zen[0]["transport"] == "zenoh"
    for f in ("rms_mm", "iae_mm_s", "final_mean_mm"):
        a, b = float(lock[0][f]), float(zen[0][f])
        assert abs(b - a) <= 0.10 * abs(a), (f, a, b)


# -- report: every number from the CSVs --------------------------------------------------
NUM = re.compile(r"(?<![\w.])-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


def renderings(x: float) -> set[str]:
    out = {rp.fmt(x), rp.fmt_p(x), f"{x:g}"}
    if float(x).is_integer():
        out.add(str(int(x)))
    return out


def allowed_numbers(root: Path) -> set[str]:
    """Every number the report may print, recomputed here from the CSVs under ``root``."""
    allowed: set[str] = set()
    for c in rp.REPORT_CONSTANTS:
        allowed |= renderings(float(c))
    vals: list[float] = []

    def add(*xs: float) -> None:
        vals.extend(float(x) for x in xs)

    def paired(xa, xb, groups) -> None:
        d = np.asarray(xa) - np.asarray(xb)
        p = 1.0 if not np.any(d != 0) else (sps.wilcoxon(d).pvalue if d.size > 1 else math.nan)
        lo, hi = st.bootstrap_mean_ci(d, groups, seed=0)
        won = sum(np.mean(np.asarray(xa)[np.asarray(groups) == g]) < np.mean(np.asarray(xb)[np.asarray(groups) == g])
                  for g in set(groups))
        add(d.size, len(set(groups)), np.mean(xa), np.mean(xb), d.mean(), lo, hi, won)
        if math.isfinite(p):
            add(p)

    for csvf in root.rglob("*.csv"):
        rows = read(csvf)
        for r in rows:
            for v in r.values():
                try:
                    add(float(v))
                except ValueError:
                    pass
        add(len(rows))
        if csvf.name == "errors.csv" and "trial" in rows[0]:  # reproduction
            res = read(csvf.parent / "results.csv")
            methods = {r["method"] for r in rows}
            for m in methods:
                fe = np.array([float(r["final_error_mm"]) for r in rows if r["method"] == m])
                rms = np.array([float(r["rms_mm"]) for r in res if r["method"] == m])
                add(fe.mean(), fe.std(), fe.max(), math.sqrt(np.mean(rms ** 2)), fe.size, rms.size)
            for b in methods - {"drl"}:
                if "drl" not in methods:
                    continue
                da = {(r["trial"], r["setpoint"]): float(r["final_error_mm"]) for r in rows if r["method"] == "drl"}
                db = {(r["trial"], r["setpoint"]): float(r["final_error_mm"]) for r in rows if r["method"] == b}
                ks = sorted(set(da) & set(db), key=lambda k: (float(k[0]), int(k[1])))
                paired([da[k] for k in ks], [db[k] for k in ks], [k[0] for k in ks])
        if csvf.name == "training.csv":
            y = np.array([float(r["mean_last10_final_error_mm"]) for r in rows])
            term = np.array([r["terminated"] == "1" for r in rows])
            level = float(np.median(y[-5:]))
            roll = np.array([np.median(y[max(0, i - 4):i + 1]) for i in range(y.size)])
            first = next(i for i in range(y.size) if np.all(roll[i:] <= 2 * level))
            add(level, y[0], first + 1, term[first:].sum(), y.size)
        if csvf.name == "errors.csv" and "transport" in rows[0]:  # sweep
            res = [r for r in read(csvf.parent / "results.csv") if r["transport"] == "lockstep"]
            conds = {(r["topology"], r["method"], r["delay_ms"], r["jitter_ms"], r["loss"]) for r in res}
            for c in conds:
                v = np.array([float(r["final_mean_mm"]) for r in sorted(res, key=lambda r: int(r["seed"]))
                              if (r["topology"], r["method"], r["delay_ms"], r["jitter_ms"], r["loss"]) == c])
                lo, hi = st.bootstrap_mean_ci(v, seed=0)
                unstable = sum(int(r["unstable"]) for r in res
                               if (r["topology"], r["method"], r["delay_ms"], r["jitter_ms"], r["loss"]) == c)
                add(v.mean(), lo, hi, v.size, unstable)
            unstable_of = {}
            for c in conds:
                sel = [r for r in res if (r["topology"], r["method"], r["delay_ms"], r["jitter_ms"], r["loss"]) == c]
                unstable_of[c] = (sum(int(r["unstable"]) for r in sel), len(sel))
            failures = good = drl_bad = 0
            for topo, d, j, p in sorted({(c[0], c[2], c[3], c[4]) for c in conds}):
                for b in ("zn", "fuzzy"):
                    sel = [r for r in rows if (r["topology"], r["delay_ms"], r["jitter_ms"], r["loss"])
                           == (topo, d, j, p)]
                    da = {(r["seed"], r["setpoint"]): float(r["final_error_mm"]) for r in sel if r["method"] == "drl"}
                    db = {(r["seed"], r["setpoint"]): float(r["final_error_mm"]) for r in sel if r["method"] == b}
                    ks = sorted(set(da) & set(db), key=lambda k: (float(k[0]), int(k[1])))
                    if ks:
                        paired([da[k] for k in ks], [db[k] for k in ks], [k[0] for k in ks])
                    ub = unstable_of.get((topo, b, d, j, p))
                    ud = unstable_of.get((topo, "drl", d, j, p))
                    if ub and ub[0] * 2 >= ub[1]:
                        failures += 1
                        if ud and ud[0] * 2 >= ud[1]:
                            drl_bad += 1
                        elif ud and ks:
                            diff = np.array([da[k] - db[k] for k in ks])
                            _lo, hi = st.bootstrap_mean_ci(diff, [k[0] for k in ks], seed=0)
                            good += int(sps.wilcoxon(diff).pvalue < 0.05 and hi < 0)
            add(failures, good, drl_bad)
    for x in vals:
        if math.isfinite(x):
            allowed |= renderings(x)
    return allowed


def numbers_in(md: str) -> list[str]:
    md = re.sub(r"`[^`]*`", "", md)          # identifiers and paths
    md = re.sub(r"\]\([^)]*\)", "]", md)      # link / image targets
    return NUM.findall(md)


def check_report(root: Path) -> str:
    md = rp.report(root).read_text()
    allowed = allowed_numbers(root)
    unknown = [n for n in numbers_in(md) if n not in allowed]
    assert not unknown, f"numbers in report.md not recomputed from the CSVs: {unknown[:20]}"
    for claim in ("(1)", "(2)", "(3)"):
        assert f"## Claim {claim}" in md
    verdicts = re.findall(r"^Verdict: \*\*(confirmed|refuted|inconclusive)\*\*", md, re.M)
    assert len(verdicts) == 3, verdicts
    return md


def test_report_from_real_outputs(repro_dir, sweep_dir: Path, tmp_path: Path) -> None:
    root = tmp_path / "all"
    shutil.copytree(repro_dir[0], root / "reproduce")
    shutil.copytree(sweep_dir, root / "sweep")
    md = check_report(root)
    assert "![analogue of the paper's Fig. 5](reproduce/fig5.png)" in md
    assert "(sweep/error_vs_delay_master.png)" in md
    # DRL was skipped (no policy) and is not in the small grid: claims 1 and 3 cannot be judged
    assert "Verdict: **inconclusive**: DRL was not run" in md
    assert "Verdict: **inconclusive**: DRL is not in the sweep" in md
    # nothing was trained: claim 2's curve is the shipped policy's record, and says so
    assert "(from a shipped artefact, not this run)" in md
    assert "**From a shipped artefact**: this curve is the training record inside `policies/paper-drl.pt`" in md
    seeds = len({r["seed"] for r in read(root / "sweep" / "results.csv")})
    assert (f"⚠ Only {seeds} seeds behind some intervals" in md) == (seeds < st.MIN_CI_GROUPS)
    assert cathlab_main(["report", str(root)]) == 0


def _synthetic(root: Path) -> None:
    """Reproduce + sweep outputs with known answers: DRL better everywhere, classical failing
    at the largest delay while DRL stays stable; a training.json that settles at episode 6."""
    rng = np.random.default_rng(0)
    (root / "rep").mkdir(parents=True)
    res, err = [], []
    for m, scale in (("drl", 0.003), ("zn", 0.012), ("fuzzy", 0.015)):
        for k in range(4):
            fe = rng.gamma(2.0, scale / 2, 25)
            for i, v in enumerate(fe):
                err.append({"method": m, "trial": k, "seed": k, "setpoint": i, "setpoint_mm": 0.1,
                            "final_error_mm": float(v)})
            res.append({"method": m, "trial": k, "seed": k, "n": 25, "final_mean_mm": float(fe.mean()),
                        "final_std_mm": float(fe.std()), "final_max_mm": float(fe.max()),
                        "rms_mm": float(rng.uniform(0.02, 0.04)), "iae_mm_s": 1.0,
                        "max_error_mm": 0.1, "gain_rejects": 0})
    rep.write_csv_atomic(root / "rep" / "results.csv", rep.RESULT_FIELDS, res)
    rep.write_csv_atomic(root / "rep" / "errors.csv", rep.ERROR_FIELDS, err)
    (root / "rep" / "meta.json").write_text(json.dumps({"kind": "reproduce", "methods_run": ["drl", "zn", "fuzzy"]}))
    curve = [0.03, 0.02, 0.012, 0.008, 0.004, 0.003, 0.003, 0.0028, 0.0031, 0.003, 0.0029, 0.003]
    (root / "training.json").write_text(json.dumps({"metrics": [
        {"episode": i, "steps": 100, "mean_last10_final_error_mm": v, "terminated": False}
        for i, v in enumerate(curve)]}))
    (root / "sw").mkdir()
    rows, errs = [], []
    for m in ("drl", "zn", "fuzzy"):
        for d in (0.0, 300.0):
            for s in range(5):
                fail = m != "drl" and d > 0
                fe = rng.gamma(2.0, (3.0 if fail else 0.003 if m == "drl" else 0.01) / 2, 10)
                key = {"transport": "lockstep", "topology": "master", "method": m, "delay_ms": d,
                       "jitter_ms": 0.0, "loss": 0.0, "seed": s}
                rows.append({**key, "n": 10, "final_mean_mm": float(fe.mean()), "final_std_mm": float(fe.std()),
                             "final_max_mm": float(fe.max()), "rms_mm": 1.0, "iae_mm_s": 1.0,
                             "max_error_mm": 5.0 if fail else 0.1, "unstable": fail, "gain_rejects": 0})
                errs += [{**key, "setpoint": i, "setpoint_mm": 0.1, "final_error_mm": float(v)}
                         for i, v in enumerate(fe)]
    rep.write_csv_atomic(root / "sw" / "results.csv", sw.RESULT_FIELDS, rows)
    rep.write_csv_atomic(root / "sw" / "errors.csv", sw.ERROR_FIELDS, errs)
    (root / "sw" / "meta.json").write_text(json.dumps({"kind": "sweep"}))


def test_report_verdicts_on_synthetic_outputs(tmp_path: Path) -> None:
    _synthetic(tmp_path)
    md = check_report(tmp_path)
    assert (tmp_path / "training.csv").is_file()  # the json curve, converted
    assert re.findall(r"^Verdict: \*\*(\w+)\*\*", md, re.M) == ["confirmed", "confirmed", "confirmed"]
    assert "DRL stays good at 2 of 2" in md
    assert "shipped artefact" not in md          # the curve is this folder's training.json
    assert "⚠ Only 4 trials behind some intervals above, fewer than 5" in md   # 4 trials
    assert "seeds behind some intervals" not in md                             # 5 seeds
    # break claim 3: DRL fails where the classical methods fail
    rows = read(tmp_path / "sw" / "results.csv")
    for r in rows:
        if r["method"] == "drl" and r["delay_ms"] == "300.0":
            r["unstable"], r["max_error_mm"] = "1", "5.0"
    rep.write_csv_atomic(tmp_path / "sw" / "results.csv", sw.RESULT_FIELDS, rows)
    md = check_report(tmp_path)
    assert re.findall(r"^Verdict: \*\*(\w+)\*\*", md, re.M)[2] == "refuted"


def test_number_check_catches_an_invented_number(tmp_path: Path) -> None:
    _synthetic(tmp_path)
    md = check_report(tmp_path) + "\nDRL error 0.001234 mm, and `paper-v2.pt` is a name\n"
    allowed = allowed_numbers(tmp_path)
    assert [n for n in numbers_in(md) if n not in allowed] == ["0.001234"]


def test_sweep_intervals_never_go_below_zero_and_topologies_share_a_scale() -> None:
    # A skewed error (one seed far out): the t-interval of its mean goes below zero.
    vals = [0.001, 0.0012, 2.0]
    assert st.t_ci(vals)[1] < 0
    rows = [{"transport": "lockstep", "topology": topo, "method": "zn", "delay_ms": "100.0",
             "jitter_ms": "0.0", "loss": "0.0", "seed": str(i), "final_mean_mm": str(v),
             "unstable": "0"} for topo, scale in (("slave", 1.0), ("master", 500.0))
            for i, v in enumerate(np.array(vals) * scale)]
    cond = sw.condition_means(rows)
    assert all(d["lo"] >= min(d["values"]) >= 0 and d["hi"] <= max(d["values"]) for d in cond.values())
    from experiments.sweep_plot import _shared_limits

    logy, (y0, y1) = _shared_limits(cond)
    assert logy and all(y0 <= d["lo"] and d["hi"] <= y1 for d in cond.values())


def test_report_without_outputs_fails_clearly(tmp_path: Path, capsys) -> None:
    assert cathlab_main(["report", str(tmp_path)]) == 2
    assert "no reproduce, sweep or benchmark output" in capsys.readouterr().err


def test_robustness_tiny(tmp_path):
    import csv

    from experiments.robustness import robustness

    out = robustness(tmp_path / "rob", seeds=1, setpoints=3, methods=("fixed", "zn"),
                     plants=("nominal", "mass +50%", "backlash"), jobs=1)
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert len(rows) == 6 and {r["plant"] for r in rows} == {"nominal", "mass +50%", "backlash"}
    assert (out / "table.md").read_text().count("|") > 10 and (out / "robustness.png").is_file()
    # the backlash plant reports its tip
    assert all(r["tip_final_error_mm_mean"] for r in rows if r["plant"] == "backlash")
    # the numbers are the lockstep runs' own
    from cathlab.lockstep import run_lockstep
    from cathlab.scenario import load_scenario

    direct = run_lockstep(load_scenario(ROOT / "scenarios" / "paper.toml",
                                        overrides=["seed=0", "setpoints.count=3",
                                                   "plant.axial.mass=30.0"])).summary()
    row = next(r for r in rows if r["plant"] == "mass +50%" and r["method"] == "fixed")
    assert float(row["final_error_mm_mean"]) == pytest.approx(direct["final_error_mm"]["mean"])
