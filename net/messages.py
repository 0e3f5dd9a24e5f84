"""The operation messages: setpoints, state, gains, status heartbeats and operator commands.

Each is a frozen dataclass validated on construction (and on decoding, by :mod:`net.protocol`);
a bad field raises :class:`~net.wire.ProtocolError` naming it. The wire layout of each is in
docs/PROTOCOL.md.

Example:
    >>> Setpoint(x=1e-4, theta=0.0, seq=1, sender="master", t=0.0).x
    0.0001
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from net.wire import (
    _HEADER_KEYS,
    _MISSING,
    COMMANDS,
    MAX_NOTE_LEN,
    MAX_SENDER_LEN,
    MAX_SOURCE_LEN,
    MAX_STATE_LEN,
    MAX_UINT,
    MODES,
    ROLES,
    SETPOINT_THETA_LIMIT_RAD,
    SETPOINT_X_LIMIT_M,
    AxisGains,
    _axis_gains,
    _choice,
    _fast_gains,
    _finite,
    _float,
    _gains_map,
    _int,
    _Message,
    _optional_float,
    _pick,
    _set,
    _str,
)

__all__ = ["Command", "Gains", "Setpoint", "State", "Status"]


@dataclass(frozen=True, kw_only=True)
class Setpoint(_Message):
    """A master command: axial position ``x`` [m] and rotation ``theta`` [rad].

    ``|x| <= 0.5`` m and ``|theta| <= 4*pi`` rad, both finite.

    Example:
        >>> from net.protocol import decode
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
    def make(cls, *, x: Any, theta: Any, seq: Any, sender: Any, t: Any) -> Setpoint:
        """A Setpoint built without re-validation when every field has its exact type and is
        in range (the master's common case), else by the validating constructor, which names
        what is wrong. Same result either way.

        Example:
            >>> Setpoint.make(x=1e-4, theta=0.0, seq=1, sender="m", t=0.0).x
            0.0001
        """
        if (type(x) is float and type(theta) is float and type(seq) is int and type(t) is float
                and type(sender) is str
                and -SETPOINT_X_LIMIT_M <= x <= SETPOINT_X_LIMIT_M
                and -SETPOINT_THETA_LIMIT_RAD <= theta <= SETPOINT_THETA_LIMIT_RAD
                and 0 <= seq <= MAX_UINT and 0 < len(sender) <= MAX_SENDER_LEN
                and -math.inf < t < math.inf):
            obj = object.__new__(cls)
            obj.__dict__.update(x=x, theta=theta, seq=seq, sender=sender, t=t)
            return obj
        return cls(x=x, theta=theta, seq=seq, sender=sender, t=t)

    @classmethod
    def _from_wire(cls, wire: Mapping[Any, Any]) -> Setpoint:
        # Fast path for the 1 kHz case: exact wire types, all in range -> no re-validation.
        # Anything else takes the validating constructor, which names what is wrong.
        g = wire.get
        return cls.make(x=g("x", _MISSING), theta=g("theta", _MISSING), seq=g("seq", _MISSING),
                        sender=g("sender", _MISSING), t=g("t", _MISSING))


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
#: Optional float fields of State (absent or nil on the wire when unknown).
_STATE_OPTIONAL = ("sp_x", "sp_theta", "x_t")
#: Floats :meth:`State.make` checks before building a State directly, and those of them that
#: may be ``None``.
_STATE_CHECKED = (*_STATE_FLOATS, "t", "sim_t", "tip_x", "sp_loss", *_STATE_OPTIONAL)
_STATE_NULLABLE = frozenset(("tip_x", "sp_loss", *_STATE_OPTIONAL))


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
    the slave, in [0, 1] (optional). ``sp_x`` [m] and ``sp_theta`` [rad] are the target the
    loop is tracking (the newest valid setpoint after the soft-limit clamp, or the position held
    by the safety supervisor; optional), so ``ex = sp_x - x``. ``x``, ``xdot``, ``theta``,
    ``thetadot`` and ``tip_x`` are the simulator's ground truth; ``x_t`` (optional) is the
    sender-clock time at which they were sampled when that is not ``t`` (the PID beside the
    master: the device's sample arrives late).

    Example:
        >>> g = AxisGains(kp=1.2, ki=1.0, kd=0.01)
        >>> st = State(x=0.0, xdot=0.0, theta=0.0, thetadot=0.0, ex=0.0, etheta=0.0, ux=0.0,
        ...            utheta=0.0, gains_axial=g, gains_rotation=g, sp_seq=-1, stale_drops=0,
        ...            rejects=0, sim_t=0.0, seq=0, sender="slave", t=0.0)
        >>> from net.protocol import decode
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
    sp_x: float | None = None
    sp_theta: float | None = None
    x_t: float | None = None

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
        for name in _STATE_OPTIONAL:
            _set(self, name, _optional_float(f"State.{name}", getattr(self, name)))

    @property
    def sample_t(self) -> float:
        """When ``x`` was sampled, on the sender's clock (``x_t`` if given, else ``t``)."""
        return self.t if self.x_t is None else self.x_t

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
        for name in _STATE_OPTIONAL:
            v = getattr(self, name)
            if v is not None:
                body[name] = v
        return body

    @classmethod
    def make(cls, *, gains_axial: Any, gains_rotation: Any, **fields: Any) -> State:
        """A State from its fields as the slave holds them at the control rate (gains as
        ``[kp, ki, kd]``, or an :class:`AxisGains`, which is validated and immutable and so
        taken as it is: a sender may pass the same one in every State). When every float -
        positions, errors, outputs, gains, times - is a finite Python float, the gains within
        ``[0, 1000]`` and the mode known, it is built directly (the slave's counters and ids
        come from its own code); otherwise the validating constructor decides, so a NaN or a
        bad value still raises naming the field. Same result as the constructor either way
        (tested).

        Example:
            >>> st = State.make(x=0.0, xdot=0.0, theta=0.0, thetadot=0.0, ex=0.0, etheta=0.0,
            ...                 ux=0.0, utheta=0.0, gains_axial=[1.0, 0.5, 0.1],
            ...                 gains_rotation=[1.0, 0.5, 0.1], sp_seq=-1, stale_drops=0,
            ...                 rejects=0, sim_t=0.0, seq=1, sender="s", t=0.0)
            >>> st.gains_axial.ki
            0.5
        """
        ga, gr = _fast_gains(gains_axial), _fast_gains(gains_rotation)
        ok = ga is not None and gr is not None and fields.get("mode", "running") in MODES
        if ok:
            for name in _STATE_CHECKED:
                v = fields.get(name)
                if v is None and name in _STATE_NULLABLE:
                    continue
                if type(v) is not float or v - v != 0.0:  # not a finite float
                    ok = False
                    break
        if not ok or fields.get("sim_t", -1.0) < 0.0 or not (
                0.0 <= (fields.get("sp_loss") or 0.0) <= 1.0):
            return cls(gains_axial=gains_axial, gains_rotation=gains_rotation, **fields)
        obj = object.__new__(cls)
        obj.__dict__.update(_STATE_DEFAULTS, **fields, gains_axial=ga, gains_rotation=gr)
        return obj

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
        for name in _STATE_OPTIONAL:
            kwargs[name] = wire.get(name)
        gains = _gains_map("State.gains", wire)
        kwargs["gains_axial"] = gains.get("axial", _MISSING)
        kwargs["gains_rotation"] = gains.get("rotation", _MISSING)
        return cls(**kwargs)


#: The State fields with defaults, as the constructor fills them in.
_STATE_DEFAULTS = {"tip_x": None, "mode": "running", "sp_sender": None, "sp_loss": None,
                   **dict.fromkeys(_STATE_OPTIONAL)}


def _state_fast(cls: type[State], wire: Mapping[Any, Any]) -> State | None:
    """The State decoder's fast path: a message with exactly the wire types, every value in
    range, is built without the validating constructor (same result, about 2x quicker: the
    tuner, the master and the lockstep runner decode every state). Anything else returns
    None and takes the validating path, which names what is wrong."""
    g = wire.get
    values = {name: g(name) for name in _STATE_FLOATS}
    for v in values.values():
        if type(v) is not float or v - v != 0.0:  # not a finite float (nan - nan is nan)
            return None
    seq, sender, t, sim_t = g("seq"), g("sender"), g("t"), g("sim_t")
    sp_seq, stale, rejects = g("sp_seq"), g("stale_drops"), g("rejects")
    tip_x, mode, sp_sender, sp_loss = g("tip_x"), g("mode", "running"), g("sp_sender"), g("sp_loss")
    gains = g("gains")
    opt = {name: g(name) for name in _STATE_OPTIONAL}
    for v in opt.values():
        if v is not None and (type(v) is not float or v - v != 0.0):
            return None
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
                  gains_axial=axial, gains_rotation=rotation, **opt)
    obj.__dict__.update(values)  # a frozen dataclass's fields live in its __dict__
    return obj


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
