"""The soak (``tests/soak.py``) in ``make test``: a 2-minute version must pass every criterion,
and the memory criterion must fail on a slave that leaks (``tests/broken_slave.py leak``).
``make soak MINUTES=30`` is the full-size run. Skipped (one line) where namespaces cannot be
made.
"""

from __future__ import annotations

import json
import sys

import pytest
from soak import CRITERIA, MAX_RSS_GROWTH_PCT, TESTS, Plan, Soak

from cathlab.hosts import unavailable

WHY = unavailable()
pytestmark = [pytest.mark.slow, pytest.mark.skipif(WHY is not None, reason=WHY or "")]
RSS = next(c for c in CRITERIA if c.startswith("RSS"))


def _show(fig: dict) -> str:
    keep = {k: v for k, v in fig.items() if k not in ("plan", "recordings")}
    return json.dumps(keep, indent=1)


def test_a_two_minute_soak_passes_every_criterion(tmp_path):
    plan = Plan.for_minutes(2)
    fig = Soak(tmp_path, plan).run()
    print("\n" + _show(fig))
    assert not fig["failed"], _show(fig)
    # what the plan asks for did happen, and was measured
    assert fig["tuner_restarts"] >= 3 and fig["link_flaps"] >= 5, _show(fig)
    assert fig["states_sent"] > 0.9 * plan.minutes * 60 * 100  # 100 Hz for the whole run
    assert {"slave.slave.rrd", "master.master.rrd", "tuner0.tuner.rrd"} <= set(fig["recordings"])
    assert all(r["growth_pct"] is not None for r in fig["rss"].values())


def test_the_memory_criterion_catches_a_slave_that_leaks(tmp_path):
    launcher = [sys.executable, str(TESTS / "broken_slave.py"), "leak"]
    plan = Plan.for_minutes(1, warmup_s=10.0, tuner_restart_s=1e9, flap_every_s=1e9)
    fig = Soak(tmp_path, plan, slave_launcher=launcher).run()
    print("\n" + _show(fig))
    assert RSS in fig["failed"], _show(fig)
    assert fig["rss"]["slave"]["growth_pct"] > MAX_RSS_GROWTH_PCT
    # only the slave leaks: the others stay inside the bound
    assert all(r["growth_pct"] <= MAX_RSS_GROWTH_PCT for n, r in fig["rss"].items() if n != "slave")
