"""The operator-command grammar (chamber.runtime.commands): every verb's accepted and
refused forms with their exact messages, and one verdict for the same input whether it
arrives through the zenoh sink, the `chamber cmd` client or Loop.command in-process.
"""

from __future__ import annotations

from typing import Any

import pytest
from support.service_loop import composed_loop, deploy_config

from chamber.cli import cmd
from chamber.runtime import commands
from chamber.runtime.commands import (
    MAX_PAYLOAD,
    VERBS,
    CommandError,
    Mode,
    ProgramAction,
    ResetAlarm,
    SelectController,
    SetPoint,
    parse,
    parse_payload,
    refusal,
)
from chamber.runtime.loop import Loop
from chamber.telemetry.zenoh.sink import answer

# --------------------------------------------------------------------------- accepted


@pytest.mark.parametrize(
    ("verb", "payload", "command"),
    [
        ("setpoint", "25", SetPoint((25.0,))),
        ("setpoint", " 25.5 ", SetPoint((25.5,))),
        ("setpoint", "+2.5e1", SetPoint((25.0,))),
        ("setpoint", "[25, 30]", SetPoint((25.0, 30.0))),
        ("setpoint", "25 30", SetPoint((25.0, 30.0))),
        ("setpoint", "25, 30", SetPoint((25.0, 30.0))),
        ("setpoint", '{"value": [25, -3e1]}', SetPoint((25.0, -30.0))),
        ("setpoint", '"27"', SetPoint((27.0,))),
        ("mode", "run", Mode("run")),
        ("mode", "RUN", Mode("run")),
        ("mode", "safe", Mode("safe")),
        ("mode", "monitor", Mode("monitor")),
        ("mode", "manual", Mode("manual")),
        ("mode", "manual 0.4", Mode("manual", (0.4,))),
        ("mode", '{"mode": "manual", "u": 0.25}', Mode("manual", (0.25,))),
        ("mode", '{"value": "manual 0.5 0.6"}', Mode("manual", (0.5, 0.6))),
        ("controller", "robust", SelectController("robust")),
        ("controller", '{"name": " pid-2.a "}', SelectController("pid-2.a")),
        ("controller", '{"value": "robust"}', SelectController("robust")),
        ("program", "start", ProgramAction("start")),
        ("program", "Start anneal", ProgramAction("start", "anneal")),
        ("program", '{"action": "start", "name": "anneal"}', ProgramAction("start", "anneal")),
        ("program", '{"action": "skip"}', ProgramAction("skip")),
        ("program", '{"value": "pause"}', ProgramAction("pause")),
        ("program", "resume", ProgramAction("resume")),
        ("program", "stop", ProgramAction("stop")),
        ("reset-alarm", "", ResetAlarm()),
        ("reset-alarm", "null", ResetAlarm()),
        ("reset-alarm", "{}", ResetAlarm()),
        ("reset-alarm", '""', ResetAlarm()),
    ],
)
def test_every_verb_accepts_its_forms(verb: str, payload: str, command: commands.Command) -> None:
    assert parse_payload(verb, payload.encode()) == command
    assert parse_payload(verb, payload) == command  # text is encoded as UTF-8
    # The canonical value, which the sink hands on, parses back to the same command.
    assert parse(verb, command.value) == command
    assert command.verb == verb


def test_canonical_values() -> None:
    assert SetPoint((25.0, 30.0)).value == [25.0, 30.0]
    assert Mode("manual", (0.4, 0.25)).value == "manual 0.4 0.25"
    assert Mode("run").value == "run"
    assert SelectController("robust").value == "robust"
    assert ProgramAction("start", "anneal").value == "start anneal"
    assert ProgramAction("stop").value == "stop"
    assert ResetAlarm().value is None


@pytest.mark.parametrize(
    ("verb", "value", "command"),
    [
        ("setpoint", 25, SetPoint((25.0,))),
        ("setpoint", 25.5, SetPoint((25.5,))),
        ("setpoint", [25, 30.0], SetPoint((25.0, 30.0))),
        ("setpoint", (25, 30), SetPoint((25.0, 30.0))),  # in-process only: JSON has no tuple
        ("setpoint", "25 30", SetPoint((25.0, 30.0))),
        ("setpoint", "[25]", None),  # a str in-process is text, never JSON
        ("mode", {"mode": "manual", "u": (0.4,)}, Mode("manual", (0.4,))),
        ("mode", "manual 0.5", Mode("manual", (0.5,))),
        ("controller", "robust", SelectController("robust")),
        ("program", "start anneal", ProgramAction("start", "anneal")),
        ("reset-alarm", None, ResetAlarm()),
    ],
)
def test_in_process_values(verb: str, value: Any, command: commands.Command | None) -> None:
    if command is None:
        with pytest.raises(CommandError):
            parse(verb, value)
    else:
        assert parse(verb, value) == command


# --------------------------------------------------------------------------- refused


REFUSED = [
    ("setpoint", b"\xff\xfe25", "payload is not UTF-8 text"),
    (
        "setpoint",
        b"1" * (MAX_PAYLOAD + 1),
        f"payload of {MAX_PAYLOAD + 1} bytes is over the {MAX_PAYLOAD}-byte limit",
    ),
    ("setpoint", b"[25", "bad JSON: Expecting ',' delimiter"),
    ("setpoint", b"[NaN]", "bad JSON: NaN is not a number"),
    ("setpoint", b"[1e999]", "bad JSON: 1e999 is not a finite number"),
    ("setpoint", b"[" * 2000 + b"]" * 2000, "bad JSON: nested too deeply"),
    ("setpoint", b"NaN", "setpoint: 'NaN' is not a number"),
    ("setpoint", b"1e999", "setpoint: '1e999' is not a finite number"),
    ("setpoint", b"1" * 400, "setpoint: 1111111111111111111111111111111111111... is out of range"),
    ("setpoint", b"true", "setpoint: True is not a number"),
    ("setpoint", b"[[25]]", "setpoint: [25] is not a number"),
    ("setpoint", b'["25"]', "setpoint: a JSON list holds numbers, not text"),
    ("setpoint", b'{"value": 25, "x": 1}', "unknown key 'x' (use value)"),
    ("setpoint", b"{}", "an empty object (use value)"),
    ("setpoint", b"", "setpoint needs a value, e.g. 25 or [25, 30]"),
    ("setpoint", b"[]", "setpoint needs at least one number"),
    ("setpoint", b"0x19", "setpoint: '0x19' is not a number"),
    ("setpoint", ", ".join(["1"] * 65).encode(), "setpoint: 65 values, at most 64"),
    ("mode", b"", "mode needs one of run, manual, monitor, safe"),
    ("mode", b"fast", "unknown mode 'fast' (use run, manual, monitor, safe)"),
    ("mode", b"run 0.5", "mode run takes no duty (only manual does)"),
    ("mode", b"manual nan", "manual duty: 'nan' is not a number"),
    ("mode", b"42", "mode must be text, got 42"),
    (
        "mode",
        b'{"mode": "manual 0.1", "u": [0.2]}',
        "give the manual duty once: in the text or as u",
    ),
    ("mode", b'{"u": [0.2]}', "mode needs one of run, manual, monitor, safe"),
    ("mode", b'{"mode": "run", "x": 1}', "unknown key 'x' (use mode, u)"),
    ("controller", b"", "controller needs a name"),
    ("controller", b"[1, 2]", "controller must be text, got [1, 2]"),
    ("controller", b"no spaces", "controller 'no spaces': use 1 to 64 of A-Z a-z 0-9 _ . -"),
    ("controller", b'{"name": "a", "value": "b"}', "unknown key 'value' (use name)"),
    ("program", b"", "program needs one of start, stop, pause, resume, skip"),
    (
        "program",
        b"explode",
        "unknown program action 'explode' (use start, stop, pause, resume, skip)",
    ),
    ("program", b"stop now", "program stop takes no name"),
    ("program", b"start a b", "program start takes one name"),
    ("program", b'{"name": "anneal"}', "program action must be text, got None"),
    ("program", b'{"action": "start", "name": 3}', "program must be text, got 3"),
    ("reset-alarm", b"now", "reset-alarm takes no value, got 'now'"),
    ("reset-alarm", b"[]", "reset-alarm takes no value, got []"),
    (
        "fire",
        b"1",
        "unknown command 'fire' (known: setpoint, mode, controller, program, reset-alarm)",
    ),
]


@pytest.mark.parametrize(("verb", "payload", "message"), REFUSED)
def test_refused_forms_and_their_messages(verb: str, payload: bytes, message: str) -> None:
    with pytest.raises(CommandError) as info:
        parse_payload(verb, payload)
    assert str(info.value).startswith(message)


def test_the_reply_text_leads_with_the_verb() -> None:
    assert refusal("mode", CommandError("mode needs one of run")) == "mode needs one of run"
    assert refusal("mode", CommandError("unknown key 'x'")) == "mode: unknown key 'x'"


# --------------------------------------------------------------------------- one verdict

# In order, on one running loop: each verdict depends on the commands before it.
SEQUENCE = [
    ("setpoint", "30"),
    ("setpoint", "[30, 31]"),  # two values for one channel: the loop's refusal
    ("setpoint", "60"),  # above the high limit
    ("setpoint", "warm"),
    ("setpoint", "NaN"),
    ("setpoint", '{"value": 28, "x": 1}'),
    ("mode", "manual 0.4"),
    ("mode", "manual 1.5"),  # outside the operating limits
    ("mode", "manual 0.4 0.5"),  # two duties for one input
    ("mode", '{"mode": "run", "u": [0.2]}'),
    ("mode", "turbo"),
    ("mode", "run"),
    ("controller", "robust"),
    ("controller", "robust"),  # already active
    ("controller", "nonesuch"),
    ("controller", "no such"),
    ("program", "pause"),  # none running
    ("program", "start nonesuch"),
    ("program", '{"action": "start", "name": "anneal"}'),
    ("program", "pause"),
    ("program", "resume"),
    ("program", "skip"),
    ("program", "stop now"),
    ("program", "stop"),
    ("reset-alarm", "now"),
    ("mode", "safe"),
    ("mode", "monitor"),  # refused while SAFE
    ("setpoint", "29"),  # taken while SAFE
    ("reset-alarm", ""),
    ("mode", "monitor"),
    ("mode", "run"),
]


def _replies(deliver: Any) -> list[tuple[bool, str]]:
    """SEQUENCE delivered at tick 50 of the loop `chamber run` composes."""
    replies: list[tuple[bool, str]] = []

    def send(loop: Loop) -> None:
        replies.extend(deliver(loop, verb, payload) for verb, payload in SEQUENCE)

    loop, _, _ = composed_loop(deploy_config(), {50: send})
    loop.run(20.0)
    return replies


def _in_process(loop: Loop, verb: str, payload: str) -> tuple[bool, str]:
    # The payload's value as an in-process caller would pass it (decoded JSON, or text).
    try:
        value = commands.decode(payload.encode())
    except CommandError as exc:
        return False, refusal(verb, exc)
    return loop.command(verb, value)


def _client(verb: str, payload: str) -> str | None:
    try:
        cmd.request(verb, payload or None, chamber="c1")
    except cmd.UsageError as exc:
        return str(exc)
    return None


def test_sink_client_and_loop_command_agree() -> None:
    through_sink = _replies(
        lambda loop, verb, payload: answer(verb, payload.encode(), loop.command)
    )
    in_process = _replies(_in_process)
    assert through_sink == in_process
    assert len(through_sink) == len(SEQUENCE)
    for (verb, payload), (ok, message) in zip(SEQUENCE, through_sink, strict=True):
        refused_here = _client(verb, payload)
        if refused_here is not None:  # the grammar's refusal: the same words everywhere
            assert not ok and message == refused_here, (verb, payload)
    verdicts = [ok for ok, _ in through_sink]
    assert verdicts == [
        True, False, False, False, False, False,
        True, False, False, False, False, True,
        True, True, False, False,
        False, False, True, True, True, True, False, True,
        False, True, False, True, True, True, True,
    ]  # fmt: skip
    replies = dict(zip(range(len(SEQUENCE)), through_sink, strict=True))
    assert replies[1] == (False, "setpoint: setpoint needs 1 value(s), got 2")
    assert replies[8] == (False, "mode: manual duty needs 1 value(s), got 2")
    assert replies[7] == (False, "manual duty outside the operating limits")
    assert replies[11] == (True, "mode run (main)")
    assert replies[15] == (
        False,
        "controller 'no such': use 1 to 64 of A-Z a-z 0-9 _ . -",
    )
    assert replies[26] == (False, "the loop is SAFE: reset the alarm first (reset-alarm)")


def test_every_verb_is_known_to_the_client() -> None:
    values = {"setpoint": "25", "mode": "run", "controller": "main", "program": "start"}
    for verb in VERBS:
        assert cmd.request(verb, values.get(verb), chamber="c1").verb == verb
