"""The zenoh sink and `chamber cmd` over real sessions on loopback (docs/contract.md §4, §5).

Every session listens on a free 127.0.0.1 port with multicast scouting off; the service's
default, tcp/127.0.0.1:7447, is never assumed to be free here.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from support import ROOT
from support.net import free_endpoint, taken_port
from support.polling import WAIT_S, wait_for

from chamber.cli import cmd
from chamber.config import TelemetrySection
from chamber.runtime.commands import MAX_PAYLOAD, VERBS, CommandError, parse_payload
from chamber.runtime.loop import Lateness, Tick
from chamber.telemetry import records
from chamber.telemetry.bus import Bus, Item
from chamber.telemetry.zenoh import session as zenoh_session
from chamber.telemetry.zenoh.sink import COMMAND_QUEUE, ZenohSink

META = records.Meta(
    chamber_id="zt",
    time_unit="min",
    ts=0.2,
    channels=("temperature",),
    actuators=("heater",),
    units=("°C",),
)


def make_tick(k: int = 0, mode: str = "run", alarms: tuple[str, ...] = ()) -> Tick:
    return Tick(
        k=k,
        t=0.2 * k,
        r=np.array([26.0]),
        y=np.array([24.5]),
        u_req=np.array([1.3]),
        u_applied=np.array([1.0]),
        saturated=np.array([True]),
        lateness=0.001,
        overruns=0,
        y_true=np.array([24.4]),
        mode=mode,
        alarms=alarms,
        stats=Lateness(0.001, 0.002, 0.003),
        controller="main",
        internals={"y_pred": 24.9, "bad": float("nan")},
    )


class Recorder:
    """A command handler that records its calls; refuses the values in ``refuse``."""

    def __init__(self, refuse: tuple[Any, ...] = ()) -> None:
        self.calls: list[tuple[str, Any]] = []
        self.refuse = refuse
        self.lock = threading.Lock()

    def __call__(self, verb: str, value: Any) -> tuple[bool, str]:
        with self.lock:
            self.calls.append((verb, value))
        if value in self.refuse:
            return False, f"{verb} {value!r} refused"
        return True, f"{verb} {value!r} done"


@pytest.fixture
def recorder() -> Recorder:
    return Recorder(refuse=([99.0], "controller-nope"))


@pytest.fixture
def sink(recorder: Recorder) -> Iterator[ZenohSink]:
    s = ZenohSink(
        META,
        listen=[free_endpoint()],
        command_handler=recorder,
        config_payload={"controller": "main", "controllers": ["main", "robust"]},
        status_period_s=0.1,
    )
    s.open()
    try:
        yield s
    finally:
        s.close()


@pytest.fixture
def client(sink: ZenohSink) -> Iterator[zenoh.Session]:
    session = zenoh_session.open_session(mode="client", connect=sink.listen)
    try:
        yield session
    finally:
        session.close()


def replies(
    session: zenoh.Session, key: str, payload: bytes | str | None = None, timeout_s: float = 2.0
) -> list[tuple[str, dict[str, Any]]]:
    out = []
    for reply in session.get(key, payload=payload, timeout=timeout_s):
        if reply.ok is not None:
            out.append(("ok", json.loads(reply.ok.payload.to_bytes())))
        else:
            assert reply.err is not None
            out.append(("err", json.loads(reply.err.payload.to_bytes())))
    return out


class Samples:
    def __init__(self) -> None:
        self.items: list[tuple[str, dict[str, Any]]] = []
        self.lock = threading.Lock()

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.items.append((str(sample.key_expr), json.loads(sample.payload.to_bytes())))

    def of(self, key: str) -> list[dict[str, Any]]:
        with self.lock:
            return [body for k, body in self.items if k == key]


# ---------------------------------------------------------------------- session config


def test_session_config_is_explicit_and_loopback_only() -> None:
    peer = zenoh_session.config_dict(listen=["tcp/127.0.0.1:7447"])
    assert peer["mode"] == "peer"
    assert peer["listen"]["endpoints"] == ["tcp/127.0.0.1:7447"]
    assert peer["scouting"]["multicast"]["enabled"] is False
    assert peer["scouting"]["gossip"]["enabled"] is True
    assert "transport" not in peer

    auth = zenoh_session.UsrPwd("alice", "s3cret")
    client = zenoh_session.config_dict(
        mode="client", listen=["tcp/127.0.0.1:1"], connect=["tcp/127.0.0.1:2"], usrpwd=auth
    )
    assert client["listen"]["endpoints"] == []  # a client never listens
    assert client["scouting"] == {"multicast": {"enabled": False}, "gossip": {"enabled": False}}
    assert client["transport"]["auth"]["usrpwd"] == {"user": "alice", "password": "s3cret"}
    assert "s3cret" not in repr(auth)

    router = zenoh_session.config_dict(
        mode="router", listen=["tcp/127.0.0.1:3"], dictionary_file="/x/users.txt"
    )
    assert router["scouting"]["gossip"]["enabled"] is False
    assert router["transport"]["auth"]["usrpwd"] == {"dictionary_file": "/x/users.txt"}
    for cfg in (peer, client, router):
        zenoh_session.make_config(cfg)  # zenoh itself accepts every key


@pytest.mark.parametrize(
    ("kwargs", "problem"),
    [
        ({"mode": "server"}, "mode 'server'"),
        ({"listen": ["localhost"]}, "not an endpoint"),
        ({"mode": "client"}, "needs at least one connect endpoint"),
    ],
)
def test_session_config_errors_are_one_line(kwargs: dict[str, Any], problem: str) -> None:
    with pytest.raises(zenoh_session.SessionError, match=problem):
        zenoh_session.config_dict(**kwargs)


def test_password_files(tmp_path: Path) -> None:
    f = tmp_path / "pw"
    f.write_text("hunter2\n")
    assert zenoh_session.credentials("op", f) == zenoh_session.UsrPwd("op", "hunter2")
    f.write_text("")
    with pytest.raises(zenoh_session.SessionError, match="empty"):
        zenoh_session.read_password(f)
    with pytest.raises(zenoh_session.SessionError, match="cannot read"):
        zenoh_session.read_password(tmp_path / "missing")
    with pytest.raises(zenoh_session.SessionError, match="no spaces"):
        zenoh_session.credentials("a:b", f)


# ---------------------------------------------------------------------- payload parsing


@pytest.mark.parametrize(
    ("verb", "payload", "value"),
    [
        ("setpoint", "25", [25.0]),
        ("setpoint", " 25.5 ", [25.5]),
        ("setpoint", "[25.0]", [25.0]),
        ("setpoint", "[25, 30]", [25.0, 30.0]),
        ("setpoint", "25 30", [25.0, 30.0]),
        ("setpoint", "25, 30", [25.0, 30.0]),
        ("setpoint", '{"value": 25}', [25.0]),
        ("setpoint", '{"value": [25, -3e1]}', [25.0, -30.0]),
        ("setpoint", '"27"', [27.0]),
        ("mode", "run", "run"),
        ("mode", "RUN", "run"),
        ("mode", '"monitor"', "monitor"),
        ("mode", "safe", "safe"),
        ("mode", "manual", "manual"),
        ("mode", "manual 0.4", "manual 0.4"),
        ("mode", '{"mode": "manual", "u": [0.4]}', "manual 0.4"),
        ("mode", '{"mode": "manual", "u": 0.25}', "manual 0.25"),
        ("mode", '{"value": "manual 0.5 0.6"}', "manual 0.5 0.6"),
        ("controller", "robust", "robust"),
        ("controller", '"robust"', "robust"),
        ("controller", '{"name": "robust"}', "robust"),
        ("controller", '{"value": "pid-2.a"}', "pid-2.a"),
        ("program", "start", "start"),
        ("program", "start anneal", "start anneal"),
        ("program", "stop", "stop"),
        ("program", "Pause", "pause"),
        ("program", '{"action": "start", "name": "anneal"}', "start anneal"),
        ("program", '{"action": "skip"}', "skip"),
        ("program", '{"value": "resume"}', "resume"),
        ("reset-alarm", "", None),
        ("reset-alarm", "null", None),
        ("reset-alarm", "{}", None),
    ],
)
def test_payload_formats(verb: str, payload: str, value: Any) -> None:
    assert parse_payload(verb, payload.encode()).value == value


BAD = [
    ("setpoint", b"\xff\xfe25", "not UTF-8"),
    ("setpoint", b"1" * (MAX_PAYLOAD + 1), "limit"),
    ("setpoint", b"[25", "bad JSON"),
    ("setpoint", b'{"value": 25', "bad JSON"),
    ("setpoint", b"NaN", "not a number"),
    ("setpoint", b"[NaN]", "bad JSON"),
    ("setpoint", b"nan", "not a number"),
    ("setpoint", b"inf", "not a number"),
    ("setpoint", b"-Infinity", "not a number"),
    ("setpoint", b"1e999", "not a finite number"),
    ("setpoint", b"[1e999]", "bad JSON"),
    ("setpoint", b"1" * 400, "out of range"),
    ("setpoint", b"true", "not a number"),
    ("setpoint", b"[true]", "not a number"),
    ("setpoint", b'["25"]', "numbers, not text"),
    ("setpoint", b"[[25]]", "not a number"),
    ("setpoint", b'{"value": 25, "x": 1}', "unknown key 'x'"),
    ("setpoint", b"{}", "empty object"),
    ("setpoint", b"", "needs a value"),
    ("setpoint", b"0x19", "not a number"),
    ("setpoint", b"1_000", "not a number"),
    ("setpoint", ", ".join(["1"] * 65).encode(), "at most 64"),
    ("setpoint", b"[" * 3000 + b"]" * 3000, "limit"),
    ("setpoint", b"[" * 2000 + b"]" * 2000, "bad JSON"),
    ("mode", b"fast", "unknown mode"),
    ("mode", b"run 0.5", "takes no duty"),
    ("mode", b"manual nan", "not a number"),
    ("mode", b"manual 0.5 junk", "not a number"),
    ("mode", b"42", "must be text"),
    ("mode", b'{"mode": "manual 0.1", "u": [0.2]}', "once"),
    ("mode", b'{"u": [0.2]}', "needs one of"),
    ("mode", b'{"mode": ["run"]}', "must be text"),
    ("controller", b"[1, 2]", "must be text"),
    ("controller", b"no spaces allowed", "use 1 to 64"),
    ("controller", b"x" * 65, "use 1 to 64"),
    ("controller", b"", "needs a name"),
    ("controller", b'{"name": "a", "value": "b"}', "unknown key"),
    ("program", b"explode", "unknown program action"),
    ("program", b"stop now", "takes no name"),
    ("program", b"start a b", "one name"),
    ("program", b'{"action": "start", "name": 3}', "must be text"),
    ("program", b'{"name": "anneal"}', "must be text"),
    ("reset-alarm", b"now", "takes no value"),
    ("reset-alarm", b"1", "takes no value"),
    ("reset-alarm", b'{"a": 1}', "takes no value"),
    ("fire", b"1", "unknown command"),
]


@pytest.mark.parametrize(("verb", "payload", "problem"), BAD)
def test_bad_payloads_are_refused(verb: str, payload: bytes, problem: str) -> None:
    with pytest.raises(CommandError, match=problem):
        parse_payload(verb, payload)


# ---------------------------------------------------------------------- publishing


@pytest.mark.realtime
def test_sink_publishes_telemetry_status_config_and_events(
    sink: ZenohSink, client: zenoh.Session
) -> None:
    got = Samples()
    subs = [
        client.declare_subscriber(sink.key(leaf), got)
        for leaf in ("telemetry", "status", "config", "event")
    ]
    try:
        # A late joiner gets the config (and the latest status) by asking for it.
        [(kind, config)] = replies(client, sink.key("config"))
        assert kind == "ok" and config["schema"] == records.CONFIG_SCHEMA
        assert config["id"] == "zt" and config["channels"] == ["temperature"]
        assert config["actuators"] == ["heater"] and config["controllers"] == ["main", "robust"]
        [(kind, status)] = replies(client, sink.key("status"))
        assert kind == "ok" and status["schema"] == records.STATUS_SCHEMA

        sink.write(Item("tick", make_tick(0, "monitor")))
        sink.write(Item("tick", make_tick(1, "run")))
        sink.write(Item("event", data={"kind": "mode", "data": {"from": "monitor", "to": "run"}}))
        sink.write(Item("config", data={"controller": "robust"}))
        assert wait_for(lambda: len(got.of(sink.key("telemetry"))) == 2)
        assert wait_for(lambda: len(got.of(sink.key("event"))) == 1)
        assert wait_for(lambda: len(got.of(sink.key("config"))) == 1)

        t = got.of(sink.key("telemetry"))[1]
        assert t["schema"] == records.TELEMETRY_SCHEMA and t["id"] == "zt"
        for key in ("t", "r", "y", "u", "u_req", "mode", "alarms"):
            assert key in t, key
        assert t["k"] == 1 and math.isclose(t["t"], 0.2)
        assert t["r"] == [26.0] and t["y"] == [24.5] and t["u"] == [1.0] and t["u_req"] == [1.3]
        assert t["mode"] == "run" and t["alarms"] == [] and t["saturated"] == [True]
        assert t["internals"]["bad"] is None  # JSON has no NaN

        e = got.of(sink.key("event"))[0]
        assert e["schema"] == records.EVENT_SCHEMA and e["kind"] == "mode"
        assert e["data"] == {"from": "monitor", "to": "run"}
        c = got.of(sink.key("config"))[0]
        assert c["schema"] == records.CONFIG_SCHEMA and c["controller"] == "robust"
        [(_, again)] = replies(client, sink.key("config"))
        assert again["controller"] == "robust"  # late joiners see the change too

        # Status: at every mode change, then at least every status_period_s without ticks.
        assert wait_for(lambda: any(s["mode"] == "run" for s in got.of(sink.key("status"))))
        n = len(got.of(sink.key("status")))
        assert wait_for(lambda: len(got.of(sink.key("status"))) >= n + 3, timeout_s=3.0)
        s = got.of(sink.key("status"))[-1]
        assert s["schema"] == records.STATUS_SCHEMA and s["id"] == "zt"
        assert s["mode"] == "run" and s["alarms"] == [] and s["controller"] == "main"

        sink.write(Item("event", data={"kind": "alarm", "data": {"code": "high", "t": 1.0}}))
        sink.write(Item("tick", make_tick(2, "safe", ("high",))))
        assert wait_for(
            lambda: any(
                s["mode"] == "safe" and s["alarms"] == [{"code": "high", "t": 1.0}]
                for s in got.of(sink.key("status"))
            )
        )
    finally:
        for sub in subs:
            sub.undeclare()


@pytest.mark.realtime
def test_liveliness_token_appears_and_disappears(recorder: Recorder) -> None:
    ep = free_endpoint()
    sink = ZenohSink(META, listen=[ep], command_handler=recorder)
    watcher = zenoh_session.open_session(mode="peer", listen=[free_endpoint()], connect=[ep])
    seen: list[tuple[str, zenoh.SampleKind]] = []
    try:
        sub = watcher.liveliness().declare_subscriber(
            "chamber/*/alive", lambda s: seen.append((str(s.key_expr), s.kind)), history=True
        )
        sink.open()
        assert wait_for(lambda: ("chamber/zt/alive", zenoh.SampleKind.PUT) in seen)
        alive = [r.ok for r in watcher.liveliness().get("chamber/zt/alive", timeout=2)]
        assert [str(s.key_expr) for s in alive if s is not None] == ["chamber/zt/alive"]
        sink.close()
        assert wait_for(lambda: ("chamber/zt/alive", zenoh.SampleKind.DELETE) in seen)
        assert list(watcher.liveliness().get("chamber/zt/alive", timeout=1)) == []
        sub.undeclare()
    finally:
        sink.close()
        watcher.close()


# ---------------------------------------------------------------------- commands


GOOD = {
    "setpoint": ("25", [25.0]),
    "mode": ('{"mode": "manual", "u": [0.4]}', "manual 0.4"),
    "controller": ("robust", "robust"),
    "program": ("start anneal", "start anneal"),
    "reset-alarm": (None, None),
}


@pytest.mark.realtime
@pytest.mark.parametrize("verb", VERBS)
def test_every_verb_through_a_real_query(
    verb: str, sink: ZenohSink, client: zenoh.Session, recorder: Recorder
) -> None:
    payload, value = GOOD[verb]
    [(kind, body)] = replies(client, sink.key(f"cmd/{verb}"), payload)
    assert kind == "ok"
    assert body == records.reply(verb, True, f"{verb} {value!r} done")
    assert recorder.calls == [(verb, value)]


@pytest.mark.realtime
def test_a_refused_command_is_an_error_reply(
    sink: ZenohSink, client: zenoh.Session, recorder: Recorder
) -> None:
    [(kind, body)] = replies(client, sink.key("cmd/setpoint"), "[99]")
    assert kind == "err"
    assert body == records.reply("setpoint", False, "setpoint [99.0] refused")
    assert recorder.calls == [("setpoint", [99.0])]
    assert sink.refused == 1 and sink.commands == 0


@pytest.mark.realtime
@pytest.mark.parametrize(("verb", "payload", "problem"), [b for b in BAD if b[0] in VERBS])
def test_bad_payloads_get_error_replies_and_never_reach_the_handler(
    verb: str,
    payload: bytes,
    problem: str,
    sink: ZenohSink,
    client: zenoh.Session,
    recorder: Recorder,
) -> None:
    [(kind, body)] = replies(client, sink.key(f"cmd/{verb}"), payload)
    assert kind == "err"
    assert body["schema"] == records.REPLY_SCHEMA and body["verb"] == verb
    assert body["ok"] is False and problem in body["message"]
    assert recorder.calls == []


@pytest.mark.realtime
def test_wildcard_queries_are_not_commands(
    sink: ZenohSink, client: zenoh.Session, recorder: Recorder
) -> None:
    assert replies(client, "chamber/zt/cmd/**", "25", timeout_s=1.0) == []
    assert replies(client, "chamber/*/cmd/setpoint", "25", timeout_s=1.0) == []
    got = replies(client, "chamber/zt/**", "25", timeout_s=1.0)
    assert sorted(body["schema"] for _, body in got) == [
        records.CONFIG_SCHEMA,
        records.STATUS_SCHEMA,
    ]
    assert recorder.calls == []


@pytest.mark.realtime
def test_a_failing_handler_is_an_error_reply() -> None:
    def broken(verb: str, value: Any) -> tuple[bool, str]:
        raise OverflowError("int too large to convert to float")

    sink = ZenohSink(META, listen=[free_endpoint()], command_handler=broken)
    sink.open()
    try:
        session = zenoh_session.open_session(mode="client", connect=sink.listen)
        try:
            [(kind, body)] = replies(session, sink.key("cmd/setpoint"), "25")
        finally:
            session.close()
    finally:
        sink.close()
    assert kind == "err" and "OverflowError" in body["message"]


@pytest.mark.realtime
def test_a_read_only_sink_declares_no_commands() -> None:
    sink = ZenohSink(META, listen=[free_endpoint()])
    sink.open()
    try:
        session = zenoh_session.open_session(mode="client", connect=sink.listen)
        try:
            assert replies(session, sink.key("cmd/setpoint"), "25", timeout_s=1.0) == []
        finally:
            session.close()
    finally:
        sink.close()


@pytest.mark.realtime
def test_a_hung_handler_holds_up_no_zenoh_thread() -> None:
    release = threading.Event()
    started = threading.Event()

    def slow(verb: str, value: Any) -> tuple[bool, str]:
        started.set()
        assert release.wait(WAIT_S)
        return True, "done"

    sink = ZenohSink(META, listen=[free_endpoint()], command_handler=slow)
    sink.open()
    session = zenoh_session.open_session(mode="client", connect=sink.listen)
    try:
        first = session.get(sink.key("cmd/setpoint"), payload="1", timeout=WAIT_S)
        assert started.wait(WAIT_S)  # the worker is stuck in the handler
        queued = [
            session.get(sink.key("cmd/setpoint"), payload="2", timeout=WAIT_S)
            for _ in range(COMMAND_QUEUE)
        ]
        # One too many: answered at once, and the config still is, by zenoh's thread.
        assert replies(session, sink.key("cmd/setpoint"), "3")[0][1]["message"] == (
            f"setpoint: busy, {COMMAND_QUEUE} commands queued"
        )
        assert replies(session, sink.key("config"))[0][0] == "ok"
        release.set()
        for handler in (first, *queued):
            [reply] = list(handler)
            assert reply.ok is not None
    finally:
        release.set()
        session.close()
        sink.close()


@pytest.mark.realtime
def test_a_sink_left_open_does_not_keep_the_process_alive() -> None:
    # zenoh's default (indirect) callbacks run on a non-daemon thread: a session that
    # was never closed would hang the interpreter's exit.
    code = (
        "from chamber.telemetry.records import Meta\n"
        "from chamber.telemetry.zenoh.sink import ZenohSink\n"
        "meta = Meta('left', 's', 1.0, ('y',), ('u',))\n"
        f"sink = ZenohSink(meta, listen=['{free_endpoint()}'],\n"
        "                 command_handler=lambda verb, value: (True, ''))\n"
        "sink.open()\n"
        "print('open')\n"
    )
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=15, env=env
    )
    assert res.returncode == 0 and res.stdout == "open\n", res.stderr


# ---------------------------------------------------------------------- failures


@pytest.mark.realtime
def test_a_port_in_use_leaves_the_service_running_without_zenoh(recorder: Recorder) -> None:
    with taken_port() as port:
        ep = f"tcp/127.0.0.1:{port}"
        sink = ZenohSink(META, listen=[ep], command_handler=recorder)
        bus = Bus([sink])
        bus.start()  # the sink's open fails: counted, not raised
        for k in range(50):
            assert bus.submit(Item("tick", make_tick(k)))
        bus.close(timeout_s=5.0)
    assert not sink.is_open
    assert sink.error is not None and "Address already in use" in sink.error
    stats = bus.stats[0]
    assert stats.errors == 1 and stats.last_error is not None
    assert stats.last_error.startswith("open: ") and stats.items == 50
    assert sink.published == 0


def test_the_sink_from_the_telemetry_section(tmp_path: Path) -> None:
    (tmp_path / "pw").write_text("svc-pw\n")
    section = TelemetrySection.model_validate(
        {
            "mode": "client",
            "listen": [],
            "connect": ["tcp/127.0.0.1:7448"],
            "auth": {"user": "chamber1", "password_file": str(tmp_path / "pw")},
        }
    )
    sink = ZenohSink.from_section(META, section)
    assert (sink.mode, sink.listen, sink.connect) == ("client", [], ["tcp/127.0.0.1:7448"])
    assert sink._usrpwd() == zenoh_session.UsrPwd("chamber1", "svc-pw")
    default = ZenohSink.from_section(META, TelemetrySection())
    assert default.listen == ["tcp/127.0.0.1:7447"] and default.mode == "peer"  # CONTRACT §5


def test_unreadable_credentials_are_an_open_error(tmp_path: Path) -> None:
    class Auth:
        user = "chamber1"
        password_file = str(tmp_path / "missing.password")

    sink = ZenohSink(META, listen=[], mode="client", connect=[free_endpoint()], auth=Auth())
    with pytest.raises(RuntimeError, match="cannot read the password file"):
        sink.open()
    assert sink.error is not None and not sink.is_open
    sink.write(Item("tick", make_tick()))  # a no-op
    sink.close()


# ---------------------------------------------------------------------- chamber cmd


def chamber_cmd(*args: str, timeout_s: float = 30.0) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(
        [sys.executable, "-m", "chamber.cli", "cmd", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        env=env,
        cwd=ROOT,
    )


@pytest.mark.realtime
def test_chamber_cmd_against_a_running_sink(sink: ZenohSink, recorder: Recorder) -> None:
    ep = sink.listen[0]
    ok = chamber_cmd("setpoint", "25", "--chamber", "zt", "--connect", ep, "--timeout", "2")
    assert ok.returncode == 0, ok.stderr
    assert ok.stdout == "setpoint [25.0] done\n" and ok.stderr == ""

    refused = chamber_cmd("setpoint", "[99]", "--chamber", "zt", "--connect", ep)
    assert refused.returncode == 1, refused.stderr
    assert refused.stdout == "setpoint [99.0] refused\n"

    assert recorder.calls == [("setpoint", [25.0]), ("setpoint", [99.0])]


@pytest.mark.realtime
def test_cmd_run_in_process(
    sink: ZenohSink, recorder: Recorder, capsys: pytest.CaptureFixture[str]
) -> None:
    ep = sink.listen[0]
    assert cmd.run("reset-alarm", None, chamber="zt", connect=[ep]) == cmd.OK
    assert capsys.readouterr().out == "reset-alarm None done\n"
    assert cmd.run("controller", "controller-nope", chamber="zt", connect=[ep]) == cmd.REFUSED
    assert capsys.readouterr().out == "controller 'controller-nope' refused\n"
    assert cmd.run("mode", "manual 0.5", chamber="zt", connect=[ep], mode="peer") == cmd.OK
    assert capsys.readouterr().out == "mode 'manual 0.5' done\n"
    assert recorder.calls == [
        ("reset-alarm", None),
        ("controller", "controller-nope"),
        ("mode", "manual 0.5"),
    ]
    # Another chamber id on the same endpoint: nobody answers.
    assert cmd.run("mode", "run", chamber="zz", connect=[ep], timeout_s=0.5) == cmd.NO_ANSWER
    out = capsys.readouterr()
    assert out.out == "" and out.err.count("\n") == 1
    assert "'zz'" in out.err and ep in out.err and len(recorder.calls) == 3


@pytest.mark.realtime
def test_chamber_cmd_when_nothing_listens() -> None:
    ep = free_endpoint()
    t0 = time.monotonic()
    res = chamber_cmd("setpoint", "25", "--chamber", "demo", "--connect", ep, "--timeout", "0.5")
    assert res.returncode == 3
    assert res.stderr.startswith("chamber cmd: no chamber 'demo' answered at " + ep)
    assert res.stderr.count("\n") == 1 and res.stdout == ""
    assert time.monotonic() - t0 < 20.0


def test_chamber_cmd_bad_usage_is_exit_2() -> None:
    res = chamber_cmd("setpoint", "abc", "--chamber", "demo", "--connect", free_endpoint())
    assert res.returncode == 2 and res.stdout == ""
    assert res.stderr == "chamber cmd: setpoint: 'abc' is not a number\n"


@pytest.mark.parametrize(
    ("args", "problem"),
    [
        (("fire", "1"), "unknown command 'fire'"),
        (("setpoint", None), "setpoint needs a VALUE"),
        (("mode", "warp"), "unknown mode"),
        (("setpoint", "1", "--chamber", "a/b"), "--chamber 'a/b'"),
        (("setpoint", "1", "--timeout", "0"), "--timeout 0"),
        (("setpoint", "1", "--timeout", "nan"), "--timeout nan"),
        (("setpoint", "1", "--connect", "localhost"), "--connect"),
        (("setpoint", "1", "--user", "alice"), "--user and --password-file go together"),
        (("setpoint", "1", "--user", "alice", "--password-file", "/no/such"), "cannot read"),
    ],
)
def test_chamber_cmd_usage_errors(
    args: tuple[Any, ...], problem: str, capsys: pytest.CaptureFixture[str]
) -> None:
    verb, value, *flags = args
    kw: dict[str, Any] = {"chamber": "demo"}
    for flag, v in zip(flags[::2], flags[1::2], strict=True):
        name = flag.removeprefix("--").replace("-", "_")
        kw[{"timeout": "timeout_s"}.get(name, name)] = (
            float(v) if name == "timeout" else [v] if name == "connect" else v
        )
    assert cmd.run(verb, value, **kw) == cmd.USAGE
    err = capsys.readouterr().err
    assert err.startswith("chamber cmd: ") and problem in err and err.count("\n") == 1


def test_cli_parser_knows_cmd_and_router() -> None:
    from chamber.cli import main as cli

    args = cli.parser().parse_args(["cmd", "setpoint", "-5", "--chamber", "demo"])
    assert (args.verb, args.value, args.chamber, args.connect) == ("setpoint", "-5", "demo", None)
    assert args.timeout == cmd.DEFAULT_TIMEOUT_S and args.mode == "client"
    args = cli.parser().parse_args(["router", "r.toml"])
    assert args.config == "r.toml"
