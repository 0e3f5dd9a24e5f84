"""The realtime runner and its pacing: node processes on the monotonic clock.

:func:`run_nodes` is the one loop every node process (``cathlab slave | master | tuner``) runs:
it steps :class:`net.node.Node` objects on absolute deadlines until a signal or the duration.

``Pacer`` never sleeps "one period" in a loop (drift accumulates): tick k is due at
``t0 + k * period`` and the pacer sleeps until then. It records how late each wake-up was and
counts deadline misses: a tick that finishes after the next period has begun. Consecutive
misses form a *burst* (a stall: the loop was off the CPU, or one tick took long); the pacer
counts the bursts and keeps the longest, since one 50 ms stall and fifty scattered late ticks
are the same miss rate but not the same fault.

``configure_realtime`` puts the calling thread under ``SCHED_FIFO`` when the process may (as
ros2_control's control node does), falling back to normal scheduling with a warning.

``StopFlag`` turns SIGINT and SIGTERM into a flag the loop polls, so every process ends its
loop, closes its Zenoh session and flushes its outputs on either signal (Python as PID 1 ignores
SIGTERM unless a handler is installed).

Example:
    >>> p = Pacer(period=0.001)
    >>> for _ in range(5):
    ...     now = p.wait()
    ...     p.done()
    >>> p.ticks
    5
"""

from __future__ import annotations

import ctypes
import logging
import math
import os
import signal
import time
from collections.abc import Callable, Sequence

import numpy as np

from net.node import Node

log = logging.getLogger("cathlab.realtime")

#: The slave's default SCHED_FIFO priority (ros2_control's control node uses 50 too): mid-range,
#: leaving room above for anything that must preempt the control loop.
DEFAULT_RT_PRIORITY = 50
_PR_SET_TIMERSLACK = 29


def check_rt_priority(priority: object) -> int:
    """``priority`` if it is a SCHED_FIFO priority (1-99) or 0 (normal scheduling), else a
    ``ValueError`` naming it and the range."""
    if isinstance(priority, bool) or not isinstance(priority, int) or not 0 <= priority <= 99:
        raise ValueError(f"priority = {priority!r}: expected an integer in [0, 99] "
                         "(0: normal scheduling)")
    return priority


def configure_realtime(priority: int = DEFAULT_RT_PRIORITY) -> str:
    """Ask the kernel to run the *calling thread* under ``SCHED_FIFO`` at ``priority`` (1-99;
    0 = do not ask) and return what it got, for the process's summary.

    Threads started later by this thread inherit the policy; child processes do not
    (``SCHED_RESET_ON_FORK``). Call it in the loop's thread after the transport and telemetry
    threads exist, so only the control loop is promoted. Without the privilege (not root, no
    ``CAP_SYS_NICE``, ``ulimit -r`` below ``priority``) the thread keeps normal scheduling with
    its timer slack cut to 1 ns (a normal thread's sleeps otherwise end up to 50 us late) and a
    warning says so: a slower loop, never a failure.

    Example:
        >>> configure_realtime(0)
        'SCHED_OTHER (not requested)'
    """
    check_rt_priority(priority)
    if priority == 0:
        return "SCHED_OTHER (not requested)"
    if not hasattr(os, "sched_setscheduler"):
        return "SCHED_OTHER (SCHED_FIFO not available on this platform)"
    policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
    try:
        os.sched_setscheduler(0, policy, os.sched_param(priority))
    except OSError as exc:
        why = f"SCHED_FIFO {priority} refused: {exc.strerror or exc}"
        try:
            ctypes.CDLL(None).prctl(_PR_SET_TIMERSLACK, 1, 0, 0, 0)
        except (OSError, AttributeError):
            pass
        log.warning("real-time scheduling: %s; running with normal scheduling (grant "
                    "CAP_SYS_NICE or `ulimit -r %d`, or pass --rt-priority 0 to silence)",
                    why, priority)
        return f"SCHED_OTHER ({why})"
    return f"SCHED_FIFO {priority}"


class StopFlag:
    """Set by SIGINT / SIGTERM (installed on construction, in the main thread)."""

    def __init__(self, install: bool = True) -> None:
        self.stopped = False
        self.signal: int | None = None
        if install:
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, self._handle)

    def _handle(self, signum: int, _frame) -> None:
        self.stopped = True
        self.signal = signum

    def __bool__(self) -> bool:
        return self.stopped


class LatenessHistogram:
    """Wake-up lateness in bounded memory: 1 us bins below 10 ms, 100 us bins up to 1 s (the
    last bin takes everything later), and the exact maximum. A process that runs for hours at
    1 kHz keeps ~160 kB here, where a list of every sample grew ~115 MB an hour.

    :meth:`percentile` is ``numpy.percentile``'s default (linear between order statistics) on
    the bins' centres: within half a bin of it (0.5 us below 10 ms), never above the maximum.

    Example:
        >>> h = LatenessHistogram()
        >>> for us in (10, 20, 30, 40, 5000): h.add(us * 1e-6)
        >>> round(h.percentile(50), 1), h.max_us, h.n
        (30.5, 5000.0, 5)
    """

    FINE_US, COARSE_US, TOP_US = 10_000, 100, 1_000_000

    def __init__(self) -> None:
        self.counts = [0] * (self.FINE_US + (self.TOP_US - self.FINE_US) // self.COARSE_US + 1)
        self.n = 0
        self.max_us = 0.0

    def add(self, lateness_s: float) -> None:
        """Count one wake-up ``lateness_s`` late (an early one counts as 0)."""
        us = lateness_s * 1e6 if lateness_s > 0 else 0.0
        if us < self.FINE_US:
            i = int(us + 1e-6)  # 30e-6 * 1e6 is 29.999...: bin 30
        else:
            i = min(self.FINE_US + int((us - self.FINE_US) // self.COARSE_US), len(self.counts) - 1)
        self.counts[i] += 1
        self.n += 1
        if us > self.max_us:
            self.max_us = us

    def _centre(self, i: int) -> float:
        if i < self.FINE_US:
            return i + 0.5
        return self.FINE_US + (i - self.FINE_US + 0.5) * self.COARSE_US

    def percentile(self, q: float) -> float:
        """The ``q``-th percentile in us (0 with no sample)."""
        if not self.n:
            return 0.0
        cum = np.cumsum(self.counts)
        rank = q / 100.0 * (self.n - 1)
        lo, hi = math.floor(rank), math.ceil(rank)
        a, b = (self._centre(int(np.searchsorted(cum, k, side="right"))) for k in (lo, hi))
        return min(a + (b - a) * (rank - lo), self.max_us)


class Pacer:
    """Absolute-deadline loop timing with lateness and miss statistics (bounded in memory:
    counters and a :class:`LatenessHistogram`)."""

    def __init__(self, period: float, t0: float | None = None, clock=time.monotonic,
                 sleep=time.sleep) -> None:
        if not period > 0:
            raise ValueError(f"period = {period!r}: expected > 0 s")
        self.period = period
        self.clock = clock
        self.sleep = sleep
        self.t0 = clock() if t0 is None else t0
        self.ticks = 0
        self.misses = 0
        self._lateness = LatenessHistogram()
        self._due = self.t0
        self._counted_from = 0
        self._counted_since = self._last_done = self.t0
        self._run = 0  # consecutive misses so far
        self.miss_bursts = 0
        self.miss_burst_max = 0

    def wait(self) -> float:
        """Sleep until the next tick is due; return the clock reading at wake-up."""
        due = self.t0 + self.ticks * self.period
        self._due = due
        now = self.clock()
        delay = due - now
        if delay > 0:
            self.sleep(delay)
            now = self.clock()
        self._lateness.add(now - due)
        return now

    def done(self) -> None:
        """Mark the tick finished; a finish after the next tick's due time is a miss."""
        self.ticks += 1
        self._last_done = now = self.clock()
        if now > self._due + self.period:
            self.misses += 1
            self._run += 1
            if self._run == 1:
                self.miss_bursts += 1
            if self._run > self.miss_burst_max:
                self.miss_burst_max = self._run
        elif self._run:
            self._run = 0

    def reset_stats(self) -> None:
        """Forget the lateness and misses so far (e.g. after a warm-up); ticks keep counting."""
        self._lateness = LatenessHistogram()
        self.misses = self.miss_bursts = self.miss_burst_max = self._run = 0
        self._counted_from = self.ticks
        self._counted_since = self.clock()

    def stats(self) -> dict:
        lat = self._lateness
        counted = self.ticks - self._counted_from
        return {
            "ticks": counted,
            "deadline_misses": self.misses,
            "miss_rate": self.misses / counted if counted else 0.0,
            "miss_bursts": self.miss_bursts,
            "miss_burst_max": self.miss_burst_max,
            "rate_hz": counted / max(self._last_done - self._counted_since, 1e-9),
            "lateness_us_p50": lat.percentile(50),
            "lateness_us_p99": lat.percentile(99),
            "lateness_us_max": lat.max_us,
        }


def run_nodes(nodes: Sequence[Node], period: float, stop: StopFlag, *,
              duration: float | None = None, warmup: float = 0.0, rt_priority: int = 0,
              on_tick: Callable[[float], bool | None] | None = None,
              pacer: Pacer | None = None) -> dict:
    """The realtime runner: step ``nodes`` on the monotonic clock until ``stop`` is set or
    ``duration`` has passed, and return the pacing figures.

    Every tick of ``period`` (absolute deadlines, :class:`Pacer`) each node whose own period is
    due is stepped with the wake-up time as ``now``, in the order given; ``on_tick(now)``
    (optional) runs after them and ends the run by returning ``False``. The loop's thread is put
    under ``SCHED_FIFO`` at ``rt_priority`` when permitted (0: normal scheduling; see
    :func:`configure_realtime`) - call this after the transport's and telemetry's threads
    exist, so only the loop is promoted. Deadline figures count from ``warmup`` s on. A
    ``pacer`` made beforehand (its ``t0`` is then the run's start, e.g. a source's time zero)
    is used instead of a new one.

    Example:
        >>> class Count:
        ...     role, period, n = "tuner", 0.002, 0
        ...     def step(self, now): self.n += 1
        ...     def summary(self): return {}
        >>> c = Count()
        >>> stats = run_nodes([c], 0.001, StopFlag(install=False), duration=0.02)
        >>> 8 <= c.n <= 11, stats["scheduling"]
        (True, 'SCHED_OTHER (not requested)')
    """
    scheduling = configure_realtime(rt_priority)
    if pacer is None:
        pacer = Pacer(period)
    elif abs(pacer.period - period) > 1e-12:
        raise ValueError(f"pacer period {pacer.period!r} differs from period {period!r}")
    sched = [(n.step, max(1, int(math.floor(n.period / period + 1e-6)))) for n in nodes]
    end = None if duration is None else pacer.t0 + duration
    warm_until = pacer.t0 + warmup if warmup > 0 else None
    while not stop:
        now = pacer.wait()
        if end is not None and now >= end:
            break
        if warm_until is not None and now >= warm_until:
            pacer.reset_stats()  # deadline figures count from the end of the warm-up
            warm_until = None
        k = pacer.ticks
        for step, stride in sched:
            if stride == 1 or k % stride == 0:
                step(now)
        if on_tick is not None and on_tick(now) is False:
            pacer.done()
            break
        pacer.done()
    return {**pacer.stats(), "scheduling": scheduling, "signal": stop.signal}
