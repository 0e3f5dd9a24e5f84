"""``cathlab certs DIR``: the files of the secure profile, made locally with ``cryptography``.

One private certificate authority signs a server certificate for the router and one client
certificate per role; every role also gets a random password, and the router gets the
user/password dictionary. Each process is given only its own folder::

    DIR/ca/ca.pem, ca-key.pem             the CA (keep ca-key.pem offline; never mounted)
    DIR/router/ca.pem, cert.pem, key.pem, users.txt, user, password
    DIR/<role>/ca.pem, cert.pem, key.pem, user, password     (role = master, slave, tuner)

The router's own ``user``/``password`` (user ``router``, in ``users.txt`` too) let its container
healthcheck (``cathlab health router``) open an authenticated session; no access-control subject
names it, so that session may neither put nor subscribe.

The router certificate names ``localhost``, ``router`` (the compose service) and 127.0.0.1 /
::1 in its subjectAltName, so clients verify the name they connect to. A client certificate's
common name is its role, which is also its user name: the router's access-control rules
(:func:`net.security.acl_rules`) require both to match. Keys and passwords are written 0600,
folders 0700, certificates 0644. Keys are ECDSA P-256 (PKCS#8 PEM), SHA-256 signatures.

Example:
    >>> import tempfile
    >>> d = generate(Path(tempfile.mkdtemp()) / "certs")
    >>> sorted(p.name for p in (d / "master").iterdir())
    ['ca.pem', 'cert.pem', 'key.pem', 'password', 'user']
    >>> oct((d / "master" / "key.pem").stat().st_mode & 0o777)
    '0o600'

The rest of the secure profile's command line lives here too: :func:`add_security_args` (the
nodes' ``--tls-ca/--tls-cert/--tls-key/--user/--password-file`` flags and their ``CATHLAB_*``
environment defaults), :func:`security_config` (flags -> :class:`net.security.SecurityConfig`)
and :func:`run_secure_router` (``cathlab router --secure DIR``).
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import json
import os
import secrets
import time
from collections.abc import Iterable, Sequence
from pathlib import Path

from net.security import ROLES, SecurityConfig

__all__ = ["ROUTER_DNS", "ROUTER_IPS", "SECURITY_ENV", "CertsError", "add_security_args", "generate",
           "run_secure_router", "security_config"]

#: Names the router certificate is valid for (``router`` is the compose service name).
ROUTER_DNS = ("localhost", "router")
ROUTER_IPS = ("127.0.0.1", "::1")


class CertsError(ValueError):
    """Bad arguments to :func:`generate` (the message names the value and what is allowed)."""


def _key():
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _pem_key(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _pem_cert(cert) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return cert.public_bytes(serialization.Encoding.PEM)


def _name(cn: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "cathlab"),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _builder(subject, issuer, public_key, days: float):
    from cryptography import x509

    now = dt.datetime.now(dt.UTC)
    return (x509.CertificateBuilder().subject_name(subject).issuer_name(issuer)
            .public_key(public_key).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(public_key), critical=False))


def make_ca(cn: str = "cathlab local CA", days: float = 3650):
    """A self-signed CA: ``(key, certificate)``."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes

    key = _key()
    cert = (_builder(_name(cn), _name(cn), key.public_key(), days)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False,
                                         encipher_only=False, decipher_only=False), critical=True)
            .sign(key, hashes.SHA256()))
    return key, cert


def issue(ca_key, ca_cert, cn: str, *, server: bool, dns: Iterable[str] = (),
          ips: Iterable[str] = (), days: float = 825):
    """A leaf certificate signed by the CA: ``(key, certificate)``; ``server`` adds serverAuth."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID

    key = _key()
    usages = [ExtendedKeyUsageOID.CLIENT_AUTH] + ([ExtendedKeyUsageOID.SERVER_AUTH] if server else [])
    sans = [x509.DNSName(n) for n in dns] + [x509.IPAddress(ipaddress.ip_address(i)) for i in ips]
    if not sans:
        sans = [x509.DNSName(cn)]
    ski = ca_cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value
    cert = (_builder(_name(cn), ca_cert.subject, key.public_key(), days)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False, crl_sign=False,
                                         content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=True,
                                         encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
            .add_extension(x509.SubjectAlternativeName(sans), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ski),
                           critical=False)
            .sign(ca_key, hashes.SHA256()))
    return key, cert


def write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` readable by its owner only (0600, whatever the umask)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, data)
    finally:
        os.close(fd)


def _write_public(path: Path, data: bytes) -> None:
    path.write_bytes(data)
    path.chmod(0o644)


def _mkdir(path: Path) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    path.chmod(0o700)
    return path


def _credentials(folder: Path, user: str) -> str:
    """Write ``folder/user`` and a new random ``folder/password`` (0600); return the password."""
    password = secrets.token_urlsafe(24)  # [A-Za-z0-9_-]: no ':' to break the dictionary
    write_private(folder / "password", (password + "\n").encode())
    _write_public(folder / "user", (user + "\n").encode())
    return password


def generate(out: Path | str, *, roles: Sequence[str] = ROLES, router_dns: Sequence[str] = ROUTER_DNS,
             router_ips: Sequence[str] = ROUTER_IPS, days: float = 825, force: bool = False) -> Path:
    """Write the CA, the router's and each role's folder under ``out``; return ``out``.

    Refuses to overwrite an existing ``out/ca`` unless ``force`` (new keys invalidate every
    certificate and password already handed out).
    """
    out = Path(out)
    if not roles or any(not r.isidentifier() or r == "router" for r in roles):
        raise CertsError(f"roles = {list(roles)!r}: expected names like 'master' (not 'router')")
    if not (1 <= days <= 36500):
        raise CertsError(f"days = {days!r}: expected [1, 36500]")
    for ip in router_ips:
        try:
            ipaddress.ip_address(ip)
        except ValueError:
            raise CertsError(f"router IP {ip!r}: expected an IPv4 or IPv6 address") from None
    if (out / "ca").exists() and not force:
        raise CertsError(f"{out}/ca exists: refusing to replace the CA (use --force to start over)")
    _mkdir(out)
    ca_key, ca_cert = make_ca(days=max(days, 3650))
    ca_pem = _pem_cert(ca_cert)
    ca_dir = _mkdir(out / "ca")
    _write_public(ca_dir / "ca.pem", ca_pem)
    write_private(ca_dir / "ca-key.pem", _pem_key(ca_key))

    router = _mkdir(out / "router")
    key, cert = issue(ca_key, ca_cert, "router", server=True, dns=router_dns, ips=router_ips, days=days)
    _write_public(router / "ca.pem", ca_pem)
    _write_public(router / "cert.pem", _pem_cert(cert))
    write_private(router / "key.pem", _pem_key(key))
    users = [f"router:{_credentials(router, 'router')}"]
    for role in roles:
        d = _mkdir(out / role)
        key, cert = issue(ca_key, ca_cert, role, server=False, days=days)
        _write_public(d / "ca.pem", ca_pem)
        _write_public(d / "cert.pem", _pem_cert(cert))
        write_private(d / "key.pem", _pem_key(key))
        users.append(f"{role}:{_credentials(d, role)}")
    write_private(router / "users.txt", ("\n".join(users) + "\n").encode())
    return out


def main_certs(out: str, *, force: bool = False, dns: Sequence[str] = (), ips: Sequence[str] = ()) -> str:
    """What ``cathlab certs`` prints after :func:`generate`."""
    d = generate(out, router_dns=(*ROUTER_DNS, *dns), router_ips=(*ROUTER_IPS, *ips), force=force)
    lines = [f"wrote {d}/: ca/ (keep ca-key.pem offline), router/, " + ", ".join(f"{r}/" for r in ROLES),
             f"router name(s): {', '.join((*ROUTER_DNS, *dns, *ROUTER_IPS, *ips))}",
             f"start the router with: cathlab router --listen tls/127.0.0.1:7447 --secure {d}/router",
             f"and each node with: --connect tls/localhost:7447 --tls-ca {d}/ROLE/ca.pem "
             f"--tls-cert {d}/ROLE/cert.pem --tls-key {d}/ROLE/key.pem --user ROLE "
             f"--password-file {d}/ROLE/password"]
    return "\n".join(lines)


# -- the command line of the secure profile -----------------------------------------------

#: The nodes' security flags (argparse dest) and the environment variables they default to.
SECURITY_ENV = {"tls_ca": "CATHLAB_TLS_CA", "tls_cert": "CATHLAB_TLS_CERT", "tls_key": "CATHLAB_TLS_KEY",
                "user": "CATHLAB_USER", "password_file": "CATHLAB_PASSWORD_FILE"}


def add_security_args(p: argparse.ArgumentParser) -> None:
    """``--tls-ca/--tls-cert/--tls-key/--user/--password-file``, each defaulting to its
    ``CATHLAB_*`` environment variable; with them, connect to ``tls/HOST:PORT``."""
    g = p.add_argument_group("security (TLS, user/password; files made by `cathlab certs DIR`)")
    for dest, metavar, text in (
        ("tls_ca", "FILE", "root CA certificate that signed the router's (DIR/ROLE/ca.pem)"),
        ("tls_cert", "FILE", "this process' client certificate (DIR/ROLE/cert.pem)"),
        ("tls_key", "FILE", "the private key of --tls-cert (DIR/ROLE/key.pem)"),
        ("user", "NAME", "user name for the router's user/password check (the role)"),
        ("password_file", "FILE", "file whose first line is the password (DIR/ROLE/password)"),
    ):
        var = SECURITY_ENV[dest]
        g.add_argument("--" + dest.replace("_", "-"), dest=dest, metavar=metavar,
                       default=os.environ.get(var) or None, help=f"{text}; default ${var}")


def security_config(args: argparse.Namespace) -> SecurityConfig | None:
    """The :class:`~net.security.SecurityConfig` of the security flags (None if none is set).

    Bad files end the command like any other bad input (a ``ScenarioError``: exit status 2).
    """
    from cathlab.scenario import ScenarioError

    values = {k: getattr(args, k, None) for k in SECURITY_ENV}
    if not any(values.values()):
        return None
    try:
        return SecurityConfig.from_files(ca=values["tls_ca"], cert=values["tls_cert"],
                                         key=values["tls_key"], user=values["user"],
                                         password_file=values["password_file"])
    except (OSError, ValueError) as exc:
        msg = str(exc)
        for name, flag in (("ca", "--tls-ca"), ("cert", "--tls-cert"), ("key", "--tls-key"),
                           ("password", "--password-file"), ("user", "--user")):
            msg = msg.replace(f"SecurityConfig.{name} = ", f"{flag} ")
        raise ScenarioError(msg if msg != str(exc) else f"security flags: {exc}") from None


def run_secure_router(args: argparse.Namespace) -> int:
    """``cathlab router --secure DIR``: a TLS-only router with mutual TLS, the user/password
    dictionary and :func:`net.security.acl_rules`, from a ``cathlab certs`` router folder.

    Prints the same JSON lines as the plain router (``"state": "up"`` once listening).
    """
    from cathlab.realtime import StopFlag
    from cathlab.scenario import ScenarioError
    from net import ZenohBus, ZenohConfig

    listen = tuple(args.listen or ["tls/127.0.0.1:7447"])
    if any(not ep.startswith("tls/") for ep in listen):
        raise ScenarioError(f"--listen {list(listen)}: --secure needs tls/ endpoints, e.g. tls/0.0.0.0:7447")
    try:
        security = SecurityConfig.router(args.secure)
    except ValueError as exc:
        raise ScenarioError(f"--secure {args.secure}: {exc}") from None
    stop = StopFlag()
    with ZenohBus(ZenohConfig(mode="router", listen=listen, security=security)):
        print(json.dumps({"role": "router", "listen": list(listen), "state": "up", "secure": True}),
              flush=True)
        t0 = time.monotonic()
        while not stop and (args.duration is None or time.monotonic() - t0 < args.duration):
            time.sleep(0.05)
    print(json.dumps({"role": "router", "state": "down", "signal": stop.signal}), flush=True)
    return 0
