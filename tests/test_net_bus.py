"""Keys, the LocalBus, and a ZenohBus inside one process."""

from __future__ import annotations

import json
import threading
import time
import uuid

import pytest

from net.bus import Bus, BusClosedError, Inbox, LocalBus
from net.channel import Channel, Impairments
from net.keys import Keys, check_key_expr, key_matches
from net.protocol import Setpoint, decode
from net.zenoh_bus import ZenohBus, ZenohConfig
from procs import free_port

KEYS = Keys("unit")


# --------------------------------------------------------------------------- keys


def test_keys_layout() -> None:
    k = Keys("lab-1_a")
    assert k.setpoint == "cathlab/lab-1_a/master/setpoint"
    assert k.state == "cathlab/lab-1_a/slave/state"
    assert k.gains == "cathlab/lab-1_a/tuner/gains"
    assert k.status("router") == "cathlab/lab-1_a/router/status"
    assert k.liveliness("tuner", "drl.0") == "cathlab/lab-1_a/tuner/alive/drl.0"
    assert k.all == "cathlab/lab-1_a/**"


@pytest.mark.parametrize("domain", ["", "a/b", "a*", "x" * 65, "é", 3])
def test_keys_reject_bad_domains(domain: object) -> None:
    with pytest.raises(ValueError, match=r"Keys.domain = .*: expected 1..64 characters"):
        Keys(domain)  # type: ignore[arg-type]


def test_keys_reject_bad_roles_and_senders() -> None:
    with pytest.raises(ValueError, match="role = 'boss': expected one of 'master'"):
        KEYS.status("boss")
    with pytest.raises(ValueError, match="sender = 'a/b': expected 1..64 characters"):
        KEYS.liveliness("slave", "a/b")


@pytest.mark.parametrize(
    ("pattern", "key", "match"),
    [
        ("a/b/c", "a/b/c", True),
        ("a/b/c", "a/b", False),
        ("a/*/c", "a/x/c", True),
        ("a/*/c", "a/x/y/c", False),
        ("a/**", "a", True),
        ("a/**", "a/x/y", True),
        ("a/**/c", "a/c", True),
        ("a/**/c", "a/x/y/c", True),
        ("a/**/c", "a/x/y/d", False),
        ("**", "anything/at/all", True),
    ],
)
def test_key_matching(pattern: str, key: str, match: bool) -> None:
    assert key_matches(pattern, key) is match


@pytest.mark.parametrize("key", ["", "/a", "a/", "a//b", "a/b*", "a/$*", "a b", "a?x", "a#"])
def test_bad_key_exprs(key: str) -> None:
    with pytest.raises(ValueError, match="key = "):
        check_key_expr(key)


# --------------------------------------------------------------------------- LocalBus


def test_local_bus_delivers_to_matching_inboxes_only() -> None:
    with LocalBus() as bus:
        sp, state = bus.subscribe(KEYS.setpoint), bus.subscribe(KEYS.state)
        everything, second_sp = bus.subscribe(KEYS.all), bus.subscribe(KEYS.setpoint)
        for i in range(3):
            bus.publish(KEYS.setpoint, bytes([i]))
        bus.publish(KEYS.state, b"s")
        assert sp.drain(0.0) == second_sp.drain(0.0) == [b"\x00", b"\x01", b"\x02"]
        assert state.drain(0.0) == [b"s"]
        assert everything.drain(0.0) == [b"\x00", b"\x01", b"\x02", b"s"]
        assert sp.drain(1.0) == []


def test_local_bus_applies_the_channel_on_the_receivers_clock() -> None:
    with LocalBus() as bus:
        slow = bus.subscribe(KEYS.setpoint, Channel(Impairments(delay_s=0.1), seed=0))
        fast = bus.subscribe(KEYS.setpoint)
        bus.publish(KEYS.setpoint, b"a")
        assert fast.drain(5.0) == [b"a"]
        assert slow.drain(5.0) == []  # offered at the first drain: receiver time 5.0
        assert slow.drain(5.0999) == []
        assert slow.drain(5.1) == [b"a"]
        assert slow.channel.stats()["delivered"] == 1


def test_inbox_horizon_releases_on_the_nearest_tick() -> None:
    """A sampled receiver draining at ticks releases what is due within ``horizon`` of ``now``:
    with horizon = half a period, each message goes out on the tick nearest its release time."""
    inbox = Inbox("k", Channel(Impairments(delay_s=0.1), seed=0))
    inbox.push(b"a", arrival=0.0003)  # due 0.1003: nearer the 0.100 tick than the 0.101 one
    inbox.push(b"b", arrival=0.0007)  # due 0.1007: nearer 0.101
    assert inbox.drain(0.099, horizon=0.0005) == []
    assert inbox.drain(0.100, horizon=0.0005) == [b"a"]
    assert inbox.drain(0.101, horizon=0.0005) == [b"b"]
    with pytest.raises(ValueError, match="horizon"):
        inbox.drain(0.2, horizon=-1.0)


@pytest.mark.parametrize("imp", [
    Impairments(),
    Impairments(delay_s=0.1),
    Impairments(delay_s=0.05, jitter_s=0.02, loss=0.1, duplicate=0.1, reorder=0.1),
    Impairments(delay_s=0.02, jitter_s=0.01, jitter_dist="pareto", outages=((0.3, 0.5),)),
    Impairments(delay_s=0.01, loss=0.2, link="tcp"),
    Impairments(ge_p_good_to_bad=0.2, ge_p_bad_to_good=0.3, active=((0.2, 0.6),)),
])
def test_inbox_skipping_idle_drains_changes_nothing(imp: Impairments) -> None:
    """The fast path (a drain with nothing arrived and nothing due skips the channel) releases
    the same messages at the same drains, and leaves the channel in the same state (counters,
    RNG), as the general path: offer what came in and ask the channel, on every drain. A drain
    the public test (``arrived``, ``release_at``) calls idle releases nothing."""
    import random

    inbox, channel = Inbox("k", Channel(imp, seed=3)), Channel(imp, seed=3)
    rnd = random.Random(0)
    for k in range(2500):
        now = k * 1e-3
        pushed = [b"%d" % k] if k < 2000 and rnd.random() < 0.1 else []
        for p in pushed:
            inbox.push(p)
            channel.offer(p, now)
        horizon = 0.5e-3 if k % 2 else 0.0
        idle = not inbox.arrived and inbox.release_at > now + horizon  # a node may skip it
        released = inbox.drain(now, horizon)
        assert released == channel.release(now + horizon), k
        assert inbox.channel.stats() == channel.stats(), k
        assert not (idle and released), k
    assert channel.delivered > 0
    for p in (b"a", b"b", b"c", b"d"):  # the RNGs are in step: the same fate for new messages
        inbox.push(p)
        channel.offer(p, 3.0)
    assert inbox.drain(3.0) == channel.release(3.0)
    assert inbox.drain(13.0) == channel.release(13.0)


def test_local_bus_with_protocol_messages() -> None:
    with LocalBus() as bus:
        inbox = bus.subscribe(KEYS.setpoint)
        for seq in range(5):
            sp = Setpoint(x=seq * 1e-4, theta=0.0, seq=seq, sender="master", t=seq * 0.01)
            bus.publish(KEYS.setpoint, sp.encode())
        got = [decode(p, Setpoint) for p in inbox.drain(0.0)]
        assert [m.seq for m in got] == list(range(5))


def test_inbox_close_and_bus_close() -> None:
    bus = LocalBus()
    inbox = bus.subscribe(KEYS.setpoint)
    assert bus.wait_matching(KEYS.setpoint)
    inbox.close()
    inbox.close()
    assert not bus.wait_matching(KEYS.setpoint)
    bus.publish(KEYS.setpoint, b"x")
    assert inbox.drain(0.0) == []
    bus.close()
    bus.close()
    assert bus.closed
    with pytest.raises(BusClosedError, match="LocalBus is closed"):
        bus.publish(KEYS.setpoint, b"x")
    with pytest.raises(BusClosedError):
        bus.subscribe(KEYS.setpoint)


def test_local_bus_rejects_wildcard_publish() -> None:
    with LocalBus() as bus, pytest.raises(ValueError, match="no wildcards"):
        bus.publish("cathlab/unit/*/setpoint", b"x")


def test_local_bus_liveliness() -> None:
    with LocalBus() as bus:
        watch = bus.watch_liveliness(KEYS.liveliness("slave", "*"))
        token = bus.liveliness_token(KEYS.liveliness("slave", "s1"))
        late = bus.watch_liveliness("cathlab/unit/**")
        assert watch.drain() == [(KEYS.liveliness("slave", "s1"), True)]
        assert late.drain() == [(KEYS.liveliness("slave", "s1"), True)]
        token.undeclare()
        token.undeclare()
        assert watch.drain() == [(KEYS.liveliness("slave", "s1"), False)]
        assert watch.alive == set()


def test_inbox_push_from_threads_while_draining() -> None:
    inbox = Inbox("k")
    n_threads, per_thread = 4, 5000

    def producer(tag: int) -> None:
        for i in range(per_thread):
            inbox.push(bytes([tag]) + i.to_bytes(2, "big"))

    threads = [threading.Thread(target=producer, args=(t,)) for t in range(n_threads)]
    for t in threads:
        t.start()
    got: list[bytes] = []
    while any(t.is_alive() for t in threads):
        got += inbox.drain(0.0)
    for t in threads:
        t.join()
    got += inbox.drain(0.0)
    assert len(got) == len(set(got)) == n_threads * per_thread
    for tag in range(n_threads):  # per-producer order is preserved
        seqs = [int.from_bytes(p[1:], "big") for p in got if p[0] == tag]
        assert seqs == list(range(per_thread))


def test_bus_is_abstract() -> None:
    with pytest.raises(TypeError):
        Bus()  # type: ignore[abstract]


# --------------------------------------------------------------------------- ZenohConfig


def test_zenoh_config_to_zenoh() -> None:
    cfg = ZenohConfig(
        mode="peer",
        listen=["tcp/127.0.0.1:7447"],
        connect=["tcp/127.0.0.1:7448"],
        router="tcp/127.0.0.1:7449",
        lease_s=2.0,
    )
    z = cfg.to_zenoh()
    assert json.loads(z.get_json("mode")) == "peer"
    assert json.loads(z.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(z.get_json("connect/endpoints")) == [
        "tcp/127.0.0.1:7448",
        "tcp/127.0.0.1:7449",
    ]
    assert json.loads(z.get_json("scouting/multicast/enabled")) is False
    assert json.loads(z.get_json("transport/link/tx/lease")) == 2000
    assert json.loads(z.get_json("transport/link/tx/queue/size/data")) == 16
    assert cfg.listen == ("tcp/127.0.0.1:7447",)  # lists are frozen into tuples


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"mode": "broker"}, "ZenohConfig.mode = 'broker': expected one of 'peer'"),
        ({"listen": "tcp/1.2.3.4:5"}, "ZenohConfig.listen = 'tcp/1.2.3.4:5': expected a list"),
        ({"connect": ["127.0.0.1:7447"]}, "ZenohConfig.connect entry '127.0.0.1:7447'"),
        ({"mode": "client"}, "a client needs a router endpoint"),
        ({"mode": "router"}, "a router must listen"),
        ({"congestion_control": "wait"}, "ZenohConfig.congestion_control = 'wait': expected"),
        ({"lease_s": 0.0}, "ZenohConfig.lease_s = 0.0: expected None or [0.1, 3600] s"),
        ({"tx_queue_batches": 17}, "ZenohConfig.tx_queue_batches = 17: expected an integer in [1, 16]"),
        ({"tx_queue_batches": 0}, "ZenohConfig.tx_queue_batches = 0: expected an integer in [1, 16]"),
        ({"tx_queue_batches": True}, "ZenohConfig.tx_queue_batches = True: expected an integer"),
    ],
)
def test_zenoh_config_validation(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError) as err:
        ZenohConfig(**kwargs)  # type: ignore[arg-type]
    assert message in str(err.value)


# --------------------------------------------------------------------------- ZenohBus


def unique_keys() -> Keys:
    return Keys(f"t{uuid.uuid4().hex[:12]}")


def drain_until(inbox: Inbox, n: int, timeout_s: float = 5.0) -> list[bytes]:
    got: list[bytes] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        got += inbox.drain(time.monotonic())
        time.sleep(0.001)
    return got


def test_zenoh_bus_in_one_session() -> None:
    keys = unique_keys()
    with ZenohBus(ZenohConfig(mode="peer")) as bus:
        inbox = bus.subscribe(keys.setpoint)
        delayed = bus.subscribe(keys.all, Channel(Impairments(delay_s=0.05), seed=0))
        assert bus.wait_matching(keys.setpoint, timeout_s=5.0)
        t0 = time.monotonic()
        for i in range(20):
            bus.publish(keys.setpoint, bytes([i]))
        assert drain_until(inbox, 20) == [bytes([i]) for i in range(20)]
        got = drain_until(delayed, 20)
        assert got == [bytes([i]) for i in range(20)]
        # the delay counts from arrival (stamped by the transport), not from the first drain
        assert time.monotonic() - t0 >= 0.05
        inbox.close()
        bus.publish(keys.setpoint, b"after")
        time.sleep(0.05)
        assert inbox.drain(time.monotonic()) == []


def test_zenoh_bus_liveliness_in_one_session() -> None:
    keys = unique_keys()
    with ZenohBus(ZenohConfig(mode="peer")) as bus:
        token = bus.liveliness_token(keys.liveliness("slave", "s1"))
        watch = bus.watch_liveliness(keys.liveliness("slave", "*"))
        deadline = time.monotonic() + 5
        while not watch.alive and time.monotonic() < deadline:
            watch.drain()
            time.sleep(0.005)
        assert watch.alive == {keys.liveliness("slave", "s1")}
        token.undeclare()
        while watch.alive and time.monotonic() < deadline:
            watch.drain()
            time.sleep(0.005)
        assert watch.alive == set()


def test_zenoh_bus_close_is_idempotent_and_final() -> None:
    keys = unique_keys()
    bus = ZenohBus(ZenohConfig(mode="peer"))
    inbox = bus.subscribe(keys.state)
    bus.liveliness_token(keys.liveliness("slave", "x"))
    bus.publish(keys.state, b"x")
    bus.close()
    bus.close()
    inbox.close()  # after the session: a no-op, not an error
    assert bus.closed and bus.session.is_closed()
    with pytest.raises(BusClosedError, match="ZenohBus is closed"):
        bus.publish(keys.state, b"x")
    with pytest.raises(BusClosedError):
        bus.subscribe(keys.state)


def test_zenoh_bus_names_the_endpoint_it_cannot_reach() -> None:
    from net.bus import BusConnectError

    ep = f"tcp/127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    with pytest.raises(BusConnectError, match=rf"cannot reach {ep} within 0.5 s .*cathlab router"):
        ZenohBus(ZenohConfig(mode="client", connect=[ep], connect_timeout_s=0.5))
    assert time.monotonic() - t0 < 5.0


def test_a_process_without_its_router_exits_with_a_clear_error() -> None:
    import subprocess
    import sys

    from procs import ROOT

    ep = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.run([sys.executable, "-m", "cathlab", "master", "--connect", ep,
                           "--connect-timeout", "0.5", "--duration", "1"],
                          capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert proc.returncode == 1, proc.stderr
    assert f"cathlab: error: cannot reach {ep} within 0.5 s" in proc.stderr
    assert "Traceback" not in proc.stderr
