"""The receiver-side impairment model: each impairment measured against its definition."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from net.channel import Channel, Impairments

STEP = 1e-4  # release-grid resolution for delay measurements [s]


def measure_delays(imp: Impairments, n: int, seed: int = 0, horizon: float = 1.0) -> np.ndarray:
    """Offer n messages at t=0 and observe each one's release time on a STEP grid."""
    ch = Channel(imp, seed=seed)
    for i in range(n):
        ch.offer(i.to_bytes(4, "big"), 0.0)
    delays = np.full(n, np.nan)
    for k in range(int(horizon / STEP) + 1):
        for payload in ch.release(k * STEP):
            delays[int.from_bytes(payload, "big")] = k * STEP
    assert ch.pending == 0
    return delays


def run_sequence(ch: Channel, n: int, dt: float = 1e-3, tail: float = 1.0) -> list[int]:
    """Offer message i at i*dt, releasing every dt; return payload indices in arrival order."""
    out: list[int] = []
    steps = n + int(tail / dt)
    for k in range(steps):
        now = k * dt
        if k < n:
            ch.offer(k.to_bytes(4, "big"), now)
        out.extend(int.from_bytes(p, "big") for p in ch.release(now))
    return out


def test_constant_delay_is_exact() -> None:
    ch = Channel(Impairments(delay_s=0.1), seed=0)
    for i, t in enumerate([0.0, 0.0123, 0.5, 2.75]):
        ch.offer(bytes([i]), t)
        assert ch.release(t + 0.1 - 1e-9) == []
        assert ch.release(t + 0.1) == [bytes([i])]
    assert ch.stats() == {
        "offered": 4,
        "dropped_loss": 0,
        "dropped_outage": 0,
        "duplicated": 0,
        "delivered": 4,
        "retransmitted": 0,
        "pending": 0,
    }


def test_constant_delay_keeps_order() -> None:
    assert run_sequence(Channel(Impairments(delay_s=0.05), seed=0), 500) == list(range(500))


def test_uniform_jitter_within_bounds_mean_near_delay() -> None:
    delays = measure_delays(Impairments(delay_s=0.1, jitter_s=0.02), 20_000)
    assert delays.min() >= 0.08 - 1e-9 and delays.max() <= 0.12 + STEP + 1e-9
    assert abs(delays.mean() - 0.1 - STEP / 2) < 1e-3
    # uniform: std = jitter / sqrt(3)
    assert abs(delays.std() - 0.02 / math.sqrt(3)) < 1e-3


def test_uniform_jitter_clipped_at_zero() -> None:
    delays = measure_delays(Impairments(delay_s=0.01, jitter_s=0.05), 5000)
    assert delays.min() == 0.0 and np.isfinite(delays).all()


def test_normal_jitter_mean_and_std() -> None:
    delays = measure_delays(Impairments(delay_s=0.2, jitter_s=0.02, jitter_dist="normal"), 20_000)
    assert abs(delays.mean() - 0.2) < 1e-3
    assert abs(delays.std() - 0.02) < 1e-3


def test_pareto_jitter_is_heavy_tailed_above_the_floor() -> None:
    imp = Impairments(delay_s=0.05, jitter_s=0.01, jitter_dist="pareto", pareto_shape=3.0)
    delays = measure_delays(imp, 20_000, horizon=3.0)
    assert delays.min() >= 0.05
    extra = delays - 0.05
    assert abs(extra.mean() - 0.01 / (3.0 - 1.0)) < 1e-3  # Lomax mean = scale / (shape - 1)
    # heavy tail: the 99.9th percentile is far beyond mean + 3 std of a normal with that spread
    assert np.quantile(extra, 0.999) > extra.mean() + 5 * extra.std()


def test_jitter_reorders_messages() -> None:
    order = run_sequence(Channel(Impairments(delay_s=0.05, jitter_s=0.01), seed=3), 1000)
    assert sorted(order) == list(range(1000)) and order != list(range(1000))


def test_bernoulli_loss_rate() -> None:
    ch = Channel(Impairments(loss=0.1), seed=1)
    n = 20_000
    delivered = run_sequence(ch, n, tail=0.0)
    rate = ch.dropped_loss / n
    assert abs(rate - 0.1) < 0.01
    assert len(delivered) == n - ch.dropped_loss == ch.delivered


@pytest.mark.parametrize(
    ("p", "r", "k_bad", "k_good"),
    [(0.01, 0.1, 0.8, 0.01), (0.02, 0.25, 1.0, 0.0), (0.05, 0.05, 0.5, 0.1)],
)
def test_gilbert_elliott_loss_matches_stationary_formula(
    p: float, r: float, k_bad: float, k_good: float
) -> None:
    imp = Impairments(ge_p_good_to_bad=p, ge_p_bad_to_good=r, ge_loss_bad=k_bad, ge_loss_good=k_good)
    expected = (r * k_good + p * k_bad) / (p + r)
    assert imp.ge_stationary_loss == pytest.approx(expected)
    ch = Channel(imp, seed=7)
    n = 100_000
    for i in range(n):
        ch.offer(b"", i * 1e-3)
    assert abs(ch.dropped_loss / n - expected) < 0.1 * expected + 0.005


def test_gilbert_elliott_losses_come_in_bursts() -> None:
    # pure GE (lose all in bad, none in good): mean burst length = 1 / p_bad_to_good
    ch = Channel(Impairments(ge_p_good_to_bad=0.02, ge_p_bad_to_good=0.25), seed=11)
    n = 50_000
    got = set(run_sequence(ch, n, tail=0.0))
    lost = np.array([i not in got for i in range(n)])
    starts = np.flatnonzero(lost[1:] & ~lost[:-1]).size + int(lost[0])
    assert abs(lost.sum() / starts - 1 / 0.25) < 0.4


def test_duplication() -> None:
    ch = Channel(Impairments(duplicate=0.3), seed=2)
    n = 20_000
    out = run_sequence(ch, n, tail=0.0)
    counts = np.bincount(out, minlength=n)
    assert set(np.unique(counts)) == {1, 2}
    assert abs(ch.duplicated / n - 0.3) < 0.015
    assert ch.delivered == len(out) == n + ch.duplicated


def test_outage_windows_drop_at_offer_and_at_arrival() -> None:
    ch = Channel(Impairments(outages=((1.0, 2.0), (3.0, 3.5))), seed=0)
    dt = 0.01
    out = run_sequence(ch, 400, dt=dt, tail=0.0)
    times = np.array(out) * dt
    assert not ((times >= 1.0 - 1e-9) & (times < 2.0 - 1e-9)).any()
    assert not ((times >= 3.0 - 1e-9) & (times < 3.5 - 1e-9)).any()
    assert ch.dropped_outage == 150 and len(out) == 250
    # with a delay, a message in flight when the outage starts is dropped on arrival
    ch = Channel(Impairments(delay_s=0.5, outages=((1.0, 2.0),)), seed=0)
    out = run_sequence(ch, 300, dt=dt)
    sent = np.array(out) * dt
    assert not ((sent >= 0.5 - 1e-9) & (sent < 2.0 - 1e-9)).any()
    assert ch.dropped_outage == 150


def test_reorder_bypasses_the_delay_queue() -> None:
    ch = Channel(Impairments(delay_s=0.1, reorder=0.25), seed=5)
    n = 4000
    out = run_sequence(ch, n)
    assert sorted(out) == list(range(n))
    inversions = sum(1 for a, b in zip(out, out[1:], strict=False) if b < a)
    assert inversions > 0.15 * n
    # the reordered ones arrived with zero delay: exactly those overtook their predecessors
    delays = measure_delays(Impairments(delay_s=0.1, reorder=0.25), 20_000)
    assert set(np.round(delays, 6)) == {0.0, 0.1}
    assert abs((delays == 0.0).mean() - 0.25) < 0.015


def test_reorder_without_delay_has_no_effect() -> None:
    ch = Channel(Impairments(reorder=0.5), seed=0)
    assert run_sequence(ch, 100, tail=0.0) == list(range(100))


RICH = Impairments(
    delay_s=0.05,
    jitter_s=0.02,
    jitter_dist="normal",
    loss=0.05,
    ge_p_good_to_bad=0.01,
    ge_p_bad_to_good=0.2,
    duplicate=0.05,
    reorder=0.05,
    outages=((0.5, 0.6),),
)


def test_same_seed_same_output_different_seed_different_output() -> None:
    a = run_sequence(Channel(RICH, seed=42), 2000)
    b = run_sequence(Channel(RICH, seed=42), 2000)
    c = run_sequence(Channel(RICH, seed=43), 2000)
    assert a == b and a != c


def test_release_order_is_stable_for_equal_times() -> None:
    ch = Channel(Impairments(delay_s=0.1, loss=0.0, duplicate=0.0, jitter_s=0.0), seed=0)
    for i in range(50):
        ch.offer(bytes([i]), 1.0)
    assert ch.release(1.1) == [bytes([i]) for i in range(50)]


@pytest.mark.parametrize("ch", [Channel.passthrough(), Channel(Impairments.none(), seed=9), Channel()])
def test_passthrough_delivers_in_order_at_the_same_now(ch: Channel) -> None:
    assert ch.is_passthrough
    for i in range(100):
        ch.offer(bytes([i]), 3.0)
    assert ch.release(3.0) == [bytes([i]) for i in range(100)]
    assert ch.release(3.0) == []
    assert ch.offered == ch.delivered == 100


def test_zero_impairments_not_passthrough_still_same_now() -> None:
    # outages far away make the channel non-trivial, yet zero delay must mean "same now"
    ch = Channel(Impairments(outages=((100.0, 101.0),)), seed=0)
    assert not ch.is_passthrough
    assert run_sequence(ch, 300, tail=0.0) == list(range(300))


# --------------------------------------------------------------------------- validation

BAD_IMPAIRMENTS = [
    ({"delay_s": -0.1}, "Impairments.delay_s = -0.1: expected a finite float in [0, 10] s"),
    ({"delay_s": 11}, "Impairments.delay_s = 11: expected a finite float in [0, 10] s"),
    ({"jitter_s": math.nan}, "Impairments.jitter_s = nan: expected a finite float in [0, 10] s"),
    ({"jitter_dist": "gauss"}, "Impairments.jitter_dist = 'gauss': expected one of 'uniform'"),
    ({"loss": 1.5}, "Impairments.loss = 1.5: expected a finite float in [0, 1]"),
    ({"loss": True}, "Impairments.loss = True: expected a finite float in [0, 1]"),
    ({"ge_p_good_to_bad": -1}, "Impairments.ge_p_good_to_bad = -1: expected a finite float"),
    ({"ge_p_bad_to_good": 2}, "Impairments.ge_p_bad_to_good = 2: expected"),
    ({"ge_loss_bad": "x"}, "Impairments.ge_loss_bad = 'x': expected a finite float in [0, 1]"),
    ({"ge_loss_good": 1.01}, "Impairments.ge_loss_good = 1.01: expected"),
    ({"duplicate": -0.5}, "Impairments.duplicate = -0.5: expected a finite float in [0, 1]"),
    ({"reorder": math.inf}, "Impairments.reorder = inf: expected a finite float in [0, 1]"),
    ({"pareto_shape": 1.0}, "Impairments.pareto_shape = 1.0: expected a finite float in (1, 100]"),
    ({"outages": ((2.0, 1.0),)}, "Impairments.outages[0] = (2.0, 1.0): expected a sequence of"),
    ({"outages": ((1.0,),)}, "Impairments.outages[0] = (1.0,): expected"),
    ({"outages": "1-2"}, "Impairments.outages = '1-2': expected a sequence of (start_s, end_s)"),
]


@pytest.mark.parametrize(("kwargs", "message"), BAD_IMPAIRMENTS)
def test_impairment_errors_name_field_value_and_range(kwargs: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError) as err:
        Impairments(**kwargs)
    assert message in str(err.value)
    with pytest.raises(ValueError) as err:
        Impairments.from_mapping(kwargs)
    assert message in str(err.value)


def test_from_mapping_rejects_unknown_keys_by_name() -> None:
    with pytest.raises(ValueError, match=r"unknown key\(s\) 'delay', 'lose'; allowed: delay_s"):
        Impairments.from_mapping({"delay": 0.1, "lose": 0.1, "jitter_s": 0.0})


def test_mapping_round_trip() -> None:
    m = RICH.to_mapping()
    assert m["outages"] == [[0.5, 0.6]]
    assert Impairments.from_mapping(m) == RICH
    assert Impairments.from_mapping({}) == Impairments.none()


def test_channel_requires_impairments() -> None:
    with pytest.raises(TypeError, match="Impairments.from_mapping"):
        Channel({"delay_s": 0.1}, seed=0)  # type: ignore[arg-type]


# -- link = "tcp": a lost message is retransmitted, in order ---------------------------------

def _stream(imp: Impairments, n: int, period: float = 0.01, seed: int = 0) -> list[tuple[int, float]]:
    """Offer n messages every ``period`` s; return (seq, latency) in release order."""
    ch = Channel(imp, seed=seed)
    out: list[tuple[int, float]] = []
    horizon = n * period + 60.0
    step = period / 4
    t, k = 0.0, 0
    while t <= horizon and len(out) < n - ch.dropped_loss:
        if k < n and t >= k * period - 1e-12:
            ch.offer(k.to_bytes(4, "big"), k * period)
            k += 1
        for p in ch.release(t):
            seq = int.from_bytes(p, "big")
            out.append((seq, t - seq * period))
        t += step
    return out


def test_tcp_link_loses_nothing_and_keeps_order() -> None:
    out = _stream(Impairments(loss=0.05, link="tcp"), 4000)
    assert [s for s, _ in out] == list(range(4000))


def test_tcp_link_turns_loss_into_retransmission_delay_and_head_of_line_blocking() -> None:
    imp = Impairments(loss=0.05, link="tcp", retransmit_s=0.015, rto_s=0.22)
    ch = Channel(imp, seed=3)
    for k in range(2000):
        ch.offer(k.to_bytes(4, "big"), k * 0.01)
    assert ch.retransmitted > 60 and ch.dropped_loss == 0
    lat = np.array([lat for _, lat in _stream(imp, 2000, seed=3)])  # 2.5 ms resolution
    # Lost messages arrive retransmit_s late (or a timeout later) ...
    assert abs(np.median(lat[lat > 0.01]) - 0.015) <= 0.0025
    # ... and the one right behind a lost one waits for it too (head-of-line blocking: 15 ms
    # after the lost one, 5 ms after its own send), so more messages are late than were lost.
    assert (lat > 0.003).sum() > ch.retransmitted
    assert np.isclose(lat, 0.005, atol=0.0026).sum() > 0.5 * ch.retransmitted
    assert lat.max() >= 0.22  # some retransmission was lost too: a timeout


def test_tcp_link_without_loss_is_the_plain_delay() -> None:
    out = _stream(Impairments(delay_s=0.05, jitter_s=0.02, link="tcp"), 500)
    assert [s for s, _ in out] == list(range(500))  # jitter cannot reorder an in-order link
    lat = np.array([lat for _, lat in out])
    assert lat.min() >= 0.03 - 0.0025 and lat.max() <= 0.07 + 0.0025 + 0.01


def test_udp_link_is_the_default_and_drops() -> None:
    assert Impairments().link == "udp"
    ch = Channel(Impairments(loss=0.05), seed=0)
    for k in range(4000):
        ch.offer(b"x", k * 0.01)
    assert 0.04 < ch.dropped_loss / 4000 < 0.06 and ch.retransmitted == 0


def test_tcp_link_gives_up_after_many_lost_retransmissions() -> None:
    ch = Channel(Impairments(loss=1.0, link="tcp"), seed=0)
    ch.offer(b"x", 0.0)
    assert ch.dropped_loss == 1 and ch.pending == 0


def test_tcp_link_is_seeded() -> None:
    imp = Impairments(loss=0.1, link="tcp")
    assert _stream(imp, 1000, seed=5) == _stream(imp, 1000, seed=5)
    assert _stream(imp, 1000, seed=5) != _stream(imp, 1000, seed=6)


@pytest.mark.parametrize(("kw", "msg"), [
    ({"link": "sctp"}, "Impairments.link = 'sctp': expected one of 'udp', 'tcp'"),
    ({"retransmit_s": -0.1}, r"Impairments.retransmit_s = -0.1: expected a finite float in \[0, 10\] s"),
    ({"rto_s": float("inf")}, r"Impairments.rto_s = inf: expected"),
])
def test_link_settings_are_validated(kw: dict, msg: str) -> None:
    with pytest.raises(ValueError, match=msg):
        Impairments(**kw)


def test_impairments_apply_only_inside_their_active_windows():
    """A fault that starts and ends during a run: loss switched on for [1, 2) s, off again."""
    ch = Channel(Impairments(loss=1.0, active=[[1.0, 2.0]]), seed=0, time_origin=10.0)
    for t in (10.5, 11.0, 11.5, 12.0, 12.5):
        ch.offer(f"{t}".encode(), t)
    assert ch.release(13.0) == [b"10.5", b"12.0", b"12.5"] and ch.dropped_loss == 2
    # a delay that goes away: what is sent after the window overtakes what is still in flight
    # on a datagram link, and waits behind it on a stream (tcp) link
    for link in ("udp", "tcp"):
        ch = Channel(Impairments(delay_s=0.5, active=[[0.0, 1.0]], link=link), seed=0)
        ch.offer(b"b", 0.9)
        ch.offer(b"late", 1.1)
        assert ch.release(1.2) == ([b"late"] if link == "udp" else []), link
        assert ch.release(1.4) == ([b"b"] if link == "udp" else [b"b", b"late"]), link
    with pytest.raises(ValueError, match=r"Impairments.active\[0\] = \(2, 1\)"):
        Impairments(active=[(2, 1)])
