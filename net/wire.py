"""The wire format's building blocks: limits, field validators and the common message header.

Every cathlab message is one msgpack map; this module holds what all of them share - the
version, the header (``v``, ``type``, ``seq``, ``sender``, ``t``), the field checks that name the
bad field, value and expected range, and :class:`ProtocolError`. The message types are in
:mod:`net.messages` and :mod:`net.loop`; :mod:`net.protocol` decodes them.

Example:
    >>> _float("Setpoint.x", float("nan"), -0.5, 0.5, "m")
    Traceback (most recent call last):
    ...
    net.wire.ProtocolError: Setpoint.x = nan: expected a finite float in [-0.5, 0.5] m
"""

from __future__ import annotations

import math
import numbers
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import msgpack
import numpy as np

PROTOCOL_VERSION = 1
MAX_PAYLOAD_BYTES = 64 * 1024
MAX_SENDER_LEN = 64
MAX_SOURCE_LEN = 32
MAX_STATE_LEN = 32
MAX_NOTE_LEN = 256
MAX_UINT = 2**64 - 1
SETPOINT_X_LIMIT_M = 0.5
SETPOINT_THETA_LIMIT_RAD = 4 * math.pi
GAIN_MAX = 1e3
ROLES: tuple[str, ...] = ("master", "slave", "tuner", "router")
#: The slave's safety modes (State.mode): tracking, holding position after the setpoint
#: watchdog fired, stopped (motors ramped off), and latched emergency stop.
MODES: tuple[str, ...] = ("waiting", "running", "hold", "stopped", "estop")
#: Operator commands (Command.command).
COMMANDS: tuple[str, ...] = ("estop", "reset")
AXES: tuple[str, ...] = ("axial", "rotation")
_GAIN_NAMES = ("kp", "ki", "kd")
_REPR_MAX = 60

# Limits given to msgpack so that a hostile payload cannot make the unpacker allocate much.
_UNPACK_LIMITS = {
    "max_str_len": 16 * 1024,
    "max_bin_len": 16 * 1024,
    "max_array_len": 1024,
    "max_map_len": 128,
    "max_ext_len": 1024,
}


class ProtocolError(ValueError):
    """A message, or a field of one, violates the wire protocol.

    Example:
        >>> from net.messages import Setpoint
        >>> try:
        ...     Setpoint(x=1.0, theta=0.0, seq=0, sender="m", t=0.0)
        ... except ProtocolError as e:
        ...     print(e)
        Setpoint.x = 1.0: expected a finite float in [-0.5, 0.5] m
    """


# --------------------------------------------------------------------------- field checks


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= _REPR_MAX else text[: _REPR_MAX - 3] + "..."


class _Missing:
    """Sentinel for a key absent from the wire map (so validators can say "is missing")."""

    def __repr__(self) -> str:
        return "<missing>"


_MISSING: Any = _Missing()


def _fail(where: str, value: Any, expected: str) -> ProtocolError:
    if value is _MISSING:
        return ProtocolError(f"{where} is missing: expected {expected}")
    return ProtocolError(f"{where} = {_show(value)}: expected {expected}")


def _fmt(x: float) -> str:
    return f"{x:.6g}"


def _float(
    where: str,
    value: Any,
    lo: float | None = None,
    hi: float | None = None,
    unit: str = "",
    note: str = "",
) -> float:
    """Return ``value`` as a finite float within ``[lo, hi]`` or raise a ProtocolError."""
    if type(value) is float:  # the common case, checked first: this runs at control rate
        out = value
    # bool is an int subclass in Python; on the wire it is a different type and never a number.
    # numpy scalars are accepted by constructors (callers compute with numpy) and stored as float.
    elif isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise _fail(where, value, _float_expected(lo, hi, unit, note))
    else:
        try:
            out = float(value)
        except OverflowError:
            raise _fail(where, value, _float_expected(lo, hi, unit, note)) from None
    if not math.isfinite(out) or (lo is not None and out < lo) or (hi is not None and out > hi):
        raise _fail(where, value, _float_expected(lo, hi, unit, note))
    return out


def _float_expected(lo: float | None, hi: float | None, unit: str, note: str) -> str:
    if lo is not None and hi is not None:
        expected = f"a finite float in [{_fmt(lo)}, {_fmt(hi)}]"
    elif lo is not None:
        expected = f"a finite float >= {_fmt(lo)}"
    else:
        expected = "a finite float"
    if unit:
        expected += f" {unit}"
    if note:
        expected += f" ({note})"
    return expected


def _int(where: str, value: Any, lo: int, hi: int = MAX_UINT) -> int:
    if type(value) is int:
        out = value
    elif isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        out = None
    else:
        out = int(value)
    if out is None or not lo <= out <= hi:
        top = "2**64-1" if hi == MAX_UINT else str(hi)
        raise _fail(where, value, f"an int in [{lo}, {top}]")
    return out


def _str(where: str, value: Any, max_len: int, min_len: int = 1) -> str:
    expected = f"a str of {min_len}..{max_len} characters"
    if not isinstance(value, str) or not min_len <= len(value) <= max_len:
        raise _fail(where, value, expected)
    return value


def _choice(where: str, value: Any, choices: Sequence[str]) -> str:
    if not isinstance(value, str) or value not in choices:
        raise _fail(where, value, "one of " + ", ".join(repr(c) for c in choices))
    return value


def _optional_float(where: str, value: Any) -> float | None:
    if value is None:
        return None
    return _float(where, value, note="or None")


def _axis_gains(where: str, value: Any) -> AxisGains:
    if isinstance(value, AxisGains):
        return value
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise _fail(where, value, "a [kp, ki, kd] list of 3 finite floats in [0, 1000]")
    kp, ki, kd = (
        _float(f"{where}.{name}", item, 0.0, GAIN_MAX) for name, item in zip(_GAIN_NAMES, value, strict=True)
    )
    return AxisGains(kp=kp, ki=ki, kd=kd)


def _set(obj: object, name: str, value: Any) -> None:
    # Frozen dataclasses: normalise a validated field in __post_init__.
    object.__setattr__(obj, name, value)


# --------------------------------------------------------------------------- messages


@dataclass(frozen=True, kw_only=True)
class AxisGains:
    """PID gains of one axis; each finite, in ``[0, 1000]``.

    Example:
        >>> AxisGains(kp=1.2, ki=1.0, kd=0.01).as_list()
        [1.2, 1.0, 0.01]
    """

    kp: float
    ki: float
    kd: float

    def __post_init__(self) -> None:
        for name in _GAIN_NAMES:
            _set(self, name, _float(f"AxisGains.{name}", getattr(self, name), 0.0, GAIN_MAX))

    def as_list(self) -> list[float]:
        """The gains as the wire's ``[kp, ki, kd]`` list.

        Example:
            >>> AxisGains(kp=1, ki=0, kd=0).as_list()
            [1.0, 0.0, 0.0]
        """
        return [self.kp, self.ki, self.kd]


@dataclass(frozen=True, kw_only=True)
class _Message:
    """Common header; subclasses add a body. Not part of the public API."""

    TYPE: ClassVar[str] = ""
    seq: int
    sender: str
    t: float

    def _check_header(self) -> None:
        name = type(self).__name__
        _set(self, "seq", _int(f"{name}.seq", self.seq, 0))
        _set(self, "sender", _str(f"{name}.sender", self.sender, MAX_SENDER_LEN))
        _set(self, "t", _float(f"{name}.t", self.t, unit="s"))

    def _body(self) -> dict[str, Any]:
        raise NotImplementedError

    def encode(self) -> bytes:
        """Serialise to msgpack bytes (header + body).

        Example:
            >>> from net.messages import Status
            >>> len(Status(role="slave", state="ok", rate_hz=1000.0, seq=0, sender="s", t=0.0)
            ...     .encode()) < 100
            True
        """
        wire: dict[str, Any] = {
            "v": PROTOCOL_VERSION,
            "type": self.TYPE,
            "seq": self.seq,
            "sender": self.sender,
            "t": self.t,
        }
        wire.update(self._body())
        payload = msgpack.packb(wire, use_bin_type=True)
        remember(payload, self)
        return payload

    @classmethod
    def _from_wire(cls, wire: Mapping[Any, Any]) -> _Message:
        raise NotImplementedError


def _pick(wire: Mapping[Any, Any], *keys: str) -> dict[str, Any]:
    """Constructor kwargs from the wire map; absent keys become the "missing" sentinel."""
    return {key: wire.get(key, _MISSING) for key in keys}


_HEADER_KEYS = ("seq", "sender", "t")


def _finite(v: Any) -> bool:
    return type(v) is float and v - v == 0.0  # False for nan and +-inf


def _fast_gains(v: Any) -> AxisGains | None:
    if type(v) is AxisGains:  # validated at construction and immutable: taken as it is
        return v
    if type(v) is not list or len(v) != 3:
        return None
    kp, ki, kd = v
    if not (_finite(kp) and _finite(ki) and _finite(kd)
            and 0.0 <= kp <= GAIN_MAX and 0.0 <= ki <= GAIN_MAX and 0.0 <= kd <= GAIN_MAX):
        return None
    g = object.__new__(AxisGains)
    g.__dict__.update(kp=kp, ki=ki, kd=kd)  # a frozen dataclass's fields live in its __dict__
    return g


def _gains_map(where: str, wire: Mapping[Any, Any]) -> dict[Any, Any]:
    gains = wire.get("gains", _MISSING)
    if not isinstance(gains, dict):
        raise _fail(where, gains, 'a map {"axial": [kp, ki, kd], "rotation": [kp, ki, kd]}')
    return gains


# -- decode memo -------------------------------------------------------------------------------
#: Decoding is a pure function of immutable bytes, and the in-process bus hands the *same*
#: bytes object to every subscriber (the lockstep runner's master, tuner and probe all read
#: each State), so recent results are kept by object identity: what :meth:`encode` made
#: (decoding a message's own encoding gives the message back: tested for every type) and what
#: :func:`net.protocol.decode` decoded. An entry holds its payload, so the id cannot be reused
#: while cached; messages are frozen dataclasses. Bytes from a transport are new objects and
#: are always decoded. The oldest entry goes first; 2048 entries cover the messages a 1 kHz
#: loop has in flight through half a second of channel delay.
MEMO_SIZE = 2048
_memo: dict[int, tuple[bytes, Any]] = {}
_memo_order: deque[int] = deque()


def remember(payload: bytes, message: Any) -> None:
    """Keep ``message`` as the decoding of ``payload`` (immutable ``bytes`` only)."""
    if type(payload) is bytes:
        key = id(payload)
        if key not in _memo:
            if len(_memo_order) >= MEMO_SIZE:
                _memo.pop(_memo_order.popleft(), None)  # the oldest
            _memo_order.append(key)
        _memo[key] = (payload, message)


def recall(payload: Any) -> Any:
    """The message remembered for this very ``payload`` object, or ``None``."""
    hit = _memo.get(id(payload))
    return hit[1] if hit is not None and hit[0] is payload else None
