"""Master, slave and tuner as separate OS processes over Zenoh: the distributed must-shows."""

from __future__ import annotations

import json
import signal
import time

import pytest

from cathlab.lockstep import run_lockstep
from cathlab.scenario import load_scenario
from net import Gains, Setpoint, State, decode
from procs import ROOT, Cluster

pytestmark = pytest.mark.slow

PAPER = str(ROOT / "scenarios" / "paper.toml")
CONSTANT = str(ROOT / "scenarios" / "constant.toml")


@pytest.fixture
def cluster(tmp_path):
    c = Cluster(tmp_path)
    yield c
    c.close()


def _collect_states(inbox, seconds: float) -> list[State]:
    out: list[State] = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        out += [decode(p, State) for p in inbox.drain(time.monotonic())]
        time.sleep(0.002)
    return out


def test_setpoints_reach_the_slave_and_state_comes_back(cluster):
    slave = cluster.start("slave", [PAPER])
    with cluster.bus() as bus:
        keys = cluster.keys()
        inbox = bus.subscribe(keys.state)
        assert bus.wait_matching(keys.setpoint, timeout_s=30)
        states = []
        for i in range(150):  # 1.5 s at 100 Hz: the setpoint watchdog stays quiet
            bus.publish(keys.setpoint, Setpoint(x=2e-4, theta=0.0, seq=i + 1, sender="test",
                                                t=time.monotonic()).encode())
            states += _collect_states(inbox, 0.01)
    res = slave.stop()
    assert res == 0
    assert states and states[-1].sp_seq >= 148 and states[-1].mode == "running"
    assert abs(states[-1].ex + states[-1].x - 2e-4) < 1e-12  # the slave tracks 0.2 mm
    assert states[-1].x > 1e-4
    summary = slave.result()
    assert summary["setpoints_applied"] == 150 and summary["signal"] == signal.SIGTERM


def test_gains_change_within_one_control_period_of_delivery(cluster):
    slave = cluster.start("slave", [PAPER, "--set", "network.state_hz=1000"])
    with cluster.bus() as bus:
        keys = cluster.keys()
        inbox = bus.subscribe(keys.state)
        assert bus.wait_matching(keys.gains, timeout_s=30)
        _collect_states(inbox, 0.5)
        t_sent = time.monotonic()
        bus.publish(keys.gains, Gains(axial=[0.7, 0.3, 0.5], source="test", seq=1, sender="t",
                                      t=t_sent).encode())
        states = _collect_states(inbox, 0.5)
    slave.stop()
    new = [s for s in states if s.gains_axial.kp == 0.7]
    old = [s for s in states if s.gains_axial.kp != 0.7]
    assert new, "the gains never arrived"
    first = min(s.t for s in new)
    assert all(s.t < first for s in old)
    # The slave applies a gains message in the very tick that drains it (its delivery), so what
    # is measured here is loopback transport (~0.1-0.5 ms) plus at most one 1 ms tick; the
    # bound leaves room for scheduling delays on a loaded 2-core machine.
    assert first - t_sent < 0.010
    assert slave.result()["gains_applied"] == 1


def test_injected_delay_and_jitter_are_measured(cluster):
    slave = cluster.start("slave", [PAPER, "--delay-ms", "100", "--jitter-ms", "10"])
    master = cluster.start("master", [PAPER, "--duration", "6"])
    assert master.wait(60) == 0
    slave.stop()
    s = slave.result()
    # the median is the injected delay plus the transport's own: sub-ms on an idle machine,
    # 3.7 ms once seen under CPU steal, so the band is asymmetric (never below the injected)
    assert 98.0 <= s["latency_ms_p50"] <= 106.0, s["latency_ms_p50"]
    # Uniform +-10 ms jitter: interquartile range 10 ms, std 10/sqrt(3) = 5.8 ms (plus sub-ms
    # transport and tick release). The IQR is robust to scheduling outliers on a busy machine,
    # so it pins the width; the std is not (9.1 ms in a suite run under emulated CPU steal,
    # 12.7-15.6 ms with a second suite beside it), so it only shows that the jitter is there.
    assert 8.5 <= s["latency_ms_p75"] - s["latency_ms_p25"] <= 11.5
    assert s["latency_ms_std"] >= 4.5
    assert s["latency_ms_p99"] <= 115.0
    assert s["stale_drops"] > 0  # jitter reorders; late ones are dropped, never applied


def test_configured_loss_is_measured(cluster):
    slave = cluster.start("slave", [PAPER, "--loss", "0.05"])
    master = cluster.start("master", [PAPER, "--duration", "8", "--set", "master.publish_hz=500"])
    assert master.wait(60) == 0
    slave.stop()
    s = slave.result()
    assert master.result()["setpoints_sent"] > 3000
    assert 0.03 <= s["setpoint_loss"] <= 0.07


def test_reordered_setpoints_are_never_applied_out_of_order(cluster):
    slave = cluster.start("slave", [PAPER, "--set", "network.state_hz=1000",
                                    "--set", "network.master_to_slave.delay_s=0.02",
                                    "--set", "network.master_to_slave.jitter_s=0.02",
                                    "--set", "network.master_to_slave.reorder=0.3"])
    with cluster.bus() as bus:
        keys = cluster.keys()
        inbox = bus.subscribe(keys.state)
        assert bus.wait_matching(keys.setpoint, timeout_s=30)
        for i in range(300):
            bus.publish(keys.setpoint, Setpoint(x=1e-6 * i, theta=0.0, seq=i + 1, sender="m",
                                                t=time.monotonic()).encode())
            time.sleep(0.002)
        states = _collect_states(inbox, 1.0)
    slave.stop()
    seqs = [s.sp_seq for s in sorted(states, key=lambda s: s.seq)]
    assert all(b >= a for a, b in zip(seqs, seqs[1:], strict=False))
    # the applied setpoint always matches the applied seq (while tracking, not holding)
    for st in states:
        if st.sp_seq > 0 and st.mode == "running":
            assert abs((st.ex + st.x) - 1e-6 * (st.sp_seq - 1)) < 1e-12
    assert slave.result()["stale_drops"] > 10


def test_lockstep_and_processes_agree(cluster):
    """Constant 1 mm, fixed gains, 100 ms delay on master->slave, the default state rate (both
    runners measure with the same probe): final errors within 10 %."""
    slave = cluster.start("slave", [CONSTANT, "--delay-ms", "100"])
    tuner = cluster.start("tuner", [CONSTANT])
    master = cluster.start("master", [CONSTANT])
    assert master.wait(90) == 0
    real = master.result()
    slave.stop()
    tuner.stop()
    assert "final_error_mm" in real, real  # the master's probe received no State
    sc = load_scenario(CONSTANT, overrides=["network.master_to_slave.delay_s=0.1"])
    assert sc.network.state_hz == 100.0
    lock = run_lockstep(sc).summary()
    a, b = real["final_error_mm"]["mean"], lock["final_error_mm"]["mean"]
    print(f"final error: processes {a:.5f} mm, lockstep {b:.5f} mm ({(a - b) / b * 100:+.1f} %); "
          f"RMS {real['rms_error_mm']:.5f} vs {lock['rms_error_mm']:.5f} mm")
    assert abs(a - b) <= 0.10 * b, (a, b)
    assert abs(real["rms_error_mm"] - lock["rms_error_mm"]) <= 0.10 * lock["rms_error_mm"]


def test_malformed_payloads_are_rejected_and_the_loop_keeps_its_rate(cluster):
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    slave = cluster.start("slave", [PAPER])
    sent = {"n": 0}
    with cluster.bus() as bus:
        keys = cluster.keys()
        assert bus.wait_matching(keys.setpoint, timeout_s=30)
        assert bus.wait_matching(keys.gains, timeout_s=30)
        good = Setpoint(x=1e-4, theta=0.0, seq=1, sender="m", t=0.0).encode()
        valid_map = json.loads(json.dumps({"v": 1, "type": "setpoint", "seq": 2, "sender": "m",
                                           "t": 0.0, "x": 0.0, "theta": 0.0}))
        import msgpack

        fixed = [b"", b"\x00", b"\xc1", msgpack.packb([1, 2]), msgpack.packb({"v": 99}),
                 msgpack.packb({**valid_map, "x": float("nan")}),
                 msgpack.packb({**valid_map, "x": float("inf")}),
                 msgpack.packb({**valid_map, "x": 1e300}),
                 msgpack.packb({**valid_map, "x": "1"}),
                 msgpack.packb({**valid_map, "v": 2}), b"x" * 70000]

        @settings(max_examples=1000, deadline=None, database=None,
                  suppress_health_check=list(HealthCheck))
        @given(st.one_of(st.binary(max_size=200),
                         st.builds(lambda d: msgpack.packb(d),
                                   st.dictionaries(st.text(max_size=8),
                                                   st.one_of(st.none(), st.integers(-2**63, 2**63),
                                                             st.floats(), st.text(max_size=20)),
                                                   max_size=10))))
        def fuzz(payload):
            for key in (keys.setpoint, keys.gains):
                bus.publish(key, payload)
                sent["n"] += 1
            time.sleep(0.0002)

        for p in fixed:
            for key in (keys.setpoint, keys.gains):
                bus.publish(key, p)
                sent["n"] += 1
        fuzz()
        bus.publish(keys.setpoint, good)
        time.sleep(1.0)
    slave.stop()
    s = slave.result()
    assert s["rejects"] >= 0.95 * sent["n"]  # everything malformed is rejected and counted
    assert s["setpoints_applied"] == 1       # and the one good setpoint still goes through
    # The loop kept its 1 kHz rate under the garbage. (Its deadline jitter depends on what else
    # the 2 cores run - here the fuzzing publisher and the router - so it is measured by
    # bench/link.py on a quiet machine, not asserted here.)
    assert s["rate_hz"] >= 990, s


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_every_process_exits_cleanly_on_signal(cluster, sig):
    procs = [cluster.start("slave", [PAPER]), cluster.start("tuner", [PAPER]),
             cluster.start("master", [PAPER])]
    # each declares its liveliness token after its signal handler (a signal before that is an
    # interrupted start: one line and exit 128 + signal, by design); a fixed 4 s sleep was not
    # enough for three starts under heavy CPU steal
    with cluster.bus() as bus:
        watch = bus.watch_liveliness(cluster.keys().liveliness("*", "*"))
        deadline = time.monotonic() + 60
        while {k.split("/")[2] for k in watch.alive} < {"slave", "tuner", "master"}:
            assert time.monotonic() < deadline, watch.alive
            watch.drain()
            time.sleep(0.05)
    time.sleep(1)
    for p in procs:
        assert p.stop(sig) == 0
        assert p.result()["signal"] == sig
    assert cluster.router.stop(sig) == 0


def test_protocol_doc_client_works(cluster):
    """The minimal client of docs/PROTOCOL.md, run as written against a real slave."""
    import subprocess
    import sys

    doc = (ROOT / "docs" / "PROTOCOL.md").read_text()
    code = doc.split("## A minimal client without cathlab")[1].split("```python")[1].split("```")[0]
    code = code.replace("tcp/127.0.0.1:7447", cluster.endpoint).replace(
        "cathlab/cathlab/", f"cathlab/{cluster.domain}/")
    slave = cluster.start("slave", [PAPER])
    with cluster.bus() as bus:
        assert bus.wait_matching(cluster.keys().setpoint, timeout_s=30)  # slave is up
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    x = float(out.stdout.split("x = ")[1].split(" mm")[0])
    assert 0.1 < x < 0.35  # the slave moved toward 0.2 mm
    slave.stop()
    # every setpoint applied but the few the client's publisher may drop under load: the doc's
    # client keeps Zenoh's default congestion control, drop (298 and 299 of 300 seen on a
    # loaded 2-core machine, 300 otherwise)
    assert 297 <= slave.result()["setpoints_applied"] <= 300


def test_the_pid_beside_the_master_runs_as_processes_and_agrees_with_lockstep(cluster):
    """network.topology = "master": the slave process is the device, the master process runs
    the PID at 1 kHz with 20 ms each way inside the loop; the run measures as lockstep does."""
    sets = ["--set", "network.topology=master", "--set", "network.slave_to_master.delay_s=0.02",
            "--set", "controller.axial.kp=0.5", "--set", "controller.axial.ki=0.1",
            "--set", "controller.axial.kd=0.5"]
    slave = cluster.start("slave", [CONSTANT, "--delay-ms", "20", *sets])
    tuner = cluster.start("tuner", [CONSTANT, *sets])
    master = cluster.start("master", [CONSTANT, *sets])
    assert master.wait(90) == 0
    real = master.result()
    device = slave.stop() == 0 and slave.result()
    tuner.stop()
    print({k: device[k] for k in ("commands", "measurements", "stale_commands", "watchdog_stops",
                                  "rejects")}, {k: real[k] for k in ("ticks", "rate_hz")})
    assert device["topology"] == "master"
    assert device["commands"] >= 0.9 * real["ticks"]  # a command for (almost) every PID tick
    assert device["rejects"] == 0
    sc = load_scenario(CONSTANT, overrides=[*(a for a in sets if a != "--set"),
                                            "network.master_to_slave.delay_s=0.02"])
    lock = run_lockstep(sc).summary()
    assert "final_error_mm" in real, real.get("metrics_error")
    a, b = real["final_error_mm"]["mean"], lock["final_error_mm"]["mean"]
    print(f"PID beside the master: processes {a:.5f} mm, lockstep {b:.5f} mm")
    assert real["states_measured"] > 0.9 * 100 * sc.duration()
    assert abs(a - b) <= 0.15 * b + 0.002, (a, b)
