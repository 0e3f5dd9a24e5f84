"""Setpoint sources: seeded, in SI inside, validated at construction."""

from __future__ import annotations

import math

import numpy as np
import pytest

from master import SetpointError, make_source


def test_gaussian_is_seeded_and_has_the_papers_statistics():
    a = make_source({"kind": "gaussian", "count": 2000, "hold_s": 0.1}, seed=5)
    b = make_source({"kind": "gaussian", "count": 2000, "hold_s": 0.1}, seed=5)
    c = make_source({"kind": "gaussian", "count": 2000, "hold_s": 0.1}, seed=6)
    va = np.array([a.value(t0)[0] for t0, _ in a.windows()])
    vb = np.array([b.value(t0)[0] for t0, _ in b.windows()])
    vc = np.array([c.value(t0)[0] for t0, _ in c.windows()])
    assert (va == vb).all() and not (va == vc).all()
    assert va.mean() == pytest.approx(0.1e-3, abs=0.005e-3)
    assert va.std() == pytest.approx(0.05e-3, abs=0.005e-3)


def test_gaussian_zero_first_and_hold():
    s = make_source({"kind": "gaussian", "count": 20, "hold_s": 0.5, "zero_first": 10}, seed=0)
    assert s.duration == 10.0
    assert all(s.value(t)[0] == 0.0 for t in np.arange(0, 5, 0.25))
    assert s.value(5.0)[0] != 0.0
    assert s.value(5.2) == s.value(5.49)


def test_constant_step_ramp_sine():
    c = make_source({"kind": "constant", "value_mm": 1.0, "duration_s": 3.0})
    assert c.value(2.0) == (1e-3, 0.0) and c.windows() == [(0.0, 3.0)]
    st = make_source({"kind": "step", "levels_mm": [0.1, 0.3], "hold_s": 2.0, "rotation_deg": 10})
    assert st.value(2.5)[0] == pytest.approx(0.3e-3)
    assert st.value(0.0)[1] == pytest.approx(math.radians(10))
    r = make_source({"kind": "ramp", "start_mm": 0, "end_mm": 1, "rate_mm_s": 1, "duration_s": 2})
    assert r.value(0.5)[0] == pytest.approx(0.5e-3) and r.value(1.9)[0] == pytest.approx(1e-3)
    s = make_source({"kind": "sine", "amplitude_mm": 0.2, "freq_hz": 1, "duration_s": 2,
                     "window_s": 0.5})
    assert s.value(0.25)[0] == pytest.approx(0.2e-3)
    assert len(s.windows()) == 4


def test_csv_source(tmp_path):
    f = tmp_path / "sp.csv"
    f.write_text("# a comment\ntime_s,position_mm,rotation_deg\n0,0.1,0\n1.0,0.2,5\n")
    s = make_source({"kind": "file", "path": str(f)})
    assert s.value(1.5) == pytest.approx((0.2e-3, math.radians(5)))
    f.write_text("0,0.1\n0,0.2\n")
    with pytest.raises(SetpointError, match="not increasing"):
        make_source({"kind": "file", "path": str(f)})
    f.write_text("0,0.1\n1,abc\n")
    with pytest.raises(SetpointError, match=r"sp.csv:2: expected"):
        make_source({"kind": "file", "path": str(f)})


@pytest.mark.parametrize(
    ("cfg", "pattern"),
    [
        ({"kind": "wave"}, "expected one of gaussian"),
        ({"kind": "gaussian", "count": 0}, r"setpoints.count = 0: expected an integer in \[1"),
        ({"kind": "gaussian", "hold_s": 0}, r"setpoints.hold_s = 0: expected a finite number in \(0"),
        ({"kind": "constant", "value_mm": float("nan")}, "value_mm = nan"),
        ({"kind": "step", "levels_mm": []}, "non-empty list"),
        ({"kind": "step", "levels_mm": [500]}, r"expected a finite number in \[-150, 150\] mm"),
        ({"kind": "file"}, "expected the path"),
    ],
)
def test_bad_sources_named(cfg, pattern):
    with pytest.raises(SetpointError, match=pattern):
        make_source(cfg)
