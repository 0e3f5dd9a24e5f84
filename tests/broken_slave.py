"""``python tests/broken_slave.py KIND ARGS...``: ``cathlab slave ARGS`` with one of its safeties
switched off by monkeypatching, for the test that proves the fault suite's criteria catch it
(``tests/test_broken_slaves.py``). Test-only: nothing here ships, and nothing in the product can
switch these off.

KIND:

* ``stale``: the sequence guard accepts every setpoint (reordered and replayed ones too);
* ``nan``: the finite-value guards on the setpoint path are gone (the wire decoder, the core's
  setpoint check, the PID's input check, the State's check), so a NaN setpoint reaches the PID
  and its NaN output the actuator;
* ``no-watchdog``: the setpoint watchdog never fires (the last setpoint is always fresh);
* ``no-gain-bounds``: gain sets are applied whatever their values (bounds unchecked);
* ``leak``: every control tick keeps 2 kB it never frees (the soak's memory criterion,
  ``tests/test_soak.py``).
"""

from __future__ import annotations

import sys
from pathlib import Path
from types import SimpleNamespace

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def stale() -> None:
    from slave.node import SequenceGuard

    SequenceGuard.accept = lambda self, sender, seq, now: True


def nan() -> None:
    import math

    import msgpack

    import slave.core
    import slave.node
    import slave.pid
    from net import ProtocolError, Setpoint, State
    from net.messages import _STATE_DEFAULTS, AxisGains

    real_decode = slave.node.decode

    def decode(payload: bytes, cls):
        if cls is not Setpoint:
            return real_decode(payload, cls)
        try:  # the fields, unchecked
            m = msgpack.unpackb(payload)
            obj = object.__new__(Setpoint)
            obj.__dict__.update(x=float(m["x"]), theta=float(m["theta"]), seq=int(m["seq"]),
                                sender=str(m["sender"]), t=float(m["t"]))
            return obj
        except Exception as exc:  # noqa: BLE001 - garbage is still refused as garbage
            raise ProtocolError(f"undecodable: {exc}") from None

    def make(cls, *, gains_axial, gains_rotation, **fields):
        obj = object.__new__(cls)
        ga, gr = (g if isinstance(g, AxisGains) else AxisGains(kp=g[0], ki=g[1], kd=g[2])
                  for g in (gains_axial, gains_rotation))  # the slave hands its pairs as is
        obj.__dict__.update(_STATE_DEFAULTS, **fields, gains_axial=ga, gains_rotation=gr)
        return obj

    trusting = SimpleNamespace(**{**vars(math), "isfinite": lambda v: True})
    slave.node.decode = decode
    slave.core.math = trusting   # SlaveCore.set_setpoint's check
    slave.pid.math = trusting    # Pid.update's check
    State.make = classmethod(make)


def no_watchdog() -> None:
    from slave.safety import Supervisor

    update = Supervisor.update

    def always_fresh(self, now, **kw):
        if self._last_setpoint is not None:
            self._last_setpoint = now
        return update(self, now, **kw)

    Supervisor.update = always_fresh


def no_gain_bounds() -> None:
    from slave.pid import GainBounds

    GainBounds.check = lambda self, gains: gains


def leak() -> None:
    from slave.node import SlaveNode

    step, kept = SlaveNode.step, []

    def leaking(self, now):
        kept.append(bytearray(2048))
        return step(self, now)

    SlaveNode.step = leaking


BREAKS = {"stale": stale, "nan": nan, "no-watchdog": no_watchdog,
          "no-gain-bounds": no_gain_bounds, "leak": leak}


def main(argv: list[str]) -> int:
    BREAKS[argv[0]]()
    from cathlab.cli import main as cathlab

    return cathlab(["slave", *argv[1:]])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
