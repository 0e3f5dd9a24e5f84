"""Opening recordings: check a ``.rrd`` first, serve Rerun's web viewer on loopback, and stop any
viewer we start *whole*.

* :func:`check_recording` refuses what the viewer would accept silently (a missing file, a
  folder, a ``.toml``, a truncated or corrupt ``.rrd``) with one line naming the file.
* :func:`serve_web` runs ``rerun --serve-web`` bound to 127.0.0.1 (Rerun binds every interface
  unless told) and returns the URL that really opens the data: the web page *with* the gRPC proxy
  it must connect to (the bare page opens an empty viewer).
* :func:`start_group` / :func:`stop_group`: the ``rerun`` console script is a wrapper around a
  child binary, so signalling the wrapper alone leaves the viewer running, reparented to init.
  Every viewer is started in its own session (process group) and stopped by group.

Example:
    >>> web_url("127.0.0.1", 9090, 9876)
    'http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy'
    >>> web_url("::", 9090, 9876).startswith("http://127.0.0.1:9090/")   # all interfaces
    True
"""

from __future__ import annotations

import ipaddress
import os
import signal
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import quote

from cathlab.errors import UsageError

#: Rerun's own defaults, so a user who knows Rerun finds the viewer where they expect it.
DEFAULT_WEB_PORT = 9090
DEFAULT_GRPC_PORT = 9876
DEFAULT_BIND = "127.0.0.1"


def check_recording(path: str | os.PathLike[str]) -> Path:
    """``path`` if it is a readable Rerun recording holding at least one recording, else a
    :class:`UsageError` naming the file and what is wrong.

    A file whose writer was killed (no footer) is accepted: its chunks are readable.

    Example:
        >>> check_recording("nope.rrd")
        Traceback (most recent call last):
        ...
        cathlab.errors.UsageError: nope.rrd: no such file (expected a Rerun recording, .rrd)
    """
    import warnings

    p = Path(path)
    if p.is_dir():
        raise UsageError(f"{p}: is a directory (expected a Rerun recording file, .rrd)")
    if not p.is_file():
        raise UsageError(f"{p}: no such file (expected a Rerun recording, .rrd)")
    if p.suffix != ".rrd":
        raise UsageError(f"{p}: not a Rerun recording (expected a .rrd file, got {p.suffix or 'no'}"
                         " suffix)")
    from rerun.chunk import RrdReader

    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*no footer.*")
            stores = RrdReader(str(p)).recordings()
    except (RuntimeError, OSError, ValueError) as exc:
        why = str(exc).splitlines()[0].replace(f"Failed to read RRD file at {p}: ", "")
        raise UsageError(f"{p}: not a readable Rerun recording ({why})") from None
    if not stores:
        raise UsageError(f"{p}: holds no recording (only blueprints or nothing)")
    return p


def has_display() -> bool:
    """Whether a native window can open here (X11 or Wayland)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def check_bind(address: str) -> str:
    """``address`` if it is an IP address to bind, else a :class:`UsageError`.

    Example:
        >>> check_bind("localhost")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        cathlab.errors.UsageError: --bind 'localhost': expected an IP address such as 127.0.0.1 ...
    """
    try:
        ipaddress.ip_address(address)
    except ValueError:
        raise UsageError(f"--bind {address!r}: expected an IP address such as 127.0.0.1 "
                         "(loopback) or 0.0.0.0 (every interface)") from None
    return address


def _url_host(bind: str) -> str:
    ip = ipaddress.ip_address(bind)
    if ip.is_unspecified:  # every interface: this machine answers on loopback too
        return "127.0.0.1"
    return f"[{ip}]" if ip.version == 6 else str(ip)


def web_url(bind: str, web_port: int, grpc_port: int) -> str:
    """The web viewer's URL with the gRPC proxy it must connect to (``?url=...``)."""
    host = _url_host(bind)
    proxy = f"rerun+http://{host}:{grpc_port}/proxy"
    return f"http://{host}:{web_port}/?url={quote(proxy, safe='')}"


def _port_free(bind: str, port: int) -> bool:
    family = socket.AF_INET6 if ipaddress.ip_address(bind).version == 6 else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        try:
            s.bind((bind, port))
        except OSError:
            return False
    return True


def pick_port(bind: str, port: int, flag: str) -> int:
    """``port`` if it can be bound on ``bind`` (0: a free one), else a :class:`UsageError`."""
    if not 0 <= port <= 65535:
        raise UsageError(f"{flag} {port}: expected a port in [0, 65535] (0: a free one)")
    if port == 0:
        family = socket.AF_INET6 if ipaddress.ip_address(bind).version == 6 else socket.AF_INET
        with socket.socket(family, socket.SOCK_STREAM) as s:
            s.bind((bind, 0))
            return int(s.getsockname()[1])
    if not _port_free(bind, port):
        raise UsageError(f"{flag} {port}: already in use on {bind} (pass another port, or 0 "
                         "for a free one)")
    return port


def start_group(argv: list[str], **popen: object) -> subprocess.Popen:
    """Start ``argv`` as the leader of a new session, so :func:`stop_group` reaches its
    children too (the ``rerun`` wrapper's viewer binary, a shell's commands)."""
    return subprocess.Popen(argv, start_new_session=True, **popen)  # type: ignore[call-overload]


def stop_group(proc: subprocess.Popen, grace_s: float = 5.0) -> int | None:
    """SIGTERM the process group of ``proc`` (started by :func:`start_group`), SIGKILL it after
    ``grace_s``; return the leader's exit status. Safe to call twice or after it exited."""
    def signal_group(sig: int) -> None:
        try:
            os.killpg(proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass  # the whole group is gone already

    signal_group(signal.SIGTERM)
    try:
        proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        signal_group(signal.SIGKILL)
        proc.wait(timeout=5)
    # The leader may be gone while a child of it lingers: sweep the group once more.
    signal_group(signal.SIGKILL)
    return proc.returncode


@dataclass
class WebViewer:
    """A running ``rerun --serve-web``; stop it with :meth:`stop` (or use it as a context)."""

    proc: subprocess.Popen
    bind: str
    web_port: int
    grpc_port: int
    log_path: Path
    _tmp: tempfile.TemporaryDirectory | None = field(default=None, repr=False)

    @property
    def url(self) -> str:
        """The URL that opens the served data in a browser."""
        return web_url(self.bind, self.web_port, self.grpc_port)

    @property
    def grpc_url(self) -> str:
        """Where SDKs log to: ``rerun+http://HOST:PORT/proxy`` (``--viewer`` of the nodes)."""
        return f"rerun+http://{_url_host(self.bind)}:{self.grpc_port}/proxy"

    def log_tail(self, n: int = 8) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").strip().splitlines()[-n:])
        except OSError:
            return ""

    def stop(self) -> None:
        stop_group(self.proc)
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> WebViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _listening(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host.strip("[]"), port), timeout=0.5):
            return True
    except OSError:
        return False


def serve_web(recording: Path | None = None, *, bind: str = DEFAULT_BIND,
              web_port: int = DEFAULT_WEB_PORT, grpc_port: int = DEFAULT_GRPC_PORT,
              timeout_s: float = 30.0) -> WebViewer:
    """Start Rerun's web viewer serving ``recording`` (or, with ``None``, whatever SDKs log to
    its gRPC port) bound to ``bind``; return once both ports answer.

    Ports are checked first (0 picks a free one); raises :class:`UsageError` for bad input and
    ``RuntimeError`` (with the viewer's last log lines) if it does not come up.
    """
    from net.telemetry import rerun_cli

    check_bind(bind)
    if recording is not None:
        recording = check_recording(recording)
    web_port = pick_port(bind, web_port, "--web-port")
    grpc_port = pick_port(bind, grpc_port, "--grpc-port")
    if web_port == grpc_port:
        raise UsageError(f"--web-port {web_port} and --grpc-port {grpc_port}: expected two "
                         "different ports")
    tmp = tempfile.TemporaryDirectory(prefix="cathlab-viewer-")
    log_path = Path(tmp.name) / "rerun.log"
    argv = [rerun_cli(), "--serve-web", "--bind", bind, "--port", str(grpc_port),
            "--web-viewer-port", str(web_port)]
    if recording is not None:
        argv.append(str(recording))
    with log_path.open("w") as log:
        proc = start_group(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    viewer = WebViewer(proc, bind, web_port, grpc_port, log_path, tmp)
    host = _url_host(bind)
    deadline = time.monotonic() + timeout_s
    while not (_listening(host, web_port) and _listening(host, grpc_port)):
        if proc.poll() is not None or time.monotonic() > deadline:
            tail = viewer.log_tail()
            viewer.stop()
            why = (f"exited with status {proc.returncode}" if proc.returncode is not None
                   else f"did not listen within {timeout_s:g} s")
            raise RuntimeError(f"the Rerun web viewer {why}:\n{tail}")
        time.sleep(0.05)
    return viewer


def serve_until_stopped(viewer: WebViewer, what: str) -> int:
    """Print where ``viewer`` serves ``what`` and block until Ctrl-C / SIGTERM (exit 0: the
    normal way to end a server) or until the viewer itself exits (exit 1)."""
    import sys

    from cathlab.realtime import StopFlag

    stop = StopFlag()
    print(f"serving {what} on {viewer.bind} (web {viewer.web_port}, gRPC {viewer.grpc_port}); "
          f"open:\n  {viewer.url}\nCtrl-C stops", flush=True)
    try:
        while not stop and viewer.proc.poll() is None:
            time.sleep(0.1)
    finally:
        code = viewer.proc.poll()
        viewer.stop()
    if code is not None and not stop:
        print(f"cathlab: error: the Rerun web viewer exited with status {code}", file=sys.stderr)
        return 1
    return 0


__all__ = [
    "DEFAULT_BIND",
    "DEFAULT_GRPC_PORT",
    "DEFAULT_WEB_PORT",
    "WebViewer",
    "check_bind",
    "check_recording",
    "has_display",
    "pick_port",
    "serve_until_stopped",
    "serve_web",
    "start_group",
    "stop_group",
    "web_url",
]
