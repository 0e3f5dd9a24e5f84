"""The benchmark's statistics (experiments/bench_report.py) and its command (cathlab benchmark,
cathlab report): verdicts at the training-seed level, pairs across conditions x training seeds
(never setpoints), and a small suite run end to end."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from experiments.bench_report import (
    paired,
    report_lines,
    seed_table,
    table_md,
    unstable_counts,
    verdicts,
)

FIELDS = ("condition", "family", "method", "train_seed", "eval_seed", "final_error_mm",
          "max_error_mm", "unstable", "kp", "ki", "kd")


def _rows(drl: dict[tuple[str, int], float], *, unstable: tuple = ()) -> list[dict[str, str]]:
    """zn 0.01 and oracle 0.002 on two conditions x two eval seeds; drl per (condition, seed)."""
    rows = []
    fam = {"nominal": "nominal", "mass_x2": "plant"}
    for cond in fam:
        for es in (1, 2):
            for m, e in (("zn", 0.01), ("oracle", 0.002), ("fuzzy", 0.02)):
                rows.append(dict(condition=cond, family=fam[cond], method=m, train_seed="0",
                                 eval_seed=str(es), final_error_mm=str(e), max_error_mm="0.1",
                                 unstable="0", kp="1", ki="1", kd="1"))
            for (c, ts), e in drl.items():
                if c == cond:
                    bad = (c, ts) in unstable
                    rows.append(dict(condition=cond, family=fam[cond], method="drl",
                                     train_seed=str(ts), eval_seed=str(es), final_error_mm=str(e),
                                     max_error_mm="3.0" if bad else "0.1",
                                     unstable="1" if bad else "0", kp="1", ki="1", kd="1"))
    return rows


def test_the_bootstrap_cis_are_reproducible_and_leave_numpy_s_global_rng_alone():
    """The same scores give the same CI, call after call (rliable 1.2's stratified bootstrap
    draws from numpy's global RNG and ignores its random_state: two runs of the same benchmark
    printed different CIs), and the caller's global RNG state is what it was."""
    import numpy as np

    from experiments.bench_report import iqm_ci

    scores = np.random.default_rng(1).random((15, 2))
    np.random.seed(7)
    expected_next = np.random.random()
    np.random.seed(7)
    first = iqm_ci(scores)
    assert np.random.random() == expected_next
    assert iqm_ci(scores) == first and iqm_ci(scores, seed=1) != first


def test_table_columns_do_not_depend_on_the_row_order_or_the_hash_seed(tmp_path: Path):
    """table.md's columns: the fixed methods in their order, then the learned ones by name, in
    every process (a set's iteration order changes with PYTHONHASHSEED)."""
    import os
    import subprocess
    import sys

    rows = _rows({("nominal", 0): 0.005, ("mass_x2", 0): 0.02})
    rows += [{**r, "method": m} for r in rows if r["method"] == "drl"
             for m in ("drl-final", "drl-15k", "drl-paper", "drl-z")]
    data = tmp_path / "rows.json"
    data.write_text(json.dumps(rows))
    code = ("import json, sys; from experiments.bench_report import table_md; "
            "rows = json.load(open(sys.argv[1])); "
            "print(table_md(rows).splitlines()[4]); print(table_md(rows[::-1]).splitlines()[4])")
    root = Path(__file__).resolve().parents[1]
    heads = set()
    for seed in ("1", "2", "3"):
        out = subprocess.run([sys.executable, "-c", code, str(data)], cwd=root, check=True,
                             capture_output=True, text=True,
                             env={**os.environ, "PYTHONHASHSEED": seed}).stdout
        heads.update(out.splitlines())
    assert heads == {"| family | condition | fuzzy | zn | oracle | drl | drl-15k | drl-final | "
                     "drl-paper | drl-z |"}, heads


def test_verdicts_need_every_condition_and_every_run_stable():
    good = {(c, ts): 0.0025 for c in ("nominal", "mass_x2") for ts in range(5)}
    v = verdicts(_rows(good))
    assert v["drl"]["nominal"]["meets"] and v["drl"]["plant"]["meets"]
    # one seed unstable on mass_x2: the plant family is missed, nominal still met
    v = verdicts(_rows(good, unstable=(("mass_x2", 3),)))
    assert v["drl"]["nominal"]["meets"] and not v["drl"]["plant"]["meets"]
    # better than ZN but above 1.5 x the oracle: missed
    v = verdicts(_rows({(c, ts): 0.004 for c in ("nominal", "mass_x2") for ts in range(5)}))
    assert not v["drl"]["nominal"]["meets"]


def test_the_table_counts_the_runs_and_training_seeds_past_2_mm():
    good = {(c, ts): 0.0025 for c in ("nominal", "mass_x2") for ts in range(5)}
    rows = _rows(good, unstable=(("mass_x2", 3), ("mass_x2", 1)))
    rows[0] = {**rows[0], "unstable": "1"}  # one ZN run on nominal
    counts = unstable_counts(rows)
    assert counts["mass_x2"]["drl"] == (4, 10, 2, 5) and counts["nominal"]["drl"] == (0, 10, 0, 5)
    assert counts["nominal"]["zn"] == (1, 2, 1, 1) and counts["mass_x2"]["zn"] == (0, 2, 0, 1)
    table = table_md(rows)
    assert "| plant | mass_x2 | 0/2 | 0/2 | 0/2 | 4/10 (2/5) |" in table
    assert "| nominal | nominal | 0/2 | 1/2 | 0/2 | 0/10 (0/5) |" in table


def test_pairs_are_conditions_by_training_seeds_not_runs():
    drl = {(c, ts): 0.005 * (ts + 1) for c in ("nominal", "mass_x2") for ts in range(5)}
    pr = paired(_rows(drl), "drl", "zn")
    assert pr["pairs"] == 10  # 2 conditions x 5 seeds (each the mean over 2 eval seeds)
    # seed 0 beats ZN's 0.01 and seed 1 ties it, on both conditions; a tie is not a win
    assert (pr["wins"], pr["ties"], pr["losses"]) == (2, 2, 6)
    ratios = [0.5 * (ts + 1) for ts in range(5)]
    assert pr["geo_ratio"] == pytest.approx(math.exp(sum(map(math.log, ratios)) / 5))
    lo, hi = pr["ci"]
    assert lo < pr["geo_ratio"] < hi
    assert 0 < pr["wilcoxon_p"] <= 1


def test_two_learned_methods_are_paired_by_training_seed():
    """Against another learned method, seed k meets that method's seed k (the same teacher
    draws), not its mean over seeds, so A against B is the reciprocal of B against A."""
    a = {(c, ts): 0.001 * (ts + 1) for c in ("nominal", "mass_x2") for ts in range(3)}
    b = {(c, ts): 0.002 if ts < 2 else 1.0 for c in ("nominal", "mass_x2") for ts in range(3)}
    rows = _rows(a) + [dict(r, method="drl-b") for r in _rows(b) if r["method"] == "drl"]
    ab, ba = paired(rows, "drl", "drl-b"), paired(rows, "drl-b", "drl")
    assert ab["pairs"] == ba["pairs"] == 6
    assert ab["geo_ratio"] == pytest.approx(1 / ba["geo_ratio"])
    # per seed 0.001/0.002, 0.002/0.002, 0.003/1.0 (the mean over b's seeds would be 0.335)
    assert ab["geo_ratio"] == pytest.approx((0.5 * 1.0 * 0.003) ** (1 / 3))
    assert (ab["wins"], ab["ties"], ab["losses"]) == (4, 2, 0)  # seed 1 ties on both conditions
    assert (ba["wins"], ba["ties"], ba["losses"]) == (0, 2, 4)


def test_seed_table_names_each_policy_and_its_stability():
    drl = {(c, ts): 0.005 for c in ("nominal", "mass_x2") for ts in range(3)}
    table = seed_table(_rows(drl, unstable=(("nominal", 2),)))
    assert [(r["train_seed"], r["stable"]) for r in table] == [(0, True), (1, True), (2, False)]
    assert all(r["wins"] == 2 and r["ties"] == 0 and r["geo_ratio"] == pytest.approx(0.5)
               for r in table)
    tied = seed_table(_rows({(c, 0): 0.01 for c in ("nominal", "mass_x2")}))
    assert [(r["wins"], r["ties"]) for r in tied] == [(0, 2)]  # equal to ZN's is not a win
    assert table[2]["max_error_mm"] == 3.0


def test_gain_table_shows_whether_a_policy_ends_at_different_gains_per_condition():
    """Seed 0 ends at one gain set everywhere (it does not adapt), seed 1 at one per condition;
    the table shows each policy's gains per condition, from its first evaluation seed."""
    from experiments.bench_report import gain_table

    rows = _rows({(c, ts): 0.005 for c in ("nominal", "mass_x2") for ts in range(2)})
    for r in rows:
        if r["method"] == "drl" and r["train_seed"] == "1":
            r["kp"] = "2" if r["condition"] == "mass_x2" else "1.5"
        if r["method"] == "zn" and r["condition"] == "mass_x2":
            r["kd"] = "0.25"
    t = gain_table(rows)
    assert [(r["method"], r["train_seed"], r["distinct"], r["runs"]) for r in t] == [
        ("zn", 0, 2, 4), ("oracle", 0, 1, 4), ("drl", 0, 1, 4), ("drl", 1, 2, 4)]
    assert t[3]["gains"] == {"nominal": (1.5, 1.0, 1.0), "mass_x2": (2.0, 1.0, 1.0)}
    assert t[0]["gains"]["mass_x2"] == (1.0, 1.0, 0.25)


def test_report_recomputes_the_verdicts_from_the_csv(tmp_path: Path):
    from cathlab.cli import main as cathlab_main

    out = tmp_path / "bench"
    out.mkdir()
    rows = _rows({(c, ts): 0.0025 for c in ("nominal", "mass_x2") for ts in range(5)},
                 unstable=(("mass_x2", 4),))
    with (out / "results.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, FIELDS)
        w.writeheader()
        w.writerows(rows)
    assert cathlab_main(["report", str(tmp_path)]) == 0
    text = (tmp_path / "report.md").read_text()
    assert "| drl | nominal | **met** |" in text
    assert "| drl | plant | **missed** |" in text and "UNSTABLE" in text
    assert "| drl | 4 | " in text and "| **no** |" in text
    assert report_lines(out, "bench")[0] == "## Adaptive DRL-PID benchmark (bench)"


def test_small_suite_end_to_end_is_resumable(tmp_path: Path):
    """cathlab benchmark --suite small on real runs: every method, a learned one from a policy
    file; a second invocation finds every run done and redoes none."""
    from cathlab.cli import main as cathlab_main

    pol = tmp_path / "policies"
    assert cathlab_main(["train", "adaptive", "--agent", "adaptive", "--episodes", "1", "--steps",
                         "3", "--eval-episodes", "1", "--out", str(pol / "adaptive-s0.pt"),
                         "--quiet"]) == 0
    out = tmp_path / "bench"
    args = ["benchmark", "--suite", "small", "--out", str(out), "--policies", str(pol)]
    assert cathlab_main(args) == 0
    with (out / "results.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    methods = {r["method"] for r in rows}
    assert methods == {"fixed", "zn", "fuzzy", "oracle", "oracle-final", "oracle-nominal", "drl"}
    assert {r["condition"] for r in rows} == {"nominal", "mass_x2", "loop_50"}
    assert all(math.isfinite(float(r["final_error_mm"])) for r in rows)
    with (out / "tuned.csv").open() as fh:  # a row's gains are the ones its method ran with
        tuned = {(t["condition"], t["method"]): tuple(float(t[k]) for k in ("kp", "ki", "kd"))
                 for t in csv.DictReader(fh)}
    for r in rows:
        if r["method"] in ("zn", "oracle", "oracle-final"):
            got = tuple(float(r[k]) for k in ("kp", "ki", "kd"))
            assert got == pytest.approx(tuned[r["condition"], r["method"]], rel=1e-9), r
        if r["method"] == "oracle-nominal":  # the nominal oracle's gains, on every condition
            got = tuple(float(r[k]) for k in ("kp", "ki", "kd"))
            assert got == pytest.approx(tuned["nominal", "oracle"], rel=1e-9), r
    for name in ("table.md", "profiles.png", "meta.json", "tuned.csv"):
        assert (out / name).stat().st_size > 0
    before = (out / "results.csv").read_text()
    assert cathlab_main(args) == 0  # resumed: nothing to do, the same rows
    assert (out / "results.csv").read_text() == before
    # resumed for one method: the folder's meta keeps every method's provenance
    assert cathlab_main([*args, "--methods", "fixed"]) == 0
    meta = json.loads((out / "meta.json").read_text())
    assert meta["policies"]["drl"] == [[0, str(pol / "adaptive-s0.pt")]]
    assert set(meta["methods"]) == {"fixed", "zn", "fuzzy", "oracle", "oracle-final",
                                    "oracle-nominal"}
    assert meta["runs_this_invocation"] == 0


def test_train_with_an_env_steps_budget_records_it(tmp_path: Path, capsys):
    """cathlab train --agent adaptive-15k: the budget is in env steps (the preset's, or
    --env-steps), the last episode cut at it; --episodes alone counts episodes again."""
    from cathlab.cli import main as cathlab_main
    from tuner.drl.policy import load_policy

    out = tmp_path / "adaptive-15k-s0.pt"
    assert cathlab_main(["train", "adaptive", "--agent", "adaptive-15k", "--env-steps", "5",
                         "--steps", "3", "--eval-episodes", "1", "--out", str(out),
                         "--quiet"]) == 0
    assert "5 env steps (3-step episodes)" in capsys.readouterr().err
    meta = load_policy(out).metadata
    assert [r["steps"] for r in meta["metrics"]] == [3, 2]
    assert meta["training"]["env_steps"] == 5 and meta["config"]["env_steps"] == 5
    assert cathlab_main(["train", "adaptive", "--agent", "adaptive-15k", "--episodes", "1",
                         "--steps", "3", "--eval-episodes", "1", "--out", str(out),
                         "--quiet"]) == 0
    assert "1 episodes x 3 steps" in capsys.readouterr().err
    assert load_policy(out).metadata["config"]["env_steps"] == 0
    # fine-tuning a policy trained on a step budget counts episodes (20), not that budget
    assert cathlab_main(["train", "adaptive", "--agent", "adaptive-15k", "--env-steps", "5",
                         "--steps", "3", "--eval-episodes", "1", "--out", str(out),
                         "--quiet"]) == 0
    tuned = tmp_path / "tuned.pt"
    assert cathlab_main(["train", "adaptive", "--init", str(out), "--steps", "3",
                         "--eval-episodes", "1", "--out", str(tuned), "--quiet"]) == 0
    assert "20 episodes x 3 steps" in capsys.readouterr().err
    assert len(load_policy(tuned).metadata["metrics"]) == 20


def test_transfer_command_writes_episodes_to_zn_per_seed_and_mode(tmp_path: Path):
    """cathlab transfer on a real (1-episode) policy: a curve per mode, its table, resumable."""
    from cathlab.cli import main as cathlab_main

    pol = tmp_path / "policies"
    assert cathlab_main(["train", "adaptive", "--agent", "adaptive", "--episodes", "1", "--steps",
                         "3", "--eval-episodes", "1", "--out", str(pol / "adaptive-s0.pt"),
                         "--quiet"]) == 0
    out = tmp_path / "transfer"
    args = ["transfer", "--policies", str(pol), "--out", str(out), "--budget", "1",
            "--conditions", "tau_x3", "--jobs", "1"]
    assert cathlab_main(args) == 0
    with (out / "transfer.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert sorted(r["mode"] for r in rows) == ["online", "scratch", "transfer"]
    assert all(r["condition"] == "tau_x3" and r["budget"] == "1" for r in rows)
    assert all(math.isfinite(float(r["zn_mm"])) and float(r["zn_mm"]) > 0 for r in rows)
    assert len({r["zn_mm"] for r in rows}) == 1  # one ZN per new plant, whatever the mode
    table = (out / "transfer.md").read_text()
    assert table.count("| tau_x3 |") == 3
    before = (out / "transfer.csv").read_text()
    assert cathlab_main(args) == 0
    assert (out / "transfer.csv").read_text() == before
    assert cathlab_main(["transfer", "--policies", str(tmp_path), "--out", str(out)]) == 2


def test_policy_prefixes_that_share_a_start_find_only_their_own_files(tmp_path: Path):
    """adaptive-s0.pt is drl's, adaptive-teacher-s0.pt drl-teacher's, adaptive-teacher-only-s0.pt
    drl-teacher-only's: no method picks up another's files."""
    from experiments.benchmark import POLICY_PREFIXES, find_policies

    for prefix in POLICY_PREFIXES.values():
        (tmp_path / f"{prefix}-s0.pt").write_bytes(b"")
        (tmp_path / f"{prefix}-s3.pt").write_bytes(b"")
    for method, prefix in POLICY_PREFIXES.items():
        found = find_policies(tmp_path, prefix)
        assert [(s, Path(p).name) for s, p in found] == [
            (0, f"{prefix}-s0.pt"), (3, f"{prefix}-s3.pt")], method


def test_the_final_error_oracle_is_no_worse_than_zn_or_any_grid_set_on_its_own_score(monkeypatch):
    """oracle-final's search starts from the better of ZN and the action grid's sets on the
    benchmark's score (at its tuning seed), so it never ends worse than any of them (a grid of
    four sets here, to keep the test short; (0.8, 0.3, 0.8) is the best of them on motor lag
    x2)."""
    import tuner.actions
    from cathlab.objective import PidObjective
    from cathlab.scenario import load_scenario, resolve_scenario
    from experiments.benchmark import ORACLE_SEED, SUITES, _scenario, tune_task
    from slave import Gains

    grid = ((0.2, 0.05, 0.2), (0.8, 0.3, 0.8), (3.0, 1.5, 10.0), (10.0, 0.05, 0.2))
    monkeypatch.setattr(tuner.actions, "GRID", grid)
    suite = SUITES["small"]
    data = load_scenario(resolve_scenario("adaptive")).to_data(resolved=True)
    row = tune_task((data, None, "tau_x2", "oracle-final", suite.setpoints, suite))
    s = _scenario(data, None, "tau_x2", suite.setpoints)
    obj = PidObjective.from_scenario(s, seed=ORACLE_SEED, criterion="final", warmup=suite.warmup)
    got = obj.evaluate(Gains(row["kp"], row["ki"], row["kd"]))
    best_grid = min(obj.evaluate(Gains(*g)) for g in grid)
    zn = tune_task((data, None, "tau_x2", "zn", suite.setpoints, suite))
    assert got <= min(best_grid, obj.evaluate(Gains(zn["kp"], zn["ki"], zn["kd"]))) + 1e-15, \
        (got, best_grid)
