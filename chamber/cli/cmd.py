"""`chamber cmd VERB VALUE --chamber ID`: one operator command over zenoh (docs/contract.md §4).

A short-lived session (client mode by default, multicast scouting off) connects to
``--connect`` (default ``tcp/127.0.0.1:7447``, the service's own listener; or a lab
router, with ``--user`` and ``--password-file``), sends VALUE as the payload of a query on
``chamber/<ID>/cmd/<VERB>`` and prints the service's reply message on one line. For a
``tls/`` endpoint, ``--tls-ca`` names the CA that signed the router's certificate, and
``--tls-cert`` with ``--tls-key`` this client's own for mutual TLS.

VALUE is sent as typed: JSON or plain text, in the forms of the operator-command grammar
(chamber.runtime.commands: ``25``, ``"[25, 30]"``, ``"manual 0.4"``, ``"start anneal"``;
reset-alarm takes none). It is checked here first with that grammar, the one the service
judges it by, so that a typo is a usage error before anything is sent.

Exit status:
    0  the service accepted the command (its message on stdout)
    1  the service refused it (its message on stdout)
    2  bad usage: unknown verb, a missing or malformed VALUE, a bad flag (stderr)
    3  no chamber answered within --timeout, or none could be reached (one line on
       stderr naming the chamber id and the endpoint)
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, TextIO

from chamber.common import ids, inputs
from chamber.runtime import commands
from chamber.telemetry import records
from chamber.telemetry.zenoh import session as zenoh_session

OK, REFUSED, USAGE, NO_ANSWER = 0, 1, 2, 3
DEFAULT_TIMEOUT_S = 5.0


class UsageError(ValueError):
    """Bad arguments: exit 2 with this one line."""


@dataclass(frozen=True)
class Request:
    verb: str
    value: str  # the payload, as given
    chamber: str
    connect: tuple[str, ...]
    timeout_s: float
    mode: str = "client"
    usrpwd: zenoh_session.UsrPwd | None = None
    tls: dict[str, Any] | None = None

    @property
    def key(self) -> str:
        return f"chamber/{self.chamber}/cmd/{self.verb}"

    @property
    def where(self) -> str:
        return ", ".join(self.connect)


@dataclass(frozen=True)
class Outcome:
    code: int
    message: str  # one line


def request(
    verb: str,
    value: str | None,
    *,
    chamber: str,
    connect: Sequence[str] | None = None,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    mode: str = "client",
    user: str | None = None,
    password_file: str | None = None,
    tls_ca: str | None = None,
    tls_cert: str | None = None,
    tls_key: str | None = None,
) -> Request:
    """Validate the command line; UsageError names what is wrong."""
    if verb not in commands.VERBS:
        raise UsageError(f"unknown command {verb!r} (use one of {', '.join(commands.VERBS)})")
    if value is None and verb != "reset-alarm":
        raise UsageError(f"{verb} needs a VALUE")
    text = "" if value is None else value
    try:
        commands.parse_payload(verb, text)
    except commands.CommandError as exc:
        raise UsageError(commands.refusal(verb, exc)) from None
    id_problem = ids.problem(chamber)
    if id_problem is not None:
        raise UsageError(f"--chamber {id_problem}")
    if not (math.isfinite(timeout_s) and timeout_s > 0):
        raise UsageError(f"--timeout {timeout_s:g}: must be a finite number of seconds > 0")
    if mode not in ("client", "peer"):
        raise UsageError(f"--mode {mode!r}: use client or peer")
    endpoints = tuple(connect) if connect else (zenoh_session.DEFAULT_ENDPOINT,)
    try:
        zenoh_session.check_endpoints("--connect", endpoints)
    except zenoh_session.SessionError as exc:
        raise UsageError(str(exc)) from None
    if (user is None) != (password_file is None):
        raise UsageError("--user and --password-file go together")
    usrpwd = None
    if user is not None and password_file is not None:
        try:
            usrpwd = zenoh_session.credentials(user, password_file)
        except zenoh_session.SessionError as exc:
            raise UsageError(str(exc)) from None
    tls = _tls(tls_ca, tls_cert, tls_key)
    try:
        zenoh_session.config_dict(mode=mode, connect=endpoints, usrpwd=usrpwd, tls=tls)
    except zenoh_session.SessionError as exc:
        raise UsageError(f"--connect: {exc}") from None
    return Request(verb, text, chamber, endpoints, float(timeout_s), mode, usrpwd, tls)


def _tls(ca: str | None, cert: str | None, key: str | None) -> dict[str, Any] | None:
    """zenoh's tls keys for a tls/ endpoint: the router's CA, and for mutual TLS this
    client's certificate and key."""
    if (cert is None) != (key is None):
        raise UsageError("--tls-cert and --tls-key go together")
    for flag, path in (("--tls-ca", ca), ("--tls-cert", cert), ("--tls-key", key)):
        problem = None if path is None else inputs.problem(path)
        if problem is not None:
            raise UsageError(f"{flag} {path!r}: {problem}")
    if ca is None and cert is None:
        return None
    tls: dict[str, Any] = {}
    if ca is not None:
        tls["root_ca_certificate"] = ca
    if cert is not None and key is not None:
        tls.update(connect_certificate=cert, connect_private_key=key, enable_mtls=True)
    return tls


def _line(text: str) -> str:
    return " ".join(str(text).split())


def _message(payload: bytes) -> tuple[bool | None, str]:
    """(ok, message) from a reply record; ok None when the payload is not one."""
    try:
        body: Any = json.loads(payload.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        return None, _line(payload.decode("utf-8", "replace"))
    if (
        isinstance(body, dict)
        and body.get("schema") == records.REPLY_SCHEMA
        and isinstance(body.get("ok"), bool)
    ):
        return body["ok"], _line(str(body.get("message", "")))
    return None, _line(json.dumps(body))


def send(req: Request) -> Outcome:
    """Open a session, send the query, read the first reply, close the session."""
    nobody = f"no chamber {req.chamber!r} answered at {req.where}"
    try:
        session = zenoh_session.open_session(
            mode=req.mode, connect=req.connect, usrpwd=req.usrpwd, tls=req.tls
        )
    except zenoh_session.SessionError:
        why = "nothing listens there, or it refused this session's credentials"
        return Outcome(NO_ANSWER, f"{nobody}: cannot connect ({why})")
    try:
        replies = session.get(
            req.key, payload=req.value.encode("utf-8", "surrogatepass"), timeout=req.timeout_s
        )
        for reply in replies:
            if reply.ok is not None:
                ok, message = _message(reply.ok.payload.to_bytes())
                return Outcome(OK if ok is not False else REFUSED, message)
            if reply.err is not None:
                _, message = _message(reply.err.payload.to_bytes())
                return Outcome(REFUSED, message)
        return Outcome(
            NO_ANSWER,
            f"{nobody} within {req.timeout_s:g} s (is it running, and may this user command it?)",
        )
    finally:
        zenoh_session.close_quietly(session)


def run(
    verb: str,
    value: str | None,
    *,
    out: TextIO | None = None,
    err: TextIO | None = None,
    **kwargs: Any,
) -> int:
    """The whole command: validate, send, print; the exit status."""
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    try:
        req = request(verb, value, **kwargs)
    except UsageError as exc:
        err.write(f"chamber cmd: {exc}\n")
        return USAGE
    outcome = send(req)
    stream = err if outcome.code == NO_ANSWER else out
    prefix = "chamber cmd: " if outcome.code == NO_ANSWER else ""
    stream.write(f"{prefix}{outcome.message}\n")
    stream.flush()
    return outcome.code


__all__ = [
    "DEFAULT_TIMEOUT_S",
    "NO_ANSWER",
    "OK",
    "REFUSED",
    "USAGE",
    "Outcome",
    "Request",
    "UsageError",
    "request",
    "run",
    "send",
]
