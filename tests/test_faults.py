"""The fault-injection suite on loopback (real processes): every case must keep the catheter safe
and pass every criterion of :mod:`fault_figures`, against a moving target and its lockstep
reference under the same impairment schedule.

`make reliability` runs it with the namespace-host cases and the broken slaves, and writes
RELIABILITY.md from the rows (:mod:`fault_report`).
"""

from __future__ import annotations

import fault_cases as fc
import pytest
from fault_report import REPORT, show

pytestmark = pytest.mark.slow

CASES = [fc.kill_master, fc.pause_master, fc.kill_tuner, fc.pause_tuner, fc.kill_slave,
         fc.pause_slave, fc.kill_router, fc.pause_router, fc.model_outage, fc.bursty_loss,
         fc.late_setpoints, fc.replay_flood, fc.garbage, fc.rogue_gains]


@pytest.mark.parametrize("case", CASES, ids=[c.__name__ for c in CASES])
def test_the_slave_passes_every_criterion(fault_run, case):
    row = case(fault_run)
    REPORT.append(row)
    print("\n" + show(row))
    assert not row["failed"], show(row)
    last = row["summaries"][-1]
    if case is fc.garbage:
        assert last["rejects"] >= 1000, last          # the garbage reached the slave, refused
    if case is fc.replay_flood:
        assert last["stale_drops"] >= 1000, last      # the replay reached it, dropped as stale
    if case is fc.rogue_gains:
        assert last["gains_rejected"] >= 20, last     # every rogue set was refused
    if case is fc.kill_slave:
        assert last["gains_applied"] >= 1, last       # the new slave gets the tuner's gains
