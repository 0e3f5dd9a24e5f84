"""Security of a cathlab Zenoh network: TLS (mutual), user/password and access control.

:class:`SecurityConfig` is a value object holding the files and credentials of one process;
:meth:`SecurityConfig.apply` writes them into a ``zenoh.Config`` (eclipse-zenoh 1.10 keys):

=========================================  ==========================================
``transport/link/tls/root_ca_certificate``  the CA that signed the other side
``transport/link/tls/listen_certificate``   router: its server certificate (+ ``listen_private_key``)
``transport/link/tls/connect_certificate``  client: its client certificate (+ ``connect_private_key``)
``transport/link/tls/enable_mtls``          both sides: client certificates are required / sent
``transport/link/protocols``                ``["tls"]``: no plain-TCP link can be opened or accepted
``transport/auth/usrpwd/user``, ``password``  client: its credentials
``transport/auth/usrpwd/dictionary_file``   router: ``user:password`` lines it accepts
``access_control``                          router: :func:`acl_rules`
=========================================  ==========================================

:func:`acl_rules` builds the router's access-control block. Default **deny**; each role (one
subject = its user name AND, with mTLS, its certificate's common name) may

* declare subscribers, liveliness subscribers and liveliness queries on ``cathlab/<d>/**``,
  and receive (egress) every put and liveliness token there;
* put and declare liveliness tokens (ingress) only under its own ``cathlab/<d>/<role>/**``:
  so only the master's user may put ``cathlab/*/master/setpoint`` and only the tuner's user
  ``cathlab/*/tuner/gains``. Two explicit deny rules say the same again for the other roles
  (an explicit deny wins over any allow, so this holds even if the default is flipped).

Example:
    >>> acl = acl_rules()
    >>> acl["default_permission"], [s["id"] for s in acl["subjects"]]
    ('deny', ['master', 'slave', 'tuner'])
    >>> "pw" in repr(SecurityConfig(user="master", password="pw"))  # never printed
    False
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import zenoh

__all__ = ["ROLES", "SecurityConfig", "acl_rules", "read_secret"]

#: The roles that get a certificate, a user and a password (``cathlab certs``).
ROLES = ("master", "slave", "tuner")

#: What every role may do on the whole domain (both flows through the router).
_READ = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
#: What a role may *send into* the router only under its own ``cathlab/<d>/<role>/**``.
_WRITE = ["put", "liveliness_token"]


def read_secret(path: str | os.PathLike[str]) -> str:
    """The first line of a secret file, without its newline (a password file)."""
    text = Path(path).read_text()
    secret = text.splitlines()[0] if text else ""
    if not secret:
        raise ValueError(f"{path}: empty secret file")
    return secret


def _file(name: str, value: str | None) -> None:
    if value is None:
        return
    try:
        if not Path(value).is_file():
            raise ValueError(f"SecurityConfig.{name} = {value!r}: no such file")
        with open(value, "rb"):
            pass
    except PermissionError:
        # The files of `cathlab certs` are 0600 and their folders 0700: only their owner reads them.
        raise ValueError(f"SecurityConfig.{name} = {value!r}: not readable by this process (uid "
                         f"{os.getuid()}); run it as the files' owner (with compose: "
                         "CATHLAB_UID=$(id -u) CATHLAB_GID=$(id -g))") from None


@dataclass(frozen=True, kw_only=True)
class SecurityConfig:
    """TLS files, credentials and access-control rules of one Zenoh session.

    ``ca`` is the root CA certificate (PEM) that signed the other side; ``cert``/``key`` this
    process' own certificate and private key (a router's server certificate, a client's client
    certificate); ``user``/``password`` a client's credentials (the password is not in the
    repr); ``users_file`` a router's ``user:password`` dictionary; ``mtls`` asks for and sends
    client certificates (default on whenever ``cert`` is set); ``access_control`` a router's
    ``access_control`` block (see :func:`acl_rules`). Every path must exist.

    Example:
        >>> import zenoh
        >>> cfg = zenoh.Config()
        >>> SecurityConfig(user="tuner", password="s3cret").apply(cfg, "client")
        >>> cfg.get_json("transport/auth/usrpwd/user")
        '"tuner"'
    """

    ca: str | None = None
    cert: str | None = None
    key: str | None = None
    user: str | None = None
    password: str | None = field(default=None, repr=False)
    users_file: str | None = None
    mtls: bool = True
    access_control: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        for name in ("ca", "cert", "key", "users_file"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, os.fspath(value))
            _file(name, getattr(self, name))
        if (self.cert is None) != (self.key is None):
            raise ValueError(f"SecurityConfig.cert = {self.cert!r}, key = {self.key!r}: give both or neither")
        if (self.user is None) != (self.password is None):
            raise ValueError(f"SecurityConfig.user = {self.user!r}: a user needs a password and vice versa")
        if self.user is not None and (not self.user or ":" in self.user):
            raise ValueError(f"SecurityConfig.user = {self.user!r}: expected a non-empty name without ':'")
        if self.access_control is not None and not isinstance(self.access_control, Mapping):
            raise ValueError(f"SecurityConfig.access_control = {self.access_control!r}: expected a mapping")

    @property
    def tls(self) -> bool:
        """Whether links are TLS (a CA or a certificate is configured)."""
        return self.ca is not None or self.cert is not None

    @classmethod
    def from_files(cls, *, ca: str | None = None, cert: str | None = None, key: str | None = None,
                   user: str | None = None, password_file: str | None = None) -> SecurityConfig:
        """A client's configuration, the password read from ``password_file``."""
        password = read_secret(password_file) if password_file is not None else None
        return cls(ca=ca, cert=cert, key=key, user=user, password=password)

    @classmethod
    def router(cls, folder: str | os.PathLike[str], *, domain: str = "*",
               roles: Sequence[str] = ROLES) -> SecurityConfig:
        """The router's configuration from a ``cathlab certs`` router folder (``ca.pem``,
        ``cert.pem``, ``key.pem``, ``users.txt``) with :func:`acl_rules` for ``roles``."""
        d = Path(folder)
        if not d.is_dir():
            raise ValueError(f"router security folder {str(d)!r}: no such folder "
                             "(make it with cathlab certs)")
        return cls(ca=str(d / "ca.pem"), cert=str(d / "cert.pem"), key=str(d / "key.pem"),
                   users_file=str(d / "users.txt"),
                   access_control=acl_rules(roles, domain=domain, cert_names=True))

    def apply(self, config: zenoh.Config, mode: str) -> None:
        """Insert this configuration into ``config`` for a session of ``mode``."""
        if mode not in ("client", "peer", "router"):
            raise ValueError(f"SecurityConfig.apply(mode={mode!r}): expected client, peer or router")

        def put(key: str, value: Any) -> None:
            config.insert_json5(key, json.dumps(value))

        tls = "transport/link/tls/"
        if self.tls:
            put("transport/link/protocols", ["tls"])
        if self.ca is not None:
            put(tls + "root_ca_certificate", self.ca)
        if self.cert is not None:
            if mode in ("router", "peer"):
                put(tls + "listen_certificate", self.cert)
                put(tls + "listen_private_key", self.key)
            if mode in ("client", "peer"):
                put(tls + "connect_certificate", self.cert)
                put(tls + "connect_private_key", self.key)
        if self.tls:
            put(tls + "enable_mtls", bool(self.mtls and (self.cert is not None)))
        if self.user is not None:
            put("transport/auth/usrpwd/user", self.user)
            put("transport/auth/usrpwd/password", self.password)
        if self.users_file is not None:
            put("transport/auth/usrpwd/dictionary_file", self.users_file)
        if self.access_control is not None:
            put("access_control", dict(self.access_control))


def acl_rules(roles: Sequence[str] = ROLES, *, domain: str = "*", cert_names: bool = False) -> dict:
    """The router's ``access_control`` block (zenoh 1.x schema: rules, subjects, policies).

    ``domain`` narrows the keys to ``cathlab/<domain>/**`` (default: every domain).
    ``cert_names`` also binds each subject to the common name of its client certificate (the
    router must then require mTLS).

    Example:
        >>> acl = acl_rules(domain="lab")
        >>> [r["key_exprs"] for r in acl["rules"] if r["id"] == "master-writes"]
        [['cathlab/lab/master/**']]
    """
    roles = list(roles)
    if not roles or len(set(roles)) != len(roles):
        raise ValueError(f"acl_rules(roles={roles!r}): expected distinct role names")
    root = f"cathlab/{domain}"
    rules: list[dict] = [
        {"id": "read", "permission": "allow", "flows": ["ingress", "egress"], "messages": _READ,
         "key_exprs": [f"{root}/**"]},
        {"id": "deliver", "permission": "allow", "flows": ["egress"], "messages": _WRITE,
         "key_exprs": [f"{root}/**"]},
    ]
    policies: list[dict] = [{"id": "everyone-reads", "rules": ["read", "deliver"], "subjects": roles}]
    for role in roles:
        rules.append({"id": f"{role}-writes", "permission": "allow", "flows": ["ingress"],
                      "messages": _WRITE, "key_exprs": [f"{root}/{role}/**"]})
        policies.append({"id": f"{role}-own-keys", "rules": [f"{role}-writes"], "subjects": [role]})
    for owner, signal in (("master", "setpoint"), ("tuner", "gains")):
        others = [r for r in roles if r != owner]
        if owner in roles and others:
            rules.append({"id": f"only-{owner}-{signal}", "permission": "deny", "flows": ["ingress"],
                          "messages": ["put"], "key_exprs": [f"{root}/{owner}/{signal}"]})
            policies.append({"id": f"only-{owner}-{signal}", "rules": [f"only-{owner}-{signal}"],
                             "subjects": others})
    subjects = []
    for role in roles:
        subject: dict[str, Any] = {"id": role, "usernames": [role]}
        if cert_names:
            subject["cert_common_names"] = [role]
        subjects.append(subject)
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}
