"""Everything that crosses a process boundary in cathlab.

- :mod:`net.protocol`: the versioned, validated msgpack wire messages (:mod:`net.wire`,
  :mod:`net.messages`, :mod:`net.loop`).
- :mod:`net.node`: the node contract the runners step.
- :mod:`net.keys`: the Zenoh key expressions of a deployment domain.
- :mod:`net.channel`: the receiver-side network impairment model (delay, jitter, loss, ...).
- :mod:`net.bus`: the ``Bus`` interface, ``LocalBus`` (in-process) and ``ZenohBus``.

``zenoh`` is imported only when a :class:`~net.zenoh_bus.ZenohBus` is built, so the lockstep runner
does not load it.

Example:
    >>> from net import Keys, LocalBus, Setpoint, decode
    >>> keys = Keys("demo")
    >>> with LocalBus() as bus:
    ...     inbox = bus.subscribe(keys.setpoint)
    ...     bus.publish(keys.setpoint, Setpoint(x=1e-4, theta=0.0, seq=0, sender="m", t=0.0)
    ...                 .encode())
    ...     [decode(p, Setpoint).x for p in inbox.drain(0.0)]
    [0.0001]
"""

from net.bus import (
    Bus,
    BusClosedError,
    Inbox,
    LivelinessToken,
    LivelinessWatch,
    LocalBus,
)
from net.channel import Channel, Impairments
from net.keys import Keys, check_key_expr, key_matches
from net.node import Node
from net.protocol import (
    COMMANDS,
    MODES,
    PROTOCOL_VERSION,
    ROLES,
    Actuation,
    AxisGains,
    Command,
    Decoder,
    Gains,
    Measurement,
    Message,
    ProtocolError,
    Setpoint,
    State,
    Status,
    decode,
)
from net.zenoh_bus import ZenohBus, ZenohConfig

__all__ = [
    "Actuation",
    "Measurement",
    "Node",
    "COMMANDS",
    "MODES",
    "PROTOCOL_VERSION",
    "ROLES",
    "AxisGains",
    "Bus",
    "BusClosedError",
    "Channel",
    "Command",
    "Decoder",
    "Gains",
    "Impairments",
    "Inbox",
    "Keys",
    "LivelinessToken",
    "LivelinessWatch",
    "LocalBus",
    "Message",
    "ProtocolError",
    "Setpoint",
    "State",
    "Status",
    "ZenohBus",
    "ZenohConfig",
    "check_key_expr",
    "decode",
    "key_matches",
]
