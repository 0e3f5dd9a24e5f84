"""Tests of tuner.fuzzy: the rule tables, the inference against scikit-fuzzy, the tuner."""

from __future__ import annotations

import math
import re
import time
from pathlib import Path

import numpy as np
import pytest

from tuner.fuzzy import (
    DKD_RULES,
    DKI_RULES,
    DKP_RULES,
    RULE_TABLES,
    TERMS,
    FuzzyPidTuner,
    FuzzyRuleBase,
    parse_rule_table,
)

# skfuzzy 0.5 calls np.maximum with a positional `out` (deprecated in numpy 2): not ours.
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning:skfuzzy.*")

# CI lays shared/ beside the clone, as it is beside the working tree here.
RULES_MD = Path(__file__).resolve().parents[2] / "shared" / "fuzzy_pid_rules.md"
V = {t: i - 3 for i, t in enumerate(TERMS)}


# ---------------------------------------------------------------- rule tables


def test_tables_spot_cells() -> None:
    # [e, de] cells read off the markdown table
    assert DKP_RULES[0, 0] == V["PB"] and DKP_RULES[6, 6] == V["NB"]
    assert DKP_RULES[1, 6] == V["NS"] and DKP_RULES[5, 0] == V["PS"]
    assert DKP_RULES[3, 3] == V["ZO"] and DKP_RULES[2, 4] == V["ZO"]
    assert DKI_RULES[0, 0] == V["NB"] and DKI_RULES[4, 6] == V["PB"]
    assert DKI_RULES[3, 3] == V["ZO"] and DKI_RULES[2, 1] == V["NM"]
    assert DKD_RULES[0, 0] == V["PS"] and DKD_RULES[0, 2] == V["NB"]
    assert DKD_RULES[5, 1] == V["NS"] and DKD_RULES[6, 1] == V["PM"]
    assert DKD_RULES[3, 3] == V["NS"] and DKD_RULES[6, 6] == V["PB"]


def test_tables_structure() -> None:
    for t in RULE_TABLES:
        assert t.shape == (7, 7) and t.dtype.kind == "i"
        assert t.min() >= -3 and t.max() <= 3
        assert not t.flags.writeable
    # ΔKp falls with e and with de, ΔKi rises with both; ΔKp is balanced.
    assert np.all(np.diff(DKP_RULES, axis=0) <= 0) and np.all(np.diff(DKP_RULES, axis=1) <= 0)
    assert np.all(np.diff(DKI_RULES, axis=0) >= 0) and np.all(np.diff(DKI_RULES, axis=1) >= 0)
    assert DKP_RULES.sum() == 0
    # ΔKd: the e = PS row is all ZO; the corners are PS/PS (e = NB) and PB/PB (e = PB).
    assert np.all(DKD_RULES[4] == 0)
    assert DKD_RULES[0, 0] == DKD_RULES[0, 6] == V["PS"]
    assert DKD_RULES[6, 0] == DKD_RULES[6, 6] == V["PB"]
    # Not exactly antisymmetric under (e, de) -> (-e, -de): the table is the published one,
    # not an idealised one.
    assert np.count_nonzero(DKP_RULES != -DKP_RULES[::-1, ::-1]) == 8


@pytest.mark.skipif(not RULES_MD.exists(), reason="shared rule-table markdown not present")
def test_tables_match_markdown() -> None:
    blocks = re.findall(r"^(ΔK[pid])\n```\n(.*?)```", RULES_MD.read_text(), re.S | re.M)
    got = {name: table for name, table in blocks}
    assert set(got) == {"ΔKp", "ΔKi", "ΔKd"}
    for name, ours in zip(("ΔKp", "ΔKi", "ΔKd"), RULE_TABLES, strict=True):
        lines = got[name].strip().splitlines()
        assert lines[0].split() == ["e\\de", *TERMS]
        assert [ln.split()[0] for ln in lines[1:]] == list(TERMS)
        body = "\n".join(" ".join(ln.split()[1:]) for ln in lines[1:])
        np.testing.assert_array_equal(parse_rule_table(body), ours, err_msg=name)


def test_parse_rejects_bad_tables() -> None:
    with pytest.raises(ValueError, match="unknown term 'XX'"):
        parse_rule_table("\n".join(["XX ZO ZO ZO ZO ZO ZO"] + ["ZO " * 7] * 6))
    with pytest.raises(ValueError, match="7 rows of 7"):
        parse_rule_table("ZO ZO")


# ---------------------------------------------------------------- against scikit-fuzzy


def _skfuzzy_system(n: int):  # noqa: ANN202
    """The same system in scikit-fuzzy: trimf sets, 49 rules, min/max, centroid."""
    fuzz = pytest.importorskip("skfuzzy")
    from skfuzzy import control as ctrl

    u = np.linspace(-3.0, 3.0, n)
    e = ctrl.Antecedent(u, "e")
    de = ctrl.Antecedent(u, "de")
    outs = [ctrl.Consequent(u, name, defuzzify_method="centroid") for name in ("kp", "ki", "kd")]
    for var in (e, de, *outs):
        for i, term in enumerate(TERMS):
            c = i - 3.0
            var[term] = fuzz.trimf(u, [c - 1.0, c, c + 1.0])
    rules = [
        ctrl.Rule(
            e[TERMS[i]] & de[TERMS[j]],
            tuple(o[TERMS[int(t[i, j]) + 3]] for o, t in zip(outs, RULE_TABLES, strict=True)),
        )
        for i in range(7)
        for j in range(7)
    ]
    return ctrl, ctrl.ControlSystem(rules)


def _skfuzzy_eval(n: int, e: np.ndarray, de: np.ndarray) -> np.ndarray:
    """skfuzzy outputs (len(e), 3); array inputs, so the rule graph is walked only once."""
    ctrl, system = _skfuzzy_system(n)
    sim = ctrl.ControlSystemSimulation(system, cache=False)
    sim.input["e"] = e
    sim.input["de"] = de
    sim.compute()
    return np.stack([sim.output[k] for k in ("kp", "ki", "kd")], axis=-1)


def _inputs(grid: int, n_random: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    g = np.linspace(-3.0, 3.0, grid)
    ee, dd = np.meshgrid(g, g)
    rng = np.random.default_rng(seed)
    # random points include some outside the universe (clipped by both implementations)
    r = rng.uniform(-3.5, 3.5, size=(n_random, 2))
    return np.r_[ee.ravel(), r[:, 0]], np.r_[dd.ravel(), r[:, 1]]


@pytest.mark.parametrize(("n", "grid", "n_random"), [(601, 25, 300), (61, 13, 200)])
def test_matches_skfuzzy(n: int, grid: int, n_random: int) -> None:
    e, de = _inputs(grid, n_random, seed=n)
    ref = _skfuzzy_eval(n, e, de)
    rb = FuzzyRuleBase(output_points=n)
    ours = np.stack(rb.evaluate(e, de), axis=-1)
    err = np.abs(ours - ref).max(axis=0)
    assert np.all(err <= 1e-6 * 6.0), f"max |ours - skfuzzy| per output: {err}"


def test_continuous_centroid_is_the_fine_grid_limit() -> None:
    e, de = _inputs(9, 200, seed=3)
    exact = np.stack(FuzzyRuleBase(output_points=None).evaluate(e, de), axis=-1)
    coarse = np.stack(FuzzyRuleBase(output_points=601).evaluate(e, de), axis=-1)
    fine = np.stack(FuzzyRuleBase(output_points=60001).evaluate(e, de), axis=-1)
    assert np.abs(fine - exact).max() < 1e-8
    # the 601-point discretisation is visible but small (~1e-5 of a unit)
    assert 1e-7 < np.abs(coarse - exact).max() < 1e-4


# ---------------------------------------------------------------- scalar vs vectorised


def test_scalar_equals_vectorised() -> None:
    e, de = _inputs(25, 500, seed=7)
    rb = FuzzyRuleBase()
    vec = np.stack(rb.evaluate(e, de), axis=-1)
    sca = np.array([rb.evaluate_scalar(a, b) for a, b in zip(e, de, strict=True)])
    np.testing.assert_allclose(sca, vec, rtol=0.0, atol=1e-12)


def test_evaluate_shapes_and_broadcast() -> None:
    rb = FuzzyRuleBase()
    e = np.linspace(-4.0, 4.0, 12).reshape(3, 4)
    out = rb.evaluate(e, 0.5)
    assert all(o.shape == (3, 4) for o in out)
    assert all(o.shape == () for o in rb.evaluate(0.2, -0.1))
    for k in range(3):
        assert float(rb.evaluate(0.2, -0.1)[k]) == pytest.approx(
            rb.evaluate_scalar(0.2, -0.1)[k], abs=1e-12
        )


def test_known_values_and_clipping() -> None:
    rb = FuzzyRuleBase()
    # only ZO x ZO fires: ΔKp = ΔKi = ZO, ΔKd = NS, full triangles -> their peaks
    assert rb.evaluate_scalar(0.0, 0.0) == pytest.approx((0.0, 0.0, -1.0), abs=1e-12)
    # NB x NB: PB / NB are half-triangles at the edge: centroid 3 - 1/3
    assert rb.evaluate_scalar(-3.0, -3.0) == pytest.approx((8 / 3, -8 / 3, 1.0), abs=1e-12)
    # outside the universe is the edge (saturating outer sets)
    assert rb.evaluate_scalar(-50.0, -7.0) == rb.evaluate_scalar(-3.0, -3.0)
    assert rb.evaluate_scalar(9.0, 3.5) == rb.evaluate_scalar(3.0, 3.0)


def test_deltas_apply_normalisation_and_scales() -> None:
    rb = FuzzyRuleBase(ke=2.0, kde=0.5, scales=(0.3, 0.06, 3.0))
    u = rb.evaluate_scalar(2.0 * 0.4, 0.5 * -1.0)
    d = rb.deltas(0.4, -1.0)
    assert d == pytest.approx((u[0] / 3 * 0.3, u[1] / 3 * 0.06, u[2] / 3 * 3.0))
    da = rb.deltas_array(np.array([0.4]), np.array([-1.0]))
    assert [float(x[0]) for x in da] == pytest.approx(d, abs=1e-14)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"ke": 0.0},
        {"kde": math.nan},
        {"scales": (0.3, 0.06)},
        {"scales": (0.3, -1.0, 3.0)},
        {"output_points": 600},
        {"output_points": 1},
    ],
)
def test_rule_base_validation(kwargs: dict) -> None:
    with pytest.raises(ValueError, match="expected"):
        FuzzyRuleBase(**kwargs)


def test_non_finite_inputs_rejected() -> None:
    rb = FuzzyRuleBase()
    with pytest.raises(ValueError, match="finite"):
        rb.evaluate_scalar(math.nan, 0.0)
    with pytest.raises(ValueError, match="finite"):
        rb.evaluate(np.array([0.0, math.inf]), 0.0)


# ---------------------------------------------------------------- timing


def test_timing_scalar_beats_skfuzzy() -> None:
    ctrl, system = _skfuzzy_system(601)
    sim = ctrl.ControlSystemSimulation(system, cache=False)
    rng = np.random.default_rng(11)
    pts = rng.uniform(-3.0, 3.0, size=(2000, 2))
    rb = FuzzyRuleBase()

    n_sk = 4
    for a, b in pts[n_sk : 2 * n_sk]:  # warm-up, then timed on other inputs
        sim.input["e"] = a
        sim.input["de"] = b
        sim.compute()
    t0 = time.perf_counter()
    for a, b in pts[:n_sk]:
        sim.input["e"] = a
        sim.input["de"] = b
        sim.compute()
    t_sk = (time.perf_counter() - t0) / n_sk

    scalar_pts = pts.tolist()
    t0 = time.perf_counter()
    for a, b in scalar_pts:
        rb.evaluate_scalar(a, b)
    t_scalar = (time.perf_counter() - t0) / len(scalar_pts)

    big = rng.uniform(-3.0, 3.0, size=(2, 100_000))
    rb.evaluate(big[0, :100], big[1, :100])
    t0 = time.perf_counter()
    rb.evaluate(big[0], big[1])
    t_vec = (time.perf_counter() - t0) / big.shape[1]

    print(
        f"\nper evaluation: ours scalar {t_scalar * 1e6:.2f} us, "
        f"ours vectorised {t_vec * 1e6:.2f} us/sample, skfuzzy {t_sk * 1e6:.0f} us "
        f"(skfuzzy / ours scalar = {t_sk / t_scalar:.0f}x)"
    )
    assert t_scalar < t_sk


# ---------------------------------------------------------------- tuner


def test_tuner_recomputes_from_base() -> None:
    rb = FuzzyRuleBase()
    tuner = FuzzyPidTuner((0.5, 0.1, 0.5), rb)
    d = rb.deltas(1.2, -0.7)
    g1 = tuner.update(1.2, -0.7)
    g2 = tuner.update(1.2, -0.7)
    assert g1 == g2 == pytest.approx((0.5 + d[0], 0.1 + d[1], 0.5 + d[2]))
    assert tuner.gains == g2


def test_tuner_accumulates_when_asked() -> None:
    rb = FuzzyRuleBase()
    wide = FuzzyPidTuner((0.5, 0.1, 0.5), rb, kmin=-10.0, kmax=10.0, accumulate=True)
    d = rb.deltas(0.3, 0.2)
    wide.update(0.3, 0.2)
    g = wide.update(0.3, 0.2)
    assert g == pytest.approx((0.5 + 2 * d[0], 0.1 + 2 * d[1], 0.5 + 2 * d[2]))
    tuner = FuzzyPidTuner((0.5, 0.1, 0.5), rb, accumulate=True)
    for _ in range(200):
        g = tuner.update(-3.0, -3.0)  # ΔKp > 0, ΔKi < 0, ΔKd > 0: run to the bounds
    assert g == (1.0, 1e-2, 1.0)
    tuner.reset()
    assert tuner.gains == (0.5, 0.1, 0.5)


def test_tuner_clips_to_bounds() -> None:
    tuner = FuzzyPidTuner((0.5, 0.1, 0.05))
    assert tuner.update(0.0, 0.0) == (0.5, 0.1, 0.01)  # ΔKd = -1 -> kmin
    tuner = FuzzyPidTuner((0.9, 0.1, 0.5), kmin=(0.1, 0.2, 0.0), kmax=(0.95, 2.0, 3.0))
    kp, ki, kd = tuner.update(-3.0, -3.0)
    assert kp == 0.95 and ki == 0.2 and kd == pytest.approx(1.5)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"base_gains": (0.1, 0.1)},
        {"base_gains": (0.1, math.nan, 0.1)},
        {"kmin": 1.0, "kmax": 0.5},
        {"kmin": (0.1, 0.1)},
        {"kmax": math.inf},
    ],
)
def test_tuner_validation(kwargs: dict) -> None:
    args = {"base_gains": (0.5, 0.1, 0.05), **kwargs}
    with pytest.raises(ValueError, match="expected"):
        FuzzyPidTuner(**args)
