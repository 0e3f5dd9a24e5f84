"""One direction's network impairment profile (:class:`Impairments`): the values the channel
model of :mod:`net.channel` applies, validated at construction, with their units and meanings
(``cathlab params`` lists them).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np

__all__ = ["JITTER_DISTS", "LINKS", "MAX_DELAY_S", "Impairments"]

JITTER_DISTS: tuple[str, ...] = ("uniform", "normal", "pareto")
LINKS: tuple[str, ...] = ("udp", "tcp")
MAX_DELAY_S = 10.0


def _check_float(name: str, value: Any, lo: float, hi: float, unit: str = "") -> float:
    suffix = f" {unit}" if unit else ""
    expected = f"a finite float in [{lo:g}, {hi:g}]{suffix}"
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
        raise ValueError(f"Impairments.{name} = {value!r}: expected {expected}")
    try:
        out = float(value)
    except (OverflowError, TypeError):
        raise ValueError(f"Impairments.{name} = {value!r}: expected {expected}") from None
    if not (math.isfinite(out) and lo <= out <= hi):
        raise ValueError(f"Impairments.{name} = {value!r}: expected {expected}")
    return out


def _check_outages(value: Any, name: str = "outages") -> tuple[tuple[float, float], ...]:
    expected = "a sequence of (start_s, end_s) pairs of finite floats with start < end"
    if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
        raise ValueError(f"Impairments.{name} = {value!r}: expected {expected}")
    out = []
    for i, window in enumerate(value):
        where = f"Impairments.{name}[{i}] = {window!r}"
        try:
            start, end = window
            start, end = float(start), float(end)
        except (TypeError, ValueError):
            raise ValueError(f"{where}: expected {expected}") from None
        if not (math.isfinite(start) and math.isfinite(end) and start < end):
            raise ValueError(f"{where}: expected {expected}")
        out.append((start, end))
    return tuple(out)


def _doc(default: Any, unit: str, why: str) -> Any:
    """A field with its unit and meaning (``cathlab params`` lists them; ranges are checked in
    ``__post_init__``)."""
    return field(default=default, metadata={"unit": unit, "doc": why})


@dataclass(frozen=True, kw_only=True)
class Impairments:
    """One direction's network impairment profile; validated at construction.

    All probabilities are in ``[0, 1]``; ``delay_s`` and ``jitter_s`` in ``[0, 10]`` s;
    ``pareto_shape`` in ``(1, 100]`` (finite mean); ``link`` is ``"udp"`` (a lost message is
    gone) or ``"tcp"`` (it is retransmitted after ``retransmit_s``, then ``rto_s`` doubling, both
    in ``[0, 10]`` s, and delivered in order). See the module docstring for semantics.

    Example:
        >>> Impairments(delay_s=0.1, jitter_s=0.01, loss=0.02).is_none
        False
        >>> Impairments(loss=1.5)
        Traceback (most recent call last):
        ...
        ValueError: Impairments.loss = 1.5: expected a finite float in [0, 1]
    """

    delay_s: float = _doc(0.0, "s", "one-way delay (step 4); the paper's network: 0.1 s")
    jitter_s: float = _doc(0.0, "s", "spread of the delay, drawn per message from jitter_dist "
                           "(reorders messages); the paper's network: 0.01 s")
    jitter_dist: str = _doc("uniform", "", "delay +- jitter uniformly, N(delay, jitter), or "
                            "delay + jitter * Lomax(pareto_shape): one of uniform, normal, pareto")
    pareto_shape: float = _doc(3.0, "", "tail of the pareto jitter, in (1, 100]: mean extra "
                               "delay jitter / (shape - 1)")
    loss: float = _doc(0.0, "", "Bernoulli loss probability per message (step 3)")
    ge_p_good_to_bad: float = _doc(0.0, "", "Gilbert-Elliott bursty loss: probability per "
                                   "message of the link going good -> bad (0: never)")
    ge_p_bad_to_good: float = _doc(1.0, "", "Gilbert-Elliott: probability per message of "
                                   "bad -> good (the mean burst lasts 1 / this messages)")
    ge_loss_bad: float = _doc(1.0, "", "Gilbert-Elliott: loss probability in the bad state")
    ge_loss_good: float = _doc(0.0, "", "Gilbert-Elliott: loss probability in the good state")
    duplicate: float = _doc(0.0, "", "probability that a message arrives twice, each copy with "
                            "its own delay")
    reorder: float = _doc(0.0, "", "probability that a message skips the delay and overtakes "
                          "those in flight (netem's reorder)")
    outages: tuple[tuple[float, float], ...] = _doc((), "s", "windows [start, end) of the "
                                                    "receiver's clock in which nothing arrives")
    active: tuple[tuple[float, float], ...] = _doc((), "s", "windows [start, end) of the "
                                                   "receiver's clock in which delay, jitter, "
                                                   "loss, duplication and reordering apply "
                                                   "(empty: always)")
    link: str = _doc("udp", "", "transport: udp (a lost message is gone) or tcp (a lost message "
                     "arrives retransmit_s late; a lost retransmission waits rto_s, doubling, "
                     "and holds back those behind it)")
    retransmit_s: float = _doc(0.015, "s", "tcp: the delay a first retransmission adds")
    rto_s: float = _doc(0.22, "s", "tcp: the retransmission timeout after a lost retransmission "
                        "(doubling each time)")

    def __post_init__(self) -> None:
        def put(name: str, value: Any) -> None:
            object.__setattr__(self, name, value)

        put("delay_s", _check_float("delay_s", self.delay_s, 0.0, MAX_DELAY_S, "s"))
        put("jitter_s", _check_float("jitter_s", self.jitter_s, 0.0, MAX_DELAY_S, "s"))
        if self.jitter_dist not in JITTER_DISTS:
            raise ValueError(
                f"Impairments.jitter_dist = {self.jitter_dist!r}: expected one of "
                + ", ".join(repr(d) for d in JITTER_DISTS)
            )
        shape = _check_float("pareto_shape", self.pareto_shape, 1.0, 100.0)
        if shape <= 1.0:
            raise ValueError(
                f"Impairments.pareto_shape = {self.pareto_shape!r}: expected a finite float "
                "in (1, 100] (the mean is infinite at 1)"
            )
        put("pareto_shape", shape)
        for name in (
            "loss",
            "ge_p_good_to_bad",
            "ge_p_bad_to_good",
            "ge_loss_bad",
            "ge_loss_good",
            "duplicate",
            "reorder",
        ):
            put(name, _check_float(name, getattr(self, name), 0.0, 1.0))
        put("outages", _check_outages(self.outages))
        put("active", _check_outages(self.active, "active"))
        if self.link not in LINKS:
            raise ValueError(f"Impairments.link = {self.link!r}: expected one of "
                             + ", ".join(repr(k) for k in LINKS))
        put("retransmit_s", _check_float("retransmit_s", self.retransmit_s, 0.0, MAX_DELAY_S, "s"))
        put("rto_s", _check_float("rto_s", self.rto_s, 0.0, MAX_DELAY_S, "s"))

    @classmethod
    def none(cls) -> Impairments:
        """A perfect network.

        Example:
            >>> Impairments.none().is_none
            True
        """
        return cls()

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any]) -> Impairments:
        """Build from a scenario-file mapping; unknown keys are rejected by name.

        Example:
            >>> Impairments.from_mapping({"delay_s": 0.1, "outages": [[1, 2]]}).outages
            ((1.0, 2.0),)
            >>> Impairments.from_mapping({"delay": 0.1})
            Traceback (most recent call last):
            ...
            ValueError: Impairments: unknown key(s) 'delay'; allowed: delay_s, jitter_s, \
jitter_dist, pareto_shape, loss, ge_p_good_to_bad, ge_p_bad_to_good, ge_loss_bad, \
ge_loss_good, duplicate, reorder, outages, active, link, retransmit_s, rto_s
        """
        if not isinstance(mapping, Mapping):
            raise ValueError(f"Impairments: expected a mapping, got {mapping!r}")
        allowed = [f.name for f in fields(cls)]
        unknown = [k for k in mapping if k not in allowed]
        if unknown:
            raise ValueError(
                "Impairments: unknown key(s) "
                + ", ".join(repr(k) for k in unknown)
                + "; allowed: "
                + ", ".join(allowed)
            )
        return cls(**mapping)

    def to_mapping(self) -> dict[str, Any]:
        """Plain-data form (lists for outages), inverse of :meth:`from_mapping`.

        Example:
            >>> m = Impairments(delay_s=0.1).to_mapping()
            >>> Impairments.from_mapping(m) == Impairments(delay_s=0.1)
            True
        """
        out = asdict(self)
        out["outages"] = [list(w) for w in self.outages]
        out["active"] = [list(w) for w in self.active]
        return out

    @property
    def ge_enabled(self) -> bool:
        """Whether the Gilbert–Elliott chain can lose anything."""
        return self.ge_loss_good > 0.0 or (self.ge_p_good_to_bad > 0.0 and self.ge_loss_bad > 0.0)

    @property
    def ge_stationary_loss(self) -> float:
        """Long-run Gilbert–Elliott loss rate ``(r*k_good + p*k_bad) / (p + r)``.

        Example:
            >>> imp = Impairments(ge_p_good_to_bad=0.01, ge_p_bad_to_good=0.09)
            >>> round(imp.ge_stationary_loss, 12)
            0.1
        """
        p, r = self.ge_p_good_to_bad, self.ge_p_bad_to_good
        if p + r == 0.0:  # never leaves the good state it starts in
            return self.ge_loss_good
        return (r * self.ge_loss_good + p * self.ge_loss_bad) / (p + r)

    @property
    def is_none(self) -> bool:
        """Whether this profile changes nothing (the channel then takes its fast path)."""
        return (
            self.delay_s == 0.0
            and self.jitter_s == 0.0
            and self.loss == 0.0
            and not self.ge_enabled
            and self.duplicate == 0.0
            and self.reorder == 0.0
            and not self.outages
        )
