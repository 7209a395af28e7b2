"""`chamber router`: an in-process zenoh router with user/password authentication and
role-based access control, on loopback; the chamber service and its operators and
viewers are real sessions connecting to it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from support import ROOT
from support.net import free_endpoint, free_port, taken_port
from support.polling import wait_for

from chamber.cli import cmd
from chamber.config import ConfigError
from chamber.runtime.loop import Tick
from chamber.telemetry import records
from chamber.telemetry.bus import Item
from chamber.telemetry.zenoh import router
from chamber.telemetry.zenoh import session as zenoh_session
from chamber.telemetry.zenoh.sink import ZenohSink

EXAMPLE = ROOT / "deploy" / "zenoh" / "router.toml"

META = records.Meta("lab1", "s", 1.0, ("temperature",), ("heater",), ("°C",))


def tick(k: int) -> Tick:
    one = np.array([float(k)])
    return Tick(k, float(k), one, one, one, one, np.array([False]), 0.0, 0, mode="run")


def recording(calls: list[tuple[str, Any]]) -> Callable[[str, Any], tuple[bool, str]]:
    def handler(verb: str, value: Any) -> tuple[bool, str]:
        calls.append((verb, value))
        return True, f"{verb} ok"

    return handler


def wait_alive(
    endpoint: str, usrpwd: zenoh_session.UsrPwd, tls: dict[str, Any] | None = None
) -> None:
    """Until the router knows the chamber: its token is declared after its queryables, so
    from then on a command finds them (a query that beats the declarations finds nobody)."""
    session = zenoh_session.open_session(mode="client", connect=[endpoint], usrpwd=usrpwd, tls=tls)
    try:
        assert wait_for(
            lambda: any(
                r.ok is not None for r in session.liveliness().get("chamber/lab1/alive", timeout=1)
            )
        )
    finally:
        session.close()


@dataclass(frozen=True)
class Auth:
    """The service's [telemetry.auth]: a user and a password file."""

    user: str
    password_file: str


@dataclass
class Lab:
    endpoint: str
    dir: Path
    calls: list[tuple[str, Any]]
    sink: ZenohSink

    def password_file(self, user: str) -> str:
        return str(self.dir / f"{user}.password")

    def session(self, user: str, password: str | None = None) -> zenoh.Session:
        pw = password if password is not None else (self.dir / f"{user}.password").read_text()
        return zenoh_session.open_session(
            mode="client", connect=[self.endpoint], usrpwd=zenoh_session.UsrPwd(user, pw.strip())
        )

    def command(self, user: str, verb: str, value: str | None, timeout_s: float = 1.0) -> int:
        req = cmd.request(
            verb,
            value,
            chamber="lab1",
            connect=[self.endpoint],
            timeout_s=timeout_s,
            user=user,
            password_file=self.password_file(user),
        )
        outcome = cmd.send(req)
        return outcome.code


ROUTER_TOML = """
listen = ["{endpoint}"]
dictionary_file = "more-users.txt"

[users]
lab1 = {{ password_file = "lab1.password" }}
alice = {{ password_file = "alice.password" }}
dash = "{dash_pw}"

[roles]
service = ["lab1"]
operator = ["alice"]
viewer = ["dash", "carol"]
"""


def write_lab(tmp: Path, endpoint: str) -> Path:
    for user, pw in (("lab1", "svc-pw"), ("alice", "op-pw"), ("dash", "view-pw")):
        (tmp / f"{user}.password").write_text(pw + "\n")
    (tmp / "eve.password").write_text("eve-pw\n")
    (tmp / "carol.password").write_text("carol-pw\n")
    (tmp / "more-users.txt").write_text("# viewers kept apart\ncarol:carol-pw\neve:eve-pw\n")
    path = tmp / "router.toml"
    path.write_text(ROUTER_TOML.format(endpoint=endpoint, dash_pw="view-pw"))
    return path


@pytest.fixture
def lab(tmp_path: Path) -> Iterator[Lab]:
    endpoint = free_endpoint()
    cfg = router.load(write_lab(tmp_path, endpoint))
    calls: list[tuple[str, Any]] = []
    lock = threading.Lock()

    def handler(verb: str, value: Any) -> tuple[bool, str]:
        with lock:
            calls.append((verb, value))
        return True, f"{verb} ok"

    with router.Router(cfg):
        sink = ZenohSink(
            META,
            mode="client",
            listen=[],
            connect=[endpoint],
            auth=Auth("lab1", str(tmp_path / "lab1.password")),
            command_handler=handler,
            config_payload={"controller": "main"},
        )
        sink.open()
        try:
            wait_alive(endpoint, zenoh_session.UsrPwd("alice", "op-pw"))
            yield Lab(endpoint, tmp_path, calls, sink)
        finally:
            sink.close()


# ---------------------------------------------------------------------- the config file


def test_the_acl_is_default_deny_with_one_subject_per_role() -> None:
    acl = router.access_control({"service": ["s"], "operator": ["o1", "o2"], "viewer": ["v"]})
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert {s["id"]: s["usernames"] for s in acl["subjects"]} == {
        "service": ["s"],
        "operator": ["o1", "o2"],
        "viewer": ["v"],
    }
    rules = {r["id"]: r for r in acl["rules"]}
    assert all(r["permission"] == "allow" for r in rules.values())
    viewer = [rules[r] for p in acl["policies"] if p["subjects"] == ["viewer"] for r in p["rules"]]
    for r in viewer:
        if r["key_exprs"] == ["chamber/**"]:  # only subscriptions may be that wide
            assert set(r["messages"]) == {"declare_subscriber", "declare_liveliness_subscriber"}
            assert r["flows"] == ["ingress"]
        else:
            assert not any("cmd" in k or "**" in k for k in r["key_exprs"])
    assert all("put" not in r["messages"] or r["flows"] == ["egress"] for r in viewer)
    assert all("query" not in r["messages"] or "**" not in r["key_exprs"][0] for r in viewer)
    assert router.access_control({"viewer": ["v"]})["policies"][0]["subjects"] == ["viewer"]


def test_the_router_config_names_file_and_key_in_errors(tmp_path: Path) -> None:
    def err(text: str) -> str:
        with pytest.raises(ConfigError) as info:
            router.parse(text, "r.toml", tmp_path)
        return str(info.value)

    assert err('users = { a = "x" }') == "r.toml: listen: missing required key"
    assert err('listen = ["nope"]\nusers = { a = "x" }').startswith("r.toml: listen: ")
    assert err('listen = ["tcp/127.0.0.1:1"]') == (
        "r.toml: users: no users: give [users] or dictionary_file"
    )
    base = 'listen = ["tcp/127.0.0.1:1"]\n'
    assert err(base + "users = { a = 3 }") == (
        "r.toml: users.a: must be a password or { password_file = ... }"
    )
    assert err(base + 'users = { a = { password = "x", password_file = "y" } }').endswith(
        "give either password or password_file"
    )
    assert err(base + 'users = { "a b" = "x" }') == (
        "r.toml: users.a b: a user name has no spaces and no ':'"
    )
    assert err(base + 'users = { a = "x" }\n[roles]\nadmin = ["a"]').startswith(
        "r.toml: roles.admin: unknown role"
    )
    assert err(base + 'users = { a = "x" }\nport = 1') == "r.toml: port: unknown key"
    assert err(base + 'users = { a = "x" }\n[tls]\ncertificate = "c"') == (
        "r.toml: tls.private_key: missing required key"
    )
    cfg = router.parse(base + 'users = { a = "x" }\n[roles]\nviewer = ["b"]', "r.toml", tmp_path)
    with pytest.raises(ConfigError, match=r"r.toml: roles.viewer: 'b' is not a user"):
        router.dictionary(cfg)
    cfg = router.parse(base + 'users = { a = { password_file = "no" } }', "r.toml", tmp_path)
    with pytest.raises(ConfigError, match=r"r.toml: users.a.password_file: cannot read"):
        router.dictionary(cfg)


def test_the_example_config_parses() -> None:
    cfg = router.load(EXAMPLE)
    assert cfg.listen == ("tcp/127.0.0.1:7447",)
    assert set(cfg.roles) == {"service", "operator", "viewer"}
    assert all(u.password_file is not None for u in cfg.users.values())
    zenoh_session.make_config(router.zenoh_config(cfg, "/dev/null"))


def test_the_router_cannot_start_on_a_port_in_use(tmp_path: Path) -> None:
    with taken_port() as port:
        endpoint = f"tcp/127.0.0.1:{port}"
        cfg = router.load(write_lab(tmp_path, endpoint))
        with pytest.raises(ConfigError, match=r"cannot start the router: .*in use"):
            router.Router(cfg).start()
    assert list(tmp_path.glob("*.users")) == []


# ---------------------------------------------------------------------- access control


@pytest.mark.realtime
def test_an_operator_command_reaches_the_handler(lab: Lab) -> None:
    assert lab.command("alice", "setpoint", "30") == cmd.OK
    assert lab.command("alice", "mode", "manual 0.2") == cmd.OK
    assert lab.calls == [("setpoint", [30.0]), ("mode", "manual 0.2")]


@pytest.mark.realtime
def test_a_viewer_command_is_denied_and_changes_nothing(lab: Lab) -> None:
    for user in ("dash", "carol", "eve"):  # two viewers, and a user without a role
        assert lab.command(user, "setpoint", "30", timeout_s=0.5) == cmd.NO_ANSWER
    viewer = lab.session("dash")
    try:
        for key in ("chamber/lab1/cmd/setpoint", "chamber/*/cmd/*", "chamber/**", "**"):
            for reply in viewer.get(key, payload="30", timeout=0.5):
                assert reply.ok is not None, key  # never an answer from a command
                assert json.loads(reply.ok.payload.to_bytes())["schema"] in (
                    records.CONFIG_SCHEMA,
                    records.STATUS_SCHEMA,
                )
    finally:
        viewer.close()
    assert lab.calls == [] and lab.sink.commands == 0 and lab.sink.refused == 0


@pytest.mark.realtime
def test_a_viewer_still_receives_telemetry_and_the_config(lab: Lab) -> None:
    viewer = lab.session("dash")
    got: list[dict[str, Any]] = []
    try:
        # As the dashboard does: everything of one chamber; the router passes on only
        # what a viewer may see.
        sub = viewer.declare_subscriber(
            "chamber/lab1/**", lambda s: got.append(json.loads(s.payload.to_bytes()))
        )
        alive = [r.ok for r in viewer.liveliness().get("chamber/*/alive", timeout=2)]
        assert [str(s.key_expr) for s in alive if s is not None] == ["chamber/lab1/alive"]
        [config] = [r.ok for r in viewer.get("chamber/lab1/config", timeout=2)]
        assert config is not None
        assert json.loads(config.payload.to_bytes())["schema"] == records.CONFIG_SCHEMA
        k = 0

        service = lab.session("lab1")
        private = service.declare_publisher("chamber/lab1/private")

        def published() -> bool:
            nonlocal k
            lab.sink.write(Item("tick", tick(k)))
            private.put('{"schema": "private"}')
            k += 1
            return sum(g["schema"] == records.TELEMETRY_SCHEMA for g in got) >= 3

        try:
            assert wait_for(published)
        finally:
            private.undeclare()
            service.close()
        assert {g["schema"] for g in got} <= {
            records.TELEMETRY_SCHEMA,
            records.STATUS_SCHEMA,
            records.CONFIG_SCHEMA,
            records.EVENT_SCHEMA,
        }
        assert got[-1]["id"] == "lab1"
        sub.undeclare()
    finally:
        viewer.close()


@pytest.mark.realtime
def test_a_viewer_cannot_publish_as_the_chamber(lab: Lab) -> None:
    viewer, operator = lab.session("dash"), lab.session("alice")
    got: list[str] = []
    try:
        sub = operator.declare_subscriber(
            "chamber/lab1/telemetry", lambda s: got.append(s.payload.to_string())
        )
        fake = viewer.declare_publisher("chamber/lab1/telemetry")
        real = 0

        def arrived() -> bool:
            nonlocal real
            fake.put('{"schema": "forged"}')
            lab.sink.write(Item("tick", tick(real)))
            real += 1
            return len(got) >= 5

        assert wait_for(arrived)
        assert not any("forged" in g for g in got)
        sub.undeclare()
        fake.undeclare()
    finally:
        viewer.close()
        operator.close()


@pytest.mark.realtime
def test_a_wrong_password_cannot_connect(lab: Lab) -> None:
    for user, pw in (("alice", "guess"), ("mallory", "x"), ("alice", "")):
        with pytest.raises(zenoh_session.SessionError):
            zenoh_session.open_session(
                mode="client", connect=[lab.endpoint], usrpwd=zenoh_session.UsrPwd(user, pw or "-")
            )
    with pytest.raises(zenoh_session.SessionError):  # no credentials at all
        zenoh_session.open_session(mode="client", connect=[lab.endpoint])
    (lab.dir / "wrong.password").write_text("guess\n")
    req = cmd.request(
        "setpoint",
        "30",
        chamber="lab1",
        connect=[lab.endpoint],
        user="alice",
        password_file=str(lab.dir / "wrong.password"),
    )
    outcome = cmd.send(req)
    assert outcome.code == cmd.NO_ANSWER and "cannot connect" in outcome.message
    assert lab.calls == []


# ---------------------------------------------------------------------- the command line


@pytest.mark.realtime
def test_chamber_router_runs_until_sigterm(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    path = write_lab(tmp_path, endpoint)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-m", "chamber.cli", "router", str(path)],
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=ROOT,
    )
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        assert line.startswith(f"chamber router: listening on {endpoint}"), line
        calls: list[tuple[str, Any]] = []
        sink = ZenohSink(
            META,
            mode="client",
            listen=[],
            connect=[endpoint],
            auth=zenoh_session.UsrPwd("lab1", "svc-pw"),
            command_handler=recording(calls),
        )
        sink.open()
        try:
            wait_alive(endpoint, zenoh_session.UsrPwd("alice", "op-pw"))
            alice = str(tmp_path / "alice.password")
            code = cmd.send(
                cmd.request(
                    "program",
                    "stop",
                    chamber="lab1",
                    connect=[endpoint],
                    user="alice",
                    password_file=alice,
                )
            ).code
        finally:
            sink.close()
        assert code == cmd.OK and calls == [("program", "stop")]
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        assert "chamber router: stopped" in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if proc.stderr is not None:
            proc.stderr.close()


def test_chamber_router_bad_config_is_exit_2(tmp_path: Path) -> None:
    path = tmp_path / "router.toml"
    path.write_text('listen = ["tcp/127.0.0.1:1"]\n[roles]\nviewer = ["nobody"]\n')
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    res = subprocess.run(
        [sys.executable, "-m", "chamber.cli", "router", str(path)],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        timeout=30,
    )
    assert res.returncode == 2
    assert res.stderr == f"chamber: {path}: users: no users: give [users] or dictionary_file\n"


# ---------------------------------------------------------------------- TLS


def _write_pki(d: Path) -> None:
    """A CA and two certificates it signs (router, alice), for 127.0.0.1."""
    import datetime
    import ipaddress

    from cryptography import x509  # type: ignore[import-not-found, unused-ignore]
    from cryptography.hazmat.primitives import hashes, serialization  # type: ignore[import-not-found, unused-ignore]
    from cryptography.hazmat.primitives.asymmetric import ec  # type: ignore[import-not-found, unused-ignore]
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID  # type: ignore[import-not-found, unused-ignore]

    now = datetime.datetime.now(datetime.UTC)

    def name(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    def builder(subject: str, issuer: x509.Name, public_key: Any) -> x509.CertificateBuilder:
        return (
            x509.CertificateBuilder()
            .subject_name(name(subject))
            .issuer_name(issuer)
            .public_key(public_key)
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=1))
        )

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (
        builder("chamber-test-ca", name("chamber-test-ca"), ca_key.public_key())
        .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .sign(ca_key, hashes.SHA256())
    )
    (d / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    for cn in ("router", "alice"):
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            builder(cn, ca.subject, key.public_key())
            .add_extension(
                x509.SubjectAlternativeName(
                    [x509.IPAddress(ipaddress.ip_address("127.0.0.1")), x509.DNSName("localhost")]
                ),
                critical=False,
            )
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(
                x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .sign(ca_key, hashes.SHA256())
        )
        (d / f"{cn}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        (d / f"{cn}.key").write_bytes(
            key.private_bytes(
                serialization.Encoding.PEM,
                serialization.PrivateFormat.PKCS8,
                serialization.NoEncryption(),
            )
        )


def _check_mutual_tls(d: Path) -> None:
    endpoint = f"tls/127.0.0.1:{free_port()}"
    (d / "router.toml").write_text(
        f'listen = ["{endpoint}"]\n'
        '[users]\nalice = "op-pw"\nlab1 = "svc-pw"\n'
        '[roles]\noperator = ["alice"]\nservice = ["lab1"]\n'
        '[tls]\ncertificate = "router.pem"\nprivate_key = "router.key"\n'
        'root_ca_certificate = "ca.pem"\nmtls = true\n'
    )
    client_tls = {
        "root_ca_certificate": str(d / "ca.pem"),
        "connect_certificate": str(d / "alice.pem"),
        "connect_private_key": str(d / "alice.key"),
        "enable_mtls": True,
    }
    calls: list[tuple[str, Any]] = []
    with router.Router(router.load(d / "router.toml")):
        sink = ZenohSink(
            META,
            mode="client",
            listen=[],
            connect=[endpoint],
            auth=zenoh_session.UsrPwd("lab1", "svc-pw"),
            command_handler=recording(calls),
            tls=client_tls,
        )
        sink.open()
        try:
            wait_alive(endpoint, zenoh_session.UsrPwd("alice", "op-pw"), client_tls)
            (d / "alice.password").write_text("op-pw\n")
            req = cmd.request(
                "setpoint",
                "30",
                chamber="lab1",
                connect=[endpoint],
                user="alice",
                password_file=str(d / "alice.password"),
                tls_ca=str(d / "ca.pem"),
                tls_cert=str(d / "alice.pem"),
                tls_key=str(d / "alice.key"),
            )
            assert cmd.send(req).code == cmd.OK
            # Without a client certificate the router refuses the link.
            no_cert = cmd.request(
                "setpoint",
                "31",
                chamber="lab1",
                connect=[endpoint],
                user="alice",
                password_file=str(d / "alice.password"),
                tls_ca=str(d / "ca.pem"),
            )
            assert cmd.send(no_cert).code == cmd.NO_ANSWER
        finally:
            sink.close()
    assert calls == [("setpoint", [30.0])]


@pytest.mark.realtime
def test_mutual_tls(tmp_path: Path) -> None:
    pytest.importorskip("cryptography", reason="the test certificates come from cryptography")
    _write_pki(tmp_path)
    _check_mutual_tls(tmp_path)
