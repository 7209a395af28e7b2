"""Fuzzed operator commands against a real loop: whatever arrives as a command payload,
nothing crashes, and a refused command leaves the loop exactly as it was.

The loop is the one `chamber run` composes from deploy/emulated.toml, on a VirtualClock
that only moves when the test lets it: the loop thread waits between ticks, so a command
is judged on a loop that nothing else is changing. 10 000 payloads go through the sink's
validation and Loop.command in-process; a few hundred more through real zenoh queries.
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support import DEPLOY
from support.net import free_endpoint

from chamber.compose import app, scenarios
from chamber.compose import drivers as hardware
from chamber.config import load
from chamber.runtime.clock import StopSignal, VirtualClock
from chamber.runtime.commands import MAX_PAYLOAD, VERBS
from chamber.runtime.loop import Controllers, Guards, Hooks, Loop, Plant, SetpointSources, Tick
from chamber.runtime.safety import Safety
from chamber.service import run as service
from chamber.telemetry import records
from chamber.telemetry.zenoh import session as zenoh_session
from chamber.telemetry.zenoh.sink import ZenohSink, answer

META = records.Meta("fuzz", "min", 0.2, ("temperature",), ("heater",))


class SteppedClock(VirtualClock):
    """Virtual time that advances one tick each time the test calls ``step``."""

    def __init__(self) -> None:
        super().__init__()
        self._go = threading.Semaphore(0)
        self.parked = threading.Event()  # the loop is waiting for its next tick

    def sleep_until(self, deadline: float, stop: StopSignal | None = None) -> bool:
        self.parked.set()
        while not self._go.acquire(timeout=0.05):
            if stop is not None and stop.is_set():
                return False
        return super().sleep_until(deadline, stop)

    def step(self) -> None:
        self.parked.clear()
        self._go.release()
        assert self.parked.wait(10.0), "the loop did not come back from its tick"


class Running:
    def __init__(self, loop: Loop, clock: SteppedClock, ticks: list[Tick]) -> None:
        self.loop, self.clock, self.ticks = loop, clock, ticks


def _loop() -> Iterator[Running]:
    cfg = load(DEPLOY / "emulated.toml")
    src = "<fuzz>"
    built = app.build(cfg, src)
    scenario = scenarios.build_scenario(cfg, built, src)
    parts = app.build_service(cfg, built, src)
    r0 = np.asarray(scenario.setpoint.at(0.0), dtype=float)
    clock = SteppedClock()
    ticks: list[Tick] = []
    stop = threading.Event()
    loop = Loop(
        plant=Plant(
            driver=hardware.make_driver(cfg, built, parts, scenario, src),
            ts=cfg.sample_time,
            u_min=built.u_min,
            u_max=built.u_max,
            u_safe=parts.u_safe,
            seconds_per_unit=cfg.seconds_per_unit,
        ),
        controllers=Controllers(built.controller, parts.controllers),
        clock=clock,
        setpoints=SetpointSources(
            scenario.setpoint.at,
            service.rate_limit(cfg, r0, src),
            service.build_programs(cfg, built.model.n_outputs, src),
        ),
        guards=Guards(
            Safety(parts.safety, built.model.n_outputs),
            cfg.service.max_overruns,
            cfg.safety.max_bad_readings,
        ),
        hooks=Hooks(on_tick=lambda t: ticks.append(t) if len(ticks) < 10 else None, stop=stop),
    )
    thread = threading.Thread(target=loop.run, name="fuzz-loop", daemon=True)
    thread.start()
    assert clock.parked.wait(10.0)
    for _ in range(25):  # five minutes of plant time: running, with a measurement
        clock.step()
    try:
        yield Running(loop, clock, ticks)
    finally:
        stop.set()
        thread.join(10.0)
        assert not thread.is_alive()


@pytest.fixture(scope="module")
def running() -> Iterator[Running]:
    yield from _loop()


def state(loop: Loop) -> tuple[Any, ...]:
    """What a refused command must not change: mode, set-point, controller, program, and
    the alarms and actuator state that go with them."""
    with loop.lock:
        saved = loop.persistent_state()
        return (
            json.dumps(saved, sort_keys=True),
            loop.state,
            loop.controller_name,
            loop.setpoints.program is None,
            tuple(a.code for a in loop.safety.active()),
        )


# ---------------------------------------------------------------------- payloads

_scalar = (
    st.none()
    | st.booleans()
    | st.integers()
    | st.builds(lambda n, sign: sign * 10**n, st.integers(0, 400), st.sampled_from([1, -1]))
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.floats(min_value=-100.0, max_value=100.0)
    | st.text(max_size=20)
    | st.sampled_from(
        ["run", "manual", "monitor", "safe", "main", "robust", "start", "anneal", "stop", "pause"]
    )
    | st.sampled_from(["NaN", "nan", "inf", "-Infinity", "1e999", "0x1f", "1_000", "25"])
)
_json_values = st.recursive(
    _scalar,
    lambda inner: (
        st.lists(inner, max_size=4)
        | st.dictionaries(
            st.sampled_from(["value", "mode", "u", "name", "action", "x", ""]), inner, max_size=3
        )
    ),
    max_leaves=8,
)


def _dump(value: Any) -> bytes:
    return json.dumps(value, allow_nan=True).encode("utf-8")


_plain = st.lists(
    st.sampled_from(
        ["run", "manual", "monitor", "safe", "start", "stop", "skip", "anneal", "robust", "main"]
    )
    | st.floats(allow_nan=True, allow_infinity=True).map(repr)
    | st.integers(-(10**30), 10**30).map(str)
    | st.text(alphabet="0123456789.eE+-,xnaif ", max_size=12),
    min_size=0,
    max_size=5,
).map(lambda parts: " ".join(parts).encode("utf-8"))

_valid = st.sampled_from(
    [
        b"25",
        b"24.5",
        b"[30]",
        b'{"value": 22}',
        b"run",
        b"monitor",
        b"manual 0.3",
        b'{"mode": "manual", "u": [0.7]}',
        b"safe",
        b"robust",
        b"main",
        b"start anneal",
        b"pause",
        b"resume",
        b"skip",
        b"stop",
        b"",
        b"{}",
        b"null",
    ]
)

payloads = st.one_of(
    st.binary(max_size=64),
    st.text(max_size=64).map(lambda s: s.encode("utf-8", "surrogatepass")),
    _json_values.map(_dump),
    _plain,
    _valid,
    _valid,
    st.integers(MAX_PAYLOAD - 8, MAX_PAYLOAD + 64).map(lambda n: b"1" * n),
    st.integers(1, 3000).map(lambda n: b"[" * n + b"]" * n),
    st.integers(1, 1500).map(lambda n: b'{"value":' * n + b"1" + b"}" * n),
)

_number = st.floats(allow_nan=True, allow_infinity=True) | st.floats(-50.0, 120.0)
_duty = st.floats(-0.5, 1.5) | st.floats(allow_nan=True, allow_infinity=True)


def _formats(value: Any) -> st.SearchStrategy[bytes]:
    """One value, written the ways a client may write it."""
    text = value if isinstance(value, str) else repr(value)
    return st.sampled_from(
        [
            text.encode("utf-8", "surrogatepass"),
            _dump(value),
            _dump([value]),
            _dump({"value": value}),
        ]
    )


_near_valid: dict[str, st.SearchStrategy[bytes]] = {
    "setpoint": st.lists(_number, min_size=1, max_size=3).flatmap(
        lambda xs: st.sampled_from(
            [
                " ".join(repr(x) for x in xs).encode(),
                _dump(xs),
                _dump({"value": xs}),
                _dump(xs[0]),
            ]
        )
    ),
    "mode": st.tuples(
        st.sampled_from(["run", "manual", "monitor", "safe", "Run", "MANUAL", "halt"]),
        st.lists(_duty, max_size=2),
    ).flatmap(
        lambda m: st.sampled_from(
            [
                " ".join([m[0], *(repr(u) for u in m[1])]).encode(),
                _dump({"mode": m[0], "u": m[1]}),
                _dump(m[0]),
            ]
        )
    ),
    "controller": st.sampled_from(["main", "robust", "pid", "Main", "robust "]).flatmap(_formats),
    "program": st.tuples(
        st.sampled_from(["start", "stop", "pause", "resume", "skip", "restart"]),
        st.sampled_from(["", "anneal", "nope", "anneal extra"]),
    ).flatmap(
        lambda p: st.sampled_from(
            [
                f"{p[0]} {p[1]}".strip().encode(),
                _dump({"action": p[0], "name": p[1]} if p[1] else {"action": p[0]}),
            ]
        )
    ),
    "reset-alarm": st.sampled_from([b"", b"null", b"{}", b'""', b"0", b"[]"]),
}


def _command(verb: str) -> st.SearchStrategy[tuple[str, bytes]]:
    # Half anything at all, half close to what the verb takes: enough of those pass
    # validation for the loop's own refusals (limits, SAFE, unknown names) to be judged.
    near = _near_valid[verb]
    raw = st.booleans().flatmap(lambda close: near if close else payloads)
    return st.tuples(st.just(verb), raw)


command = st.sampled_from(VERBS).flatmap(_command)


# 10 000 payloads: 1000 examples of ten commands each (drawing ten at a time spares most
# of Hypothesis's per-example overhead; a failure still shrinks to one command).
PER_EXAMPLE = 10
FUZZ = settings(
    max_examples=1000,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
commands = st.lists(
    st.tuples(command, st.integers(0, 3)).map(lambda c: (c[0][0], c[0][1], c[1])),
    min_size=PER_EXAMPLE,
    max_size=PER_EXAMPLE,
)


def _check_value(verb: str, value: Any) -> None:
    """What the handler is handed when a payload passes validation."""
    if verb == "setpoint":
        assert isinstance(value, list) and 1 <= len(value) <= 64
        assert all(type(x) is float and math.isfinite(x) for x in value)
    elif verb == "reset-alarm":
        assert value is None
    else:
        assert isinstance(value, str) and value == value.strip() and value


@given(batch=commands)
@FUZZ
def test_fuzzed_payloads_never_crash_and_refusals_change_nothing(
    running: Running, batch: list[tuple[str, bytes, int]]
) -> None:
    loop = running.loop
    for verb, raw, ticks in batch:
        seen: list[Any] = []

        def handler(v: str, value: Any, seen: list[Any] = seen) -> tuple[bool, str]:
            _check_value(v, value)
            seen.append(value)
            return loop.command(v, value)

        if ticks == 3:
            running.clock.step()
        before = state(loop)
        ok, message = answer(verb, raw, handler)
        after = state(loop)
        assert isinstance(message, str) and message
        if not ok:
            assert after == before, (verb, raw[:80], message)
        if seen and verb == "setpoint" and ok:
            assert loop.persistent_state()["setpoint"] == seen[0]


# ---------------------------------------------------------------------- through zenoh


@pytest.fixture(scope="module")
def wired(running: Running) -> Iterator[tuple[Running, ZenohSink, zenoh.Session]]:
    endpoint = free_endpoint()
    sink = ZenohSink(META, listen=[endpoint], command_handler=running.loop.command)
    sink.open()
    client = zenoh_session.open_session(mode="client", connect=[endpoint])
    try:
        yield running, sink, client
    finally:
        client.close()
        sink.close()


@pytest.mark.realtime
@given(cmd=command)
@settings(
    max_examples=300,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
def test_fuzzed_payloads_through_real_queries(
    wired: tuple[Running, ZenohSink, zenoh.Session], cmd: tuple[str, bytes]
) -> None:
    verb, raw = cmd
    running, sink, client = wired
    before = state(running.loop)
    got = []
    for reply in client.get(sink.key(f"cmd/{verb}"), payload=raw, timeout=5.0):
        sample = reply.ok if reply.ok is not None else reply.err
        assert sample is not None
        got.append((reply.ok is not None, json.loads(sample.payload.to_bytes())))
    assert len(got) == 1, "every command gets exactly one answer"
    ok, body = got[0]
    assert body["schema"] == records.REPLY_SCHEMA and body["verb"] == verb
    assert body["ok"] is ok and isinstance(body["message"], str)
    if not ok:
        assert state(running.loop) == before, (verb, raw[:80], body["message"])
