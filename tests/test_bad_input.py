"""No traceback anywhere on the command line (issue 17 part 6).

Every subcommand meets a table of bad inputs, most of it generated from the parser itself (one
bad value per kind of flag each subcommand has: a scenario name, ``--set``, an output path, a
recording path, a URL, an endpoint, integers, times, choices), plus hand-written cases for
values that fail deeper checks, missing peers and early signals. Each ends with one line on
stderr naming the value and what was expected, and exit status 2 before anything starts (1 for
a peer that is not there, 130 / 143 for SIGINT / SIGTERM). The table is printed at the end of
the run (``CATHLAB_BAD_INPUT_TABLE=FILE`` also writes it as markdown, see docs/CLI.md).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from cathlab.cli import build_parser
from conftest import BAD_INPUT_TABLE
from procs import ROOT, free_port

#: What each subcommand needs besides the bad value to get as far as checking it.
BASE = {"run": ["paper"], "tune": ["paper", "--tuner", "fixed"], "config": ["paper"],
        "report": ["{tmp}"], "view": ["{rrd}"], "info": ["{rrd}"], "echo": ["state"],
        "hz": ["state"], "certs": ["{tmp}/certs"]}
#: Commands whose --out is a folder (the others write one file).
OUT_FOLDER = {"reproduce", "sweep", "robustness", "benchmark", "transfer"}


@dataclass(frozen=True)
class Case:
    argv: tuple[str, ...]
    message: str  # a fragment of the one line expected on stderr
    status: int = 2
    signal: int | None = None  # sent once the process is importing the commands

    @property
    def id(self) -> str:
        return " ".join(self.argv) + (f" <{signal.Signals(self.signal).name}>" if self.signal else "")


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _flag(action: argparse.Action) -> str:
    return max(action.option_strings, key=len)


def _cases_for(name: str, parser: argparse.ArgumentParser) -> list[Case]:
    """One bad value per kind of argument of subcommand ``name``."""
    base = BASE.get(name, [])
    out: list[Case] = []
    kinds: set[str] = set()  # argparse's own checks: one case per kind and subcommand

    def case(args: list[str], message: str, kind: str | None = None) -> None:
        if kind is None or kind not in kinds:
            out.append(Case((name, *base, *args), message))
            kinds.add(kind or "")

    for a in parser._actions:
        if isinstance(a, argparse._HelpAction):
            continue
        if not a.option_strings:  # positionals
            if a.dest == "scenario":
                out.append(Case((name, "papr", *base[1:]),
                                "scenario 'papr' not found; did you mean 'paper'?"))
            elif a.dest == "file":
                out.append(Case((name, "{missing}.rrd"), "nope.rrd: no such file"))
                out.append(Case((name, "{tmp}"), "is a directory"))
            elif a.dest == "dir" and name == "certs":
                out.append(Case((name, "/proc/nope"), "cannot write '/proc/nope'"))
            elif a.dest == "dir" and name == "report":
                out.append(Case((name, "{missing}"), "nope is not a folder"))
            elif a.dest == "out" and name == "figures":
                out.append(Case((name, "{file}"), "is a file (expected a folder)"))
            elif a.dest == "out":
                out.append(Case((name, "{tmp}"), "is a directory (expected a file path)"))
            continue
        flag = _flag(a)
        if a.dest == "set":
            case([flag, "plant.axial.mass=-1"], "plant.axial.mass = -1: expected a number in (0, 10000] kg")
        elif a.dest == "record":
            case([flag, "{tmp}"], "is a directory (expected a file path ending in .rrd)")
            case([flag, "/proc/nope/x.rrd"], "cannot create the folder '/proc/nope'")
        elif a.dest == "viewer":
            case([flag, "notaurl"], f"{flag} 'notaurl': expected rerun://")
        elif a.dest == "out" and name in OUT_FOLDER:
            case([flag, "{file}"], "is a file (expected a folder)")
            case([flag, "/proc/nope/x"], "cannot create the folder '/proc/nope/x'")
        elif a.dest in ("out", "checkpoint"):
            case([flag, "/proc/nope/x.out"], "cannot create the folder '/proc/nope'")
            case([flag, "{tmp}"], "is a directory (expected a file path)")
        elif a.dest in ("connect", "listen"):
            case([flag, "bogus"], f"{flag} 'bogus': expected '<protocol>/<address>'")
        elif a.dest == "domain":
            case([flag, "a/b"], f"{flag} 'a/b': expected 1..64 characters")
        elif a.dest in ("tls_ca", "tls_cert", "tls_key", "password_file"):
            case([flag, "{missing}.pem", "--connect", "tls/127.0.0.1:1"],
                 f"{flag} '{{missing}}.pem': no such file", "tls")
        elif a.dest == "bind":
            case(["--web", flag, "localhost"], f"{flag} 'localhost': expected an IP address")
        elif a.choices is not None:
            case([flag, "bogus"], "invalid choice: 'bogus'", "choice")
        elif getattr(a.type, "__name__", "") in ("integer", "_count"):
            case([flag, "-1"], "'-1': expected an integer", "integer")
        elif getattr(a.type, "__name__", "") == "_port":
            case([flag, "70000"], "'70000': expected a port in [0, 65535]", "port")
        elif a.type is float or getattr(a.type, "__name__", "") == "_positive":
            case([flag, "abc"], "'abc'", "float")
            case([flag, "nan"], "nan")  # every time is checked past argparse: each flag
    return out


#: The node processes share their network and recording flags: each shared (flag, value) is
#: tried on one of them.
ROLES = ("slave", "master", "tuner")


def generated() -> list[Case]:
    cases, shared = [], set()
    for name, p in _subcommands().items():
        for c in _cases_for(name, p):
            key = c.argv[len(BASE.get(name, [])) + 1:]
            if name in ROLES:
                if key in shared:
                    continue
                shared.add(key)
            cases.append(c)
    return cases


#: Deeper checks, missing peers and signals, written by hand (the first 23 were test_tools').
HAND: list[Case] = [
    Case(("view", "{toml}"), "not a Rerun recording (expected a .rrd file"),
    Case(("view", "{corrupt}"), "not a readable Rerun recording"),
    Case(("view", "{missing}.rrd"), "no such file"),
    Case(("view", "{tmp}"), "is a directory"),
    Case(("info", "{corrupt}"), "not a readable Rerun recording"),
    Case(("view", "{rrd}", "--web", "--bind", "localhost"), "--bind 'localhost': expected an IP address"),
    Case(("view", "{rrd}"), "no display here"),
    Case(("certs", "/proc/nope"), "cannot write '/proc/nope'"),
    Case(("run", "paper", "--record", "{tmp}"), "is a directory (expected a file path ending in .rrd)"),
    Case(("run", "paper", "--record", "/proc/nope/x.rrd"), "cannot create the folder '/proc/nope'"),
    Case(("run", "paper", "--viewer", "notaurl"), "--viewer 'notaurl': expected rerun://"),
    Case(("slave", "paper", "--record", "{tmp}"), "is a directory (expected a file path ending in .rrd)"),
    Case(("master", "paper", "--viewer", "notaurl"), "--viewer 'notaurl': expected rerun://"),
    Case(("run", "paper", "--set", "controller.rate_hz=333"),
         "controller.rate_hz = 333: the control period (3.003 ms) must be a whole number of physics "
         "steps (plant.timestep = 1 ms); expected 1000/n Hz, e.g. 1000, 500, 250"),
    Case(("run", "papr"), "scenario 'papr' not found; did you mean 'paper'?"),
    Case(("rnu", "paper"), "'rnu' is not a cathlab command; did you mean 'run'?"),
    Case(("demo", "--loss", "1.5"), "--loss 1.5: expected a probability in [0, 1]"),
    Case(("demo", "--delay-ms", "-10"), "--delay-ms -10.0: expected a finite time >= 0 ms"),
    Case(("demo", "--tuner", "drl", "--policy", "{corrupt_pt}"), "unreadable (truncated or corrupt?)"),
    Case(("demo", "--web", "--viewer", "rerun+http://127.0.0.1:1/proxy"), "--web and --viewer"),
    Case(("echo", "state", "--domain", "a/b"), "--domain 'a/b': expected 1..64 characters"),
    Case(("echo", "a//b"), "KEY 'a//b'"),
    # -- values that fail deeper checks
    Case(("train", "--out", "/proc/nope/t.pt"), "--out '/proc/nope/t.pt': cannot create the folder '/proc/nope'"),
    Case(("train", "--set", "setpoints.kind=sine", "--set", "setpoints.count=3"),
         "setpoints.count: unknown key for kind 'sine'"),
    Case(("run", "paper", "--set", "plant.axial.mas=1"), "plant.axial.mas: unknown key (allowed here:"),
    Case(("run", "paper", "--set", "nokey"), "--set 'nokey': expected key=value"),
    Case(("run", "paper", "--set", "plant.backlash.half_width_m=1e-5"),
         "plant.backlash: only allowed with plant.variant = \"backlash\""),
    Case(("run", "paper", "--tuner", "drl", "--policy", "{corrupt_pt}"), "unreadable (truncated or corrupt?)"),
    Case(("run", "paper", "--tuner", "zn", "--identify"),
         "--identify applies to --tuner drl (without --gains); got tuner 'zn'"),
    Case(("run", "paper", "--tuner", "drl", "--identify", "--rank", "0"),
         "--rank 0: expected an integer in [1, 48] (the grid's sets)"),
    Case(("run", "paper", "--tuner", "drl", "--rank", "4"),
         "--rank needs --identify (the identified loop ranks the policy's candidates)"),
    Case(("run", "paper", "--tuner", "drl", "--shape"),
         "--shape needs --identify (it is how the loop is identified)"),
    Case(("run", "paper", "--tuner", "drl", "--identify", "--rank", "4", "--rank-periods", "0"),
         "--rank-periods 0: expected an integer in [1, 1000]"),
    Case(("run", "paper", "--tuner", "drl", "--identify", "--rank-periods", "10"),
         "--rank-periods needs --rank (it is how the model scores the candidates)"),
    Case(("run", "paper", "--gains", "{missing}.json"), "gains file not found"),
    Case(("run", "{toml_bad}"), "not valid TOML"),
    Case(("tune", "paper", "--tuner", "zn", "--out", "/proc/nope/g.json"), "cannot create the folder '/proc/nope'"),
    Case(("slave", "--loss", "2"), "--loss (as loss) = 2.0: expected a finite float in [0, 1]"),
    Case(("slave", "--connect-timeout", "-1"), "--connect-timeout -1.0: expected [0, 3600] s"),
    Case(("master", "--step-mm", "0"), "--step-mm 0.0: expected a finite step > 0 mm"),
    Case(("router", "--secure", "{missing}"), "no such folder (make it with cathlab certs)"),
    Case(("reproduce", "--methods", "magic"), "method 'magic': expected one of drl, zn, fuzzy, fixed, optimal"),
    Case(("reproduce", "--optimal-seed", "0", "--trials", "2", "--out", "{tmp}/r"),
         "optimal seed 0 is one of the trial seeds 0..1"),
    Case(("sweep", "--grid", "{toml_bad}", "--out", "{tmp}/s"), "not valid TOML"),
    Case(("sweep", "--grid", "nope", "--out", "{tmp}/s"), "grid 'nope': not a file nor a shipped grid"),
    Case(("sweep", "--only", "nonsense", "--out", "{tmp}/s"), "cell filter 'nonsense': expected key=value"),
    Case(("robustness", "--plants", "moon", "--out", "{tmp}/r"), "plants ['moon']: expected some of nominal"),
    Case(("report", "{tmp}"), "no reproduce, sweep or benchmark output under"),
    Case(("recording-plot", "{tmp}/o.png", "--from", "{corrupt}"), "not a readable Rerun recording"),
    Case(("config", "paper", "--set", "setpoints.kind=bogus"), "setpoints.kind = 'bogus': expected one of gaussian"),
    Case(("params", "paper", "--set", "colour.x=1"), "colour: unknown key (allowed here:"),
    Case(("scenarios", "extra"), "unrecognized arguments: extra"),
    Case(("certs", "{tmp}/c", "--ip", "notanip"), "router IP 'notanip': expected an IPv4 or IPv6 address"),
    # -- missing peers: a runtime failure, exit 1
    Case(("slave", "--connect", "tcp/127.0.0.1:{port}", "--connect-timeout", "0.5"), "cannot reach tcp/127.0.0.1:", 1),
    Case(("master", "--connect", "tcp/127.0.0.1:{port}", "--connect-timeout", "0.5"), "cannot reach tcp/127.0.0.1:", 1),
    Case(("tuner", "--connect", "tcp/127.0.0.1:{port}", "--connect-timeout", "0.5"), "cannot reach tcp/127.0.0.1:", 1),
    Case(("nodes", "--connect", "tcp/127.0.0.1:{port}", "--connect-timeout", "0.5"), "cannot reach tcp/127.0.0.1:", 1),
    Case(("echo", "state", "--connect", "tcp/127.0.0.1:{port}", "--connect-timeout", "0.5"), "cannot reach", 1),
    Case(("hz", "state", "--connect", "tcp/127.0.0.1:{port}", "--connect-timeout", "0.5"), "cannot reach", 1),
    # -- early signals: while the command's modules are still loading
    Case(("run", "paper"), "cathlab: interrupted by SIGINT", 130, signal.SIGINT),
    Case(("run", "paper"), "cathlab: interrupted by SIGTERM", 143, signal.SIGTERM),
    Case(("demo", "--duration", "30"), "cathlab: interrupted by SIGTERM", 143, signal.SIGTERM),
    Case(("train", "--episodes", "1", "--steps", "3", "--out", "{tmp}/t.pt"), "cathlab: interrupted by SIGINT", 130,
         signal.SIGINT),
]

CASES = HAND + [c for c in generated() if c.id not in {h.id for h in HAND}]


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bad")
    f = {"tmp": d, "missing": d / "nope", "file": d / "a-file", "toml": ROOT / "scenarios" / "paper.toml",
         "corrupt": d / "bad.rrd", "rrd": d / "good.rrd", "corrupt_pt": d / "bad.pt",
         "toml_bad": d / "bad.toml"}
    f["file"].write_text("not a folder\n")
    f["corrupt"].write_bytes(b"RRF2" + os.urandom(200))
    f["corrupt_pt"].write_bytes(os.urandom(300))
    f["toml_bad"].write_text("x = \n")
    r = subprocess.run([sys.executable, "-m", "cathlab", "run", "paper", "--set", "setpoints.count=1",
                        "--record", str(f["rrd"])], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return f


def _importing(pid: int) -> bool:
    """The process has begun loading the commands' modules (MuJoCo's library is mapped)."""
    try:
        return "mujoco" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


def _env() -> dict[str, str]:
    return {**os.environ, "DISPLAY": "", "WAYLAND_DISPLAY": "", "PYTHONUNBUFFERED": "1"}


@pytest.fixture(scope="module")
def port() -> int:
    return free_port()  # nothing listens there


@pytest.fixture(scope="module")
def forked(files, port, tmp_path_factory) -> dict[str, dict]:
    """The cases without a signal, each run in a process forked from one that has loaded the
    command line once (tests/forked_cli.py: the console script's code, a fraction of the time)."""
    cwd = tmp_path_factory.mktemp("cwd")
    cases = [c for c in CASES if c.signal is None]
    payload = [{"argv": [a.format(**files, port=port) for a in c.argv], "cwd": str(cwd),
                "env": _env(), "timeout": 120} for c in cases]
    r = subprocess.run([sys.executable, str(ROOT / "tests" / "forked_cli.py")], input=json.dumps(payload),
                       capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    return {c.id: res for c, res in zip(cases, json.loads(r.stdout), strict=True)}


def _run_signalled(case: Case, args: list[str], cwd: Path) -> dict:
    """``python -m cathlab ARGS``, signalled once it is loading the commands' modules."""
    proc = subprocess.Popen([sys.executable, "-m", "cathlab", *args], cwd=cwd, env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not _importing(proc.pid) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.002)
        proc.send_signal(case.signal)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return {"status": proc.returncode, "stdout": out, "stderr": err}


def test_the_table_covers_every_subcommand_with_enough_cases():
    commands = {c.argv[0] for c in CASES}
    assert set(_subcommands()) <= commands, set(_subcommands()) - commands
    assert len(CASES) >= 40
    assert {c.status for c in CASES} == {1, 2, 130, 143}
    assert len({c.id for c in CASES}) == len(CASES), "duplicate cases"


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_is_one_line_and_the_right_exit_status(case, files, port, forked, request, tmp_path):
    args = [a.format(**files, port=port) for a in case.argv]
    r = forked[case.id] if case.signal is None else _run_signalled(case, args, tmp_path)
    err = r["stderr"].strip()
    shown = err.replace(str(files["tmp"]), "{tmp}").replace(str(ROOT), ".").replace(str(port), "{port}")
    request.config.stash[BAD_INPUT_TABLE].append((f"cathlab {case.id}", shown, r["status"]))
    assert r["status"] == case.status, (r["status"], err)
    assert err.count("\n") == 0, err
    assert "Traceback" not in err and "weights_only" not in err
    assert re.match(r"^cathlab( [a-z-]+)?: (error: |interrupted by )", err), err
    assert case.message.format(**files, port=port) in err, err
    if case.status == 2:
        assert r["stdout"] == "", "nothing ran: no process was started, no table printed"
        message = err.split(": error: ", 1)[1]
        keys = [a.split("=", 1)[0].split(".") for a in args if "=" in a]
        given = args + [a.split("=", 1)[1] for a in args if "=" in a] + [
            ".".join(k[:n]) for k in keys for n in range(1, len(k) + 1)]
        assert any(a in message for a in given), f"the message names no value given: {err}"
