"""Zenoh sessions from plain arguments: one place that knows zenoh's configuration keys.

Every session this project opens goes through ``config_dict`` / ``open_session``:

- ``mode``: ``"peer"`` (the service's default), ``"client"`` (``chamber cmd``, dashboards
  behind a router) or ``"router"`` (``chamber router``). A client never listens: its
  ``listen`` endpoints are ignored.
- ``listen`` / ``connect``: zenoh endpoints, e.g. ``tcp/127.0.0.1:7447`` (docs/contract.md §5),
  checked by ``check_endpoint`` before zenoh sees them (zenoh itself takes any
  ``proto/text`` and only times out on it): ``tcp/``, ``udp/``, ``tls/``, ``quic/`` or
  ``ws/`` with ``HOST:PORT`` (a name, an IPv4 address or ``[IPv6]``; port 1..65535, 0 too
  for a listener: any free port), or ``unixsock-stream/PATH``; zenoh's ``?metadata`` and
  ``#config`` suffixes may follow.
- Multicast scouting is always off (``scouting/multicast/enabled = false``): a session
  talks to the endpoints it is given and nothing else on the lab network.
- A router with nothing to connect to opens at once (``scouting/delay = 0``).
- Gossip (``scouting/gossip/enabled``) is on only for a peer without credentials, where it
  lets peers that share a listening peer find each other. It is off for routers and for
  authenticated sessions: a router that gossips would hand every peer the others'
  locators and the peers would then link directly, around the router's access control.
- ``usrpwd``: the user name and password this session presents (``transport/auth/usrpwd``
  ``user`` and ``password``); ``dictionary_file``: the ``user:password`` lines a router
  checks incoming sessions against (``transport/auth/usrpwd/dictionary_file``).
- ``access_control``: zenoh 1.x ACL (``enabled``, ``default_permission``, ``rules``,
  ``subjects``, ``policies``), passed through as given (chamber.telemetry.zenoh.router builds it).
- ``tls``: certificate paths for ``tls/`` endpoints (``transport/link/tls``):
  ``root_ca_certificate``, ``listen_certificate``, ``listen_private_key``,
  ``connect_certificate``, ``connect_private_key``, ``enable_mtls``.

Errors are ``SessionError`` (a ValueError) with one line of text; zenoh's own messages
are cut at the source-location suffix it appends.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from chamber.common import inputs

MODES = ("peer", "client", "router")
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

# Endpoint grammar (see the docstring): the protocols addressed by HOST:PORT, and by PATH.
HOST_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
PATH_PROTOCOLS = ("unixsock-stream",)
_HOST_PORT = re.compile(
    r"(?P<host>\[[0-9A-Fa-f:.]+(%[\w.\-]+)?\]|[A-Za-z0-9_.\-]+):(?P<port>[0-9]{1,5})"
)
_GRAMMAR = "PROTO/HOST:PORT with PROTO tcp, udp, tls, quic or ws, or unixsock-stream/PATH"
_LOCATION = re.compile(r"\s+at /\S+\.rs:\d+\.?")


class SessionError(ValueError):
    """A session that cannot be configured or opened; str() is one line."""


@dataclass(frozen=True)
class UsrPwd:
    """The user name and password a session presents to a router."""

    user: str
    password: str

    def __repr__(self) -> str:  # never print the password
        return f"UsrPwd(user={self.user!r})"


def read_password(path: str | Path) -> str:
    """The first line of a password file (a trailing newline is not part of it)."""
    p = Path(path)
    problem = inputs.problem(p)
    if problem is not None:
        raise SessionError(f"cannot read the password file {str(p)!r}: {problem}")
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise SessionError(f"cannot read the password file {str(p)!r}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise SessionError(f"the password file {str(p)!r} is not UTF-8 text") from None
    lines = text.splitlines()
    password = lines[0] if lines else ""
    if not password:
        raise SessionError(f"the password file {str(p)!r} is empty")
    return password


def credentials(user: str, password_file: str | Path) -> UsrPwd:
    if not user or ":" in user or any(c.isspace() for c in user):
        raise SessionError(f"user {user!r}: a user name has no spaces and no ':'")
    return UsrPwd(user, read_password(password_file))


def one_line(exc: BaseException) -> str:
    """zenoh's error text without its Rust source locations, on one line."""
    text = _LOCATION.sub("", str(exc))
    return " ".join(text.split()) or type(exc).__name__


def check_endpoint(endpoint: object, *, listen: bool = False) -> str | None:
    """What is wrong with a zenoh endpoint (one line, starting with its repr), or None."""
    if not isinstance(endpoint, str) or not endpoint or any(c.isspace() for c in endpoint):
        return f"{endpoint!r} is not an endpoint like {DEFAULT_ENDPOINT}"
    proto, slash, rest = endpoint.partition("/")
    address = rest.partition("#")[0].partition("?")[0]
    if not slash or proto not in HOST_PORT_PROTOCOLS + PATH_PROTOCOLS:
        return f"{endpoint!r} is not an endpoint like {DEFAULT_ENDPOINT} ({_GRAMMAR})"
    if proto in PATH_PROTOCOLS:
        return None if address else f"{endpoint!r}: {proto}/ needs a socket path"
    m = _HOST_PORT.fullmatch(address)
    if m is None:
        return f"{endpoint!r} is not an endpoint like {DEFAULT_ENDPOINT}: {proto}/ needs HOST:PORT"
    lowest = 0 if listen else 1
    if not lowest <= int(m["port"]) <= 65535:
        return f"{endpoint!r}: the port must be {lowest}..65535"
    return None


def check_endpoints(what: str, endpoints: Sequence[str], *, listen: bool = False) -> list[str]:
    """The endpoints as a list, each checked; SessionError names ``what`` (a key or a flag)."""
    if isinstance(endpoints, str):
        endpoints = [endpoints]
    out = []
    for ep in endpoints:
        problem = check_endpoint(ep, listen=listen)
        if problem is not None:
            raise SessionError(f"{what}: {problem}")
        out.append(ep)
    return out


def config_dict(
    *,
    mode: str = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    usrpwd: UsrPwd | None = None,
    dictionary_file: str | Path | None = None,
    access_control: Mapping[str, Any] | None = None,
    tls: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The zenoh configuration, as the JSON object ``Config.from_json5`` reads."""
    if mode not in MODES:
        raise SessionError(f"mode {mode!r}: use one of {', '.join(MODES)}")
    listen_eps = [] if mode == "client" else check_endpoints("listen", listen, listen=True)
    connect_eps = check_endpoints("connect", connect)
    if mode == "client" and not connect_eps:
        raise SessionError("a client needs at least one connect endpoint")
    gossip = mode == "peer" and usrpwd is None
    cfg: dict[str, Any] = {
        "mode": mode,
        "listen": {"endpoints": listen_eps},
        "connect": {"endpoints": connect_eps},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": gossip}},
    }
    if mode == "router" and not connect_eps:
        # Nothing to discover: open at once instead of after the scouting delay (500 ms).
        # A peer keeps the delay: that is when the declarations of the sessions it
        # connects to arrive, and a query sent before then finds nobody.
        cfg["scouting"]["delay"] = 0
    auth: dict[str, Any] = {}
    if usrpwd is not None:
        auth["user"] = usrpwd.user
        auth["password"] = usrpwd.password
    if dictionary_file is not None:
        auth["dictionary_file"] = str(dictionary_file)
    if auth:
        cfg["transport"] = {"auth": {"usrpwd": auth}}
    if tls:
        cfg.setdefault("transport", {})["link"] = {"tls": dict(tls)}
    if access_control is not None:
        cfg["access_control"] = dict(access_control)
    return cfg


def make_config(cfg: Mapping[str, Any]) -> zenoh.Config:
    """A ``zenoh.Config`` from the JSON object ``config_dict`` returns."""
    try:
        return zenoh.Config.from_json5(json.dumps(cfg))
    except zenoh.ZError as exc:
        raise SessionError(f"bad zenoh configuration: {one_line(exc)}") from None


def open_config(cfg: Mapping[str, Any]) -> zenoh.Session:
    """Open a session from a ``config_dict`` object; SessionError when it cannot."""
    config = make_config(cfg)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise SessionError(one_line(exc)) from None


def open_session(**kwargs: Any) -> zenoh.Session:
    """Open a session; the arguments are those of ``config_dict``."""
    return open_config(config_dict(**kwargs))


def close_quietly(*objects: Any) -> list[str]:
    """Undeclare or close each object in order (tokens, queryables, publishers, then the
    session); never raises. Returns what went wrong, one line each."""
    problems = []
    for obj in objects:
        if obj is None:
            continue
        try:
            if isinstance(obj, zenoh.Session):
                if not obj.is_closed():
                    obj.close()
            else:
                obj.undeclare()
        except Exception as exc:
            problems.append(f"{type(obj).__name__}: {one_line(exc)}")
    return problems


__all__ = [
    "DEFAULT_ENDPOINT",
    "MODES",
    "SessionError",
    "UsrPwd",
    "check_endpoint",
    "check_endpoints",
    "close_quietly",
    "config_dict",
    "credentials",
    "make_config",
    "one_line",
    "open_config",
    "open_session",
    "read_password",
]
