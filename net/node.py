"""The node contract: what a master, slave, tuner or device node is, for the runners that step it.

A node is a plain object with a role, a period and ``step(now)``. It talks to other nodes only
through the :class:`~net.bus.Bus` it was given and reads time only from the ``now`` it is
handed. That is what lets one node run unchanged on both runners:

* the **lockstep** runner (:mod:`cathlab.lockstep`): every node of a run in one process, over a
  :class:`~net.bus.LocalBus`, on a virtual clock, as fast as the CPU allows, deterministic;
* the **realtime** runner (:mod:`cathlab.realtime`): the nodes of one process over a
  :class:`~net.zenoh_bus.ZenohBus`, paced on the monotonic clock with absolute deadlines.

What a node may do in ``step(now)``:

* drain its inboxes (``inbox.drain(now, ...)``: the channel model releases what has arrived by
  ``now`` on this node's clock), decode, validate, count and log what it received;
* do its work (control, tune, sample a setpoint source) on times derived from ``now`` only;
* publish through its bus, and log to the telemetry it was given.

What it may not do: sleep, block, read a wall clock, start threads, reach into another node's
objects, or raise on bad input from the network (count it and carry on). Its constructor
subscribes; nothing is published before the first ``step``.

Scheduling: the runner calls ``step`` at least every ``period`` seconds (the lockstep runner
at exactly the multiples of ``period`` that fall on its control ticks; the realtime runner on
a pacer of that period). A node decides *what* is due at ``now`` itself, on an absolute
schedule, so a late or early call never accumulates drift. Nodes of one run are stepped in a
fixed order within an instant (master, tuner, slave, device), so what one node publishes at
``now`` is in the others' inboxes at their next step.

``summary()`` returns the node's JSON-able figures at the end of a run (counters, latencies),
which the process prints as its one-line summary.

Example:
    >>> from net.bus import LocalBus
    >>> class Echo:
    ...     role, period = "tuner", 0.01
    ...     def __init__(self, bus): self.bus, self.inbox, self.n = bus, bus.subscribe("a/b"), 0
    ...     def step(self, now): self.n += len(self.inbox.drain(now))
    ...     def summary(self): return {"received": self.n}
    >>> bus = LocalBus(); node = Echo(bus)
    >>> isinstance(node, Node)
    True
    >>> bus.publish("a/b", b"x"); node.step(0.0); node.summary()
    {'received': 1}
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

__all__ = ["Node"]


@runtime_checkable
class Node(Protocol):
    """A master, slave, tuner or device node (the contract is the module docstring)."""

    #: ``"master"``, ``"slave"``, ``"tuner"`` or ``"device"``.
    role: str
    #: The runner calls :meth:`step` at least this often [s].
    period: float

    def step(self, now: float) -> None:
        """Do what is due at ``now`` (this node's clock, s); never sleeps or blocks."""

    def summary(self) -> dict[str, Any]:
        """JSON-able figures of the run so far (counters, latencies)."""
