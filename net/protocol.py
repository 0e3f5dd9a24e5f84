"""The cathlab wire protocol: versioned, validated msgpack messages.

Every message is one msgpack map with short string keys. The header is common to all types:

====== ======================================================================
key    meaning
====== ======================================================================
``v``      protocol version (int, currently ``1``; any other value is rejected)
``type``   ``"setpoint"`` | ``"state"`` | ``"gains"`` | ``"status"``
``seq``    per-sender monotonically increasing unsigned int
``sender`` sender id (str, 1..64 chars)
``t``      the sender's send time, float seconds on the *sender's* clock
====== ======================================================================

The body keys are the field names of the dataclasses below. Unknown keys are ignored (forward
compatibility); an unknown version is not. Optional fields may be absent or ``nil``.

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
import math
import numbers
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Generic, TypeVar, overload

import msgpack
import numpy as np

__all__ = [
    "MAX_PAYLOAD_BYTES",
    "MAX_SENDER_LEN",
    "PROTOCOL_VERSION",
    "ROLES",
    "COMMANDS",
    "MODES",
    "AxisGains",
    "Command",
    "Decoder",
    "Gains",
    "Message",
    "ProtocolError",
    "Setpoint",
    "State",
    "Status",
    "decode",
]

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
        return msgpack.packb(wire, use_bin_type=True)

    @classmethod
    def _from_wire(cls, wire: Mapping[Any, Any]) -> _Message:
        raise NotImplementedError


def _pick(wire: Mapping[Any, Any], *keys: str) -> dict[str, Any]:
    """Constructor kwargs from the wire map; absent keys become the "missing" sentinel."""
    return {key: wire.get(key, _MISSING) for key in keys}


_HEADER_KEYS = ("seq", "sender", "t")


@dataclass(frozen=True, kw_only=True)
class Setpoint(_Message):
    """A master command: axial position ``x`` [m] and rotation ``theta`` [rad].

    ``|x| <= 0.5`` m and ``|theta| <= 4*pi`` rad, both finite.

    Example:
        >>> sp = Setpoint(x=1e-4, theta=0.1, seq=1, sender="master", t=0.01)
        >>> decode(sp.encode()).x
        0.0001
    """

    TYPE: ClassVar[str] = "setpoint"
    x: float
    theta: float

    def __post_init__(self) -> None:
        self._check_header()
        lim_x, lim_t = SETPOINT_X_LIMIT_M, SETPOINT_THETA_LIMIT_RAD
        _set(self, "x", _float("Setpoint.x", self.x, -lim_x, lim_x, "m"))
        _set(self, "theta", _float("Setpoint.theta", self.theta, -lim_t, lim_t, "rad", "±4π"))

    def _body(self) -> dict[str, Any]:
        return {"x": self.x, "theta": self.theta}

    @classmethod
    def _from_wire(cls, wire: Mapping[Any, Any]) -> Setpoint:
        # Fast path for the 1 kHz case: exact wire types, all in range -> no re-validation.
        # Anything else takes the validating constructor, which names what is wrong.
        g = wire.get
        x, th, seq, sender, t = g("x"), g("theta"), g("seq"), g("sender"), g("t")
        if (type(x) is float and type(th) is float and type(seq) is int and type(t) is float
                and type(sender) is str
                and -SETPOINT_X_LIMIT_M <= x <= SETPOINT_X_LIMIT_M
                and -SETPOINT_THETA_LIMIT_RAD <= th <= SETPOINT_THETA_LIMIT_RAD
                and 0 <= seq <= MAX_UINT and 0 < len(sender) <= MAX_SENDER_LEN
                and -math.inf < t < math.inf):
            obj = object.__new__(cls)
            for name, value in (("x", x), ("theta", th), ("seq", seq), ("sender", sender),
                                ("t", t)):
                object.__setattr__(obj, name, value)
            return obj
        return cls(**_pick(wire, *_HEADER_KEYS, "x", "theta"))


_STATE_FLOATS: dict[str, str] = {
    "x": "m",
    "xdot": "m/s",
    "theta": "rad",
    "thetadot": "rad/s",
    "ex": "m",
    "etheta": "rad",
    "ux": "N",
    "utheta": "N·m",
}


@dataclass(frozen=True, kw_only=True)
class State(_Message):
    """Slave state for both axes, published by the slave's control loop.

    Floats are finite. ``gains_axial`` / ``gains_rotation`` accept an :class:`AxisGains` or a
    ``[kp, ki, kd]`` sequence; on the wire they are ``gains: {"axial": [...], "rotation": [...]}``.
    ``sp_seq`` is the ``seq`` of the setpoint applied (-1 if none yet) and ``sp_sender`` its
    sender (optional); ``mode`` the slave's safety mode (one of :data:`MODES`); ``stale_drops`` and
    ``rejects`` count setpoints dropped as stale and rejected as invalid; ``sim_t`` >= 0 is the
    slave's simulation time [s]; ``tip_x`` is the catheter tip position [m] if the plant has one;
    ``sp_loss`` the fraction of the master's setpoints (by their seq span) that never reached
    the slave, in [0, 1] (optional).

    Example:
        >>> g = AxisGains(kp=1.2, ki=1.0, kd=0.01)
        >>> st = State(x=0.0, xdot=0.0, theta=0.0, thetadot=0.0, ex=0.0, etheta=0.0, ux=0.0,
        ...            utheta=0.0, gains_axial=g, gains_rotation=g, sp_seq=-1, stale_drops=0,
        ...            rejects=0, sim_t=0.0, seq=0, sender="slave", t=0.0)
        >>> decode(st.encode(), State).gains_axial.kp
        1.2
    """

    TYPE: ClassVar[str] = "state"
    x: float
    xdot: float
    theta: float
    thetadot: float
    ex: float
    etheta: float
    ux: float
    utheta: float
    gains_axial: AxisGains
    gains_rotation: AxisGains
    sp_seq: int
    stale_drops: int
    rejects: int
    sim_t: float
    tip_x: float | None = None
    mode: str = "running"
    sp_sender: str | None = None
    sp_loss: float | None = None

    def __post_init__(self) -> None:
        self._check_header()
        _set(self, "mode", _choice("State.mode", self.mode, MODES))
        for name, unit in _STATE_FLOATS.items():
            _set(self, name, _float(f"State.{name}", getattr(self, name), unit=unit))
        _set(self, "gains_axial", _axis_gains("State.gains.axial", self.gains_axial))
        _set(self, "gains_rotation", _axis_gains("State.gains.rotation", self.gains_rotation))
        _set(self, "sp_seq", _int("State.sp_seq", self.sp_seq, -1))
        _set(self, "stale_drops", _int("State.stale_drops", self.stale_drops, 0))
        _set(self, "rejects", _int("State.rejects", self.rejects, 0))
        _set(self, "sim_t", _float("State.sim_t", self.sim_t, lo=0.0, unit="s"))
        _set(self, "tip_x", _optional_float("State.tip_x", self.tip_x))
        if self.sp_sender is not None:
            _set(self, "sp_sender", _str("State.sp_sender", self.sp_sender, MAX_SENDER_LEN))
        if self.sp_loss is not None:
            _set(self, "sp_loss", _float("State.sp_loss", self.sp_loss, 0.0, 1.0, note="or None"))

    def _body(self) -> dict[str, Any]:
        body: dict[str, Any] = {name: getattr(self, name) for name in _STATE_FLOATS}
        body["gains"] = {
            "axial": self.gains_axial.as_list(),
            "rotation": self.gains_rotation.as_list(),
        }
        body["sp_seq"] = self.sp_seq
        body["stale_drops"] = self.stale_drops
        body["rejects"] = self.rejects
        body["sim_t"] = self.sim_t
        if self.tip_x is not None:
            body["tip_x"] = self.tip_x
        body["mode"] = self.mode
        if self.sp_sender is not None:
            body["sp_sender"] = self.sp_sender
        if self.sp_loss is not None:
            body["sp_loss"] = self.sp_loss
        return body

    @classmethod
    def _from_wire(cls, wire: Mapping[Any, Any]) -> State:
        fast = _state_fast(cls, wire)
        return fast if fast is not None else cls._from_wire_checked(wire)

    @classmethod
    def _from_wire_checked(cls, wire: Mapping[Any, Any]) -> State:
        """The validating decoder (every field through the constructor's checks)."""
        kwargs = _pick(wire, *_HEADER_KEYS, *_STATE_FLOATS, "sp_seq", "stale_drops", "rejects")
        kwargs["sim_t"] = wire.get("sim_t", _MISSING)
        kwargs["tip_x"] = wire.get("tip_x")
        kwargs["mode"] = wire.get("mode", "running")
        kwargs["sp_sender"] = wire.get("sp_sender")
        kwargs["sp_loss"] = wire.get("sp_loss")
        gains = _gains_map("State.gains", wire)
        kwargs["gains_axial"] = gains.get("axial", _MISSING)
        kwargs["gains_rotation"] = gains.get("rotation", _MISSING)
        return cls(**kwargs)


def _finite(v: Any) -> bool:
    return type(v) is float and v - v == 0.0  # False for nan and +-inf


def _fast_gains(v: Any) -> AxisGains | None:
    if type(v) is not list or len(v) != 3:
        return None
    kp, ki, kd = v
    if not (_finite(kp) and _finite(ki) and _finite(kd)
            and 0.0 <= kp <= GAIN_MAX and 0.0 <= ki <= GAIN_MAX and 0.0 <= kd <= GAIN_MAX):
        return None
    g = object.__new__(AxisGains)
    object.__setattr__(g, "kp", kp)
    object.__setattr__(g, "ki", ki)
    object.__setattr__(g, "kd", kd)
    return g


def _state_fast(cls: type[State], wire: Mapping[Any, Any]) -> State | None:
    """The State decoder's fast path: a message with exactly the wire types, every value in
    range, is built without the validating constructor (same result, about 2x quicker: the
    tuner, the master and the lockstep runner decode every state). Anything else returns
    None and takes the validating path, which names what is wrong."""
    g = wire.get
    values = {name: g(name) for name in _STATE_FLOATS}
    if not all(_finite(v) for v in values.values()):
        return None
    seq, sender, t, sim_t = g("seq"), g("sender"), g("t"), g("sim_t")
    sp_seq, stale, rejects = g("sp_seq"), g("stale_drops"), g("rejects")
    tip_x, mode, sp_sender, sp_loss = g("tip_x"), g("mode", "running"), g("sp_sender"), g("sp_loss")
    gains = g("gains")
    if not (type(seq) is int and 0 <= seq <= MAX_UINT
            and type(sender) is str and 0 < len(sender) <= MAX_SENDER_LEN
            and _finite(t) and _finite(sim_t) and sim_t >= 0.0
            and type(sp_seq) is int and -1 <= sp_seq <= MAX_UINT
            and type(stale) is int and 0 <= stale <= MAX_UINT
            and type(rejects) is int and 0 <= rejects <= MAX_UINT
            and (tip_x is None or _finite(tip_x))
            and (sp_loss is None or (_finite(sp_loss) and 0.0 <= sp_loss <= 1.0))
            and type(mode) is str and mode in MODES
            and (sp_sender is None or (type(sp_sender) is str
                                       and 0 < len(sp_sender) <= MAX_SENDER_LEN))
            and type(gains) is dict):
        return None
    axial, rotation = _fast_gains(gains.get("axial")), _fast_gains(gains.get("rotation"))
    if axial is None or rotation is None:
        return None
    obj = object.__new__(cls)
    values.update(seq=seq, sender=sender, t=t, sim_t=sim_t, sp_seq=sp_seq, stale_drops=stale,
                  rejects=rejects, tip_x=tip_x, mode=mode, sp_sender=sp_sender, sp_loss=sp_loss,
                  gains_axial=axial, gains_rotation=rotation)
    for name, value in values.items():
        object.__setattr__(obj, name, value)
    return obj


def _gains_map(where: str, wire: Mapping[Any, Any]) -> dict[Any, Any]:
    gains = wire.get("gains", _MISSING)
    if not isinstance(gains, dict):
        raise _fail(where, gains, 'a map {"axial": [kp, ki, kd], "rotation": [kp, ki, kd]}')
    return gains


@dataclass(frozen=True, kw_only=True)
class Gains(_Message):
    """A gain update from a tuner: PID gains for ``axial`` and optionally ``rotation``.

    Each gain is finite in ``[0, 1000]``; ``source`` names the tuner (``"fixed"``, ``"zn"``,
    ``"fuzzy"``, ``"drl"``, ``"schedule"``, ...; 1..32 chars).

    Example:
        >>> g = Gains(axial=[1.2, 1.0, 0.01], source="drl", seq=3, sender="tuner", t=1.0)
        >>> g.axial.kd, g.rotation
        (0.01, None)
    """

    TYPE: ClassVar[str] = "gains"
    axial: AxisGains
    rotation: AxisGains | None = None
    source: str

    def __post_init__(self) -> None:
        self._check_header()
        _set(self, "axial", _axis_gains("Gains.gains.axial", self.axial))
        if self.rotation is not None:
            _set(self, "rotation", _axis_gains("Gains.gains.rotation", self.rotation))
        _set(self, "source", _str("Gains.source", self.source, MAX_SOURCE_LEN))

    def _body(self) -> dict[str, Any]:
        gains: dict[str, Any] = {"axial": self.axial.as_list()}
        if self.rotation is not None:
            gains["rotation"] = self.rotation.as_list()
        return {"gains": gains, "source": self.source}

    @classmethod
    def _from_wire(cls, wire: Mapping[Any, Any]) -> Gains:
        gains = _gains_map("Gains.gains", wire)
        return cls(
            **_pick(wire, *_HEADER_KEYS, "source"),
            axial=gains.get("axial", _MISSING),
            rotation=gains.get("rotation"),
        )


@dataclass(frozen=True, kw_only=True)
class Status(_Message):
    """A heartbeat: ``role`` (master/slave/tuner/router), ``state`` (1..32 chars), the node's
    loop ``rate_hz`` (finite, >= 0) and an optional ``note`` (<= 256 chars).

    Example:
        >>> Status(role="tuner", state="training", rate_hz=10.0, seq=0, sender="t1", t=0.0).role
        'tuner'
    """

    TYPE: ClassVar[str] = "status"
    role: str
    state: str
    rate_hz: float
    note: str | None = None

    def __post_init__(self) -> None:
        self._check_header()
        _set(self, "role", _choice("Status.role", self.role, ROLES))
        _set(self, "state", _str("Status.state", self.state, MAX_STATE_LEN))
        _set(self, "rate_hz", _float("Status.rate_hz", self.rate_hz, lo=0.0, unit="Hz"))
        if self.note is not None:
            _set(self, "note", _str("Status.note", self.note, MAX_NOTE_LEN, min_len=0))

    def _body(self) -> dict[str, Any]:
        body: dict[str, Any] = {"role": self.role, "state": self.state, "rate_hz": self.rate_hz}
        if self.note is not None:
            body["note"] = self.note
        return body

    @classmethod
    def _from_wire(cls, wire: Mapping[Any, Any]) -> Status:
        return cls(**_pick(wire, *_HEADER_KEYS, "role", "state", "rate_hz"), note=wire.get("note"))


@dataclass(frozen=True, kw_only=True)
class Command(_Message):
    """An operator command to the slave: ``"estop"`` (latched emergency stop: motors off at once)
    or ``"reset"`` (clear a latched e-stop or fault); optional ``reason`` (<= 256 chars).

    Example:
        >>> Command(command="estop", reason="button", seq=1, sender="master", t=0.0).command
        'estop'
    """

    TYPE: ClassVar[str] = "command"
    command: str
    reason: str | None = None

    def __post_init__(self) -> None:
        self._check_header()
        _set(self, "command", _choice("Command.command", self.command, COMMANDS))
        if self.reason is not None:
            _set(self, "reason", _str("Command.reason", self.reason, MAX_NOTE_LEN, min_len=0))

    def _body(self) -> dict[str, Any]:
        body: dict[str, Any] = {"command": self.command}
        if self.reason is not None:
            body["reason"] = self.reason
        return body

    @classmethod
    def _from_wire(cls, wire: Mapping[Any, Any]) -> Command:
        return cls(**_pick(wire, *_HEADER_KEYS, "command"), reason=wire.get("reason"))


Message = Setpoint | State | Gains | Status | Command
"""Any decoded message."""

_TYPES: dict[str, type[_Message]] = {
    cls.TYPE: cls for cls in (Setpoint, State, Gains, Status, Command)
}
_KINDS = ", ".join(repr(k) for k in sorted(_TYPES))
M = TypeVar("M", Setpoint, State, Gains, Status, Command)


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
    return _TYPES[kind]._from_wire(wire)  # type: ignore[return-value]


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
