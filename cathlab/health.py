"""``cathlab health ROLE``: is one node of a deployment alive, by its own signs of life?

The container healthchecks of ``compose.yaml`` run it as ``python -m cathlab.health ROLE ...``
(it imports Zenoh and the wire schema only, not the simulator: a check costs ~0.2 s of CPU).

* ``router``: a Zenoh client session to ``--connect`` opens, i.e. the router itself completes
  the Zenoh handshake (with TLS, its client certificate and the ``router`` user's password in
  the secure profile). A socket that merely accepts is not enough.
* ``slave``, ``master``, ``tuner``: the node's own liveliness token
  ``cathlab/<domain>/<role>/alive/*`` answers a liveliness query, **and** a message the node
  keeps publishing arrives within ``--max-age`` seconds: the slave's State (every control
  period), the master's setpoints (``publish_hz``), the tuner's gains (republished every
  second). So a slave whose loop hangs while its Zenoh threads still hold the token is
  unhealthy, and so is one that lost its router.

Security flags default to the same ``CATHLAB_TLS_*`` / ``CATHLAB_USER`` /
``CATHLAB_PASSWORD_FILE`` variables as the node's own, so a check in the node's container
authenticates as the node. Exit status: 0 healthy, 1 not (one line on stderr says why), 2 bad
input (one line naming the value).

Example:
    >>> build_parser().parse_args(["slave", "--domain", "lab"]).max_age
    2.5
"""

from __future__ import annotations

import argparse
import sys
import time

from cathlab.certs import SECURITY_ENV, add_security_args

#: What each node role publishes continuously (key attribute of :class:`net.Keys`).
FRESH = {"slave": "state", "master": "setpoint", "tuner": "gains"}
ROLES = ("router", *FRESH)
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


class Unhealthy(Exception):
    """The node is not healthy; the message says why."""


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (0.0 < value <= 600.0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a time in (0, 600] s")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cathlab health",
                                description="Exit 0 if the node is alive by its own signs of "
                                "life (router: a Zenoh session opens; slave/master/tuner: its "
                                "liveliness token and a fresh message), else 1.")
    p.add_argument("role", choices=ROLES)
    p.add_argument("--connect", default=DEFAULT_CONNECT, metavar="ENDPOINT",
                   help=f"the router to ask (default {DEFAULT_CONNECT})")
    p.add_argument("--domain", default="cathlab", help="key prefix cathlab/<domain>/... "
                   "(default cathlab)")
    p.add_argument("--max-age", type=_positive, default=2.5, metavar="S",
                   help="a node's message must arrive within S s (default 2.5)")
    p.add_argument("--timeout", type=_positive, default=5.0, metavar="S",
                   help="give up connecting after S s (default 5)")
    add_security_args(p)
    return p


def _security(args: argparse.Namespace):
    from net.security import SecurityConfig

    values = {k: getattr(args, k, None) for k in SECURITY_ENV}
    if not any(values.values()):
        return None
    return SecurityConfig.from_files(ca=values["tls_ca"], cert=values["tls_cert"],
                                     key=values["tls_key"], user=values["user"],
                                     password_file=values["password_file"])


def check(role: str, *, connect: str, domain: str = "cathlab", max_age_s: float = 2.5,
          timeout_s: float = 5.0, security=None) -> str:
    """Return a one-line description of what proved ``role`` alive, or raise :class:`Unhealthy`.

    ``security`` is a :class:`net.security.SecurityConfig` (or None for plain TCP).
    """
    from net import Keys, ZenohBus, ZenohConfig, decode
    from net.bus import BusConnectError
    from net.protocol import ProtocolError

    if role not in ROLES:
        raise ValueError(f"role = {role!r}: expected one of {', '.join(ROLES)}")
    keys = Keys(domain)  # a bad domain is bad input, before any connection
    cfg = ZenohConfig(mode="client", connect=(connect,), connect_timeout_s=timeout_s,
                      security=security)
    t0 = time.monotonic()
    try:
        bus = ZenohBus(cfg)
    except BusConnectError as exc:
        raise Unhealthy(f"{role}: {exc}") from None
    with bus:
        if role == "router":
            return f"router: a Zenoh session to {connect} opened in {time.monotonic() - t0:.2f} s"
        key = getattr(keys, FRESH[role])
        inbox = bus.subscribe(key)
        tokens = [str(r.ok.key_expr)
                  for r in bus.session.liveliness().get(keys.liveliness(role, "*"), timeout=timeout_s)
                  if r.ok is not None]
        if not tokens:
            raise Unhealthy(f"{role}: no liveliness token {keys.liveliness(role, '*')} on {connect}")
        deadline = time.monotonic() + max_age_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise Unhealthy(f"{role}: token {tokens[0]} is there, but no {FRESH[role]} message "
                                f"on {key} within {max_age_s:g} s (is its loop stuck?)")
            inbox.wait(left)
            for payload in inbox.drain(time.monotonic()):
                try:
                    decode(payload)
                except ProtocolError:
                    continue  # not a valid message: keep waiting for one
                return (f"{role}: token {tokens[0]}, and a {FRESH[role]} message "
                        f"{time.monotonic() - t0:.2f} s after connecting")


def main(argv: list[str] | None = None) -> int:
    """``cathlab health ...``; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        security = _security(args)
        line = check(args.role, connect=args.connect, domain=args.domain, max_age_s=args.max_age,
                     timeout_s=args.timeout, security=security)
    except Unhealthy as exc:
        print(f"cathlab health: {exc}", file=sys.stderr)
        return 1
    except (OSError, ValueError) as exc:
        print(f"cathlab health: error: {exc}", file=sys.stderr)
        return 2
    print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
