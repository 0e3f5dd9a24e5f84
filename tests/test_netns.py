"""Separate network hosts with real link faults (:mod:`cathlab.hosts`): router, slave, master and
tuner in their own network namespaces, linked by veth pairs, on real addresses; kernel packet
loss (iptables ``statistic``), bandwidth limits (``tbf``), link cuts (``ip link set down``) and,
where the kernel has it, ``netem`` delay. Then what the in-process model cannot know: 5 % packet
loss on a Zenoh TCP link and on a UDP link against the channel model (experiments/links.py),
and a 2 s cut of the slave's link. Skipped (one line) where namespaces cannot be made.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from cathlab.hosts import Hosts, cathlab_argv, iptables_missing, netem_missing, unavailable

WHY = unavailable()
pytestmark = [pytest.mark.slow, pytest.mark.skipif(WHY is not None, reason=WHY or "")]
ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable


def _netns() -> set[str]:
    return set(subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout.split())


def _health(hosts: Hosts, host: str, endpoint: str) -> int:
    return hosts.ns_run(host, [PY, "-m", "cathlab.health", "router", "--connect", endpoint,
                               "--timeout", "1"], check=False).returncode


def test_hosts_talk_over_their_own_links_not_loopback(tmp_path: Path) -> None:
    before = _netns()
    with Hosts(["slave", "master"]) as h:
        assert {h.namespace(x) for x in ("router", "slave", "master")} <= _netns()
        h.popen("router", cathlab_argv("router", "--listen", "tcp/0.0.0.0:7447"),
                stdout=(tmp_path / "r.out").open("w"), stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 30
        while _health(h, "slave", h.hub_endpoint("slave")) != 0:
            assert time.monotonic() < deadline, (tmp_path / "r.out").read_text()
        assert h.address("slave") == "10.231.1.2" and h.hub_endpoint("master") == "tcp/10.231.2.1:7447"
        assert _health(h, "master", h.hub_endpoint("master")) == 0          # its own link
        assert _health(h, "slave", "tcp/127.0.0.1:7447") == 1               # no router on its loopback
        assert _health(h, "master", h.hub_endpoint("slave")) == 1           # no route to another link
        assert h.namespace("slave") not in subprocess.run(["ip", "-o", "link"], capture_output=True,
                                                          text=True).stdout  # nothing in ours
    assert _netns() == before


_SINK = """
import socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_%s); s.bind(("0.0.0.0", 9999))
if "%s" == "STREAM":
    s.listen(1); c, _ = s.accept(); n = 0; t0 = None
    while True:
        b = c.recv(65536)
        if not b: break
        t0 = t0 or time.monotonic(); n += len(b)
    print(n, time.monotonic() - t0)
else:
    s.settimeout(2.0); n = 0
    try:
        while True: s.recv(2048); n += 1
    except socket.timeout: print(n)
"""

_SEND = """
import socket, sys, time
kind, host, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
if kind == "STREAM":
    s = socket.create_connection((host, 9999), timeout=30); s.sendall(b"x" * n); s.close()
else:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for _ in range(n): s.sendto(b"x" * 100, (host, 9999)); time.sleep(0.0002)
"""


def _transfer(h: Hosts, kind: str, n: int) -> list[str]:
    """Send n bytes (STREAM) or n datagrams (DGRAM) from the router's host to the slave's."""
    sink = h.popen("slave", [PY, "-c", _SINK % (kind, kind)], stdout=subprocess.PIPE)
    time.sleep(0.5)
    h.ns_run("router", [PY, "-c", _SEND, kind, h.address("slave"), str(n)])
    out, _ = sink.communicate(timeout=60)
    return out.decode().split()


NO_IPTABLES = iptables_missing()


@pytest.mark.skipif(NO_IPTABLES is not None, reason=NO_IPTABLES or "")
def test_kernel_loss_bandwidth_and_cuts_on_a_link() -> None:
    with Hosts(["slave"]) as h:
        # Loss: iptables' statistic match drops that fraction of what the host receives.
        h.set_loss("slave", 0.2, direction="in", proto="udp")
        assert "--probability 0.2" in h.firewall("slave")
        got = int(_transfer(h, "DGRAM", 3000)[0])
        assert 0.74 * 3000 < got < 0.86 * 3000, got
        h.clear_loss("slave")
        assert "statistic" not in h.firewall("slave")
        # Bandwidth: tbf on both ends; 1 MB through 4 Mbit/s takes about 2 s, unlimited ~ms.
        n, free_s = _transfer(h, "STREAM", 1_000_000)
        h.set_rate("slave", "4mbit")
        assert "tbf" in h.qdiscs("slave") and "rate 4Mbit" in h.qdiscs("slave")
        n, limited_s = _transfer(h, "STREAM", 1_000_000)
        rate = int(n) * 8 / float(limited_s)
        assert 2.0e6 < rate < 4.6e6, rate
        assert float(limited_s) > 10 * float(free_s)
        h.clear_qdisc("slave")
        # A cut: nothing passes until the link is back.
        h.cut("slave")
        assert h.ns_run("router", [PY, "-c", _SEND, "STREAM", h.address("slave"), "1"],
                        check=False).returncode != 0
        h.restore("slave")


def test_kernel_delay_with_netem() -> None:
    why = netem_missing()
    if why:
        pytest.skip(why)
    with Hosts(["slave"]) as h:
        h.set_delay("slave", 25.0)
        code = ("import socket, time; t = time.monotonic(); "
                f"socket.socket().connect_ex(('{h.address('slave', 'hub')}', 9)); "
                "print(time.monotonic() - t)")
        rtt = float(h.ns_run("slave", [PY, "-c", code]).stdout)
        assert rtt > 0.045, rtt  # 25 ms each way


@pytest.mark.skipif(NO_IPTABLES is not None, reason=NO_IPTABLES or "")
def test_packet_loss_on_tcp_and_udp_links_against_the_channel_model(tmp_path: Path) -> None:
    """The table of docs/NETWORK.md: kernel loss of 5 % of packets on the slave's link."""
    from experiments.links import compare as compare_links
    from experiments.links import fit_rto, markdown, model_row

    t0 = time.monotonic()
    tcp, tcp_model, udp, udp_model = compare_links(0.05, tcp_s=90.0, udp_s=60.0, workdir=tmp_path)
    fitted_rto = fit_rto(tcp)
    tcp_fit = model_row("tcp", 0.05, rto_s=fitted_rto, max_over=tcp.messages)
    plain_on_tcp = model_row("udp", 0.05, messages=100_000)
    table = markdown([tcp, tcp_model, tcp_fit, udp, udp_model])
    print(f"\n{table}\nrto_s fitted to this TCP run: {fitted_rto} s; wall {time.monotonic() - t0:.0f} s")
    if os.environ.get("CATHLAB_LINKS_REPORT"):
        Path(os.environ["CATHLAB_LINKS_REPORT"]).write_text(table + f"\n\nrto_s fitted: {fitted_rto}\n")
    # UDP: a lost packet is a lost message; the latency of what arrives is the clean link's.
    assert 0.03 < udp.message_loss < 0.075, udp
    assert abs(udp_model.message_loss - udp.message_loss) <= 0.02, (udp_model, udp)
    # The two UDP runs go side by side, yet each ~1 ms tail is its own processes' scheduling:
    # 12 % apart on an idle machine, 1.28 vs 1.03 ms under CPU steal, and 2.02 vs
    # 0.68 ms in one CI run (a 1.3 ms gap). What the check must catch is a loss that turns into
    # delay, which on any retransmitting path is the RTO's scale (>= 200 ms, the TCP rows below);
    # so the tails agree within 20 % or 10 ms, an order of magnitude under that scale.
    assert abs(udp_model.p99_ms - udp.p99_ms) <= max(0.2 * udp.p99_ms, 10.0), (udp_model, udp)
    assert max(udp_model.p99_ms, udp.p99_ms) < 50.0, (udp_model, udp)
    # TCP: (almost) nothing is lost; the loss became retransmission delay and head-of-line
    # blocking: a tail on the scale of the kernel's retransmission timeout (>= 200 ms), far above
    # the UDP link's. On an idle machine that is two orders of magnitude (215 vs ~1 ms); CI under
    # load saw 206 vs 31 ms (the UDP tail grows with the machine's stalls, the RTO does not
    # shrink), so the check is the RTO's scale and a factor 5.
    assert tcp.message_loss < 0.02, tcp
    assert tcp.p99_ms > max(100.0, 5 * udp.p99_ms), (tcp, udp)
    assert abs(plain_on_tcp.message_loss - tcp.message_loss) > 0.02  # the plain model is wrong for TCP
    # The link = "tcp" model: its default (an idle machine's calibration) is in the right range,
    # and with the retransmission timeout of this machine it reproduces the run.
    assert abs(tcp_model.message_loss - tcp.message_loss) <= 0.02
    # The default is one idle machine's calibration (rto_s 0.22 s), so it is checked to an order
    # of magnitude only: under CI's load the kernel's RTO grew and its p99 reached 621 ms against
    # the default's 215 ms (2.9x). The fit below is the check that the model reproduces the run.
    assert 0.2 * tcp.p99_ms < tcp_model.p99_ms < 5.0 * tcp.p99_ms, (tcp_model, tcp)
    # Linux's RTO is >= 200 ms (more with RTT variance); the fit also absorbs the run's spread
    # (how many timeouts it happened to have: 0.185 s was seen), so only a wide band is checked.
    assert 0.1 <= fitted_rto <= 1.0, fitted_rto
    assert abs(tcp_fit.message_loss - tcp.message_loss) <= 0.02
    assert abs(tcp_fit.p99_ms - tcp.p99_ms) <= 0.2 * tcp.p99_ms, (tcp_fit, tcp)


def _lines(path: Path) -> list[dict]:
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            pass
    return out


def test_a_2_s_cut_of_the_slave_link_holds_the_slave_and_it_recovers(tmp_path: Path) -> None:
    domain = "c" + uuid.uuid4().hex[:10]
    with Hosts(["slave", "master"]) as h:
        def start(host: str, argv: list[str], name: str) -> subprocess.Popen:
            return h.popen(host, argv, stdout=(tmp_path / f"{name}.out").open("w"),
                           stderr=(tmp_path / f"{name}.err").open("w"), cwd=ROOT)

        start("router", cathlab_argv("router", "--listen", "tcp/0.0.0.0:7447"), "router")
        slave = start("slave", cathlab_argv("slave", "paper", "--connect", h.hub_endpoint("slave"),
                                            "--domain", domain, "--rt-priority", "0"), "slave")
        watch = start("master", [PY, str(ROOT / "tests" / "liveliness_watch.py"), h.hub_endpoint("master"),
                                 f"cathlab/{domain}/slave/alive/*", "40"], "watch")
        master = start("master", cathlab_argv("master", "paper", "--connect", h.hub_endpoint("master"),
                                              "--domain", domain, "--duration", "16"), "master")
        deadline = time.monotonic() + 60
        while not any(d.get("alive") for d in _lines(tmp_path / "watch.out")):
            assert time.monotonic() < deadline and slave.poll() is None, (tmp_path / "slave.err").read_text()
            time.sleep(0.1)
        time.sleep(4.0)  # the master is running (it waited for the slave)
        t_cut = time.monotonic()
        h.cut("slave")
        time.sleep(2.0)
        t_back = time.monotonic()
        h.restore("slave")
        assert master.wait(timeout=60) == 0, (tmp_path / "master.err").read_text()
        slave.terminate()
        slave.wait(timeout=20)
        watch.terminate()
    events = [d for d in _lines(tmp_path / "watch.out") if "alive" in d]
    gone = [d["t"] for d in events if not d["alive"] and d["t"] > t_cut]
    back = [d["t"] for d in events if d["alive"] and d["t"] > t_back]
    assert gone and back, events
    detect_s, reconnect_s = gone[0] - t_cut, back[0] - t_back
    s = [d for d in _lines(tmp_path / "slave.out") if d.get("role") == "slave"][-1]
    notes = [(t, e) for t, e in s["events"]]
    print(f"\nlink cut 2 s: Zenoh declared the slave gone {detect_s:.2f} s after the cut, and it was "
          f"back {reconnect_s:.2f} s after the link; slave events: {notes}")
    assert 0.3 < detect_s < 2.5, detect_s          # the 1 s lease, not TCP's minutes
    assert reconnect_s < 8.0, reconnect_s
    held = [t for t, e in notes if "holding" in e]
    assert held and t_cut < held[0] < t_cut + 1.5, notes           # the watchdog held the position
    resumed = [t for t, e in notes if t > held[0] and ("running" in e or "resum" in e)]
    assert resumed and resumed[0] > t_back, notes                   # and tracking came back
    m = [d for d in _lines(tmp_path / "master.out") if d.get("role") == "master"][-1]
    assert m["final_error_mm"]["mean"] < 0.1, m                      # the run ended tracking


def test_demo_on_separate_hosts() -> None:
    before = _netns()
    r = subprocess.run([PY, "-m", "cathlab", "demo", "--hosts", "--duration", "6", "--tuner", "drl"],
                       capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "hosts (network namespaces" in r.stdout and "slave 10.231.1.2" in r.stdout, r.stdout
    assert "final error (mm)" in r.stdout and "tuner                 drl" in r.stdout, r.stdout
    assert _netns() == before
    bad = subprocess.run([PY, "-m", "cathlab", "demo", "--hosts", "--viewer", "rerun+http://127.0.0.1:9876/proxy"],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr
    assert "--viewer" in bad.stderr and "--record" in bad.stderr and not bad.stdout  # nothing started
