"""Long commands show a progress bar with an ETA on a terminal (a real pseudo-terminal here) and
stay quiet with --json, --no-progress / --quiet, or when their output is not a terminal; train on
a tiny budget gives finite figures and no warning (issue 17 part 7)."""

from __future__ import annotations

import fcntl
import json
import math
import os
import pty
import re
import select
import struct
import subprocess
import sys
import termios
from pathlib import Path

from procs import ROOT

#: tqdm's elapsed<remaining: the ETA.
ETA = re.compile(r"\[\d\d:\d\d<\d\d:\d\d")
SHORT = ["--set", "setpoints.count=1", "--set", "setpoints.hold_s=0.2"]


def on_terminal(*args: str, cwd: Path, timeout: float = 300) -> tuple[int, str]:
    """``python -m cathlab ARGS`` with stdout and stderr on one pseudo-terminal 120 columns wide
    (a pty starts 0 x 0, on which tqdm draws nothing); returns the status and what it showed."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))
    proc = subprocess.Popen([sys.executable, "-m", "cathlab", *args], cwd=cwd, stdin=subprocess.DEVNULL,
                            stdout=slave, stderr=slave, close_fds=True)
    os.close(slave)
    chunks = []
    try:
        while True:
            ready, _, _ = select.select([master], [], [], 0.5)
            if ready:
                try:
                    data = os.read(master, 65536)
                except OSError:  # the child closed the terminal
                    break
                if not data:
                    break
                chunks.append(data)
            elif proc.poll() is not None:
                break
        proc.wait(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(master)
    return proc.returncode, b"".join(chunks).decode(errors="replace")


def piped(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cathlab", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=300)


def _bar(text: str, desc: str) -> bool:
    return desc in text and ETA.search(text) is not None


def test_tune_optimal_shows_the_generations_with_an_eta_on_a_terminal_only(tmp_path):
    args = ["tune", "paper", "--tuner", "optimal", "--maxiter", "3", "--popsize", "2", *SHORT,
            "--out", str(tmp_path / "g.json")]
    status, shown = on_terminal(*args, cwd=tmp_path)
    assert status == 0, shown
    assert _bar(shown, "tuning paper (optimal)") and "3/3" in shown and "gen/s" in shown, shown
    r = piped(*args, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "gen/s" not in r.stderr and "\r" not in r.stderr and "%|" not in r.stderr


def test_run_tuner_optimal_searches_with_a_bar_and_json_stays_quiet(tmp_path):
    """No saved gains in these folders: the optimal tuner searches before the run."""
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    status, shown = on_terminal("run", "paper", "--tuner", "optimal", *SHORT, cwd=tmp_path / "a")
    assert status == 0, shown
    assert _bar(shown, "tuning paper (optimal)") and re.search(r" \d+/15 ", shown), shown
    status, shown = on_terminal("run", "paper", "--tuner", "optimal", *SHORT, "--json",
                                cwd=tmp_path / "b")
    assert status == 0, shown
    assert "gen/s" not in shown and "\r" not in shown.replace("\r\n", "\n"), shown
    assert json.loads(shown.splitlines()[-1])["tuner"] == "optimal"


def test_sweep_and_reproduce_show_bars_on_a_terminal_and_not_otherwise(tmp_path):
    grid = tmp_path / "g.toml"
    grid.write_text('scenario = "paper"\nsetpoints = 1\ndelay_ms = [0, 50]\nmethods = ["fixed"]\n'
                    'seeds = [0]\ntopologies = ["slave"]\n')
    sweep = ["sweep", "--grid", str(grid), "--jobs", "1"]
    status, shown = on_terminal(*sweep, "--out", str(tmp_path / "s1"), cwd=tmp_path)
    assert status == 0, shown
    assert _bar(shown, "sweep g:") and "2/2" in shown, shown
    status, shown = on_terminal(*sweep, "--out", str(tmp_path / "s2"), "--no-progress", cwd=tmp_path)
    assert status == 0 and "cell/s" not in shown, shown
    r = piped(*sweep, "--out", str(tmp_path / "s3"), cwd=tmp_path)
    assert r.returncode == 0 and "cell/s" not in r.stderr + r.stdout, r.stderr
    rep = ["reproduce", "--trials", "2", "--setpoints", "1", "--methods", "fixed", "--jobs", "1"]
    status, shown = on_terminal(*rep, "--out", str(tmp_path / "r1"), cwd=tmp_path)
    assert status == 0, shown
    assert _bar(shown, "reproduce:") and "2/2" in shown, shown
    r = piped(*rep, "--out", str(tmp_path / "r2"), cwd=tmp_path)
    assert r.returncode == 0 and "run/s" not in r.stderr + r.stdout, r.stderr


def test_train_on_a_tiny_budget_gives_finite_figures_without_warnings(tmp_path):
    out = tmp_path / "tiny.pt"
    r = subprocess.run([sys.executable, "-W", "error", "-m", "cathlab", "train", "--episodes", "1",
                        "--steps", "3", "--eval-episodes", "2", "--out", str(out)], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "Warning" not in r.stderr and "step/s" not in r.stderr, r.stderr
    held = re.search(r"held-out final error: (\S+) \+- (\S+) mm \(base gains (\S+) mm\)", r.stdout)
    assert held, r.stdout
    assert all(math.isfinite(float(v)) for v in held.groups()), r.stdout
    assert out.is_file() and out.with_suffix(".png").is_file()
    from tuner.drl.policy import load_policy

    meta = load_policy(out).metadata
    ev = meta["evaluation"]
    assert math.isfinite(ev["final_error_mm_mean"]) and math.isfinite(ev["final_error_mm_std"])
    assert meta["training"] == {"episodes": 1, "steps": 3, "env_steps": 3, "teacher_env_steps": 0}
    status, shown = on_terminal("train", "--episodes", "1", "--steps", "40", "--eval-episodes", "1",
                                "--out", str(tmp_path / "t2.pt"), cwd=tmp_path)
    assert status == 0, shown
    assert _bar(shown, "train drl") and "/40 " in shown, shown


def test_train_quiet_draws_no_bar_on_a_terminal(tmp_path):
    status, shown = on_terminal("train", "--episodes", "1", "--steps", "2", "--eval-episodes", "1",
                                "--out", str(tmp_path / "t.pt"), "--quiet", cwd=tmp_path)
    assert status == 0, shown
    assert "step/s" not in shown and "saved" in shown, shown
