"""The zenoh sink: the chamber's telemetry, status, config and events on zenoh, and its
operator commands as queryables (docs/contract.md §5).

Key expressions, for a chamber ``<id>``:

    chamber/<id>/telemetry        publisher: records.telemetry, every tick
    chamber/<id>/status           publisher: records.status, on a mode or alarm change and
                                  at least every ``status_period_s`` (a heartbeat thread);
                                  also a queryable answering the latest status
    chamber/<id>/config           publisher: records.config, on open and on every change;
                                  also a queryable answering the latest config
    chamber/<id>/event            publisher: records.event (mode changes, alarms, commands)
    chamber/<id>/alive            liveliness token, declared last and undeclared first
    chamber/<id>/cmd/<verb>       queryables: setpoint, mode, controller, program, reset-alarm

Late joiners: a dashboard that starts after the service gets the config (and the status)
with a plain ``session.get("chamber/<id>/config")``. A queryable was chosen over zenoh's
AdvancedPublisher cache because it works with any zenoh client (no AdvancedSubscriber
needed), is stable API (zenoh.ext's advanced publisher is marked unstable), and passes a
router's access control with the ordinary ``query``/``reply`` messages, where the cache
would need rules for its ``@adv/...`` liveliness and query keys as well.

Every payload is UTF-8 JSON (encoding ``application/json``) without NaN.

Commands. The query's payload is the command's value, as JSON or as plain text:

    setpoint      25  |  25 30  |  25, 30  |  [25.0]  |  [25, 30]  |  {"value": 25}
                  |  {"value": [25, 30]}        finite numbers, one per channel
    mode          run  |  monitor  |  safe  |  manual  |  manual 0.4  |  "run"
                  |  {"mode": "manual", "u": [0.4]}  |  {"value": "manual 0.4"}
    controller    robust  |  "robust"  |  {"name": "robust"}  |  {"value": "robust"}
    program       start  |  start anneal  |  stop  |  pause  |  resume  |  skip
                  |  {"action": "start", "name": "anneal"}  |  {"value": "start anneal"}
    reset-alarm   (empty)  |  null  |  {}

A payload that starts with ``{``, ``[`` or ``"`` must be valid JSON; anything else is
read as JSON when it parses (``25``, ``null``) and as plain text otherwise. Rejected,
without calling the command handler, and so changing nothing: payloads over
``MAX_PAYLOAD`` bytes (4 KiB), text that is not UTF-8, bad JSON, NaN or infinite numbers
(``NaN``, ``Infinity``, ``1e999``), wrong types (``true`` as a set-point, a list as a
controller name), unknown keys in an object, unknown modes and program actions, names
outside ``[A-Za-z0-9_.-]{1,64}`` and more than ``MAX_CHANNELS`` values. A valid payload is
passed on normalised (setpoint: a list of floats; mode and program: the loop's text form,
``"manual 0.4"``; controller: the name; reset-alarm: None) to
``command_handler(verb, value)``, whose ``(ok, message)`` is the answer.

Replies: the payload is always ``records.reply(verb, ok, message)``. An accepted command
is answered with ``query.reply`` on the command's key; every refusal (a rejected payload
or the handler's ``ok = False``) with ``query.reply_err``, so that a generic zenoh tool
shows it as an error too; a client reads the JSON either way. Only a query for exactly
``chamber/<id>/cmd/<verb>`` is a command: a wildcard get that merely intersects the key
(``chamber/**``) is dropped unanswered, so that no sweep can ever set five values at once.

Threads: ``open``, ``write`` and ``close`` run on the telemetry bus thread (publishing
never delays a tick); a daemon thread re-publishes the status. Queryable callbacks run on
zenoh's own threads and never block them: config and status are answered from bytes
kept ready, commands are queued (at most ``COMMAND_QUEUE``; more are answered "busy")
for one daemon worker thread, which validates the payload and calls
``command_handler`` (Loop.command, which takes the loop's lock) one command at a time;
every exception there becomes an error reply. When the session cannot be opened (the port is in
use, a router refuses the credentials), ``open`` records the reason in ``error`` and
raises, so the bus counts it; ``write`` then publishes nothing, and tries to open the
session again at most every ``reopen_after_s`` (wall time) until it opens, while the
service runs on without zenoh. ``fault`` (read by the telemetry bus, which reports it to
chamber.runtime.health) names the problem while it lasts: the session is not open, the status
heartbeat failed, or replies to queries failed within the last ``CALLBACK_FAULT_S``.
The status payload carries the service's ``faults`` list (empty when all is well).
"""

from __future__ import annotations

import json
import math
import queue
import re
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import zenoh

from chamber.common.jsonready import jsonready
from chamber.config import TelemetrySection
from chamber.telemetry import records
from chamber.telemetry.bus import Item
from chamber.telemetry.zenoh import session as zenoh_session
from chamber.telemetry.zenoh.session import UsrPwd

VERBS = ("setpoint", "mode", "controller", "program", "reset-alarm")
MAX_PAYLOAD = 4096  # bytes
MAX_CHANNELS = 64
MODES = ("run", "manual", "monitor", "safe")
PROGRAM_ACTIONS = ("start", "stop", "pause", "resume", "skip")
JSON = "application/json"
COMMAND_QUEUE = 16  # commands waiting for the loop; more are answered "busy"
REOPEN_AFTER_S = 10.0  # wall seconds between attempts to open a session that failed
CALLBACK_FAULT_S = 60.0  # a failed reply to a query is a fault for this long

_NAME = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")
_NUMBER = re.compile(r"^[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?$")
_SEP = re.compile(r"[\s,]+")

CommandHandler = Callable[[str, Any], tuple[bool, str]]


class PasswordFileAuth(Protocol):
    """What the service's [telemetry.auth] section gives: a user and a password file."""

    @property
    def user(self) -> str: ...

    @property
    def password_file(self) -> str: ...


class PayloadError(ValueError):
    """A command payload that is refused before it reaches the loop."""


# ---------------------------------------------------------------------- command payloads


def _reject_constant(name: str) -> Any:
    raise PayloadError(f"{name} is not a number")


def _finite_float(text: str) -> float:
    x = float(text)
    if not math.isfinite(x):
        raise PayloadError(f"{text} is not a finite number")
    return x


def decode(raw: bytes) -> Any:
    """The payload's value: parsed JSON, plain text (str), or None when empty."""
    if len(raw) > MAX_PAYLOAD:
        raise PayloadError(f"payload of {len(raw)} bytes is over the {MAX_PAYLOAD}-byte limit")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise PayloadError("payload is not UTF-8 text") from None
    text = text.strip()
    if not text:
        return None
    try:
        return json.loads(text, parse_constant=_reject_constant, parse_float=_finite_float)
    except PayloadError as exc:
        if text[0] in '{["':
            raise PayloadError(f"bad JSON: {exc}") from None
    except (ValueError, RecursionError) as exc:
        if text[0] in '{["':
            why = exc.msg if isinstance(exc, json.JSONDecodeError) else "nested too deeply"
            raise PayloadError(f"bad JSON: {why}") from None
    return text


def _number(x: Any, what: str) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float | str):
        raise PayloadError(f"{what}: {_show(x)} is not a number")
    if isinstance(x, str):
        if not _NUMBER.match(x):
            raise PayloadError(f"{what}: {_show(x)} is not a number")
    try:
        value = float(x)
    except OverflowError:
        raise PayloadError(f"{what}: {_show(x)} is out of range") from None
    if not math.isfinite(value):
        raise PayloadError(f"{what}: {_show(x)} is not a finite number")
    return value


def _numbers(x: Any, what: str) -> list[float]:
    if isinstance(x, str):
        items: list[Any] = [t for t in _SEP.split(x.strip()) if t]
    elif isinstance(x, list):
        items = x
    else:
        items = [x]
    if not items:
        raise PayloadError(f"{what} needs at least one number")
    if len(items) > MAX_CHANNELS:
        raise PayloadError(f"{what}: {len(items)} values, at most {MAX_CHANNELS}")
    return [_number(v, what) for v in items]


def _show(x: Any) -> str:
    text = repr(x)
    return text if len(text) <= 40 else text[:37] + "..."


def _fields(value: Mapping[str, Any], verb: str, allowed: Sequence[str]) -> None:
    extra = sorted(str(k) for k in value if k not in allowed)
    if extra:
        raise PayloadError(f"unknown key {extra[0]!r} (use {', '.join(allowed)})")
    if not value:
        raise PayloadError(f"an empty object (use {', '.join(allowed)})")


def _text(x: Any, what: str) -> str:
    if not isinstance(x, str):
        raise PayloadError(f"{what} must be text, got {_show(x)}")
    return x


def _name(x: Any, what: str) -> str:
    name = _text(x, what).strip()
    if not _NAME.match(name):
        raise PayloadError(f"{what} {_show(name)}: use 1 to 64 of A-Z a-z 0-9 _ . -")
    return name


def _setpoint(value: Any) -> list[float]:
    if isinstance(value, dict):
        _fields(value, "setpoint", ("value",))
        value = value["value"]
    if value is None:
        raise PayloadError("setpoint needs a value, e.g. 25 or [25, 30]")
    if isinstance(value, list) and any(isinstance(v, str) for v in value):
        raise PayloadError("setpoint: a JSON list holds numbers, not text")
    return _numbers(value, "setpoint")


def _mode(value: Any) -> str:
    u: list[float] = []
    if isinstance(value, dict):
        if "value" in value:
            _fields(value, "mode", ("value",))
            value = value["value"]
        else:
            _fields(value, "mode", ("mode", "u"))
            if "u" in value:
                u = _numbers(value["u"], "manual duty")
            value = value.get("mode")
    if value is None:
        raise PayloadError(f"mode needs one of {', '.join(MODES)}")
    parts = _text(value, "mode").split()
    if not parts:
        raise PayloadError(f"mode needs one of {', '.join(MODES)}")
    name, args = parts[0].lower(), parts[1:]
    if name not in MODES:
        raise PayloadError(f"unknown mode {_show(parts[0])} (use {', '.join(MODES)})")
    if args:
        if u:
            raise PayloadError("give the manual duty once: in the text or as u")
        u = _numbers(args, "manual duty")
    if u and name != "manual":
        raise PayloadError(f"mode {name} takes no duty (only manual does)")
    if len(u) > MAX_CHANNELS:
        raise PayloadError(f"manual duty: {len(u)} values, at most {MAX_CHANNELS}")
    return " ".join([name, *(repr(x) for x in u)])


def _controller(value: Any) -> str:
    if isinstance(value, dict):
        key = "name" if "name" in value else "value"
        _fields(value, "controller", (key,))
        value = value[key]
    if value is None:
        raise PayloadError("controller needs a name")
    return _name(value, "controller")


def _program(value: Any) -> str:
    if isinstance(value, dict):
        if "value" in value:
            _fields(value, "program", ("value",))
            value = value["value"]
        else:
            _fields(value, "program", ("action", "name"))
            action = _text(value.get("action"), "program action")
            name = value.get("name")
            value = action if name is None else f"{action} {_name(name, 'program')}"
    if value is None:
        raise PayloadError(f"program needs one of {', '.join(PROGRAM_ACTIONS)}")
    parts = _text(value, "program").split()
    if not parts:
        raise PayloadError(f"program needs one of {', '.join(PROGRAM_ACTIONS)}")
    action, args = parts[0].lower(), parts[1:]
    if action not in PROGRAM_ACTIONS:
        known = ", ".join(PROGRAM_ACTIONS)
        raise PayloadError(f"unknown program action {_show(parts[0])} (use {known})")
    if action != "start" and args:
        raise PayloadError(f"program {action} takes no name")
    if len(args) > 1:
        raise PayloadError("program start takes one name")
    return " ".join([action, *(_name(a, "program") for a in args)])


def _reset_alarm(value: Any) -> None:
    if value is None or value == {} or value == "":
        return None
    raise PayloadError(f"reset-alarm takes no value, got {_show(value)}")


_NORMALISE: dict[str, Callable[[Any], Any]] = {
    "setpoint": _setpoint,
    "mode": _mode,
    "controller": _controller,
    "program": _program,
    "reset-alarm": _reset_alarm,
}


def parse_command(verb: str, raw: bytes | str) -> Any:
    """The value to hand to ``command_handler(verb, value)``; PayloadError if refused."""
    normalise = _NORMALISE.get(verb)
    if normalise is None:
        raise PayloadError(f"unknown command {verb!r} (known: {', '.join(VERBS)})")
    data = raw.encode("utf-8", "surrogatepass") if isinstance(raw, str) else bytes(raw)
    return normalise(decode(data))


def answer(verb: str, raw: bytes, handler: CommandHandler) -> tuple[bool, str]:
    """Validate ``raw`` and, when valid, run the handler: the (ok, message) to reply."""
    try:
        value = parse_command(verb, raw)
    except PayloadError as exc:
        message = str(exc)
        return False, message if message.startswith(verb) else f"{verb}: {message}"
    try:
        ok, message = handler(verb, value)
    except Exception as exc:  # a fault in the handler is a refusal, never a crash
        return False, f"{verb}: failed: {type(exc).__name__}: {exc}"
    return bool(ok), str(message)


# ---------------------------------------------------------------------- the sink


def _dumps(obj: Mapping[str, Any]) -> bytes:
    # The payloads are JSON-ready already (records.py maps NaN to null); the cleaning pass,
    # two thirds of the cost, is for the odd value that is not.
    try:
        return json.dumps(obj, allow_nan=False).encode("utf-8")
    except (TypeError, ValueError):
        return json.dumps(jsonready(obj), allow_nan=False).encode("utf-8")


class ZenohSink:
    """Publishes one chamber on zenoh and answers its commands (see the module docstring)."""

    name = "zenoh"

    def __init__(
        self,
        meta: records.Meta,
        *,
        listen: Sequence[str] = (zenoh_session.DEFAULT_ENDPOINT,),
        connect: Sequence[str] = (),
        mode: str = "peer",
        auth: UsrPwd | PasswordFileAuth | None = None,
        command_handler: CommandHandler | None = None,
        config_payload: Mapping[str, Any] | None = None,
        status_period_s: float = 1.0,
        tls: Mapping[str, Any] | None = None,
        reopen_after_s: float | None = None,
    ) -> None:
        if not (math.isfinite(status_period_s) and status_period_s > 0):
            raise ValueError("status_period_s must be a finite number > 0")
        self.meta = meta
        self.listen = list(listen)
        self.connect = list(connect)
        self.mode = mode
        self.auth = auth
        self.tls = None if tls is None else dict(tls)  # zenoh_session's tls keys
        self.command_handler = command_handler
        self.status_period_s = float(status_period_s)
        self.prefix = f"chamber/{meta.chamber_id}"
        self.error: str | None = None  # why the session is not open, if it is not
        self.published = 0
        self.commands = 0
        self.refused = 0
        self.callback_errors = 0
        self.reopen_after_s = REOPEN_AFTER_S if reopen_after_s is None else float(reopen_after_s)
        self._wanted = False  # open() was called and close() was not: keep trying
        self._reopen_at = 0.0  # monotonic
        self._callback_error_at: float | None = None  # monotonic
        self._session: zenoh.Session | None = None
        self._pubs: dict[str, Any] = {}
        self._queryables: list[Any] = []
        self._token: Any = None
        self._lock = threading.RLock()  # the status state, shared with the heartbeat
        self._stop = threading.Event()
        self._heartbeat: threading.Thread | None = None
        self._commands: queue.Queue[tuple[str, Any] | None] | None = None
        self._worker: threading.Thread | None = None
        self._config = records.config(meta, config_payload or {})
        self._config_bytes = _dumps(self._config)
        self._mode = "idle"
        self._alarm_codes: tuple[str, ...] = ()
        self._alarms: dict[str, dict[str, Any]] = {}  # code -> the alarm event's data
        self._status_extra: dict[str, Any] = {"faults": []}
        self._status_bytes = _dumps(self._status())

    @classmethod
    def from_section(
        cls,
        meta: records.Meta,
        section: TelemetrySection,
        *,
        command_handler: CommandHandler | None = None,
        config_payload: Mapping[str, Any] | None = None,
    ) -> ZenohSink:
        """From the config's [telemetry] section (listen, connect, mode, auth)."""
        return cls(
            meta,
            listen=section.listen,
            connect=section.connect,
            mode=section.mode,
            auth=section.auth,
            command_handler=command_handler,
            config_payload=config_payload,
        )

    @property
    def is_open(self) -> bool:
        return self._session is not None

    @property
    def fault(self) -> str | None:
        """What is wrong now, if anything (see the module docstring)."""
        if self.error is not None:
            return self.error
        at = self._callback_error_at
        if at is not None and time.monotonic() - at < CALLBACK_FAULT_S:
            return f"zenoh: {self.callback_errors} repl(ies) to queries failed so far"
        return None

    def key(self, leaf: str) -> str:
        return f"{self.prefix}/{leaf}"

    # -------------------------------------------------------------- lifecycle

    def _usrpwd(self) -> UsrPwd | None:
        auth = self.auth
        if auth is None or isinstance(auth, UsrPwd):
            return auth
        return zenoh_session.credentials(auth.user, Path(auth.password_file))

    def open(self) -> None:
        self._wanted = True
        try:
            self._open()
        except Exception as exc:
            text = zenoh_session.one_line(exc)
            self.error = f"zenoh: {text}"
            self._teardown()
            self._reopen_at = time.monotonic() + self.reopen_after_s
            raise RuntimeError(self.error) from None
        self.error = None

    def _open(self) -> None:
        session = zenoh_session.open_session(
            mode=self.mode,
            listen=self.listen,
            connect=self.connect,
            usrpwd=self._usrpwd(),
            tls=self.tls,
        )
        self._session = session
        drop, block = zenoh.CongestionControl.DROP, zenoh.CongestionControl.BLOCK
        # Telemetry is superseded every tick: dropped under congestion, never queued up.
        # The rest is rare and matters: it may hold up the bus thread, never the loop.
        for leaf, cc in (("telemetry", drop), ("status", block), ("config", block)):
            self._pubs[leaf] = session.declare_publisher(
                self.key(leaf), encoding=JSON, congestion_control=cc
            )
        self._pubs["event"] = session.declare_publisher(
            self.key("event"), encoding=JSON, congestion_control=block
        )
        for leaf in ("config", "status"):
            self._queryables.append(
                session.declare_queryable(self.key(leaf), _direct(self._latest(leaf)))
            )
        if self.command_handler is not None:
            self._commands = queue.Queue(maxsize=COMMAND_QUEUE)
            self._worker = threading.Thread(
                target=self._serve,
                args=(self._commands, self.command_handler),
                name=f"zenoh-cmd-{self.meta.chamber_id}",
                daemon=True,
            )
            self._worker.start()
            for verb in VERBS:
                key = self.key(f"cmd/{verb}")
                self._queryables.append(
                    session.declare_queryable(key, _direct(self._on_command(verb)))
                )
        self._pubs["config"].put(self._config_bytes)
        self._publish_status()
        self._token = session.liveliness().declare_token(self.key("alive"))
        self._stop.clear()
        self._heartbeat = threading.Thread(
            target=self._beat, name=f"zenoh-status-{self.meta.chamber_id}", daemon=True
        )
        self._heartbeat.start()

    def close(self) -> None:
        self._wanted = False
        self._stop.set()
        if self._heartbeat is not None:
            self._heartbeat.join(timeout=2.0)
            self._heartbeat = None
        problems = self._teardown()
        if problems:
            raise RuntimeError("zenoh close: " + "; ".join(problems))

    def _teardown(self) -> list[str]:
        # The token goes first: once "alive" is gone nobody should expect an answer. The
        # commands already queued are answered before the session closes.
        with self._lock:
            session, self._session = self._session, None
            first = [self._token, *self._queryables]
            last = [*self._pubs.values(), session]
            self._token, self._queryables, self._pubs = None, [], {}
        problems = zenoh_session.close_quietly(*first)
        commands, self._commands = self._commands, None
        if commands is not None:
            try:
                commands.put(None, timeout=2.0)
            except queue.Full:  # a handler that hangs: its daemon worker is left behind
                pass
        if self._worker is not None:
            self._worker.join(timeout=2.0)
            self._worker = None
        return problems + zenoh_session.close_quietly(*last)

    # -------------------------------------------------------------- publishing

    def write(self, item: Item) -> None:
        if self._session is None:
            # A status item still updates what the next session will publish first.
            if item.kind == "status":
                with self._lock:
                    self._write(item)
            if not (self._wanted and time.monotonic() >= self._reopen_at):
                return
            try:
                self.open()
            except RuntimeError:
                return  # self.error says why; the bus reports it
        with self._lock:
            self._write(item)

    def _write(self, item: Item) -> None:
        if item.kind == "tick" and item.tick is not None:
            tick = item.tick
            wall = item.data.get("wall_time")
            payload = records.telemetry(tick, self.meta, wall_time=wall)
            self._put("telemetry", _dumps(payload))
            self._status_extra.update(
                k=tick.k,
                t=tick.t,
                controller=tick.controller,
                program=None if tick.program is None else dict(tick.program),
                overruns=tick.overruns,
            )
            if tick.mode != self._mode or tuple(tick.alarms) != self._alarm_codes:
                self._mode, self._alarm_codes = tick.mode, tuple(tick.alarms)
                self._publish_status()
        elif item.kind == "event":
            self._event(item.data)
        elif item.kind == "config":
            body = item.data
            record = (
                dict(body)
                if body.get("schema") == records.CONFIG_SCHEMA
                else records.config(self.meta, body)
            )
            self._config = record
            self._config_bytes = _dumps(record)
            self._put("config", self._config_bytes)
        elif item.kind == "status":
            data = dict(item.data)
            if "mode" in data:
                self._mode = str(data.pop("mode"))
            if "alarms" in data:
                alarms = data.pop("alarms") or []
                full = [dict(a) if isinstance(a, Mapping) else {"code": str(a)} for a in alarms]
                self._alarms = {str(a.get("code")): a for a in full}
                self._alarm_codes = tuple(self._alarms)
            data.pop("schema", None)
            self._status_extra.update(data)
            self._publish_status()

    def _event(self, data: Mapping[str, Any]) -> None:
        # An event item is {"kind": ..., "data": {...}} or {"kind": ..., **fields}.
        if data.get("schema") == records.EVENT_SCHEMA:
            record = dict(data)
        else:
            kind = str(data.get("kind", "event"))
            inner = data.get("data")
            fields = (
                dict(inner)
                if isinstance(inner, Mapping)
                else {k: v for k, v in data.items() if k != "kind"}
            )
            record = records.event(self.meta, kind, fields)
        self._put("event", _dumps(record))
        what, info = record.get("kind"), record.get("data")
        if not isinstance(info, Mapping):
            return
        if what == "alarm" and "code" in info:
            code = str(info["code"])
            self._alarms[code] = dict(info)
            if code not in self._alarm_codes:
                self._alarm_codes = (*self._alarm_codes, code)
            self._publish_status()
        elif what == "mode" and "to" in info and info["to"] != self._mode:
            self._mode = str(info["to"])
            self._publish_status()

    def _status(self) -> dict[str, Any]:
        alarms = [self._alarms.get(code, {"code": code}) for code in self._alarm_codes]
        return records.status(self.meta, self._mode, alarms, self._status_extra)

    def _publish_status(self) -> None:
        with self._lock:
            self._status_bytes = _dumps(self._status())
            pub = self._pubs.get("status")
            if pub is not None:
                pub.put(self._status_bytes)
                self.published += 1

    def _beat(self) -> None:
        while not self._stop.wait(self.status_period_s):
            try:
                self._publish_status()
            except Exception as exc:  # the session went away under us: stop quietly
                self.error = f"zenoh: status: {zenoh_session.one_line(exc)}"
                return

    def _put(self, leaf: str, payload: bytes) -> None:
        pub = self._pubs.get(leaf)
        if pub is not None:
            pub.put(payload)
            self.published += 1

    # -------------------------------------------------------------- queryables

    def _latest(self, leaf: str) -> Callable[[zenoh.Query], None]:
        key = self.key(leaf)

        def reply(query: zenoh.Query) -> None:
            try:
                payload = self._config_bytes if leaf == "config" else self._status_bytes
                query.reply(key, payload, encoding=JSON)
            except Exception:
                self._callback_failed()
            finally:
                _drop(query)

        return reply

    def _on_command(self, verb: str) -> Callable[[zenoh.Query], None]:
        key = self.key(f"cmd/{verb}")

        def on_query(query: zenoh.Query) -> None:
            # On a zenoh thread: never block it. The worker thread runs the handler.
            if str(query.key_expr) != key:
                _drop(query)  # a wildcard sweep, not a command addressed to this verb
                return
            commands = self._commands
            try:
                if commands is None:
                    raise queue.Full
                commands.put_nowait((verb, query))
            except queue.Full:
                self._reply(query, verb, False, f"{verb}: busy, {COMMAND_QUEUE} commands queued")

        return on_query

    def _serve(
        self, commands: queue.Queue[tuple[str, Any] | None], handler: CommandHandler
    ) -> None:
        while True:
            job = commands.get()
            if job is None:
                return
            verb, query = job
            try:
                payload = query.payload
                raw = b"" if payload is None else payload.to_bytes()
                ok, message = answer(verb, raw, handler)
            except Exception as exc:
                ok, message = False, f"{verb}: failed: {type(exc).__name__}: {exc}"
            self._reply(query, verb, ok, message)

    def _reply(self, query: zenoh.Query, verb: str, ok: bool, message: str) -> None:
        try:
            body = _dumps(records.reply(verb, ok, message))
            if ok:
                self.commands += 1
                query.reply(self.key(f"cmd/{verb}"), body, encoding=JSON)
            else:
                self.refused += 1
                query.reply_err(body, encoding=JSON)
        except Exception:
            self._callback_failed()
        finally:
            _drop(query)

    def _callback_failed(self) -> None:
        # On a zenoh thread: two plain assignments, no lock, nothing that could block.
        self.callback_errors += 1
        self._callback_error_at = time.monotonic()


def _direct(callback: Callable[[zenoh.Query], None]) -> Any:
    # Run on zenoh's own thread (indirect=False): an indirect callback gets a Python
    # thread that is not a daemon, and one left behind by a session that was never
    # closed keeps the interpreter from exiting. These callbacks only copy bytes or
    # queue the query, so zenoh's thread is never held up.
    return zenoh.handlers.Callback(callback, indirect=False)


def _drop(query: zenoh.Query) -> None:
    # Finalises the query at once, so the querier does not wait for its timeout.
    try:
        query.drop()
    except Exception:
        pass


__all__ = [
    "COMMAND_QUEUE",
    "MAX_CHANNELS",
    "MAX_PAYLOAD",
    "VERBS",
    "CommandHandler",
    "PasswordFileAuth",
    "PayloadError",
    "ZenohSink",
    "answer",
    "decode",
    "parse_command",
]
