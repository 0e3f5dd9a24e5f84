"""The suite's checks can fail: each criterion of :mod:`fault_figures` meant to catch a breakage
fails when the case runs on a slave broken that way (``tests/broken_slave.py``, test-only
monkeypatching; nothing of it ships). The real slave passes the same cases in
``tests/test_faults.py``.
"""

from __future__ import annotations

import sys

import fault_cases as fc
import pytest
from fault_report import BROKEN, show
from faults import TESTS

pytestmark = pytest.mark.slow

#: (broken slave, the case that meets the breakage, the criterion that must catch it)
BREAKAGES = [
    ("stale", fc.replay_flood, "no stale setpoint applied"),
    ("nan", fc.garbage, "no non-finite value"),
    ("no-watchdog", fc.kill_master, "detected in time"),
    ("no-gain-bounds", fc.rogue_gains, "gains within bounds"),
]


@pytest.mark.parametrize(("broken", "case", "criterion"), BREAKAGES,
                         ids=[b[0] for b in BREAKAGES])
def test_the_criterion_fails_on_its_broken_slave(fault_run, broken, case, criterion):
    launcher = [sys.executable, str(TESTS / "broken_slave.py"), broken]
    row = case(lambda **kw: fault_run(slave_launcher=launcher, **kw))
    BROKEN.append({"broken": broken, "criterion": criterion, "row": row})
    print(f"\nbroken slave {broken!r}, case {row['case']!r}: failed {row['failed']}\n{show(row)}")
    assert criterion in row["failed"], show(row)
