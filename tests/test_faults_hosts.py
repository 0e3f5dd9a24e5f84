"""The fault suite's real network faults: router, slave, tuner and master each on its own
network-namespace host (:mod:`cathlab.hosts`) with real links, and the faults the kernel makes on
them - a link cut, packet-loss bursts over TCP and over UDP, a bandwidth limit below the
telemetry's rate, a partition of the tuner, a router restart - plus the channel model's
500 +- 100 ms on top of the real link. Every criterion of :mod:`fault_figures` must pass.
Skipped (one line) where namespaces cannot be made.
"""

from __future__ import annotations

import functools

import fault_cases as fc
import pytest
from fault_report import REPORT, show

from cathlab.hosts import iptables_missing, unavailable

WHY = unavailable()
pytestmark = [pytest.mark.slow, pytest.mark.skipif(WHY is not None, reason=WHY or "")]

CASES = {
    "link_cut": fc.link_cut,
    "kernel_loss_tcp": functools.partial(fc.kernel_loss, link="tcp"),
    "kernel_loss_udp": functools.partial(fc.kernel_loss, link="udp"),
    "bandwidth_below_telemetry": fc.bandwidth,
    "late_setpoints_on_the_real_link": functools.partial(fc.late_setpoints, place="hosts"),
    "tuner_partition": fc.tuner_partition,
    "router_restart": fc.router_restart,
}


NO_IPTABLES = iptables_missing()


@pytest.mark.parametrize("name", list(CASES))
def test_the_slave_passes_every_criterion_on_real_links(fault_run, name):
    if name.startswith("kernel_loss") and NO_IPTABLES:
        pytest.skip(NO_IPTABLES)
    row = CASES[name](fault_run)
    REPORT.append(row)
    print("\n" + show(row))
    assert not row["failed"], show(row)
