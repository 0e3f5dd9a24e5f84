"""Separate network hosts on one machine: Linux network namespaces linked by veth pairs.

:class:`Hosts` makes one namespace per host, a *hub* (e.g. the Zenoh router's host) and
*spokes* (slave, master, tuner), each spoke linked to the hub by its own veth pair with real
addresses (``10.<net>.<i>.1`` on the hub's end, ``10.<net>.<i>.2`` on the spoke's, a /24 per
link). Processes started with :meth:`Hosts.popen` run inside a host's namespace, so nodes talk
over those addresses, not loopback. Nothing touches the machine's own network: the namespaces,
their links, addresses, firewall rules and qdiscs exist only inside them, and :meth:`close`
kills the processes it started and deletes the namespaces (which removes everything else).

On a link the kernel supplies what it can (measured on this project's machines):

* packet loss: :meth:`Hosts.set_loss`, iptables' ``statistic`` match (``-j DROP``);
* bandwidth: :meth:`Hosts.set_rate`, a ``tbf`` qdisc on both ends;
* link cuts: :meth:`Hosts.cut` / :meth:`Hosts.restore`, ``ip link set ... down/up``;
* delay and jitter: :meth:`Hosts.set_delay` with ``sch_netem`` where the kernel has it
  (:func:`netem_missing` says why not); otherwise they stay in the application channel model.

Needs root (``CAP_SYS_ADMIN`` and ``CAP_NET_ADMIN``) and the ``ip`` command; loss needs
``iptables``. :func:`unavailable` returns why hosts cannot be made here (``None`` if they can).

Example (as root)::

    with Hosts(["slave", "master"]) as hosts:
        hosts.popen("router", ["cathlab", "router", "--listen", "tcp/0.0.0.0:7447"])
        hosts.popen("slave", ["cathlab", "slave", "--connect", hosts.hub_endpoint("slave")])
        hosts.set_loss("slave", 0.05)
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
import uuid
from collections.abc import Sequence

__all__ = ["Hosts", "HostsError", "netem_missing", "unavailable"]


class HostsError(RuntimeError):
    """A namespace, link or fault could not be set up; the message has the command and why."""


def _run(argv: Sequence[str], *, check: bool = True) -> subprocess.CompletedProcess[str]:
    try:
        r = subprocess.run(list(argv), capture_output=True, text=True, timeout=30)
    except FileNotFoundError:
        raise HostsError(f"{argv[0]}: command not found (install iproute2 / iptables)") from None
    if check and r.returncode != 0:
        raise HostsError(f"`{' '.join(argv)}` failed: {(r.stderr or r.stdout).strip()}")
    return r


def unavailable() -> str | None:
    """Why network-namespace hosts cannot be made here, or ``None`` if they can (probed by
    creating and deleting a namespace)."""
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    name = f"clprobe-{uuid.uuid4().hex[:8]}"
    r = _run(["ip", "netns", "add", name], check=False)
    if r.returncode != 0:
        return (f"cannot create a network namespace (`ip netns add`: {r.stderr.strip()}); "
                "needs root or CAP_SYS_ADMIN + CAP_NET_ADMIN")
    _run(["ip", "netns", "delete", name], check=False)
    return None


def iptables_missing() -> str | None:
    """Why kernel packet loss (:meth:`Hosts.set_loss`, iptables' ``statistic`` match) cannot be
    used here (``None`` if it can): the hosts themselves work without it.

    Example:
        >>> iptables_missing() is None or "iptables" in iptables_missing()
        True
    """
    why = unavailable()
    if why is not None:
        return why
    if shutil.which("iptables") is None:
        return "no `iptables` command (kernel packet loss needs it: apt-get install iptables)"
    return None


def netem_missing() -> str | None:
    """Why ``tc ... netem`` cannot be used here (``None`` if it can): probed on a namespace's
    loopback, so the machine's own interfaces are never touched."""
    why = unavailable()
    if why is not None:
        return why
    name = f"clprobe-{uuid.uuid4().hex[:8]}"
    _run(["ip", "netns", "add", name])
    try:
        r = _run(["ip", "netns", "exec", name, "tc", "qdisc", "add", "dev", "lo", "root", "netem",
                  "delay", "1ms"], check=False)
        if r.returncode != 0:
            return f"this kernel has no sch_netem (`tc qdisc add ... netem`: {r.stderr.strip()})"
        return None
    finally:
        _run(["ip", "netns", "delete", name], check=False)


class Hosts:
    """Network namespaces as hosts: a hub and spokes, one veth link per spoke.

    ``spokes`` are the hosts linked to the hub (``hub``, default ``"router"``). ``net`` picks
    the address block ``10.<net>.0.0/16`` (any value works: the addresses exist only inside
    the namespaces). Namespace names start with a unique prefix, so concurrent runs coexist.
    """

    def __init__(self, spokes: Sequence[str], hub: str = "router", *, net: int = 231) -> None:
        if not spokes or len(set(spokes)) != len(spokes) or hub in spokes:
            raise ValueError(f"spokes = {list(spokes)!r}, hub = {hub!r}: expected distinct names, "
                             "the hub not among the spokes")
        if not (0 <= net <= 255) or len(spokes) > 250:
            raise ValueError(f"net = {net!r}: expected 0..255 (and at most 250 spokes)")
        self.hub = hub
        self.spokes = tuple(spokes)
        self.net = net
        self.tag = f"cl{uuid.uuid4().hex[:6]}"
        self.procs: list[subprocess.Popen] = []
        self._made: list[str] = []

    # -- names and addresses -------------------------------------------------------------
    def namespace(self, host: str) -> str:
        """The namespace name of ``host`` (``<tag>-<host>``)."""
        self._check(host)
        return f"{self.tag}-{host}"

    def _index(self, spoke: str) -> int:
        if spoke not in self.spokes:
            raise ValueError(f"{spoke!r}: not a spoke (expected one of {', '.join(self.spokes)})")
        return self.spokes.index(spoke) + 1

    def device(self, spoke: str, end: str) -> str:
        """The veth of ``spoke``'s link on its ``"hub"`` or ``"spoke"`` end (<= 15 chars)."""
        if end not in ("hub", "spoke"):
            raise ValueError(f"end = {end!r}: expected 'hub' or 'spoke'")
        return f"{self.tag}{self._index(spoke)}{'h' if end == 'hub' else 's'}"

    def address(self, spoke: str, end: str = "spoke") -> str:
        """The IPv4 address of ``spoke``'s link end (``"spoke"``: the spoke's own address)."""
        self.device(spoke, end)
        return f"10.{self.net}.{self._index(spoke)}.{1 if end == 'hub' else 2}"

    def hub_endpoint(self, spoke: str, port: int = 7447, proto: str = "tcp") -> str:
        """The Zenoh endpoint a spoke uses to reach the hub over its own link."""
        return f"{proto}/{self.address(spoke, 'hub')}:{port}"

    def _check(self, host: str) -> None:
        if host != self.hub and host not in self.spokes:
            raise ValueError(f"{host!r}: not a host (expected {self.hub} or one of "
                             f"{', '.join(self.spokes)})")

    # -- life cycle ------------------------------------------------------------------------
    def __enter__(self) -> Hosts:
        self.create()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def create(self) -> None:
        """Make the namespaces and links (undone by :meth:`close`, also after a failure)."""
        try:
            for host in (self.hub, *self.spokes):
                ns = f"{self.tag}-{host}"
                _run(["ip", "netns", "add", ns])
                self._made.append(ns)
                self.ns_run(host, ["ip", "link", "set", "lo", "up"])
            for spoke in self.spokes:
                h, s = self.device(spoke, "hub"), self.device(spoke, "spoke")
                # Created inside the hub's namespace: the pair never appears in the machine's own.
                self.ns_run(self.hub, ["ip", "link", "add", h, "type", "veth", "peer", "name", s])
                self.ns_run(self.hub, ["ip", "link", "set", s, "netns", self.namespace(spoke)])
                self.ns_run(self.hub, ["ip", "addr", "add", f"{self.address(spoke, 'hub')}/24",
                                       "dev", h])
                self.ns_run(spoke, ["ip", "addr", "add", f"{self.address(spoke)}/24", "dev", s])
                self.ns_run(self.hub, ["ip", "link", "set", h, "up"])
                self.ns_run(spoke, ["ip", "link", "set", s, "up"])
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Stop every process started here (SIGTERM, SIGKILL after 10 s), delete the namespaces."""
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
        self.procs.clear()
        # Whatever those processes left running in the namespaces (daemons such as a Ray node's):
        # every process in a namespace made here descends from this object's commands.
        for ns in self._made:
            self._end_pids(ns)
        while self._made:
            _run(["ip", "netns", "delete", self._made.pop()], check=False)

    @staticmethod
    def _end_pids(ns: str) -> None:
        def pids() -> list[int]:
            r = _run(["ip", "netns", "pids", ns], check=False)
            return [int(x) for x in r.stdout.split()] if r.returncode == 0 else []

        for sig in (signal.SIGTERM, signal.SIGKILL):
            left = pids()
            for pid in left:
                try:
                    os.kill(pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + 10
            while left and time.monotonic() < deadline:
                time.sleep(0.1)
                left = pids()
            if not left:
                return

    # -- running things in a host ------------------------------------------------------------
    def prefix(self, host: str) -> list[str]:
        """The argv prefix that runs a command inside ``host``'s namespace."""
        return ["ip", "netns", "exec", self.namespace(host)]

    def ns_run(self, host: str, argv: Sequence[str], *, check: bool = True,
               ) -> subprocess.CompletedProcess[str]:
        """Run a command in ``host`` and wait for it."""
        return _run([*self.prefix(host), *argv], check=check)

    def popen(self, host: str, argv: Sequence[str], *, stdout=None, stderr=None,
              cwd: str | os.PathLike[str] | None = None, env: dict[str, str] | None = None,
              ) -> subprocess.Popen:
        """Start a process in ``host``; :meth:`close` stops it if it still runs."""
        p = subprocess.Popen([*self.prefix(host), *argv], stdout=stdout, stderr=stderr,
                             stdin=subprocess.DEVNULL, cwd=cwd, env=env)
        self.procs.append(p)
        return p

    # -- faults on a spoke's link ------------------------------------------------------------
    def set_loss(self, spoke: str, probability: float, *, direction: str = "in",
                 proto: str | None = None) -> None:
        """Drop each packet on ``spoke``'s link with ``probability`` (iptables ``statistic``
        match in the spoke's namespace): ``"in"`` what the spoke receives, ``"out"`` what it
        sends, ``"both"``; ``proto`` (``"tcp"``/``"udp"``) limits it to one protocol."""
        if not (isinstance(probability, (int, float)) and 0.0 <= probability <= 1.0):
            raise ValueError(f"probability = {probability!r}: expected [0, 1]")
        if direction not in ("in", "out", "both"):
            raise ValueError(f"direction = {direction!r}: expected 'in', 'out' or 'both'")
        if proto not in (None, "tcp", "udp"):
            raise ValueError(f"proto = {proto!r}: expected None, 'tcp' or 'udp'")
        self.clear_loss(spoke)
        dev = self.device(spoke, "spoke")
        match = ["-p", proto] if proto else []
        rule = [*match, "-m", "statistic", "--mode", "random", "--probability",
                repr(float(probability)), "-j", "DROP"]
        if direction in ("in", "both"):
            self.ns_run(spoke, ["iptables", "-A", "INPUT", "-i", dev, *rule])
        if direction in ("out", "both"):
            self.ns_run(spoke, ["iptables", "-A", "OUTPUT", "-o", dev, *rule])

    def clear_loss(self, spoke: str) -> None:
        """Remove the loss rules of :meth:`set_loss` from ``spoke``'s namespace."""
        for chain in ("INPUT", "OUTPUT"):
            self.ns_run(spoke, ["iptables", "-F", chain], check=False)

    def set_rate(self, spoke: str, rate: str, *, burst: str = "16kb", latency: str = "50ms") -> None:
        """Limit ``spoke``'s link to ``rate`` (``tc`` syntax, e.g. ``"1mbit"``) each way with a
        ``tbf`` qdisc on both ends (queueing at most ``latency`` before dropping)."""
        for host, end in ((self.hub, "hub"), (spoke, "spoke")):
            self.ns_run(host, ["tc", "qdisc", "replace", "dev", self.device(spoke, end), "root",
                               "tbf", "rate", rate, "burst", burst, "latency", latency])

    def set_delay(self, spoke: str, delay_ms: float, jitter_ms: float = 0.0) -> None:
        """Kernel delay (and jitter) on both ends of ``spoke``'s link with ``netem``; a
        :class:`HostsError` naming the reason where the kernel has no ``sch_netem``."""
        why = netem_missing()
        if why is not None:
            raise HostsError(why)
        for host, end in ((self.hub, "hub"), (spoke, "spoke")):
            extra = [f"{jitter_ms:g}ms"] if jitter_ms else []
            self.ns_run(host, ["tc", "qdisc", "replace", "dev", self.device(spoke, end), "root",
                               "netem", "delay", f"{delay_ms:g}ms", *extra])

    def clear_qdisc(self, spoke: str) -> None:
        """Back to the default qdisc on both ends of ``spoke``'s link."""
        for host, end in ((self.hub, "hub"), (spoke, "spoke")):
            self.ns_run(host, ["tc", "qdisc", "del", "dev", self.device(spoke, end), "root"],
                        check=False)

    def cut(self, spoke: str) -> None:
        """Cut ``spoke``'s link (``ip link set ... down`` on the spoke's end: no carrier)."""
        self.ns_run(spoke, ["ip", "link", "set", self.device(spoke, "spoke"), "down"])

    def restore(self, spoke: str) -> None:
        """Bring ``spoke``'s link back up after :meth:`cut` (addresses and routes return)."""
        self.ns_run(spoke, ["ip", "link", "set", self.device(spoke, "spoke"), "up"])

    def qdiscs(self, host: str) -> str:
        """``tc qdisc show`` inside ``host`` (for diagnostics and tests)."""
        return self.ns_run(host, ["tc", "qdisc", "show"]).stdout

    def firewall(self, host: str) -> str:
        """``iptables -S`` inside ``host`` (for diagnostics and tests)."""
        return self.ns_run(host, ["iptables", "-S"]).stdout

    def __repr__(self) -> str:
        return f"Hosts(tag={self.tag!r}, hub={self.hub!r}, spokes={list(self.spokes)!r})"


def cathlab_argv(*args: str) -> list[str]:
    """``python -m cathlab ARGS`` with this interpreter (what :meth:`Hosts.popen` should run)."""
    import sys

    return [sys.executable, "-m", "cathlab", *args]



class Placement:
    """Where ``cathlab demo --hosts`` runs its processes (see :func:`cathlab.demo.run_demo`):
    the router on the hub host, listening on every link of that host, and each node on its own
    spoke host, connecting over its own link."""

    def __init__(self, hosts: Hosts) -> None:
        self.hosts = hosts

    def prefix(self, role: str) -> list[str]:
        return self.hosts.prefix(role)

    def listen(self, port: int) -> list[str]:
        # Only the router host's own links exist in its namespace: 0.0.0.0 means those.
        return [f"tcp/0.0.0.0:{port}"]

    def connect(self, role: str, port: int) -> str:
        return self.hosts.hub_endpoint(role, port)

    def describe(self) -> str:
        """One line naming each host and its address."""
        h = self.hosts
        parts = [f"{h.hub} " + "/".join(h.address(s, "hub") for s in h.spokes)]
        parts += [f"{s} {h.address(s)}" for s in h.spokes]
        return "hosts (network namespaces, one veth link each to the router's): " + ", ".join(parts)


class demo_hosts:  # noqa: N801 (a context manager used like a function)
    """``with demo_hosts() as placement:`` the hosts of ``cathlab demo --hosts`` (router, slave,
    tuner, master), removed on exit; a :class:`HostsError` saying why where they cannot be made."""

    def __init__(self) -> None:
        why = unavailable()
        if why is not None:
            raise HostsError(f"--hosts: {why}")
        self.hosts = Hosts(["slave", "tuner", "master"])

    def __enter__(self) -> Placement:
        self.hosts.create()
        placement = Placement(self.hosts)
        print(placement.describe(), flush=True)
        return placement

    def __exit__(self, *exc: object) -> None:
        self.hosts.close()


def check_hosts_flags(hosts: bool, viewer: str | None, web: bool) -> None:
    """``--hosts`` with ``--viewer`` or ``--web`` is bad input (UsageError), caught before
    anything starts: the hosts have their own network and cannot reach a viewer here."""
    if hosts and (viewer or web):
        from cathlab.errors import UsageError

        flag = "--web" if web else f"--viewer {viewer}"
        raise UsageError(f"{flag} with --hosts: the hosts have their own network and cannot reach "
                         "a viewer here; use --record FILE.rrd and open it afterwards")


def hosts_context(wanted: bool):
    """``demo_hosts()`` if ``wanted`` else a context giving ``None`` (the demo on loopback)."""
    import contextlib

    return demo_hosts() if wanted else contextlib.nullcontext(None)
