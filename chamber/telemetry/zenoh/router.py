"""`chamber router CONFIG`: a zenoh router for the lab, run in-process, with user/password
authentication and access control by role.

zenohd is not packaged here; the zenoh Python package opens a session in ``"router"``
mode, which routes for every client and peer that connects to it. Multicast scouting and
gossip are off: sessions reach the router only by its endpoints, and peers are not told
about each other, so all their traffic passes the router and its access control.

The config file (TOML; relative paths are relative to the file)::

    listen = ["tcp/127.0.0.1:7447"]     # the router's endpoints (required)
    dictionary_file = "users.txt"       # optional: "user:password" lines, zenoh's format

    [users]                             # optional if dictionary_file names everyone
    chamber1 = { password_file = "chamber1.password" }   # the first line of the file
    alice = { password = "change-me" }
    dash = "change-me-too"              # shorthand for { password = ... }

    [roles]                             # every user named here must exist
    service = ["chamber1"]              # a chamber service: publishes, answers commands
    operator = ["alice"]                # reads everything, may query chamber/*/cmd/**
    viewer = ["dash"]                   # may only subscribe to / get telemetry, status,
                                        # config, event and the alive tokens

    [tls]                               # optional: for tls/ endpoints in `listen`
    certificate = "router.pem"          # the router's certificate chain (PEM)
    private_key = "router.key"
    root_ca_certificate = "ca.pem"      # checks the clients' certificates when mtls
    mtls = true                         # clients must present a certificate (default false)

Access control (zenoh 1.x ``access_control``) is default-deny. A user who authenticates
but has no role can connect and do nothing. What each role is allowed, on the router's
links to that user ("ingress": from the user; "egress": to the user):

    service   every message type, both ways, on chamber/**
    operator  ingress: query, declare_subscriber, declare_liveliness_subscriber and
              liveliness_query on chamber/**; egress: put, delete, reply,
              declare_queryable and liveliness_token on chamber/**
    viewer    ingress: declare_subscriber and declare_liveliness_subscriber on
              chamber/**; query on chamber/*/telemetry, status, config and event;
              liveliness_query on chamber/*/alive; egress: put, delete, reply and
              declare_queryable on those four keys, liveliness_token on chamber/*/alive

So a viewer's query on ``chamber/<id>/cmd/<verb>`` never reaches the service (it gets no
reply at all) and neither does its put on a telemetry key. A viewer may subscribe to
``chamber/<id>/**`` (the dashboard does): the router forwards it only the samples the
egress rules allow. zenoh matches a rule only when the rule's key expression includes
the message's, so a viewer's *query* must name the keys (``chamber/<id>/config``; a
``get("chamber/**")`` is refused whole), while an operator may use ``chamber/**``.

A chamber service behind the router sets, in its [telemetry], ``mode = "client"``,
``connect = ["tcp/<router>:7447"]``, ``listen = []`` (a service that still listens can be
reached around the router) and ``auth = { user = "chamber1", password_file = "..." }``.
"""

from __future__ import annotations

import os
import signal
import sys
import tempfile
import threading
import tomllib
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

import zenoh

from chamber.common import inputs
from chamber.config import ConfigError, read_text
from chamber.telemetry.zenoh import session as zenoh_session

ROLES = ("service", "operator", "viewer")
ALL_MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)
DATA_KEYS = ("chamber/*/telemetry", "chamber/*/status", "chamber/*/config", "chamber/*/event")
ALIVE_KEYS = ("chamber/*/alive",)
ALL_KEYS = ("chamber/**",)


@dataclass(frozen=True)
class User:
    name: str
    password: str | None = None
    password_file: Path | None = None


@dataclass(frozen=True)
class TlsFiles:
    certificate: Path
    private_key: Path
    root_ca_certificate: Path | None = None
    mtls: bool = False


@dataclass(frozen=True)
class RouterConfig:
    source: str
    listen: tuple[str, ...]
    users: Mapping[str, User] = field(default_factory=dict)
    dictionary_file: Path | None = None
    roles: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    tls: TlsFiles | None = None


# ---------------------------------------------------------------------- the config file


def _strings(source: str, key: str, value: Any) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise ConfigError(source, key, "must be a list of non-empty strings")
    return tuple(value)


def _path(base: Path, value: Any, source: str, key: str) -> Path:
    if not isinstance(value, str) or not value:
        raise ConfigError(source, key, "must be a file name")
    p = Path(value)
    return p if p.is_absolute() else base / p


def _only(source: str, where: str, table: Mapping[str, Any], keys: Sequence[str]) -> None:
    for k in table:
        if k not in keys:
            raise ConfigError(source, f"{where}{k}", "unknown key")


def _user_name(source: str, key: str, name: str) -> None:
    if not name or ":" in name or any(c.isspace() for c in name):
        raise ConfigError(source, key, "a user name has no spaces and no ':'")


def parse(text: str, source: str, base: Path | None = None) -> RouterConfig:
    """The router config from TOML text; ConfigError names the file, the key, the problem."""
    base = Path(".") if base is None else base
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, "", f"not valid TOML: {exc}") from None
    _only(source, "", raw, ("listen", "dictionary_file", "users", "roles", "tls"))
    listen = _listen(raw, source)
    dictionary = None
    if "dictionary_file" in raw:
        dictionary = _path(base, raw["dictionary_file"], source, "dictionary_file")
    users = _users(raw.get("users", {}), source, base)
    if not users and dictionary is None:
        raise ConfigError(source, "users", "no users: give [users] or dictionary_file")
    roles = _roles(raw.get("roles", {}), source)
    tls = None if "tls" not in raw else _tls_files(raw["tls"], source, base)
    return RouterConfig(source, listen, users, dictionary, roles, tls)


def _listen(raw: Mapping[str, Any], source: str) -> tuple[str, ...]:
    if "listen" not in raw:
        raise ConfigError(source, "listen", "missing required key")
    listen = _strings(source, "listen", raw["listen"])
    if not listen:
        raise ConfigError(source, "listen", "needs at least one endpoint")
    try:
        zenoh_session.config_dict(mode="router", listen=listen)
    except zenoh_session.SessionError as exc:
        raise ConfigError(source, "listen", str(exc).removeprefix("listen: ")) from None
    return listen


def _users(table: Any, source: str, base: Path) -> dict[str, User]:
    """[users]: each a password, or a file whose first line is the password."""
    if not isinstance(table, dict):
        raise ConfigError(source, "users", "must be a table of user = password entries")
    users: dict[str, User] = {}
    for name, spec in table.items():
        key = f"users.{name}"
        _user_name(source, key, name)
        if isinstance(spec, str):
            spec = {"password": spec}
        if not isinstance(spec, dict):
            raise ConfigError(source, key, "must be a password or { password_file = ... }")
        _only(source, f"{key}.", spec, ("password", "password_file"))
        if ("password" in spec) == ("password_file" in spec):
            raise ConfigError(source, key, "give either password or password_file")
        if "password" in spec:
            pw = spec["password"]
            if not isinstance(pw, str) or not pw or "\n" in pw:
                raise ConfigError(source, f"{key}.password", "must be a non-empty line of text")
            users[name] = User(name, password=pw)
        else:
            users[name] = User(
                name,
                password_file=_path(base, spec["password_file"], source, f"{key}.password_file"),
            )
    return users


def _roles(table: Any, source: str) -> dict[str, tuple[str, ...]]:
    """[roles]: each role's user names (whether they exist is ``dictionary``'s check)."""
    if not isinstance(table, dict):
        raise ConfigError(source, "roles", "must be a table of role = [users]")
    roles: dict[str, tuple[str, ...]] = {}
    for role, names in table.items():
        if role not in ROLES:
            raise ConfigError(source, f"roles.{role}", f"unknown role (use {', '.join(ROLES)})")
        roles[role] = _strings(source, f"roles.{role}", names)
        for name in roles[role]:
            _user_name(source, f"roles.{role}", name)
    return roles


def _tls_files(t: Any, source: str, base: Path) -> TlsFiles:
    if not isinstance(t, dict):
        raise ConfigError(source, "tls", "must be a table")
    _only(source, "tls.", t, ("certificate", "private_key", "root_ca_certificate", "mtls"))
    for k in ("certificate", "private_key"):
        if k not in t:
            raise ConfigError(source, f"tls.{k}", "missing required key")
    mtls = t.get("mtls", False)
    if not isinstance(mtls, bool):
        raise ConfigError(source, "tls.mtls", "must be true or false")
    ca = t.get("root_ca_certificate")
    if mtls and ca is None:
        raise ConfigError(source, "tls.root_ca_certificate", "mtls needs the clients' CA")
    return TlsFiles(
        _path(base, t["certificate"], source, "tls.certificate"),
        _path(base, t["private_key"], source, "tls.private_key"),
        None if ca is None else _path(base, ca, source, "tls.root_ca_certificate"),
        mtls,
    )


def load(path: str | Path) -> RouterConfig:
    """The router config file ``path`` (relative paths in it are relative to it)."""
    p = Path(path)
    return parse(read_text(p), str(p), p.parent)


def dictionary(cfg: RouterConfig) -> str:
    """zenoh's user:password lines for every user: the dictionary file's, then [users]'s
    (which win). Checks that everyone in [roles] has a password."""
    entries: dict[str, str] = {}
    if cfg.dictionary_file is not None:
        problem = inputs.problem(cfg.dictionary_file)
        if problem is not None:
            raise ConfigError(cfg.source, "dictionary_file", f"{cfg.dictionary_file}: {problem}")
        try:
            text = cfg.dictionary_file.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            why = exc.strerror if isinstance(exc, OSError) else "not UTF-8 text"
            raise ConfigError(cfg.source, "dictionary_file", f"cannot read: {why}") from None
        for n, line in enumerate(text.splitlines(), 1):
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            name, sep, pw = line.partition(":")
            if not sep or not name or not pw:
                raise ConfigError(cfg.source, "dictionary_file", f"line {n}: not user:password")
            entries[name] = pw
    for user in cfg.users.values():
        if user.password is not None:
            entries[user.name] = user.password
        else:
            assert user.password_file is not None
            try:
                entries[user.name] = zenoh_session.read_password(user.password_file)
            except zenoh_session.SessionError as exc:
                raise ConfigError(
                    cfg.source, f"users.{user.name}.password_file", str(exc)
                ) from None
    for role, names in cfg.roles.items():
        for name in names:
            if name not in entries:
                raise ConfigError(cfg.source, f"roles.{role}", f"{name!r} is not a user")
    return "".join(f"{u}:{pw}\n" for u, pw in entries.items())


# ---------------------------------------------------------------------- access control


def _rule(rid: str, messages: Sequence[str], flows: Sequence[str], keys: Sequence[str]) -> dict:
    return {
        "id": rid,
        "messages": list(messages),
        "flows": list(flows),
        "permission": "allow",
        "key_exprs": list(keys),
    }


def access_control(roles: Mapping[str, Sequence[str]]) -> dict[str, Any]:
    """zenoh's ``access_control`` object for the roles (see the module docstring)."""
    both = ("ingress", "egress")
    rules = {
        "service": [_rule("service-all", ALL_MESSAGES, both, ALL_KEYS)],
        "operator": [
            _rule(
                "operator-in",
                (
                    "query",
                    "declare_subscriber",
                    "declare_liveliness_subscriber",
                    "liveliness_query",
                ),
                ("ingress",),
                ALL_KEYS,
            ),
            _rule(
                "operator-out",
                ("put", "delete", "reply", "declare_queryable", "liveliness_token"),
                ("egress",),
                ALL_KEYS,
            ),
        ],
        "viewer": [
            # A viewer may subscribe as widely as it likes (a dashboard follows
            # chamber/<id>/**): what reaches it is decided by the egress rules below.
            _rule(
                "viewer-subscribe",
                ("declare_subscriber", "declare_liveliness_subscriber"),
                ("ingress",),
                ALL_KEYS,
            ),
            _rule("viewer-in", ("query",), ("ingress",), DATA_KEYS),
            _rule("viewer-in-alive", ("liveliness_query",), ("ingress",), ALIVE_KEYS),
            _rule(
                "viewer-out",
                ("put", "delete", "reply", "declare_queryable"),
                ("egress",),
                DATA_KEYS,
            ),
            _rule("viewer-out-alive", ("liveliness_token",), ("egress",), ALIVE_KEYS),
        ],
    }
    used = [r for r in ROLES if roles.get(r)]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [rule for r in used for rule in rules[r]],
        "subjects": [{"id": r, "usernames": list(roles[r])} for r in used],
        "policies": [
            {"id": f"{r}-policy", "rules": [rule["id"] for rule in rules[r]], "subjects": [r]}
            for r in used
        ],
    }


def _tls(cfg: RouterConfig) -> dict[str, Any] | None:
    if cfg.tls is None:
        return None
    out: dict[str, Any] = {
        "listen_certificate": str(cfg.tls.certificate),
        "listen_private_key": str(cfg.tls.private_key),
        "enable_mtls": cfg.tls.mtls,
    }
    if cfg.tls.root_ca_certificate is not None:
        out["root_ca_certificate"] = str(cfg.tls.root_ca_certificate)
    return out


def zenoh_config(cfg: RouterConfig, dictionary_file: str | Path) -> dict[str, Any]:
    """The router session's zenoh configuration, as a JSON object."""
    return zenoh_session.config_dict(
        mode="router",
        listen=cfg.listen,
        dictionary_file=dictionary_file,
        access_control=access_control(cfg.roles),
        tls=_tls(cfg),
    )


# ---------------------------------------------------------------------- running it


class Router:
    """The router session: ``start`` opens it, ``close`` closes it."""

    def __init__(self, cfg: RouterConfig) -> None:
        self.cfg = cfg
        self.session: zenoh.Session | None = None

    def start(self) -> None:
        text = dictionary(self.cfg)
        # zenoh reads the dictionary from a file, once, when the session opens: a private
        # temporary file that is gone again before start returns.
        fd, path = tempfile.mkstemp(prefix="chamber-router-", suffix=".users")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
            self.session = zenoh_session.open_config(zenoh_config(self.cfg, path))
        except zenoh_session.SessionError as exc:
            raise ConfigError(self.cfg.source, "", f"cannot start the router: {exc}") from None
        finally:
            os.unlink(path)

    def close(self) -> None:
        session, self.session = self.session, None
        zenoh_session.close_quietly(session)

    def __enter__(self) -> Router:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@contextmanager
def _signals(stop: threading.Event) -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handle(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {s: signal.signal(s, handle) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def run(path: str | Path, *, stop: threading.Event | None = None, err: TextIO | None = None) -> int:
    """Run the router until SIGTERM/SIGINT (or ``stop``); 0 on a clean stop."""
    err = sys.stderr if err is None else err
    cfg = load(path)
    stop = threading.Event() if stop is None else stop
    with _signals(stop), Router(cfg):
        who = ", ".join(f"{r}: {', '.join(cfg.roles[r])}" for r in ROLES if cfg.roles.get(r))
        err.write(f"chamber router: listening on {', '.join(cfg.listen)} ({who or 'no roles'})\n")
        err.flush()
        while not stop.wait(0.2):
            pass
    err.write("chamber router: stopped\n")
    return 0


__all__ = [
    "ROLES",
    "Router",
    "RouterConfig",
    "access_control",
    "dictionary",
    "load",
    "parse",
    "run",
    "zenoh_config",
]
