"""Zenoh key expressions of a cathlab deployment: ``cathlab/<domain>/<role>/<signal>``.

The *domain* separates deployments (and tests) sharing one network: two runs with different
domains never see each other's messages. Key strings are built here and nowhere else.

Example:
    >>> k = Keys("lab1")
    >>> k.setpoint, k.state, k.gains
    ('cathlab/lab1/master/setpoint', 'cathlab/lab1/slave/state', 'cathlab/lab1/tuner/gains')
    >>> k.status("slave"), k.liveliness("slave", "slave-1")
    ('cathlab/lab1/slave/status', 'cathlab/lab1/slave/alive/slave-1')
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cached_property

from net.protocol import ROLES

__all__ = ["PREFIX", "Keys", "check_key_expr", "key_matches"]

PREFIX = "cathlab"
_DOMAIN_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")
_SENDER_RE = re.compile(r"[A-Za-z0-9_.-]{1,64}")
_FORBIDDEN_CHARS = set("#?$ \t\r\n")


@dataclass(frozen=True)
class Keys:
    """The key expressions of one domain; ``domain`` matches ``[A-Za-z0-9_-]{1,64}``.

    Immutable, so each fixed key is built once, on first use, and kept (nodes publish on
    them at the control rate).

    Example:
        >>> Keys("t42").all
        'cathlab/t42/**'
        >>> Keys("a/b")
        Traceback (most recent call last):
        ...
        ValueError: Keys.domain = 'a/b': expected 1..64 characters of [A-Za-z0-9_-]
    """

    domain: str

    def __post_init__(self) -> None:
        if not isinstance(self.domain, str) or not _DOMAIN_RE.fullmatch(self.domain):
            raise ValueError(f"Keys.domain = {self.domain!r}: expected 1..64 characters of [A-Za-z0-9_-]")

    @cached_property
    def root(self) -> str:
        """``cathlab/<domain>``."""
        return f"{PREFIX}/{self.domain}"

    @cached_property
    def all(self) -> str:
        """Every key of the domain: ``cathlab/<domain>/**`` (for recorders and routers)."""
        return f"{self.root}/**"

    @cached_property
    def setpoint(self) -> str:
        """Master → slave setpoints: ``cathlab/<domain>/master/setpoint``."""
        return f"{self.root}/master/setpoint"

    @cached_property
    def state(self) -> str:
        """Slave → everyone state: ``cathlab/<domain>/slave/state``."""
        return f"{self.root}/slave/state"

    @cached_property
    def measurement(self) -> str:
        """Slave device → controller samples when the PID runs beside the master:
        ``cathlab/<domain>/slave/measurement``."""
        return f"{self.root}/slave/measurement"

    @cached_property
    def actuation(self) -> str:
        """Controller → slave device motor commands when the PID runs beside the master:
        ``cathlab/<domain>/master/actuation``."""
        return f"{self.root}/master/actuation"

    @cached_property
    def gains(self) -> str:
        """Tuner → slave gain updates: ``cathlab/<domain>/tuner/gains``."""
        return f"{self.root}/tuner/gains"

    def command(self, role: str) -> str:
        """Operator commands (e-stop, reset) sent by ``role``: ``cathlab/<domain>/<role>/command``;
        the slave listens on ``role="*"``.

        Example:
            >>> Keys("d").command("master")
            'cathlab/d/master/command'
        """
        return f"{self.root}/{_role(role)}/command"

    def status(self, role: str) -> str:
        """Heartbeats of ``role``: ``cathlab/<domain>/<role>/status``; ``role="*"`` for all.

        Example:
            >>> Keys("d").status("*")
            'cathlab/d/*/status'
        """
        return f"{self.root}/{_role(role)}/status"

    def liveliness(self, role: str, sender: str) -> str:
        """Liveliness token of one node: ``cathlab/<domain>/<role>/alive/<sender>``.

        ``sender`` matches ``[A-Za-z0-9_.-]{1,64}``, or is ``"*"`` to watch every node of a role.

        Example:
            >>> Keys("d").liveliness("master", "*")
            'cathlab/d/master/alive/*'
        """
        if sender != "*" and (not isinstance(sender, str) or not _SENDER_RE.fullmatch(sender)):
            raise ValueError(
                f"Keys.liveliness sender = {sender!r}: expected 1..64 characters of [A-Za-z0-9_.-] or '*'"
            )
        return f"{self.root}/{_role(role)}/alive/{sender}"


def _role(role: str) -> str:
    if role != "*" and role not in ROLES:
        choices = ", ".join(repr(r) for r in ROLES)
        raise ValueError(f"role = {role!r}: expected one of {choices} or '*'")
    return role


def check_key_expr(key: str, wildcards: bool = True) -> str:
    """Validate a key expression (Zenoh syntax, whole-chunk ``*`` / ``**`` wildcards only).

    Returns ``key``; raises ``ValueError`` naming the problem.

    Example:
        >>> check_key_expr("cathlab/d/**")
        'cathlab/d/**'
        >>> check_key_expr("a//b")
        Traceback (most recent call last):
        ...
        ValueError: key = 'a//b': expected non-empty chunks separated by single '/'
    """
    if not isinstance(key, str) or not key:
        raise ValueError(f"key = {key!r}: expected a non-empty str")
    bad = sorted(set(key) & _FORBIDDEN_CHARS)
    if bad:
        raise ValueError(f"key = {key!r}: expected no characters among {bad!r}")
    chunks = key.split("/")
    if any(not c for c in chunks):
        raise ValueError(f"key = {key!r}: expected non-empty chunks separated by single '/'")
    for chunk in chunks:
        if "*" in chunk and chunk not in ("*", "**"):
            raise ValueError(f"key = {key!r}: expected '*' and '**' only as whole chunks")
        if chunk in ("*", "**") and not wildcards:
            raise ValueError(f"key = {key!r}: expected a concrete key (no wildcards) here")
    return key


def key_matches(pattern: str, key: str) -> bool:
    """Whether concrete ``key`` is matched by ``pattern`` (``*`` = one chunk, ``**`` = any).

    Example:
        >>> key_matches("cathlab/*/slave/**", "cathlab/d/slave/state")
        True
        >>> key_matches("cathlab/*/slave", "cathlab/d/slave/state")
        False
    """
    return _match(pattern.split("/"), key.split("/"))


def _match(pat: list[str], chunks: list[str]) -> bool:
    if not pat:
        return not chunks
    head = pat[0]
    if head == "**":
        return any(_match(pat[1:], chunks[i:]) for i in range(len(chunks) + 1))
    if not chunks:
        return False
    return (head == "*" or head == chunks[0]) and _match(pat[1:], chunks[1:])
