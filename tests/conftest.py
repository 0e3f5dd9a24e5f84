"""Shared fixtures: shipped scenario paths and quiet plants for exact comparisons."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import pytest
from fault_fixtures import fault_run  # noqa: F401  (the fault suites' runs)

from leaks import no_process_left_behind  # noqa: F401  (session-wide: nothing left running)
from sim import PlantParams, SensorParams

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"

#: (command line, stderr, exit status) of each bad-input case run (tests/test_bad_input.py).
BAD_INPUT_TABLE = pytest.StashKey[list]()


def pytest_configure(config: pytest.Config) -> None:
    config.stash[BAD_INPUT_TABLE] = []


def pytest_terminal_summary(terminalreporter, exitstatus, config: pytest.Config) -> None:
    """The bad-input table, printed after the run (and written as markdown to
    ``$CATHLAB_BAD_INPUT_TABLE`` when set); the broken slaves' failed criteria."""
    _broken_slaves_summary(terminalreporter)
    rows = config.stash.get(BAD_INPUT_TABLE, [])
    if not rows:
        return
    terminalreporter.section(f"bad input: {len(rows)} command lines, one line each on stderr")
    w = min(60, max(len(r[0]) for r in rows))
    for argv, err, status in rows:
        terminalreporter.line(f"{argv.ljust(w)}  {str(status):>3}  {err}")
    target = os.environ.get("CATHLAB_BAD_INPUT_TABLE")
    if target:
        def cell(text: str) -> str:
            return text.replace("|", "\\|")

        lines = ["| command line | exit | stderr (one line) |", "|---|---|---|"]
        lines += [f"| `{cell(a)}` | {s} | {cell(e)} |" for a, e, s in rows]
        Path(target).write_text("\n".join(lines) + "\n")


def _broken_slaves_summary(terminalreporter) -> None:
    """What each broken slave of tests/test_broken_slaves.py failed (shown even when it passed:
    the test passes because its criterion failed)."""
    import sys

    report = sys.modules.get("fault_report")
    if report is None or not report.BROKEN:
        return
    terminalreporter.section(f"broken slaves: {len(report.BROKEN)} criteria that must fail")
    for b in report.BROKEN:
        r = b["row"]
        caught = "FAILS" if b["criterion"] in r["failed"] else "passes (not caught!)"
        figs = (f"stale applied {r['stale applied']}, non-finite (system/injected/actuator) "
                f"{report._cell(r, 'non-finite')}, detect {report._cell(r, 'detect (s)')} s, "
                f"gains out of bounds {r['gains out of bounds']}")
        terminalreporter.line(f"{b['broken']:<15} {r['case']!r}: criterion {b['criterion']!r} "
                              f"{caught}; all failed: {', '.join(r['failed']) or 'none'}; "
                              f"{figs}")


@pytest.fixture
def ideal_sensor_params() -> PlantParams:
    """The rigid plant with a perfect encoder (no quantisation, no noise)."""
    return replace(PlantParams.for_variant("rigid"),
                   sensor=SensorParams(axial_resolution=0.0, axial_noise_std=0.0,
                                       rotation_resolution=0.0, rotation_noise_std=0.0))


# -- nothing left behind ---------------------------------------------------------------------

def _lines(argv: list[str]) -> list[str]:
    import subprocess

    try:
        r = subprocess.run(argv, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return []
    return [line for line in r.stdout.splitlines() if line.strip()] if r.returncode == 0 else []


def _system_state() -> dict[str, set[str]]:
    """What the container and network-host tests could leave behind on this machine."""
    import re
    import shutil

    state = {
        "network namespaces": {line.split()[0] for line in _lines(["ip", "netns", "list"])},
        "veth links": {line.split(":")[1].strip() for line in _lines(["ip", "-o", "link", "show", "type", "veth"])},
        "qdiscs": set(_lines(["tc", "qdisc", "show"])),
        # iptables-save without its comments (dates) and packet counters
        "iptables rules": {re.sub(r"\[\d+:\d+\]", "", line) for line in _lines(["iptables-save"])
                           if not line.startswith("#")} if shutil.which("iptables-save") else set(),
    }
    if shutil.which("docker") and _lines(["docker", "info", "--format", "{{.ServerVersion}}"]):
        state["containers"] = set(_lines(["docker", "ps", "-aq"]))
        state["volumes"] = set(_lines(["docker", "volume", "ls", "-q"]))
        state["networks"] = set(_lines(["docker", "network", "ls", "-q"]))
        # Images other than the tests' own tags (cathlab:local, cathlab:viewer).
        images = _lines(["docker", "image", "ls", "-a", "--no-trunc", "--format", "{{.ID}} {{.Repository}}:{{.Tag}}"])
        ours = {line.split()[0] for line in images if line.split()[1] in ("cathlab:local", "cathlab:viewer")}
        state["images"] = {line.split()[0] for line in images} - ours
    return state


@pytest.fixture(scope="session", autouse=True)
def nothing_left_behind():
    """After the session, no network namespace, veth, qdisc or iptables rule of this machine, and
    no container, volume, network or image of its Docker daemon, that was not there before."""
    before = _system_state()
    yield
    after = _system_state()
    left = {k: sorted(after[k] - before.get(k, set())) for k in after}
    left = {k: v for k, v in left.items() if v}
    assert not left, f"the tests left this behind: {left}"


def pytest_sessionfinish(session, exitstatus) -> None:
    """``make reliability``: RELIABILITY.md from the fault suites' rows (tests/fault_report.py)."""
    out = os.environ.get("CATHLAB_RELIABILITY_REPORT")
    if not out:
        return
    import sys

    report = sys.modules.get("fault_report")
    if report is not None and report.REPORT:
        report.write_report(Path(out), report.REPORT, report.BROKEN)
