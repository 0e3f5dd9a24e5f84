"""The ``fault_run`` fixture of the fault suites: ``fault_run(**kw)`` starts a
:class:`faults.FaultRun` (in its own folder under the test's tmp_path), waits until it tracks its
target, and returns it; whatever a case leaves running is stopped at the end."""

from __future__ import annotations

import pytest
from faults import FaultRun


@pytest.fixture
def fault_run(tmp_path):
    runs: list[FaultRun] = []

    def make(**kw) -> FaultRun:
        wd = tmp_path / f"run{len(runs)}"
        wd.mkdir()
        r = FaultRun(wd, **kw)
        runs.append(r)
        r.wait_running()
        return r

    yield make
    for r in runs:
        r.close()
