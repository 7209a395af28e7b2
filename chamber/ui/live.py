"""The live dashboard (``chamber dashboard``): a ``Dashboard`` fed from zenoh.

It subscribes to ``chamber/<id>/**`` (telemetry, status, config and events: docs/contract.md
§5) and to the service's liveliness token ``chamber/<id>/alive``, through a session that
connects to the given endpoints and listens nowhere (chamber.telemetry.zenoh.session). A
dashboard started after the service asks its ``config`` and ``status`` queryables for
what was published before it came; without a config the names are inferred until one
arrives.

Zenoh calls back on its own threads, and Rerun's time cursor is per thread: the callbacks
only queue what they receive (dropping when the queue is full, never blocking zenoh) and
the caller's thread logs it all.
"""

from __future__ import annotations

import json
import queue
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import zenoh

from chamber.telemetry.records import CONFIG_SCHEMA, STATUS_SCHEMA
from chamber.telemetry.zenoh import session as zenoh_session
from chamber.ui.dashboard import Dashboard
from chamber.ui.viewer import DashboardError, StopOn

DEFAULT_ENDPOINT = zenoh_session.DEFAULT_ENDPOINT


def open_session(endpoints: Sequence[str], mode: str = "peer") -> zenoh.Session:
    """A session that connects to ``endpoints`` and listens nowhere; DashboardError when
    it cannot open."""
    try:
        return zenoh_session.open_session(mode=mode, connect=list(endpoints))
    except zenoh_session.SessionError as exc:
        raise DashboardError(f"zenoh {', '.join(endpoints)}: {exc}") from None


def _decode(raw: bytes) -> dict[str, Any] | None:
    try:
        obj = json.loads(raw)
    except (ValueError, UnicodeDecodeError):
        return None
    return obj if isinstance(obj, dict) else None


def query_latest(
    session: Any, chamber_id: str, leaf: str, schema: str, timeout_s: float
) -> dict[str, Any] | None:
    """The latest payload from the service's queryable ``chamber/<id>/<leaf>`` (the zenoh
    sink answers ``config`` and ``status``), or None without one."""
    try:
        for reply in session.get(f"chamber/{chamber_id}/{leaf}", timeout=timeout_s):
            sample = reply.ok
            if sample is None:
                continue
            payload = _decode(sample.payload.to_bytes())
            if payload is not None and payload.get("schema") == schema:
                return payload
    except Exception:  # no queryable, a router that refuses queries: wait for a sample
        return None
    return None


def run_live(
    dashboard: Dashboard,
    chamber_id: str,
    endpoints: Sequence[str],
    *,
    mode: str = "peer",
    duration_s: float | None = None,
    stop: StopOn | None = None,
    query_timeout_s: float = 2.0,
    log: Callable[[str], None] | None = None,
) -> int:
    """Feed ``dashboard`` from ``chamber/<id>/**`` until ``stop`` or ``duration_s`` of wall
    time; returns the number of payloads logged."""
    say = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    stop = stop or StopOn()
    inbox: queue.Queue[tuple[str, Any]] = queue.Queue(maxsize=100_000)

    def on_sample(sample: Any) -> None:
        try:
            inbox.put_nowait(("sample", sample.payload.to_bytes()))
        except queue.Full:  # the viewer cannot keep up: drop, never block zenoh
            pass

    def on_alive(sample: Any) -> None:
        inbox.put(("alive", sample.kind == zenoh.SampleKind.PUT))

    deadline = None if duration_s is None else time.monotonic() + duration_s
    fed = 0
    session = open_session(endpoints, mode)
    key = f"chamber/{chamber_id}/**"
    declared: list[Any] = []
    try:
        declared.append(session.declare_subscriber(key, on_sample))
        declared.append(
            session.liveliness().declare_subscriber(
                f"chamber/{chamber_id}/alive", on_alive, history=True
            )
        )
        # A late joiner asks for what the service published before it came.
        config = query_latest(session, chamber_id, "config", CONFIG_SCHEMA, query_timeout_s)
        status = query_latest(session, chamber_id, "status", STATUS_SCHEMA, query_timeout_s)
        for payload in (config, status):
            if payload is not None and dashboard.feed(payload):
                fed += 1
        say(
            f"chamber dashboard: subscribed to {key} via {', '.join(endpoints)}"
            + ("" if config is not None else " (no config yet: names inferred until one comes)")
        )
        while not stop.is_set():
            if deadline is not None and time.monotonic() >= deadline:
                break
            wait = 0.2 if deadline is None else max(0.0, min(0.2, deadline - time.monotonic()))
            try:
                what, data = inbox.get(timeout=wait)
            except queue.Empty:
                continue
            if what == "alive":
                dashboard.liveliness(bool(data))
                continue
            payload = _decode(data)
            if payload is not None and dashboard.feed(payload):
                fed += 1
    finally:
        for obj in declared:
            obj.undeclare()
        session.close()
    return fed


__all__ = ["DEFAULT_ENDPOINT", "open_session", "query_latest", "run_live"]
