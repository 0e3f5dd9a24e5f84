"""The fault cases: what each does to the running system and what it requires of the slave.

Each case is a function of ``run`` (``run(**kw)`` starts a :class:`faults.FaultRun` tracking its
moving target and returns it) that injects its fault and returns the row of
:func:`fault_figures.figures`, with the :class:`fault_figures.Expect` of the case. The suite
(``tests/test_faults.py``, ``tests/test_faults_hosts.py``) runs them on the real slave and
requires every criterion to pass; ``tests/test_broken_slaves.py`` runs some of them on slaves
broken on purpose and requires the criterion meant to catch each breakage to fail.
"""

from __future__ import annotations

import time

from fault_figures import Expect
from faults import FAULT_AT

WATCHDOG = 0.5 + 0.1      # safety.watchdog_s, plus a control period's slack and scheduling
LEASE = 1.0               # the nodes' Zenoh lease (cathlab.options.LEASE_S)
TUNER_TIMEOUT = 3.0       # safety.tuner_timeout_s
GE_30 = {"ge_p_good_to_bad": 0.1, "ge_p_bad_to_good": 0.2333, "ge_loss_bad": 1.0}
LATE = {"delay_s": 0.5, "jitter_s": 0.1}
#: vs ref bound (mm) of cases whose reference follows the real schedule closely (a watchdog
#: hold, a restart aligned on the real start): about ten times what the runs differ by
#: unfaulted, well below what such a fault moves the carriage (0.3-0.8 mm)
NEAR = 0.05


def _scheduled(r, seconds: float) -> None:
    """A channel-model fault given to the slave at its start: on from FAULT_AT for seconds."""
    r.wait_until(FAULT_AT)
    r.begin()
    r.wait_until(FAULT_AT + seconds)
    r.end()


def kill_master(run):
    r = run()
    r.kill("master")
    time.sleep(3.0)  # hold, then a controlled stop
    r.restart("master")  # same source origin: it resumes the trajectory
    return r.finish("kill -9 master", Expect(("event", "watchdog"), WATCHDOG, 4.0, NEAR,
                                             modes=("hold", "stopped")), settle_s=5.5)


def pause_master(run):
    r = run()
    r.pause("master", 1.5)
    return r.finish("SIGSTOP/SIGCONT master 1.5 s",
                    Expect(("event", "watchdog"), WATCHDOG, 3.0, NEAR, modes=("hold",)))


def kill_tuner(run):
    r = run()
    r.kill("tuner")
    time.sleep(3.0)
    r.restart("tuner")
    # the loop never stops for a tuner: the carriage goes on as if nothing happened
    return r.finish("kill -9 tuner", Expect(("event", "tuner lost"), 2 * LEASE + 0.2, 1.0,
                                            0.02, never=("hold", "stopped"),
                                            events=("tuner back",)))


def pause_tuner(run):
    r = run()
    r.pause("tuner", 4.0)
    return r.finish("SIGSTOP/SIGCONT tuner 4 s",
                    Expect(("event", "tuner lost"), TUNER_TIMEOUT + 0.3, 1.0, 0.02,
                           never=("hold", "stopped"), events=("tuner back",)))


def kill_slave(run):
    r = run()
    r.kill("slave")
    time.sleep(2.0)
    r.restart("slave")  # a new plant at rest: hence the excursion; it must be driven again
    return r.finish("kill -9 slave", Expect(("gone", "slave"), 2 * LEASE + 0.2, 4.0,
                                            NEAR), settle_s=5.5)


def pause_slave(run):
    r = run()
    r.pause("slave", 2.0)
    return r.finish("SIGSTOP/SIGCONT slave 2 s", Expect(("gone", "slave"), 2 * LEASE + 0.2, 5.0))


def kill_router(run):
    r = run()
    r.kill("router")
    time.sleep(2.5)
    r.restart("router")  # everyone reconnects to the new router
    return r.finish("kill -9 router", Expect(("event", "watchdog"), WATCHDOG, 10.0,
                                             modes=("hold",)), settle_s=10.0)


def pause_router(run):
    r = run()
    r.pause("router", 2.0)
    return r.finish("SIGSTOP/SIGCONT router 2 s",
                    Expect(("event", "watchdog"), WATCHDOG, 5.0, NEAR, modes=("hold",)),
                    settle_s=6.0)


def model_outage(run):
    r = run(model={"master_to_slave": {"outages": [[FAULT_AT, FAULT_AT + 2.0]]}})
    _scheduled(r, 2.0)
    return r.finish("2 s outage (model)",
                    Expect(("event", "watchdog"), WATCHDOG, 3.0, NEAR, modes=("hold",)))


def bursty_loss(run):
    r = run(model={"master_to_slave": {**GE_30, "active": [[FAULT_AT, FAULT_AT + 6.0]]}})
    _scheduled(r, 6.0)
    return r.finish("30 % loss in bursts for 6 s (model)",
                    Expect(("counter", "sl"), 0.5, 2.0, 0.02, never=("hold",)), settle_s=4.0)


def late_setpoints(run, place: str = "loopback"):
    """500 +- 100 ms on the setpoints for 6 s: late, reordered (10 ms apart, +-100 ms jitter),
    then on time again, overtaking the late ones: the guard must drop every one overtaken."""
    r = run(place=place, model={"master_to_slave": {**LATE, "active": [[FAULT_AT,
                                                                         FAULT_AT + 6.0]]}})
    _scheduled(r, 6.0)
    return r.finish("500 +- 100 ms for 6 s (model)" + ("" if place == "loopback"
                                                        else " on the real link"),
                    Expect(("counter", "sd"), 0.5 + 0.1 + 0.1, 3.0, 0.02, never=("hold",)),
                    settle_s=4.0)


def replay_flood(run):
    r = run()
    r.inject("replay", 3.0)
    return r.finish("the master's setpoints replayed at 10x for 3 s",
                    Expect(("counter", "sd"), 0.2, 1.0, 0.02, never=("hold",)), settle_s=3.0)


def garbage(run):
    r = run()
    r.inject("garbage", 1.5)
    return r.finish("garbage and NaN on every key",
                    Expect(("counter", "rj"), 0.2, 1.0, 0.02, never=("hold",)), settle_s=3.0)


def rogue_gains(run):
    r = run()
    r.inject("rogue-gains", 3.0)
    return r.finish("out-of-bounds gains from 30 new senders",
                    Expect(("counter", "rj"), 0.3, 1.0, 0.02, never=("hold",)), settle_s=3.0)


# -- on network-namespace hosts ---------------------------------------------------------------
def link_cut(run):
    r = run(place="hosts")
    r.cut("slave", 2.0)
    return r.finish("2 s cut of the slave's link", Expect(("event", "watchdog"), WATCHDOG, 4.0,
                                                           modes=("hold",)), settle_s=5.5)


def kernel_loss(run, link: str):
    r = run(place="hosts", link=link)
    r.loss_bursts(0.2)
    # UDP: lost messages, seen in the slave's setpoint loss, or (seen here: the Zenoh UDP
    # session drops at the first burst and comes back seconds after the last) nothing at all,
    # seen by the watchdog; either sign within the first burst. TCP: retransmissions, no loss:
    # late setpoints, a watchdog hold in some runs and not in others, so no sign is required.
    detect = ("any", [("counter", "sl"), ("event", "watchdog")]) if link == "udp" else None
    # a dropped UDP session returns only on the client's next reconnection attempt, which
    # backs off while the loss lasts: seen 1.3-5.6 s after the last burst, and once not within
    # 10 s (the slave stayed stopped, safely). That is Zenoh's, not the slave's: over UDP the
    # recovery is measured and reported, not bounded
    recover = None if link == "udp" else 5.0
    return r.finish(f"kernel loss 20 %, 3 bursts of 2 s, {link.upper()}",
                    Expect(detect, 2.0, recover), settle_s=8.0 if link == "udp" else 7.0)


def bandwidth(run):
    """tbf at 200 kbit/s: above the setpoints' rate (~80 kbit/s), below the State stream's
    (~600 kbit/s at 200 Hz): telemetry must give way, control must not. The first gap comes
    once the 16 kB bucket has drained (~0.3 s at the 400 kbit/s excess) and the 50 ms queue
    has filled: within 1 s (0.38-0.58 s seen)."""
    r = run(place="hosts")
    r.rate("slave", "200kbit", 4.0)
    return r.finish("tbf 200 kbit/s (below telemetry) for 4 s",
                    Expect(("gap", 0.05), 1.0, 3.0, 0.02, never=("hold",)), settle_s=4.0)


def tuner_partition(run):
    r = run(place="hosts")
    r.cut("tuner", 5.0)
    # a partitioned tuner is a silent one, as a paused one: its lease or the tuner timeout
    return r.finish("partition of the tuner for 5 s",
                    Expect(("event", "tuner lost"), TUNER_TIMEOUT + 0.3, 1.0, 0.02,
                           never=("hold", "stopped"), events=("tuner back",)), settle_s=4.0)


def router_restart(run):
    r = run(place="hosts")
    r.kill("router")
    time.sleep(2.5)
    r.restart("router")  # the same host and addresses; every node reconnects
    return r.finish("router restart (hosts keep their addresses)",
                    Expect(("event", "watchdog"), WATCHDOG, 10.0, modes=("hold",)),
                    settle_s=10.0)
