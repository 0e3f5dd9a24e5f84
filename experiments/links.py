"""Real links against the channel model: packet loss in the kernel on a Zenoh TCP link and on a
Zenoh UDP link, measured on the slave, beside the in-process model's message loss.

``python -m experiments.links`` (as root: it makes network namespaces). Each real row runs the
router, the slave and the master on their own hosts (:class:`cathlab.hosts.Hosts`), the master
over TCP, the slave over ``tcp`` or ``udp``, and reports what the slave saw of the master's
100 Hz setpoints: message loss (seq gaps) and one-way latency p50 / p99 / max.

=====================  ============================================================================
``tcp kernel``         the slave's link drops each packet it receives with probability ``loss``
                       (iptables ``statistic`` match); no application model. Long (default
                       180 s): its p99 comes from rare retransmission timeouts (see NETWORK.md).
``udp kernel``         the same on a UDP link.
``udp model``          a clean UDP link, the application model on the slave: ``loss`` as
                       Bernoulli message loss (the model's default, ``link = "udp"``).
``tcp model``          the in-process model alone: :data:`CALIBRATED` ``["tcp"]`` (``link =
                       "tcp"``) on a 100 Hz stream of 10^6 messages through
                       :class:`net.channel.Channel` (its expectation; a real run of the same
                       length as the kernel row spreads as much as that row does).
=====================  ============================================================================

The two UDP rows run at the same time (the same machine load), then the TCP kernel row. The
slave runs with normal scheduling (``--rt-priority 0``): a SCHED_FIFO slave would starve the
router and the master that share its CPUs here. The loss rule goes in only once the slave is
healthy (its liveliness token and a fresh State seen from the master's host), so what gets lost
is the setpoint stream, not Zenoh's declarations.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cathlab.hosts import Hosts, cathlab_argv

#: The channel-model setting that stands for each transport under packet loss (docs/NETWORK.md):
#: over TCP a lost packet is a retransmission delay and head-of-line blocking (the defaults of
#: ``retransmit_s``/``rto_s`` are calibrated here), over UDP a lost message.
CALIBRATED = {"tcp": {"link": "tcp"}, "udp": {"link": "udp"}}
PORT = 7447
PUBLISH_HZ = 100.0


@dataclass(frozen=True)
class Row:
    """One configuration, as the slave saw it (latencies in ms)."""

    link: str               # the slave's link: tcp | udp
    impairment: str         # kernel | model
    loss_setting: float     # packet loss (kernel) or message loss (model), 0..1
    messages: int           # setpoints offered to the slave (seq span)
    message_loss: float     # fraction of them that never arrived
    p50_ms: float
    p99_ms: float
    max_ms: float
    where: str = "real"     # real (processes on namespace hosts) | in-process
    setting: str = ""       # the model setting beyond loss and link, e.g. "rto_s = 0.19"

    def cells(self) -> list[str]:
        what = (f"kernel: {self.loss_setting * 100:g} % of packets" if self.impairment == "kernel"
                else f"model: loss = {self.loss_setting:g}, link = \"{self.link}\""
                + (f", {self.setting}" if self.setting else ""))
        return [self.link.upper(), what, self.where, str(self.messages),
                f"{self.message_loss * 100:.1f} %", f"{self.p50_ms:.2f}", f"{self.p99_ms:.1f}",
                f"{self.max_ms:.1f}"]


HEADER = ["link", "loss", "run", "messages", "message loss", "p50 ms", "p99 ms", "max ms"]


def model_overrides(link: str, loss: float) -> list[str]:
    """The slave's ``--set`` overrides of a model row (the calibrated setting of ``link``)."""
    d = "network.master_to_slave"
    return [f"{d}.loss={float(loss)!r}", *(f"{d}.{k}={json.dumps(v)}" for k, v in CALIBRATED[link].items())]


def _wait_healthy(hosts: Hosts, domain: str, timeout_s: float = 90.0) -> None:
    deadline = time.monotonic() + timeout_s
    argv = [sys.executable, "-m", "cathlab.health", "slave", "--connect",
            hosts.hub_endpoint("master", PORT), "--domain", domain]
    while True:
        r = hosts.ns_run("master", argv, check=False)
        if r.returncode == 0:
            return
        if time.monotonic() > deadline:
            raise RuntimeError(f"the slave did not become healthy in {timeout_s:g} s: {r.stderr.strip()}")
        time.sleep(0.5)


def measure(link: str, impairment: str, loss: float, *, duration_s: float, net: int = 231,
            workdir: Path | None = None) -> Row:
    """One real row (see the module docstring): what the slave measured."""
    if link not in ("tcp", "udp") or impairment not in ("kernel", "model"):
        raise ValueError(f"link = {link!r}, impairment = {impairment!r}: expected tcp|udp and "
                         "kernel|model")
    domain = "l" + uuid.uuid4().hex[:10]
    with tempfile.TemporaryDirectory(prefix="cathlab-links-") as tmp, \
            Hosts(["slave", "master"], net=net) as hosts:
        work = Path(workdir or tmp) / f"{link}-{impairment}"
        work.mkdir(parents=True, exist_ok=True)
        sets = ["--set", f"master.publish_hz={PUBLISH_HZ!r}"]

        def start(host: str, role: str, *args: str) -> subprocess.Popen:
            return hosts.popen(host, cathlab_argv(role, *args), stdout=(work / f"{role}.out").open("w"),
                               stderr=(work / f"{role}.err").open("w"))

        start("router", "router", "--listen", f"tcp/0.0.0.0:{PORT}", "--listen", f"udp/0.0.0.0:{PORT}")
        model = [] if impairment == "kernel" else [a for o in model_overrides(link, loss)
                                                  for a in ("--set", o)]
        slave = start("slave", "slave", "paper", *sets, *model, "--connect",
                      hosts.hub_endpoint("slave", PORT, link), "--domain", domain, "--rt-priority", "0")
        _wait_healthy(hosts, domain)
        if impairment == "kernel" and loss > 0:
            hosts.set_loss("slave", loss, direction="in", proto=link)
        master = start("master", "master", "paper", *sets, "--connect",
                       hosts.hub_endpoint("master", PORT), "--domain", domain,
                       "--duration", repr(duration_s))
        if master.wait(timeout=duration_s + 120) != 0:
            raise RuntimeError(f"master failed: {(work / 'master.err').read_text()[-2000:]}")
        slave.terminate()
        slave.wait(timeout=30)
        s = _summary(work / "slave.out", "slave")
    got = s["setpoints_applied"] + s["stale_drops"]
    sent = round(got / (1.0 - s["setpoint_loss"])) if s["setpoint_loss"] < 1 else got
    return Row(link, impairment, float(loss), int(sent), float(s["setpoint_loss"]),
               float(s["latency_ms_p50"]), float(s["latency_ms_p99"]), float(s["latency_ms_max"]))


def _summary(path: Path, role: str) -> dict:
    for line in reversed(path.read_text().splitlines()):
        try:
            d = json.loads(line)
        except json.JSONDecodeError:
            continue
        if d.get("role") == role and "signal" in d:
            return d
    raise RuntimeError(f"{role} printed no summary ({path})")


def model_row(link: str, loss: float, *, messages: int = 1_000_000, seed: int = 0,
              max_over: int | None = None, **setting: float) -> Row:
    """The in-process model alone on a ``PUBLISH_HZ`` stream: the calibrated setting of
    ``link`` (or ``setting``, e.g. ``rto_s=0.3``) with ``loss``, through
    :class:`net.channel.Channel`, exact release times. ``max`` is taken over the first
    ``max_over`` messages (a run's length; default all)."""
    from net.channel import Channel, Impairments

    ch = Channel(Impairments(loss=float(loss), **{**CALIBRATED[link], **setting}), seed=seed)
    period = 1.0 / PUBLISH_HZ
    lat = np.full(messages, np.nan)
    k = 0
    while k < messages or ch.pending:
        nxt = ch.next_release()
        if k < messages and (nxt is None or k * period <= nxt):
            ch.offer(k.to_bytes(4, "big"), k * period)
            k += 1
            continue
        if nxt == -np.inf:  # a pass-through channel (no loss): due when offered
            nxt = (k - 1) * period
        for payload in ch.release(nxt):
            i = int.from_bytes(payload, "big")
            lat[i] = nxt - i * period
    got = lat[~np.isnan(lat)] * 1e3
    head = lat[: max_over or messages]
    head = head[~np.isnan(head)] * 1e3
    return Row(link, "model", float(loss), messages, 1.0 - got.size / messages,
               float(np.percentile(got, 50)), float(np.percentile(got, 99)),
               float(head.max()) if head.size else 0.0, where="in-process",
               setting=", ".join(f"{k} = {v:g}" for k, v in setting.items()))


def fit_rto(measured: Row, *, messages: int = 200_000) -> float:
    """The ``rto_s`` with which the ``link = "tcp"`` model's p99 matches ``measured`` (a TCP
    kernel row), by bisection on [0.01, 5] s. The retransmission timeout is what varies from
    machine to machine (Linux: at least 200 ms, more when the RTT varies, e.g. under load);
    ``retransmit_s`` stays at its default."""
    lo, hi = 0.01, 5.0
    for _ in range(14):
        mid = (lo + hi) / 2
        if model_row("tcp", measured.loss_setting, messages=messages, rto_s=mid).p99_ms < measured.p99_ms:
            lo = mid
        else:
            hi = mid
    return round((lo + hi) / 2, 3)


def compare(loss: float = 0.05, *, tcp_s: float = 180.0, udp_s: float = 60.0,
            workdir: Path | None = None) -> list[Row]:
    """The rows of the module docstring: the two UDP rows side by side (threads: the same
    machine load for both, as their p99 is the clean link's, a few ms of scheduling), then the
    TCP kernel row, then the in-process TCP model row."""
    rows: dict[str, Row] = {}
    errors: list[BaseException] = []

    def run(name: str, *args, **kw) -> None:
        try:
            rows[name] = measure(*args, **kw)
        except BaseException as exc:  # reported after the others finished
            errors.append(exc)

    jobs = [threading.Thread(target=run, args=("udp kernel", "udp", "kernel", loss),
                             kwargs={"duration_s": udp_s, "net": 232, "workdir": workdir}),
            threading.Thread(target=run, args=("udp model", "udp", "model", loss),
                             kwargs={"duration_s": udp_s, "net": 233, "workdir": workdir})]
    for j in jobs:
        j.start()
    for j in jobs:
        j.join()
    if errors:
        raise errors[0]
    rows["tcp kernel"] = measure("tcp", "kernel", loss, duration_s=tcp_s, net=231, workdir=workdir)
    rows["tcp model"] = model_row("tcp", loss, max_over=rows["tcp kernel"].messages)
    return [rows[k] for k in ("tcp kernel", "tcp model", "udp kernel", "udp model")]


def markdown(rows: list[Row]) -> str:
    """The rows as a markdown table."""
    lines = ["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    lines += ["| " + " | ".join(r.cells()) + " |" for r in rows]
    return "\n".join(lines)


def links(*, loss: float = 0.05, tcp_duration: float = 180.0,
          udp_duration: float = 60.0) -> list[Row]:
    """``cathlab links``: the four rows (TCP and UDP, kernel loss and the model) at ``loss``,
    the TCP kernel run ``tcp_duration`` s and each UDP run ``udp_duration`` s. Raises
    ``ValueError`` naming a bad value and ``RuntimeError`` where network hosts cannot be made."""
    if not (isinstance(loss, float) and 0.0 <= loss < 1.0):
        raise ValueError(f"--loss {loss!r}: expected a probability in [0, 1)")
    for name, v in (("tcp-duration", tcp_duration), ("udp-duration", udp_duration)):
        if not 5.0 <= v <= 3600.0:
            raise ValueError(f"--{name} {v!r}: expected [5, 3600] s")
    from cathlab.hosts import unavailable

    why = unavailable()
    if why:
        raise RuntimeError(why)
    return compare(loss, tcp_s=tcp_duration, udp_s=udp_duration)


if __name__ == "__main__":  # ``python -m experiments.links``: a shim onto the command line
    from cathlab.cli import main as cathlab_main

    sys.exit(cathlab_main(["links", *sys.argv[1:]]))
