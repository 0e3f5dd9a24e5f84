"""Run many ``cathlab`` command lines quickly, each in its own process.

A fresh ``python -m cathlab`` spends ~1 s loading MuJoCo, SciPy and the commands before it
looks at its arguments; a table of 100+ bad inputs would spend minutes there. So this script,
run once as a fresh single-threaded interpreter, loads the command line once and then forks one
child per command line: the child changes into its folder, takes its environment, has its
stdout and stderr sent to files and runs ``cathlab.cli.main(argv)`` - the console script's
code - exiting with its status, or, like the interpreter, printing the traceback of an
uncaught exception and exiting 1. A child that runs longer than its timeout is killed with its
process group (and reported with status ``None``).

Input on stdin: a JSON list of ``{"argv": [...], "cwd": str, "env": {...}, "timeout": s}``;
output on stdout: a JSON list of ``{"status": int | None, "stdout": str, "stderr": str}``.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import tempfile
import time
import traceback


def _child(argv: list[str], cwd: str, env: dict[str, str], out: str, err: str) -> None:
    code = 1
    try:
        os.setpgid(0, 0)
        os.chdir(cwd)
        os.environ.clear()
        os.environ.update(env)
        for fd, path in ((1, out), (2, err)):
            target = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            os.dup2(target, fd)
            os.close(target)
        sys.stdout = open(1, "w", closefd=False)  # noqa: SIM115  (flushed below)
        sys.stderr = open(2, "w", closefd=False)  # noqa: SIM115
        from cathlab.cli import main

        sys.argv = ["cathlab", *argv]
        code = main(argv)
    except SystemExit as exc:  # argparse (--help, usage errors)
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        if isinstance(exc.code, str):
            print(exc.code, file=sys.stderr)
    except BaseException:  # what the interpreter would print for an uncaught exception
        traceback.print_exc()
        code = 1
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # noqa: BLE001  (a closed pipe: nothing more to say)
                pass
        os._exit(code if isinstance(code, int) else 1)


def run(argv: list[str], cwd: str, env: dict[str, str], timeout: float) -> dict:
    with tempfile.TemporaryDirectory(prefix="cathlab-fork-") as tmp:
        out, err = os.path.join(tmp, "out"), os.path.join(tmp, "err")
        pid = os.fork()
        if pid == 0:
            _child(argv, cwd, env, out, err)
        deadline = time.monotonic() + timeout
        status = None
        while time.monotonic() < deadline:
            done, raw = os.waitpid(pid, os.WNOHANG)
            if done:
                status = os.waitstatus_to_exitcode(raw)
                break
            time.sleep(0.005)
        if status is None:
            try:
                os.killpg(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            os.waitpid(pid, 0)
        with open(out) as fo, open(err) as fe:
            return {"status": status, "stdout": fo.read(), "stderr": fe.read()}


def main() -> None:
    cases = json.load(sys.stdin)
    from cathlab.cli.entry import build_parser

    build_parser()  # every command module loaded once, before the first fork

    json.dump([run(**c) for c in cases], sys.stdout)


if __name__ == "__main__":
    main()
