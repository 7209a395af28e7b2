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

Late joiners get the config (and the status) with a plain get on its key, answered from
the latest payload (docs/architecture.md §7). Every payload is UTF-8 JSON (encoding
``application/json``) without NaN.

Commands. A query's payload is the command's value, judged by the operator-command
grammar (chamber.runtime.commands, which lists the forms). A refused payload never reaches
the command handler and so changes nothing; a valid one is handed on in its canonical
form (setpoint: a list of floats; mode and program: text such as ``"manual 0.4"``;
controller: the name; reset-alarm: None) to ``command_handler(verb, value)``, whose
``(ok, message)`` is the answer.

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
every exception there becomes an error reply. When the session cannot be opened (the port
is in use, a router refuses the credentials), ``open`` records the reason in ``error`` and
raises, so the bus counts it; ``write`` then publishes nothing, and tries to open the
session again at most every ``reopen_after_s`` (wall time) until it opens, while the
service runs on without zenoh. ``fault`` (read by the telemetry bus, which reports it to
chamber.runtime.health) names the problem while it lasts: the session is not open, the
status heartbeat failed, or replies to queries failed within the last
``CALLBACK_FAULT_S``. The status payload carries the service's ``faults`` list (empty
when all is well).
"""

from __future__ import annotations

import json
import math
import queue
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import zenoh

from chamber.common.jsonready import jsonready
from chamber.config import TelemetrySection
from chamber.runtime import commands
from chamber.telemetry import records
from chamber.telemetry.bus import Item
from chamber.telemetry.zenoh import session as zenoh_session
from chamber.telemetry.zenoh.session import UsrPwd

JSON = "application/json"
COMMAND_QUEUE = 16  # commands waiting for the loop; more are answered "busy"
REOPEN_AFTER_S = 10.0  # wall seconds between attempts to open a session that failed
CALLBACK_FAULT_S = 60.0  # a failed reply to a query is a fault for this long

CommandHandler = Callable[[str, Any], tuple[bool, str]]


class PasswordFileAuth(Protocol):
    """What the service's [telemetry.auth] section gives: a user and a password file."""

    @property
    def user(self) -> str: ...

    @property
    def password_file(self) -> str: ...


def answer(verb: str, raw: bytes, handler: CommandHandler) -> tuple[bool, str]:
    """Validate ``raw`` and, when valid, run the handler: the (ok, message) to reply."""
    try:
        command = commands.parse_payload(verb, raw)
    except commands.CommandError as exc:
        return False, commands.refusal(verb, exc)
    try:
        ok, message = handler(verb, command.value)
    except Exception as exc:  # a fault in the handler is a refusal, never a crash
        return False, f"{verb}: failed: {type(exc).__name__}: {exc}"
    return bool(ok), str(message)


# ---------------------------------------------------------------------- the sink


def _dumps(obj: Mapping[str, Any]) -> bytes:
    # The payloads are JSON-ready already (records.py maps NaN to null); the cleaning pass
    # is only for the odd value that is not.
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
            for verb in commands.VERBS:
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
    "CommandHandler",
    "PasswordFileAuth",
    "ZenohSink",
    "answer",
]
