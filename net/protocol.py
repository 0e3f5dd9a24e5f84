"""The cathlab wire protocol: versioned, validated msgpack messages.

Every message is one msgpack map with short string keys. The header is common to all types:

====== ======================================================================
key    meaning
====== ======================================================================
``v``      protocol version (int, currently ``1``; any other value is rejected)
``type``   ``"setpoint"`` | ``"state"`` | ``"gains"`` | ``"status"`` | ``"command"`` |
           ``"measurement"`` | ``"actuation"``
``seq``    per-sender monotonically increasing unsigned int
``sender`` sender id (str, 1..64 chars)
``t``      the sender's send time, float seconds on the *sender's* clock
====== ======================================================================

The body keys are the field names of the message dataclasses (:mod:`net.messages`, and
:mod:`net.loop` for the PID-beside-the-master topology; field checks in :mod:`net.wire`).
Unknown keys are ignored (forward compatibility); an unknown version is not.
Optional fields may be absent or ``nil``.

Validation happens once, at the edge: in the dataclass constructors and in :func:`decode`.
Any failure raises :class:`ProtocolError` (a ``ValueError``) whose message names the field, the
offending value and what was expected, e.g.
``"Setpoint.x = nan: expected a finite float in [-0.5, 0.5] m"``. :func:`decode` raises nothing
else for any input, which is fuzzed in the tests.

Example:
    >>> sp = Setpoint(x=1e-4, theta=0.0, seq=7, sender="master", t=12.5)
    >>> decode(sp.encode(), Setpoint) == sp
    True
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from typing import Generic, TypeVar, overload

import msgpack

from net.loop import Actuation, Measurement
from net.messages import Command, Gains, Setpoint, State, Status, _state_fast  # noqa: F401
from net.wire import (
    _REPR_MAX,
    _UNPACK_LIMITS,
    AXES,
    COMMANDS,
    GAIN_MAX,
    MAX_PAYLOAD_BYTES,
    MAX_SENDER_LEN,
    MODES,
    PROTOCOL_VERSION,
    ROLES,
    AxisGains,
    ProtocolError,
    _fail,
    _Message,
    _show,
    recall,
    remember,
)

__all__ = [
    "AXES",
    "COMMANDS",
    "GAIN_MAX",
    "MAX_PAYLOAD_BYTES",
    "MAX_SENDER_LEN",
    "MODES",
    "PROTOCOL_VERSION",
    "ROLES",
    "Actuation",
    "AxisGains",
    "Command",
    "Decoder",
    "Gains",
    "Measurement",
    "Message",
    "ProtocolError",
    "Setpoint",
    "State",
    "Status",
    "decode",
]


Message = Setpoint | State | Gains | Status | Command | Measurement | Actuation
"""Any decoded message."""

_TYPES: dict[str, type[_Message]] = {
    cls.TYPE: cls for cls in (Setpoint, State, Gains, Status, Command, Measurement, Actuation)
}
_KINDS = ", ".join(repr(k) for k in sorted(_TYPES))
M = TypeVar("M", Setpoint, State, Gains, Status, Command, Measurement, Actuation)


# --------------------------------------------------------------------------- decoding


@overload
def decode(payload: bytes, expected: type[M]) -> M: ...
@overload
def decode(payload: bytes, expected: None = None) -> Message: ...


def decode(payload: bytes, expected: type[M] | None = None) -> M | Message:
    """Parse and validate one message; raise :class:`ProtocolError` on anything wrong.

    ``expected`` (a message class) additionally requires that type. Payloads larger than
    :data:`MAX_PAYLOAD_BYTES` are rejected before unpacking.

    Example:
        >>> raw = Setpoint(x=0.0, theta=0.0, seq=0, sender="m", t=0.0).encode()
        >>> type(decode(raw)).__name__
        'Setpoint'
        >>> try:
        ...     decode(raw, Gains)
        ... except ProtocolError as e:
        ...     print(e)
        message.type = 'setpoint': expected 'gains'
    """
    hit = recall(payload)
    if hit is not None and (expected is None or type(hit) is expected):
        return hit  # type: ignore[return-value]
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise _fail("payload", payload, "bytes")
    size = payload.nbytes if isinstance(payload, memoryview) else len(payload)
    if size > MAX_PAYLOAD_BYTES:
        raise ProtocolError(f"payload size = {size} bytes: expected at most {MAX_PAYLOAD_BYTES} bytes")
    try:
        wire = msgpack.unpackb(payload, raw=False, strict_map_key=True, **_UNPACK_LIMITS)
    except (ValueError, msgpack.UnpackException) as exc:  # ExtraData, FormatError, StackError...
        raise ProtocolError(
            f"payload = {_show(bytes(payload))}: expected one msgpack map "
            f"({type(exc).__name__}: {str(exc)[:_REPR_MAX]})"
        ) from None
    if not isinstance(wire, dict):
        raise _fail("message", wire, "a msgpack map")
    if "v" not in wire:
        raise ProtocolError(f"message.v is missing: expected protocol version {PROTOCOL_VERSION}")
    version = wire["v"]
    if isinstance(version, bool) or not isinstance(version, int) or version != PROTOCOL_VERSION:
        raise _fail("message.v", version, f"protocol version {PROTOCOL_VERSION}")
    if "type" not in wire:
        raise ProtocolError(f"message.type is missing: expected one of {_KINDS}")
    kind = wire["type"]
    if not isinstance(kind, str) or kind not in _TYPES:
        raise _fail("message.type", kind, f"one of {_KINDS}")
    if expected is not None and expected not in _TYPES.values():
        raise TypeError(f"decode(expected={expected!r}): expected one of {_TYPES} or None")
    if expected is not None and kind != expected.TYPE:
        raise _fail("message.type", kind, repr(expected.TYPE))
    msg = _TYPES[kind]._from_wire(wire)
    remember(payload, msg)
    return msg  # type: ignore[return-value]


class Decoder(Generic[M]):
    """Decodes the payloads of one message type for a receiver that must keep running: valid
    messages come back in order, malformed ones are counted in :attr:`rejects` and logged
    (the first ``log_first`` of them, then silently) and never raise.

    Example:
        >>> import logging
        >>> dec = Decoder(Setpoint, logging.getLogger("doc"), log_first=0)
        >>> good = Setpoint(x=0.0, theta=0.0, seq=1, sender="m", t=0.0).encode()
        >>> [m.seq for m in dec([good, b"junk", good])], dec.rejects
        ([1, 1], 1)
    """

    def __init__(self, cls: type[M], logger: logging.Logger, log_first: int = 20) -> None:
        self.cls = cls
        self.log = logger
        self.log_first = log_first
        self.rejects = 0

    def __call__(self, payloads: Iterable[bytes]) -> list[M]:
        out: list[M] = []
        for p in payloads:
            try:
                out.append(decode(p, self.cls))
            except ProtocolError as exc:
                self.rejects += 1
                if self.rejects <= self.log_first:
                    self.log.warning("rejected %s: %s", self.cls.TYPE, exc)
        return out

