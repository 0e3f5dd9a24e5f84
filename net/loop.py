"""The networked-loop messages: what crosses the network when the PID runs beside the master.

In the master-side topology (``network.topology = "master"``, the teleoperation systems the
paper cites) the slave device only senses and actuates; the PID runs on the operator's side, so
every control period a :class:`Measurement` goes device -> controller and an :class:`Actuation`
goes controller -> device, each through its direction's channel model. In the card's topology
(the PID on the slave) neither is sent.

Example:
    >>> from net.protocol import decode
    >>> m = Measurement(x=1e-4, theta=0.0, x_true=1.01e-4, xdot=0.0, theta_true=0.0,
    ...                 thetadot=0.0, sim_t=0.5, seq=1, sender="device", t=0.5)
    >>> decode(m.encode(), Measurement).x
    0.0001
    >>> decode(Actuation(ux=0.2, utheta=0.0, seq=1, sender="ctl", t=0.5).encode()).ux
    0.2
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from net.wire import (
    _HEADER_KEYS,
    _MISSING,
    MAX_SENDER_LEN,
    MAX_UINT,
    _finite,
    _float,
    _Message,
    _optional_float,
    _pick,
    _set,
)

__all__ = ["Actuation", "Measurement"]

_TRUTH = ("x_true", "xdot", "theta_true", "thetadot")
_CHECKED = ("x", "theta", *_TRUTH, "sim_t", "t")


@dataclass(frozen=True, kw_only=True)
class Measurement(_Message):
    """One sample of the slave device: the encoder readings the PID uses (``x`` [m], ``theta``
    [rad]) and the simulator's ground truth at the same instant (``x_true``, ``xdot``,
    ``theta_true``, ``thetadot``, optional ``tip_x``; the controller reports them in its State),
    taken at device simulation time ``sim_t`` >= 0 s. Every float finite.
    """

    TYPE: ClassVar[str] = "measurement"
    x: float
    theta: float
    x_true: float
    xdot: float
    theta_true: float
    thetadot: float
    sim_t: float
    tip_x: float | None = None

    def __post_init__(self) -> None:
        self._check_header()
        for name, unit in (("x", "m"), ("theta", "rad"), ("x_true", "m"), ("xdot", "m/s"),
                           ("theta_true", "rad"), ("thetadot", "rad/s")):
            _set(self, name, _float(f"Measurement.{name}", getattr(self, name), unit=unit))
        _set(self, "sim_t", _float("Measurement.sim_t", self.sim_t, lo=0.0, unit="s"))
        _set(self, "tip_x", _optional_float("Measurement.tip_x", self.tip_x))

    @classmethod
    def make(cls, **fields: Any) -> Measurement:
        """A Measurement built without re-validation when every float is a finite Python float
        (the device's case at 1 kHz), else by the validating constructor. Same result."""
        g = fields.get
        ok = (type(g("seq")) is int and g("seq") >= 0 and type(g("sender")) is str
              and 0 < len(g("sender")) <= MAX_SENDER_LEN and (g("tip_x") is None or _finite(g("tip_x"))))
        if ok:
            for n in _CHECKED:
                if not _finite(g(n)):
                    ok = False
                    break
        if ok and fields["sim_t"] >= 0.0:
            obj = object.__new__(cls)
            obj.__dict__.update({"tip_x": None, **fields})
            return obj
        return cls(**fields)

    def _body(self) -> dict[str, Any]:
        body = {"x": self.x, "theta": self.theta, "sim_t": self.sim_t,
                **{name: getattr(self, name) for name in _TRUTH}}
        if self.tip_x is not None:
            body["tip_x"] = self.tip_x
        return body

    @classmethod
    def _from_wire(cls, wire: Mapping[Any, Any]) -> Measurement:
        # Fast path (1 kHz): exact wire types, all finite -> built without re-validation.
        g = wire.get
        names = ("x", "theta", *_TRUTH, "t")
        values = {n: g(n) for n in names}
        seq, sender, sim_t, tip = g("seq"), g("sender"), g("sim_t"), g("tip_x")
        if (all(_finite(v) for v in values.values()) and _finite(sim_t) and sim_t >= 0.0
                and (tip is None or _finite(tip)) and type(seq) is int and 0 <= seq <= MAX_UINT
                and type(sender) is str and 0 < len(sender) <= MAX_SENDER_LEN):
            obj = object.__new__(cls)
            values.update(seq=seq, sender=sender, sim_t=sim_t, tip_x=tip)
            for name, value in values.items():
                object.__setattr__(obj, name, value)
            return obj
        kwargs = _pick(wire, *_HEADER_KEYS, "x", "theta", *_TRUTH)
        kwargs["sim_t"] = wire.get("sim_t", _MISSING)
        kwargs["tip_x"] = wire.get("tip_x")
        return cls(**kwargs)


@dataclass(frozen=True, kw_only=True)
class Actuation(_Message):
    """One control output for the slave device's motors: axial force ``ux`` [N] and roller
    torque ``utheta`` [N·m], finite (the device saturates them at its own limits)."""

    TYPE: ClassVar[str] = "actuation"
    ux: float
    utheta: float

    def __post_init__(self) -> None:
        self._check_header()
        _set(self, "ux", _float("Actuation.ux", self.ux, unit="N"))
        _set(self, "utheta", _float("Actuation.utheta", self.utheta, unit="N·m"))

    @classmethod
    def make(cls, *, ux: Any, utheta: Any, seq: Any, sender: Any, t: Any) -> Actuation:
        """An Actuation built without re-validation when the fields have their exact types
        and are finite (the controller's case at 1 kHz), else by the validating constructor."""
        if (_finite(ux) and _finite(utheta) and _finite(t) and type(seq) is int
                and 0 <= seq <= MAX_UINT and type(sender) is str
                and 0 < len(sender) <= MAX_SENDER_LEN):
            obj = object.__new__(cls)
            obj.__dict__.update(ux=ux, utheta=utheta, seq=seq, sender=sender, t=t)
            return obj
        return cls(ux=ux, utheta=utheta, seq=seq, sender=sender, t=t)

    def _body(self) -> dict[str, Any]:
        return {"ux": self.ux, "utheta": self.utheta}

    @classmethod
    def _from_wire(cls, wire: Mapping[Any, Any]) -> Actuation:
        g = wire.get
        ux, ut, seq, sender, t = g("ux"), g("utheta"), g("seq"), g("sender"), g("t")
        if (_finite(ux) and _finite(ut) and _finite(t) and type(seq) is int
                and 0 <= seq <= MAX_UINT and type(sender) is str and 0 < len(sender) <= MAX_SENDER_LEN):
            obj = object.__new__(cls)
            for name, value in (("ux", ux), ("utheta", ut), ("seq", seq), ("sender", sender),
                                ("t", t)):
                object.__setattr__(obj, name, value)
            return obj
        return cls(**_pick(wire, *_HEADER_KEYS, "ux", "utheta"))

