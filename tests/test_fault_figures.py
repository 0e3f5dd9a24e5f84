"""The fault suite's figures on made-up observations and its lockstep reference (fast: no
processes). The slow suites depend on these definitions; here they are pinned where a wrong
one would pass unnoticed: recovery counted from the fault's end, a stale seq caught per
sender, detection only from a real sign, a reference that follows its schedule."""

from __future__ import annotations

import math

import numpy as np
from fault_figures import BAND_MM, CRITERIA, Expect, _detect, _down_until_back, _recover, _stale, failed
from reference import Schedule, reference


def test_recovery_counts_from_the_faults_end_not_its_start():
    tau = np.arange(0.0, 20.0, 0.01)
    dist = np.where((tau >= 10.0) & (tau < 13.5), 0.3, 0.001)  # out of band 10-13.5 s
    assert abs(_recover(tau, dist, te=12.0) - 1.5) < 0.02    # fault ended at 12 s
    assert _recover(np.arange(0.0, 20.0, 0.01), np.full(2000, 0.001), te=12.0) == 0.0


def test_no_recovery_is_nan_and_fails_its_criterion():
    tau = np.arange(0.0, 20.0, 0.01)
    dist = np.where(tau >= 10.0, 2 * BAND_MM, 0.0)
    assert math.isnan(_recover(tau, dist, te=12.0))
    row = {"recover (s)": math.nan}
    assert not passes(row, "recovered in time")


def test_missing_reference_counts_as_out_of_band():
    tau = np.arange(0.0, 20.0, 0.01)
    dist = np.where(tau > 19.8, np.nan, 0.0)
    assert math.isnan(_recover(tau, dist, te=12.0))


def state(t: float, q: int, sender: str = "master", slave: str = "slave") -> dict:
    return {"t": t, "q": q, "ss": sender, "id": slave}


def test_a_seq_going_back_is_stale_per_sender_but_a_restart_after_silence_is_not():
    assert _stale([state(0.0, 5), state(0.01, 6), state(0.02, 4)]) == 1
    # another sender's lower seq is its own sequence
    assert _stale([state(0.0, 5), state(0.01, 3, "tuner"), state(0.02, 6)]) == 0
    # a sender silent for long enough may restart its sequence
    assert _stale([state(0.0, 500), state(30.0, 1)]) == 0


def test_detection_comes_from_a_real_sign_or_is_nan():
    obs = {"s": [{"r": 9.0, "rj": 0}, {"r": 10.2, "rj": 0}, {"r": 10.3, "rj": 2}], "l": []}
    assert abs(_detect("counter", "rj", obs, [], 10.0) - 0.3) < 1e-9
    obs_quiet = {"s": [{"r": 9.0, "rj": 0}, {"r": 10.2, "rj": 0}], "l": []}
    assert math.isnan(_detect("counter", "rj", obs_quiet, [], 10.0))
    assert math.isnan(_detect("event", "watchdog", obs_quiet, [(9.0, "watchdog")], 10.0))
    assert not passes({"detect (s)": math.nan}, "detected in time",
                           Expect(("event", "watchdog"), 1.0))


def test_a_restarted_node_is_back_when_it_really_was():
    down = {"slave": [(10.0, 12.0)], "master": [(3.0, 5.0)]}
    began = {"slave-a": 100.0, "slave-b": 113.5}               # monotonic; origin 100
    obs = {"p": [{"id": "m", "r": 104.0}, {"id": "m", "r": 106.25}]}
    assert _down_until_back(down, began, obs, {"m"}, 100.0) == {
        "slave": [(10.0, 13.5)], "master": [(3.0, 6.25)]}
    # not back yet (nothing seen after the command): the commanded end stands
    assert _down_until_back(down, {"slave-a": 100.0}, {"p": []}, {"m"}, 100.0) == down


def test_the_reference_follows_its_schedule():
    from fault_figures import _scenario

    sc = _scenario()
    start = {"master_to_slave": [(0.0, 1.0)]}
    clean = reference(sc, Schedule(outages=start), 10.0)
    cut = reference(sc, Schedule(outages={"master_to_slave": [(0.0, 1.0), (5.0, 7.0)]}), 10.0)
    k = int(5.0 / clean.dt)
    assert np.array_equal(clean.x[:k], cut.x[:k])              # the same run before the fault
    assert np.nanmax(np.abs(clean.x[k:] - cut.x[k:])) > 0.1e-3   # the held target shows
    assert np.array_equal(clean.x, reference(sc, Schedule(outages=start), 10.0).x,
                          equal_nan=True)  # seeded


def passes(row: dict, name: str, expect: Expect | None = None) -> bool:
    """Whether the criterion ``name`` passes on a row that only has the figures it reads."""
    return CRITERIA[name](row, expect or Expect())


def test_failed_names_every_criterion_a_bad_row_fails():
    row = {"slave alive": False, "nonfinite system": 1, "nonfinite actuator": 0,
           "outside limits": 3, "stale applied": 2, "gains out of bounds": 1,
           "detect (s)": 2.0, "recover (s)": math.nan, "vs ref (mm)": 1.0,
           "slave did": "running", "all events": []}
    ex = Expect(("event", "watchdog"), 0.6, 5.0, 0.05, modes=("hold",))
    assert failed(row, ex) == ["slave alive", "no non-finite value", "within limits",
                               "no stale setpoint applied", "gains within bounds",
                               "detected in time", "recovered in time",
                               "close to the reference", "safety reaction"]


def test_any_sign_is_the_first_that_came():
    obs = {"s": [{"r": 9.0, "sl": 0.0}, {"r": 12.0, "sl": 0.3}], "l": []}
    events = [(10.6, "running -> hold: watchdog: no setpoint for 0.5 s, holding")]
    sign = ("any", [("counter", "sl"), ("event", "watchdog")])
    assert abs(_detect(*sign, obs, events, 10.0) - 0.6) < 1e-9
    assert abs(_detect(*sign, obs, [], 10.0) - 2.0) < 1e-9
    assert math.isnan(_detect(*sign, {"s": obs["s"][:1], "l": []}, [], 10.0))


def test_a_setpoint_blackout_is_where_the_applied_seq_stood_still():
    from fault_figures import _blackouts

    tau = np.concatenate([np.arange(9.0, 10.0, 0.005), np.arange(12.0, 13.0, 0.005)])
    q = np.concatenate([np.arange(200) // 2, 500 + np.arange(200) // 2])  # 100 Hz setpoints
    states = [{"id": "s", "q": int(k)} for k in q]
    (a, b), = _blackouts(states, tau, 9.5)
    assert abs(a - 9.99) < 1e-6 and b == 12.0  # from where the seq last advanced
    assert _blackouts(states[:200], tau[:200], 9.5) == []           # no gap: no blackout
    assert _blackouts(states, tau, 12.5) == []                      # before the fault: not its


def test_an_unbounded_recovery_is_reported_but_not_required():
    row = {"recover (s)": math.nan}
    assert passes(row, "recovered in time", Expect(recover_within_s=None))
    assert not passes(row, "recovered in time", Expect(recover_within_s=8.0))


def test_a_paused_master_or_router_is_back_when_the_slave_applied_a_setpoint_again():
    from fault_figures import _ended_when_applied

    windows = {"master_to_slave": [(0.0, 2.0), (16.0, 18.0)], "tuner_to_slave": [(16.0, 18.0)]}
    gaps = [(15.99, 18.7)]  # the slave applied no new setpoint until 18.7 s
    assert _ended_when_applied(windows, "master_to_slave", gaps) == {
        "master_to_slave": [(0.0, 2.0), (16.0, 18.7)], "tuner_to_slave": [(16.0, 18.0)]}
    # setpoints flowed again at the commanded end: nothing moves; no such window: unchanged
    assert _ended_when_applied(windows, "master_to_slave", [(15.99, 18.0)]) == windows
    assert _ended_when_applied(windows, "master", gaps) is windows


def test_the_loop_lag_is_how_far_the_slave_fell_behind_its_plant_clock():
    from fault_figures import _lag, _scenario, _target_speed_mm_s

    st = np.arange(0.0, 2.0, 0.005)                      # a State every 5 ms of plant time
    stall = np.where((st >= 1.0) & (st < 1.1), 1.1 - st, 0.0)  # 100 ms off the CPU at 1 s
    t = 50.0 + st + stall                                # send times: monotonic, origin 50
    states = [{"t": float(a), "st": float(b)} for a, b in zip(t, st, strict=True)]
    lag = _lag(states, st, 50.0)
    assert abs(lag.max() - 0.1) < 1e-9 and lag[st < 1.0].max() < 1e-9
    # measured outside the fault: a loop that blocked during it earns no allowance
    from fault_figures import _loop_lag

    assert abs(_loop_lag(lag, st, 0.0, []) - 0.1) < 1e-9
    assert _loop_lag(lag, st, 0.0, [(0.9, 1.5)]) < 1e-9
    assert _loop_lag(lag, st, 1.5, []) < 1e-9  # nor does one before `since` (the first setpoint)
    # the suite's target, 0.5 +- 0.3 mm at 0.2 Hz: 2 pi 0.2 0.3 = 0.377 mm/s at the most
    assert abs(_target_speed_mm_s(_scenario(), 10.0) - 2 * math.pi * 0.2 * 0.3) < 1e-3


def test_the_lag_allowance_and_the_start_up_widen_their_bounds_and_no_more():
    ex = Expect(recover_within_s=4.0, excursion_mm=0.05)
    row = {"vs ref (mm)": 0.08, "lag allowance (mm)": 0.04, "recover (s)": 6.0,
           "start-up (s)": 2.5}
    assert passes(row, "close to the reference", ex) and passes(row, "recovered in time", ex)
    assert not passes({**row, "lag allowance (mm)": 0.02}, "close to the reference", ex)
    assert not passes({**row, "start-up (s)": 1.5}, "recovered in time", ex)
    # an excursion a fault causes (0.3-0.8 mm) is far outside what a 10 ms stall excuses
    assert not passes({"vs ref (mm)": 0.3, "lag allowance (mm)": 0.0038},
                      "close to the reference", ex)
