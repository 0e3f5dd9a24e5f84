"""The tuner interface: every tuning period a tuner sees what the loop did and returns gains.

The same object serves the lockstep runner, the Gymnasium env and the tuner process: it never
touches a transport or a clock, it is handed observations.

Example:
    >>> from slave import BASE_GAINS
    >>> t = make_tuner("fixed")
    >>> t.reset({"axial": BASE_GAINS, "rotation": BASE_GAINS})["axial"].kp
    1.2
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from slave import Gains


@dataclass(frozen=True)
class TuningObservation:
    """What happened in the last tuning period (controller units: mm for the axial axis)."""

    t: float
    setpoint_mm: float
    errors_mm: np.ndarray = field(repr=False)
    gains: dict[str, Gains] = field(default_factory=dict)
    #: Mean age (s) of the period's states when they reached the tuner (0 if unknown).
    latency_s: float = 0.0
    #: Fraction of the states expected in the period that did not arrive (0 if unknown).
    state_loss: float = 0.0
    #: Mean age (s) of the measurement each state reports when it was sent (``t - x_t``): the
    #: networked loop's feedback delay with the PID beside the master, else 0.
    loop_latency_s: float = 0.0
    #: The PID sits beside the master (``network.topology = "master"``): the loop crosses the
    #: network. Configuration, not a measurement: known before the first window.
    loop: bool = False


class Tuner(ABC):
    """Chooses PID gains. ``reset`` gives the starting gains, ``update`` may change them."""

    name = "tuner"
    #: Tuning period this tuner needs (s); ``None`` uses the scenario's ``tuner.period_s``.
    period_s: float | None = None
    #: The PID sits beside the master: set by the tuner node from its scenario's topology
    #: before :meth:`reset`, for a tuner that reads it before its first pick.
    loop: bool = False

    @abstractmethod
    def reset(self, gains: dict[str, Gains], *, seed: int | None = None) -> dict[str, Gains]:
        """Start of a run: return the gains to start with (per axis)."""

    def update(self, obs: TuningObservation) -> dict[str, Gains] | None:
        """End of a tuning period: return new gains per axis, or ``None`` to keep them."""
        return None


class FixedTuner(Tuner):
    """Keeps the scenario's gains (the paper's base gains unless the scenario says otherwise)."""

    name = "fixed"

    def __init__(self, gains: dict[str, Gains] | None = None) -> None:
        self._gains = gains

    def reset(self, gains: dict[str, Gains], *, seed: int | None = None) -> dict[str, Gains]:
        return dict(self._gains or gains)


_REGISTRY: dict[str, type[Tuner]] = {"fixed": FixedTuner}


def register(name: str, cls: type[Tuner]) -> None:
    """Make ``cls`` known to :func:`make_tuner` as ``name`` (a name is registered once)."""
    if not (isinstance(cls, type) and issubclass(cls, Tuner)):
        raise TypeError(f"register({name!r}, {cls!r}): expected a Tuner subclass")
    if _REGISTRY.get(name, cls) is not cls:
        raise ValueError(f"tuner name {name!r} is already registered to {_REGISTRY[name].__name__}")
    _REGISTRY[name] = cls


def known_tuners() -> tuple[str, ...]:
    return tuple(_REGISTRY)


def make_tuner(name: str, **kwargs) -> Tuner:
    """A tuner by name; an unknown name raises ``ValueError`` listing the known ones."""
    try:
        cls = _REGISTRY[name]
    except KeyError:
        raise ValueError(
            f"tuner {name!r} is not known: expected one of {', '.join(_REGISTRY)}"
        ) from None
    return cls(**kwargs)
