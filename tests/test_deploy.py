"""Deployment: the Dockerfile, compose.yaml and its secure override, ``cathlab certs``, and the
Zenoh security (TLS, user/password, access control) of the secure profile.

These tests need no Docker engine (tests/test_compose_docker.py runs the same files on a real
one): the files are parsed (PyYAML) and interpolated like compose does (``${VAR:-default}``);
every command and healthcheck must be a valid invocation; then the services' commands run as
local processes with the same arguments and environment, the service name ``router`` mapped to
127.0.0.1, the mounted folders mapped to local ones, free ports instead of 7447/9090/9876, and
each ``depends_on`` condition honoured (``service_healthy``: the service's own healthcheck
command passes, run with the service's environment).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
import yaml

from cathlab.viewer import start_group, stop_group

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = ROOT / "compose.yaml"
SECURE = ROOT / "compose.secure.yaml"
DEPLOY_MD = ROOT / "docs" / "DEPLOY.md"
CONTAINER_PORTS = (7447, 9090, 9876)
NODES = ("slave", "tuner", "master")

# -- compose, the parts we need ------------------------------------------------------------

_VAR = re.compile(r"\$(?:\{(?P<name>[A-Za-z_][A-Za-z0-9_]*)(?:(?P<op>:?-)(?P<default>[^}]*))?\}"
                  r"|(?P<plain>[A-Za-z_][A-Za-z0-9_]*)|(?P<dollar>\$))")


def interpolate(text: str, env: dict[str, str]) -> str:
    """Compose's variable substitution: ``${V:-d}``, ``${V-d}``, ``${V}``, ``$V``, ``$$``."""

    def sub(m: re.Match) -> str:
        if m["dollar"]:
            return "$"
        name = m["name"] or m["plain"]
        if m["op"] == ":-":
            return env.get(name) or m["default"]
        if m["op"] == "-":
            return env.get(name, m["default"])
        return env.get(name, "")

    return _VAR.sub(sub, text)


def _walk(obj, fn):
    if isinstance(obj, dict):
        return {k: _walk(v, fn) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_walk(v, fn) for v in obj]
    return fn(obj) if isinstance(obj, str) else obj


def variables(obj) -> dict[str, str | None]:
    """Every ``${VAR...}`` used in a compose file, with its default (None if it has none)."""
    found: dict[str, str | None] = {}

    def visit(s: str) -> str:
        for m in _VAR.finditer(s):
            name = m["name"] or m["plain"]
            if name:
                found[name] = m["default"] if m["op"] else found.get(name)
        return s

    _walk(obj, visit)
    return found


def _merge(base, over, key: str = ""):
    """Compose's merge of an override file: mappings merge, ``ports``/``volumes`` append,
    everything else (``command``, ``entrypoint``, scalars) is replaced."""
    if isinstance(base, dict) and isinstance(over, dict):
        out = dict(base)
        for k, v in over.items():
            out[k] = _merge(base[k], v, k) if k in base else v
        return out
    if key in ("ports", "volumes") and isinstance(base, list) and isinstance(over, list):
        return base + [v for v in over if v not in base]
    return over


def load(*files: Path) -> dict:
    config: dict = {}
    for f in files:
        config = _merge(config, yaml.safe_load(f.read_text()))
    return config


PROFILES = {"plain": (COMPOSE,), "secure": (COMPOSE, SECURE)}


def services(profile: str, env: dict[str, str] | None = None) -> dict[str, dict]:
    """The services of a profile after interpolation with ``env`` (default: no variables set)."""
    config = load(*PROFILES[profile])
    return _walk(config["services"], lambda s: interpolate(s, env or {}))


def dockerfile_entrypoint() -> list[str]:
    """The exec-form ENTRYPOINT of the Dockerfile's default (last) stage."""
    found = re.findall(r"^ENTRYPOINT\s+(\[.*\])\s*$", (ROOT / "Dockerfile").read_text(), re.M)
    assert found, "Dockerfile has no exec-form ENTRYPOINT"
    return json.loads(found[-1])


def argv_of(service: dict) -> list[str]:
    """The container's argv: entrypoint (the image's unless overridden) + command."""
    entry = service.get("entrypoint") or dockerfile_entrypoint()
    entry = [entry] if isinstance(entry, str) else list(entry)
    command = service.get("command") or []
    return entry + ([command] if isinstance(command, str) else list(command))


def local_exe(argv: list[str]) -> list[str]:
    """``cathlab ...`` -> this interpreter's ``python -m cathlab ...``; ``rerun`` -> the venv's."""
    if argv[0] == "cathlab":
        return [sys.executable, "-m", "cathlab", *argv[1:]]
    if argv[0] == "rerun":
        exe = Path(sys.executable).with_name("rerun")
        return [str(exe) if exe.exists() else shutil.which("rerun") or "rerun", *argv[1:]]
    if argv[0] in ("python", "python3"):
        return [sys.executable, *argv[1:]]
    raise AssertionError(f"unexpected executable {argv[0]!r}")


def _interpolated_command_vars(profile: str) -> set[str]:
    config = load(*PROFILES[profile])
    return {v for s in config["services"].values()
            for v in variables([s.get("command"), s.get("entrypoint")])}


# -- static checks ---------------------------------------------------------------------------

@pytest.mark.parametrize("profile", PROFILES)
def test_compose_has_the_services_with_init_healthchecks_and_recordings(profile: str) -> None:
    svc = services(profile)
    assert set(svc) == {"router", "slave", "tuner", "master", "viewer"}
    config = load(*PROFILES[profile])
    assert "recordings" in config["volumes"]
    assert "name" not in config  # docker-compose 1.29 refuses a top-level name
    for name, s in svc.items():
        assert s.get("init") is True, name
        assert s["healthcheck"]["test"][0] in ("CMD", "CMD-SHELL"), name
        assert "start_interval" not in s["healthcheck"], name  # Compose v2 refuses it on Engine < 25
        assert "ulimits" not in s, name  # compose.rt.yaml: a runtime that cannot set rtprio refuses
        assert any(str(v).startswith("recordings:/data/recordings") for v in s["volumes"]), name
        assert s["image"] == ("cathlab:viewer" if name == "viewer" else "cathlab:local"), name
    # One image for the nodes, built by one service; the slim viewer image by the viewer.
    builders = {n: s["build"] for n, s in svc.items() if "build" in s}
    assert set(builders) == {"router", "viewer"}, builders
    assert builders["router"]["target"] == "cathlab" and builders["viewer"]["target"] == "viewer"
    assert all(b["context"] == "." for b in builders.values())
    # Every node depends on the router, so the image exists before the first one starts.
    assert all(svc[n]["depends_on"]["router"]["condition"] == "service_healthy" for n in NODES)


@pytest.mark.parametrize("profile", PROFILES)
def test_healthchecks_test_each_nodes_own_liveness(profile: str) -> None:
    """Not the router's reachability: ``cathlab.health ROLE`` (token + fresh message), with the
    node's own endpoint and domain; the viewer's own web page."""
    from cathlab.health import build_parser

    for name, s in services(profile).items():
        test = s["healthcheck"]["test"][1:]
        if name == "viewer":
            assert "127.0.0.1:9090" in " ".join(test)
            continue
        assert test[:3] == ["python", "-m", "cathlab.health"], (name, test)
        args = build_parser().parse_args(test[3:])
        assert args.role == name, (name, test)
        if name != "router":
            cmd = argv_of(s)
            assert args.connect == cmd[cmd.index("--connect") + 1] and args.domain == "cathlab", name


def test_the_rt_override_gives_the_slave_rtprio_only() -> None:
    rt = yaml.safe_load((ROOT / "compose.rt.yaml").read_text())
    assert rt == {"services": {"slave": {"ulimits": {"rtprio": 50}}}}


@pytest.mark.parametrize("profile", PROFILES)
def test_every_command_is_a_valid_invocation(profile: str) -> None:
    """``<argv> --help`` exits 0 after interpolation with the defaults (argparse checks every
    option value before --help), and the cathlab arguments also parse and name a scenario."""
    from cathlab.cli import build_parser, resolve_scenario

    procs = {}
    for name, s in services(profile).items():
        argv = argv_of(s)
        assert all("${" not in a for a in argv), (name, argv)
        if argv[0] == "cathlab":
            args = build_parser().parse_args(argv[1:])
            if hasattr(args, "scenario"):
                assert resolve_scenario(args.scenario).is_file(), (name, args.scenario)
        procs[name] = subprocess.Popen(local_exe(argv) + ["--help"], stdout=subprocess.PIPE,
                                       stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    for name, p in procs.items():
        out, _ = p.communicate(timeout=60)
        assert p.returncode == 0, f"{name}: {argv_of(services(profile)[name])} --help:\n{out[-2000:]}"


def test_environment_variables_are_documented_defaulted_and_used() -> None:
    """Every variable: documented in docs/DEPLOY.md, has a default, and either reaches a command
    (interpolated) or is read by the CLI itself (a service's ``environment``), or sets a port,
    a mount or a build argument."""
    from cathlab.certs import SECURITY_ENV

    doc = DEPLOY_MD.read_text()
    read_by_cli = set(SECURITY_ENV.values())
    used: dict[str, str | None] = {}
    env_keys: set[str] = set()
    for profile in PROFILES:
        config = load(*PROFILES[profile])
        used.update(variables(config["services"]))
        for s in config["services"].values():
            env_keys |= set(s.get("environment") or {})
    for var, default in used.items():
        assert f"`{var}`" in doc, f"{var} is not documented in docs/DEPLOY.md"
        assert default is not None, f"${{{var}}} has no default"
    for var in env_keys:
        assert f"`{var}`" in doc, f"{var} is not documented in docs/DEPLOY.md"
        assert var in read_by_cli, f"{var} is set in a service's environment but the CLI does not read it"
    for var in read_by_cli:
        assert f"`{var}`" in doc, f"{var} (read by the CLI) is not documented in docs/DEPLOY.md"
    in_commands = _interpolated_command_vars("plain") | _interpolated_command_vars("secure")
    others = {v for v in used if v not in in_commands}
    assert others <= {"CATHLAB_BIND", "CATHLAB_ROUTER_PORT", "CATHLAB_WEB_PORT", "CATHLAB_GRPC_PORT",
                      "CATHLAB_UID", "CATHLAB_GID", "CATHLAB_CERTS", "CATHLAB_BASE_IMAGE",
                      "CATHLAB_TORCH_FIND_LINKS", "CATHLAB_BUILD_NETWORK"}, others


@pytest.mark.parametrize(("var", "value", "service", "dest", "expected"), [
    ("CATHLAB_DELAY_MS", "250", "slave", "delay_ms", 250.0),
    ("CATHLAB_JITTER_MS", "3", "slave", "jitter_ms", 3.0),
    ("CATHLAB_LOSS", "0.05", "slave", "loss", 0.05),
    ("CATHLAB_TUNER", "zn", "tuner", "tuner", "zn"),
    ("CATHLAB_DURATION", "7.5", "master", "duration", 7.5),
    ("CATHLAB_DOMAIN", "lab2", "master", "domain", "lab2"),
    ("CATHLAB_SCENARIO", "sine", "slave", "scenario", "sine"),
])
@pytest.mark.parametrize("profile", PROFILES)
def test_a_variable_reaches_the_invocation(profile, var, value, service, dest, expected) -> None:
    from cathlab.cli import build_parser

    argv = argv_of(services(profile, {var: value})[service])
    assert getattr(build_parser().parse_args(argv[1:]), dest) == expected


def test_security_variables_are_read_by_the_cli(tmp_path: Path, monkeypatch) -> None:
    """The secure services set CATHLAB_TLS_*/CATHLAB_USER/CATHLAB_PASSWORD_FILE; the CLI's
    defaults come from them and make the session's SecurityConfig."""
    from cathlab.certs import generate, security_config
    from cathlab.cli import build_parser

    certs = generate(tmp_path / "certs")
    svc = services("secure")["master"]
    for k, v in svc["environment"].items():
        monkeypatch.setenv(k, v.replace("/run/cathlab/certs", str(certs / "master")))
    args = build_parser().parse_args(argv_of(svc)[1:])
    sec = security_config(args)
    assert sec.user == "master" and sec.password == (certs / "master" / "password").read_text().strip()
    assert sec.ca == str(certs / "master" / "ca.pem") and sec.key == str(certs / "master" / "key.pem")


@pytest.mark.parametrize("profile", PROFILES)
def test_published_ports_bind_loopback_by_default(profile: str) -> None:
    published = 0
    for name, s in services(profile).items():
        for p in s.get("ports", []):
            if isinstance(p, dict):
                assert p.get("host_ip") == "127.0.0.1", (name, p)
            else:
                assert str(p).startswith("127.0.0.1:") and str(p).count(":") == 2, (name, p)
            published += 1
        assert "network_mode" not in s, name
    assert published == 3  # router 7447, viewer web 9090 and gRPC 9876


@pytest.mark.parametrize("profile", PROFILES)
def test_every_service_that_needs_the_router_depends_on_it(profile: str) -> None:
    for name, s in services(profile).items():
        argv = argv_of(s)
        needs = any("router:7447" in a for a in argv)
        assert needs == (name in NODES), name
        if needs:
            cond = s["depends_on"]["router"]["condition"]
            assert cond in ("service_healthy", "service_started"), (name, cond)


def test_secure_profile_mounts_only_each_role_folder_and_never_the_ca_key() -> None:
    svc = services("secure")
    for name in ("router", *NODES):
        mounts = [v for v in svc[name]["volumes"] if not v.startswith("recordings:")]
        assert mounts == [f"./certs/{name}:/run/cathlab/certs:ro"], (name, mounts)
        assert all("tls/" in a for a in argv_of(svc[name]) if "7447" in a), name
    assert "--secure" in argv_of(svc["router"])


def test_dockerfile() -> None:
    text = (ROOT / "Dockerfile").read_text()
    # A normal public base by default; any python3 image (the tests: a debootstrap one) as an arg.
    assert re.search(r"^ARG BASE_IMAGE=python:3\.11-slim$", text, re.M)
    assert text.index("ARG BASE_IMAGE") < text.index("FROM ")
    stages = re.findall(r"^FROM (\S+) AS (\S+)$", text, re.M)
    assert stages == [("${BASE_IMAGE}", "python"), ("python", "viewer"), ("viewer", "cathlab")], stages
    # torch: the CPU index by default, or a wheel folder (URL) where that index is unreachable.
    assert "pip install torch==2.13.0 --index-url \"$TORCH_INDEX_URL\"" in text
    assert "ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu" in text
    assert '--find-links "$TORCH_FIND_LINKS" "torch==2.13.0+cpu"' in text
    assert text.index("torch==2.13.0") < text.index("-r /tmp/requirements.txt")
    assert re.search(r"^ENV .*MUJOCO_GL=(egl|disable)", text, re.M | re.S)
    assert "# syntax" not in text and "--mount" not in text  # the classic builder of Engine 20.10
    users = re.findall(r"^USER\s+(\S+)", text, re.M)
    assert users and users[-1] not in ("root", "0")
    viewer = text[text.index("AS viewer"):text.index("AS cathlab")]
    assert re.findall(r"^USER\s+(\S+)", viewer, re.M) == ["cathlab"] and "torch" not in viewer
    assert dockerfile_entrypoint() == ["cathlab"]
    ignored = (ROOT / ".dockerignore").read_text().split()
    for entry in (".venv", ".git", "certs", "**/*.pem", "recordings"):
        assert entry in ignored, entry


# -- cathlab certs -----------------------------------------------------------------------------

def test_certs_files_permissions_and_chain(tmp_path: Path) -> None:
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    out = tmp_path / "certs"
    r = subprocess.run([sys.executable, "-m", "cathlab", "certs", str(out)], capture_output=True,
                       text=True, cwd=tmp_path, timeout=60)
    assert r.returncode == 0, r.stderr
    ca = x509.load_pem_x509_certificate((out / "ca" / "ca.pem").read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for folder in ("router", *NODES):
        d = out / folder
        assert (d / "ca.pem").read_bytes() == (out / "ca" / "ca.pem").read_bytes()
        cert = x509.load_pem_x509_certificate((d / "cert.pem").read_bytes())
        cert.verify_directly_issued_by(ca)
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == folder
        assert (d / "key.pem").stat().st_mode & 0o777 == 0o600
        assert d.stat().st_mode & 0o777 == 0o700
    assert (out / "ca" / "ca-key.pem").stat().st_mode & 0o777 == 0o600
    san = x509.load_pem_x509_certificate((out / "router" / "cert.pem").read_bytes()) \
        .extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert set(san.get_values_for_type(x509.DNSName)) >= {"localhost", "router"}
    assert "127.0.0.1" in {str(ip) for ip in san.get_values_for_type(x509.IPAddress)}
    users = dict(line.split(":", 1) for line in (out / "router" / "users.txt").read_text().split())
    assert set(users) == {*NODES, "router"}  # the router's own user: for its healthcheck only
    for role in (*NODES, "router"):
        assert (out / role / "password").stat().st_mode & 0o777 == 0o600
        assert users[role] == (out / role / "password").read_text().strip()
    assert (out / "router" / "users.txt").stat().st_mode & 0o777 == 0o600
    again = subprocess.run([sys.executable, "-m", "cathlab", "certs", str(out)], capture_output=True,
                           text=True, cwd=tmp_path, timeout=60)
    assert again.returncode == 2 and "refusing to replace the CA" in again.stderr


def test_acl_rules_and_the_zenoh_keys_they_set(tmp_path: Path) -> None:
    import zenoh

    from cathlab.certs import generate
    from net.security import SecurityConfig, acl_rules

    acl = acl_rules(cert_names=True)
    assert acl["enabled"] and acl["default_permission"] == "deny"
    writes = {p["subjects"][0]: p["rules"] for p in acl["policies"] if p["id"].endswith("-own-keys")}
    rules = {r["id"]: r for r in acl["rules"]}
    assert rules[writes["master"][0]]["key_exprs"] == ["cathlab/*/master/**"]
    assert rules[writes["tuner"][0]]["key_exprs"] == ["cathlab/*/tuner/**"]
    assert {s["id"]: (s["usernames"], s["cert_common_names"]) for s in acl["subjects"]} == \
        {r: ([r], [r]) for r in NODES}
    certs = generate(tmp_path / "certs")
    cfg = zenoh.Config()
    SecurityConfig.router(certs / "router").apply(cfg, "router")
    tls = json.loads(cfg.get_json("transport/link/tls"))
    assert tls["listen_certificate"].endswith("router/cert.pem") and tls["enable_mtls"] is True
    assert json.loads(cfg.get_json("transport/link/protocols")) == ["tls"]
    assert json.loads(cfg.get_json("transport/auth/usrpwd/dictionary_file")).endswith("users.txt")
    assert json.loads(cfg.get_json("access_control"))["policies"] == acl["policies"]
    with pytest.raises(ValueError, match="give both or neither"):
        SecurityConfig(cert=str(certs / "master" / "cert.pem"))


# -- the services as local processes ---------------------------------------------------------

def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Stack:
    """The services of a profile as local processes: ``router`` -> 127.0.0.1, container ports ->
    free local ports, mounts -> local folders; started in ``depends_on`` order."""

    def __init__(self, profile: str, workdir: Path, env: dict[str, str]) -> None:
        self.workdir = workdir
        self.ports = {p: free_port() for p in CONTAINER_PORTS}
        self.services = services(profile, env)
        self.mounts = {"/data/recordings": str(workdir / "recordings")}
        (workdir / "recordings").mkdir(parents=True, exist_ok=True)
        self.procs: dict[str, subprocess.Popen] = {}

    def local(self, text: str, mounts: dict[str, str]) -> str:
        def endpoint(m: re.Match) -> str:
            return f"127.0.0.1{m[2]}{self.ports[int(m[3])]}"

        text = re.sub(r"\b(router|viewer|0\.0\.0\.0|127\.0\.0\.1)(['\"]?,\s*|:)(7447|9090|9876)\b",
                      endpoint, text)
        if text == "0.0.0.0":
            return "127.0.0.1"
        if text.isdigit() and int(text) in self.ports:
            return str(self.ports[int(text)])
        for inside, outside in sorted(mounts.items(), key=lambda kv: -len(kv[0])):
            text = text.replace(inside, outside)
        return text

    def _mounts(self, s: dict) -> dict[str, str]:
        mounts = dict(self.mounts)
        for v in s.get("volumes", []):
            src, dst = v.split(":")[:2]
            if src.startswith(("./", "/")):
                mounts[dst] = str((self.workdir / src).resolve()) if src.startswith("./") else src
        return mounts

    def start(self, name: str) -> subprocess.Popen:
        s = self.services[name]
        mounts = self._mounts(s)
        for dep, spec in (s.get("depends_on") or {}).items():
            if dep not in self.procs:
                self.start(dep)
            if spec["condition"] == "service_healthy":
                self.wait_healthy(dep)
        argv = [self.local(a, mounts) for a in local_exe(argv_of(s))]
        env = {k: v for k, v in os.environ.items() if not k.startswith("CATHLAB_")}
        env |= {k: self.local(str(v), mounts) for k, v in (s.get("environment") or {}).items()}
        env["PYTHONUNBUFFERED"] = "1"
        out, err = (self.workdir / f"{name}.out").open("w"), (self.workdir / f"{name}.err").open("w")
        # Its own process group: the viewer's `rerun` is a wrapper around a child binary, and
        # stopping the wrapper alone would leave the viewer running.
        self.procs[name] = start_group(argv, stdout=out, stderr=err, stdin=subprocess.DEVNULL,
                                       cwd=self.workdir, env=env)
        return self.procs[name]

    def healthy(self, name: str) -> bool:
        s = self.services[name]
        test = s["healthcheck"]["test"]
        assert test[0] == "CMD", test
        mounts = self._mounts(s)
        argv = [self.local(a, mounts) for a in local_exe(test[1:])]
        env = {k: v for k, v in os.environ.items() if not k.startswith("CATHLAB_")}
        env |= {k: self.local(str(v), mounts) for k, v in (s.get("environment") or {}).items()}
        return subprocess.run(argv, capture_output=True, timeout=30, env=env, cwd=self.workdir).returncode == 0

    def wait_healthy(self, name: str, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while not self.healthy(name):
            assert self.procs[name].poll() is None, f"{name} exited:\n{self.stderr(name)}"
            assert time.monotonic() < deadline, f"{name} not healthy in {timeout} s:\n{self.stderr(name)}"
            time.sleep(0.2)

    def stderr(self, name: str) -> str:
        return (self.workdir / f"{name}.err").read_text()[-3000:]

    def summary(self, name: str) -> dict:
        for line in reversed((self.workdir / f"{name}.out").read_text().splitlines()):
            try:
                d = json.loads(line)
            except json.JSONDecodeError:
                continue
            if "signal" in d:
                return d
        raise AssertionError(f"{name} printed no summary:\n{self.stderr(name)}")

    def stop(self) -> None:
        """SIGTERM each service's process group (nodes first, router last), SIGKILL after 15 s."""
        for name in ("master", "slave", "tuner", "viewer", "router"):
            p = self.procs.get(name)
            if p is not None:
                stop_group(p, grace_s=15)


def _demo(profile: str, tmp_path: Path, env: dict[str, str]) -> Stack:
    stack = Stack(profile, tmp_path, env)
    try:
        master = stack.start("master")  # starts router, viewer, slave and tuner (healthy) first
        for name in NODES:
            stack.wait_healthy(name)  # the master too: its token and its setpoints
        assert master.wait(timeout=60) == 0, stack.stderr("master")
    finally:
        stack.stop()
    m, s, t = (stack.summary(n) for n in ("master", "slave", "tuner"))
    duration = float(env["CATHLAB_DURATION"])
    assert m["setpoints_sent"] >= 0.8 * 100 * duration and m["states_received"] > 0
    assert {"final_error_mm", "rms_error_mm", "iae_mm_s"} <= set(m), m
    assert m["final_error_mm"]["mean"] < 0.2
    assert s["setpoints_applied"] > 0, s                    # setpoints flow
    assert s["gains_applied"] >= 1, s                       # gains arrive (from the tuner)
    assert t["gains_published"] >= 1, t
    assert 90 < s["latency_ms_p50"] < 140, s                 # CATHLAB_DELAY_MS=100 reached the slave
    _check_recordings(stack, env.get("CATHLAB_RUN", "cathlab"))
    return stack


def _check_recordings(stack: Stack, run: str) -> None:
    """Each node wrote /data/recordings/<run>.<role>.rrd (the volume), complete, one recording
    (without rerun's footer, as every process's file unless --record-footer)."""
    from net.telemetry import read_recording_ids, verify_recording

    ids = set()
    for role in NODES:
        path = stack.workdir / "recordings" / f"{run}.{role}.rrd"
        verify_recording(path, check_footers=False)
        ids |= {str(i) for i in read_recording_ids(path)}
    assert ids == {run}, ids


@pytest.mark.slow
def test_compose_demo_runs_end_to_end(tmp_path: Path) -> None:
    _demo("plain", tmp_path, {"CATHLAB_DURATION": "4", "CATHLAB_DOMAIN": "t" + uuid.uuid4().hex[:10],
                              "CATHLAB_RUN": "run-" + uuid.uuid4().hex[:6]})


@pytest.mark.slow
def test_secure_compose_demo_runs_end_to_end(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "cathlab", "certs", "certs"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=60)  # as DEPLOY.md says, on the host
    assert r.returncode == 0, r.stderr
    stack = _demo("secure", tmp_path, {"CATHLAB_DURATION": "4",
                                       "CATHLAB_DOMAIN": "t" + uuid.uuid4().hex[:10]})
    assert json.loads((tmp_path / "router.out").read_text().splitlines()[0])["secure"] is True
    assert stack.summary("slave")["rejects"] == 0


@pytest.mark.slow
def test_viewer_service_serves_the_web_viewer(tmp_path: Path) -> None:
    import urllib.request

    stack = Stack("plain", tmp_path, {})
    try:
        stack.start("viewer")
        stack.wait_healthy("viewer")
        with urllib.request.urlopen(f"http://127.0.0.1:{stack.ports[9090]}/", timeout=5) as r:
            assert r.status == 200
        with socket.create_connection(("127.0.0.1", stack.ports[9876]), timeout=5):
            pass  # the gRPC port the SDKs log to
    finally:
        stack.stop()


def test_every_node_records_and_streams_to_the_viewer() -> None:
    for profile in PROFILES:
        for name, s in services(profile).items():
            if name in NODES:
                argv = argv_of(s)
                assert argv[argv.index("--viewer") + 1] == "rerun+http://viewer:9876/proxy"
                assert argv[argv.index("--record") + 1] == "/data/recordings/cathlab.rrd"
                assert argv[argv.index("--recording-id") + 1] == "cathlab"
                assert s["depends_on"]["viewer"]["condition"] == "service_healthy"


# -- security on loopback, with the secure profile's configuration ----------------------------

@pytest.fixture(scope="module")
def secure_router(tmp_path_factory):
    """The secure profile's router service as a local process; its certs made by cathlab certs."""
    from cathlab.certs import generate

    work = tmp_path_factory.mktemp("secure")
    generate(work / "certs")
    generate(work / "other")  # another CA, same layout
    stack = Stack("secure", work, {"CATHLAB_DOMAIN": "t" + uuid.uuid4().hex[:10]})
    try:
        stack.start("router")
        stack.wait_healthy("router")
        yield stack
    finally:
        stack.stop()


def _config(stack: Stack, role: str, *, certs: str = "certs", ca_from: str | None = None,
            user: str | None = "", password: str | None = None, endpoint: str | None = None,
            timeout: float = 2.0):
    """A client's ZenohConfig built like the role's secure service (its environment and command),
    with one thing changed."""
    from cathlab.certs import security_config
    from cathlab.cli import build_parser
    from net import ZenohConfig
    from net.security import SecurityConfig

    s = stack.services[role]
    folder = stack.workdir / certs / role
    env = {k: v.replace("/run/cathlab/certs", str(folder)) for k, v in s["environment"].items()}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        args = build_parser().parse_args([stack.local(a, {}) for a in argv_of(s)[1:]])
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    sec = security_config(args)
    changes: dict = {}
    if ca_from is not None:
        changes["ca"] = str(stack.workdir / ca_from / role / "ca.pem")
    if user is None:
        changes |= {"user": None, "password": None}
    elif password is not None:
        changes |= {"user": user or sec.user, "password": password}
    fields = {k: getattr(sec, k) for k in ("ca", "cert", "key", "user", "password")} | changes
    return ZenohConfig(mode="client", connect=(endpoint or args.connect[0],), connect_timeout_s=timeout,
                       congestion_control="block", security=SecurityConfig(**fields)), args.domain


def _refused(stack: Stack, role: str, **change) -> str:
    from net import ZenohBus
    from net.bus import BusConnectError

    cfg, _ = _config(stack, role, timeout=1.0, **change)
    t0 = time.monotonic()
    with pytest.raises(BusConnectError, match="cannot reach .* TLS certificate and credentials") as exc:
        ZenohBus(cfg).close()
    assert time.monotonic() - t0 < 10
    return str(exc.value)


@pytest.mark.slow
def test_no_credentials_or_a_wrong_password_cannot_connect(secure_router) -> None:
    _refused(secure_router, "master", user=None)                    # valid TLS, no user/password
    _refused(secure_router, "master", password="not-the-password")  # valid TLS, wrong password
    _refused(secure_router, "tuner", user="master", password="x")   # someone else's name


@pytest.mark.slow
def test_tls_with_another_ca_or_without_tls_is_refused(secure_router) -> None:
    _refused(secure_router, "master", certs="other", ca_from="certs")  # client cert of another CA
    _refused(secure_router, "master", ca_from="other")                 # router cert not trusted
    port = secure_router.ports[7447]
    _refused(secure_router, "master", endpoint=f"tcp/127.0.0.1:{port}")  # plain TCP to the router


@pytest.mark.slow
def test_only_the_master_puts_setpoints_and_only_the_tuner_gains(secure_router) -> None:
    from net import AxisGains, Gains, Keys, Setpoint, ZenohBus, decode

    cfg, domain = _config(secure_router, "slave")
    keys = Keys(domain)
    with ZenohBus(cfg) as slave:                      # stands in for the slave: slave's credentials
        setpoints, gains = slave.subscribe(keys.setpoint), slave.subscribe(keys.gains)

        def put_as(role: str, key: str, **change) -> tuple[bool, list[str]]:
            """(whether the publisher saw the subscriber, the senders the subscriber got)."""
            c, _ = _config(secure_router, role, **change)
            with ZenohBus(c) as bus:
                matching = bus.wait_matching(key, timeout_s=3)
                for seq in range(20):
                    msg = (Setpoint(x=1e-4, theta=0.0, seq=seq, sender=role, t=time.monotonic())
                           if key == keys.setpoint else
                           Gains(axial=AxisGains(kp=1.0, ki=0.5, kd=0.1), source=role, seq=seq,
                                 sender=role, t=time.monotonic()))
                    bus.publish(key, msg.encode())
                    time.sleep(0.005)
                time.sleep(0.5)
            inbox = setpoints if key == keys.setpoint else gains
            return matching, [decode(p).sender for p in inbox.drain(time.monotonic() + 1)]

        # A valid role sees the subscriber (declarations reach it) but its puts are dropped.
        assert put_as("tuner", keys.setpoint) == (True, [])
        assert put_as("slave", keys.setpoint) == (True, [])
        assert put_as("master", keys.gains) == (True, [])
        # The tuner's certificate with the master's password connects, but matches no subject
        # (user AND certificate name): default deny, it does not even see the subscriber.
        pw = (secure_router.workdir / "certs" / "master" / "password").read_text().strip()
        assert put_as("tuner", keys.setpoint, user="master", password=pw) == (False, [])
        assert put_as("master", keys.setpoint) == (True, ["master"] * 20)
        assert put_as("tuner", keys.gains) == (True, ["tuner"] * 20)


def _compose_v1() -> str | None:
    exe = os.environ.get("CATHLAB_TEST_COMPOSE_V1") or shutil.which("docker-compose")
    if not exe:
        return None
    r = subprocess.run([exe, "version", "--short"], capture_output=True, text=True, timeout=60)
    return exe if r.returncode == 0 and r.stdout.startswith("1.") else None


@pytest.mark.skipif(_compose_v1() is None, reason="no docker-compose 1.x (.ci/run installs 1.29.2)")
def test_docker_compose_1_29_reads_every_profile(tmp_path: Path) -> None:
    """The Compose v1 still on many hosts (Debian's 20.10 era) validates and interpolates every
    combination of the files: no top-level `name`, no `start_interval`, nothing it lacks."""
    env = {**os.environ, "CATHLAB_CERTS": str(tmp_path)}
    for extra in ([], ["-f", "compose.secure.yaml"], ["-f", "compose.rt.yaml"]):
        r = subprocess.run([_compose_v1(), "-p", "cathlab", "-f", "compose.yaml", *extra, "config", "-q"],
                           capture_output=True, text=True, timeout=60, cwd=ROOT, env=env)
        assert r.returncode == 0, (extra, r.stderr)
