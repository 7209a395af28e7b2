"""The operator commands: one grammar for every way a command arrives, and the handlers
that apply a parsed command to the loop (docs/contract.md §4.7, §5.2).

A command is a verb and a value. The same ``parse`` judges the value whether it comes from
a zenoh query (``parse_payload`` decodes the payload first), from ``chamber cmd`` (which
checks the value before sending it) or from ``Loop.command`` in-process, so the three give
the same verdict and the same message. The forms, per verb:

    setpoint      25  |  25 30  |  25, 30  |  [25.0]  |  [25, 30]  |  {"value": 25}
                  |  {"value": [25, 30]}        finite numbers, one per channel
    mode          run  |  monitor  |  safe  |  manual  |  manual 0.4  |  "run"
                  |  {"mode": "manual", "u": [0.4]}  |  {"value": "manual 0.4"}
    controller    robust  |  "robust"  |  {"name": "robust"}  |  {"value": "robust"}
    program       start  |  start anneal  |  stop  |  pause  |  resume  |  skip
                  |  {"action": "start", "name": "anneal"}  |  {"value": "start anneal"}
    reset-alarm   (empty)  |  null  |  {}

A payload (bytes) that starts with ``{``, ``[`` or ``"`` must be valid JSON; anything else
is read as JSON when it parses (``25``, ``null``) and as plain text otherwise. An
in-process value is taken as it is (a str is text, never JSON; a tuple counts as a list).
Refused, with a ``CommandError`` and before anything is applied: payloads over
``MAX_PAYLOAD`` bytes, text that is not UTF-8, bad JSON, NaN or infinite numbers (``NaN``,
``Infinity``, ``1e999``), wrong types (``true`` as a set-point, a list as a controller
name), unknown keys in an object, unknown modes and program actions, names outside
``[A-Za-z0-9_.-]{1,64}`` and more than ``MAX_CHANNELS`` values. ``refusal`` turns the
error into the reply text (the verb, then the problem).

A parsed command is one of the frozen dataclasses below; its ``value`` is its canonical
form (setpoint: a list of floats; mode and program: text such as ``"manual 0.4"`` or
``"start anneal"``; controller: the name; reset-alarm: None), which is what the zenoh sink
hands its command handler and what parses back to the same command.

``apply`` runs a command against the loop (under the loop's lock) and answers
``(accepted, message)``. What the grammar cannot know is judged there, on the loop as it
is: the number of channels and inputs, the safety rules for a set-point, the operating
limits for a manual duty, the configured controllers and programs, a loop in SAFE. A
refusal changes nothing. A handler raises ValueError where the value does not fit the
loop (a set-point for two channels on one); ``Loop.command`` answers that as
``"<verb>: <problem>"`` and records no command event for it.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, TypeAlias

import numpy as np

from chamber.runtime.modes import State
from chamber.runtime.safety import Alarm

if TYPE_CHECKING:
    from chamber.runtime.loop import Loop

VERBS = ("setpoint", "mode", "controller", "program", "reset-alarm")
MAX_PAYLOAD = 4096  # bytes
MAX_CHANNELS = 64
MODES = ("run", "manual", "monitor", "safe")
PROGRAM_ACTIONS = ("start", "stop", "pause", "resume", "skip")

_NAME = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")
_NUMBER = re.compile(r"^[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?$")
_SEP = re.compile(r"[\s,]+")

Reply: TypeAlias = tuple[bool, str]


class CommandError(ValueError):
    """A command refused by the grammar, before it reaches the loop."""


def refusal(verb: str, error: Exception) -> str:
    """The reply text for a refused command: the problem, led by the verb."""
    message = str(error)
    return message if message.startswith(verb) else f"{verb}: {message}"


# ---------------------------------------------------------------------- the commands


@dataclass(frozen=True)
class SetPoint:
    """Hold these set-points (one per channel); stops a running program."""

    values: tuple[float, ...]
    verb: ClassVar[str] = "setpoint"

    @property
    def value(self) -> list[float]:
        return list(self.values)


@dataclass(frozen=True)
class Mode:
    """Change mode; ``duty`` (manual only) is the operator's duty, one per input."""

    name: str  # one of MODES
    duty: tuple[float, ...] = ()
    verb: ClassVar[str] = "mode"

    @property
    def value(self) -> str:
        return " ".join([self.name, *(repr(x) for x in self.duty)])


@dataclass(frozen=True)
class SelectController:
    """Make the named controller the active one."""

    name: str
    verb: ClassVar[str] = "controller"

    @property
    def value(self) -> str:
        return self.name


@dataclass(frozen=True)
class ProgramAction:
    """Start (the named or the first configured), stop, pause, resume or skip a program."""

    action: str  # one of PROGRAM_ACTIONS
    name: str | None = None  # start only
    verb: ClassVar[str] = "program"

    @property
    def value(self) -> str:
        return self.action if self.name is None else f"{self.action} {self.name}"


@dataclass(frozen=True)
class ResetAlarm:
    """Clear the latched alarms if their causes are gone; SAFE returns to MONITOR."""

    verb: ClassVar[str] = "reset-alarm"

    @property
    def value(self) -> None:
        return None


Command: TypeAlias = SetPoint | Mode | SelectController | ProgramAction | ResetAlarm


# ---------------------------------------------------------------------- the grammar


def _show(x: Any) -> str:
    text = repr(x)
    return text if len(text) <= 40 else text[:37] + "..."


def _reject_constant(name: str) -> Any:
    raise CommandError(f"{name} is not a number")


def _finite_float(text: str) -> float:
    x = float(text)
    if not math.isfinite(x):
        raise CommandError(f"{text} is not a finite number")
    return x


def decode(raw: bytes) -> Any:
    """A payload's value: parsed JSON, plain text (str), or None when empty."""
    if len(raw) > MAX_PAYLOAD:
        raise CommandError(f"payload of {len(raw)} bytes is over the {MAX_PAYLOAD}-byte limit")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise CommandError("payload is not UTF-8 text") from None
    text = text.strip()
    if not text:
        return None
    try:
        return json.loads(text, parse_constant=_reject_constant, parse_float=_finite_float)
    except CommandError as exc:
        if text[0] in '{["':
            raise CommandError(f"bad JSON: {exc}") from None
    except (ValueError, RecursionError) as exc:
        if text[0] in '{["':
            why = exc.msg if isinstance(exc, json.JSONDecodeError) else "nested too deeply"
            raise CommandError(f"bad JSON: {why}") from None
    return text


def _number(x: Any, what: str) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float | str):
        raise CommandError(f"{what}: {_show(x)} is not a number")
    if isinstance(x, str) and not _NUMBER.match(x):
        raise CommandError(f"{what}: {_show(x)} is not a number")
    try:
        value = float(x)
    except OverflowError:
        raise CommandError(f"{what}: {_show(x)} is out of range") from None
    if not math.isfinite(value):
        raise CommandError(f"{what}: {_show(x)} is not a finite number")
    return value


def _numbers(x: Any, what: str) -> tuple[float, ...]:
    if isinstance(x, str):
        items: Sequence[Any] = [t for t in _SEP.split(x.strip()) if t]
    elif isinstance(x, list | tuple):
        items = x
    else:
        items = [x]
    if not items:
        raise CommandError(f"{what} needs at least one number")
    if len(items) > MAX_CHANNELS:
        raise CommandError(f"{what}: {len(items)} values, at most {MAX_CHANNELS}")
    return tuple(_number(v, what) for v in items)


def _fields(value: Mapping[str, Any], allowed: Sequence[str]) -> None:
    extra = sorted(str(k) for k in value if k not in allowed)
    if extra:
        raise CommandError(f"unknown key {extra[0]!r} (use {', '.join(allowed)})")
    if not value:
        raise CommandError(f"an empty object (use {', '.join(allowed)})")


def _text(x: Any, what: str) -> str:
    if not isinstance(x, str):
        raise CommandError(f"{what} must be text, got {_show(x)}")
    return x


def _name(x: Any, what: str) -> str:
    name = _text(x, what).strip()
    if not _NAME.match(name):
        raise CommandError(f"{what} {_show(name)}: use 1 to 64 of A-Z a-z 0-9 _ . -")
    return name


def _keyword(value: Any, verb: str, choices: Sequence[str], unknown: str) -> list[str]:
    """A text command's words, the first lower-cased and one of ``choices``."""
    needs = f"{verb} needs one of {', '.join(choices)}"
    if value is None:
        raise CommandError(needs)
    words = _text(value, verb).split()
    if not words:
        raise CommandError(needs)
    if words[0].lower() not in choices:
        raise CommandError(f"{unknown} {_show(words[0])} (use {', '.join(choices)})")
    return [words[0].lower(), *words[1:]]


def _setpoint(value: Any) -> SetPoint:
    if isinstance(value, Mapping):
        _fields(value, ("value",))
        value = value["value"]
    if value is None:
        raise CommandError("setpoint needs a value, e.g. 25 or [25, 30]")
    if isinstance(value, list | tuple) and any(isinstance(v, str) for v in value):
        raise CommandError("setpoint: a JSON list holds numbers, not text")
    return SetPoint(_numbers(value, "setpoint"))


def _mode(value: Any) -> Mode:
    u: tuple[float, ...] = ()
    if isinstance(value, Mapping) and "value" in value:
        _fields(value, ("value",))
        value = value["value"]
    elif isinstance(value, Mapping):
        _fields(value, ("mode", "u"))
        if "u" in value:
            u = _numbers(value["u"], "manual duty")
        value = value.get("mode")
    name, *args = _keyword(value, "mode", MODES, "unknown mode")
    if args:
        if u:
            raise CommandError("give the manual duty once: in the text or as u")
        u = _numbers(args, "manual duty")
    if u and name != "manual":
        raise CommandError(f"mode {name} takes no duty (only manual does)")
    return Mode(name, u)


def _controller(value: Any) -> SelectController:
    if isinstance(value, Mapping):
        key = "name" if "name" in value else "value"
        _fields(value, (key,))
        value = value[key]
    if value is None:
        raise CommandError("controller needs a name")
    return SelectController(_name(value, "controller"))


def _program(value: Any) -> ProgramAction:
    if isinstance(value, Mapping) and "value" in value:
        _fields(value, ("value",))
        value = value["value"]
    elif isinstance(value, Mapping):
        _fields(value, ("action", "name"))
        action = _text(value.get("action"), "program action")
        name = value.get("name")
        value = action if name is None else f"{action} {_name(name, 'program')}"
    action, *args = _keyword(value, "program", PROGRAM_ACTIONS, "unknown program action")
    if action != "start" and args:
        raise CommandError(f"program {action} takes no name")
    if len(args) > 1:
        raise CommandError("program start takes one name")
    return ProgramAction(action, _name(args[0], "program") if args else None)


def _reset_alarm(value: Any) -> ResetAlarm:
    if value is None or value == {} or value == "":
        return ResetAlarm()
    raise CommandError(f"reset-alarm takes no value, got {_show(value)}")


_GRAMMAR: dict[str, Callable[[Any], Command]] = {
    "setpoint": _setpoint,
    "mode": _mode,
    "controller": _controller,
    "program": _program,
    "reset-alarm": _reset_alarm,
}


def _grammar(verb: str) -> Callable[[Any], Command]:
    grammar = _GRAMMAR.get(verb)
    if grammar is None:
        raise CommandError(f"unknown command {verb!r} (known: {', '.join(VERBS)})")
    return grammar


def parse(verb: str, value: Any = None) -> Command:
    """The command ``verb`` with an in-process ``value``; CommandError if refused."""
    return _grammar(verb)(value)


def parse_payload(verb: str, raw: bytes | str) -> Command:
    """The command ``verb`` with a zenoh payload (bytes, or text to encode as UTF-8)."""
    grammar = _grammar(verb)
    data = raw.encode("utf-8", "surrogatepass") if isinstance(raw, str) else bytes(raw)
    return grammar(decode(data))


# ---------------------------------------------------------------------- the handlers


def _fit(values: Sequence[float], n: int, what: str) -> np.ndarray:
    if len(values) != n:
        raise ValueError(f"{what} needs {n} value(s), got {len(values)}")
    return np.array(values, dtype=float)


def _apply_setpoint(loop: Loop, command: SetPoint) -> Reply:
    setpoints = loop.setpoints
    n = setpoints.last.size if setpoints.last is not None else setpoints.n_outputs
    sp = _fit(command.values, n, "setpoint")
    why = loop.safety.setpoint_problem(sp)
    if why is not None:
        return False, why
    setpoints.hold(sp)
    return True, f"setpoint {', '.join(f'{x:g}' for x in sp)}"


def _apply_mode(loop: Loop, command: Mode) -> Reply:
    modes, t = loop.modes, loop.t_last
    if command.name == "safe":
        loop.trip(Alarm("operator_safe", "the operator put the loop in SAFE", t))
        return True, "mode safe"
    if modes.state is State.SAFE:
        return False, "the loop is SAFE: reset the alarm first (reset-alarm)"
    if command.name == "monitor":
        modes.enter(State.MONITOR, loop.y_last, loop.u_last, t)
        loop.hold_safe(t)
        return True, "mode monitor"
    if command.name == "run":
        modes.enter(State.RUN, loop.y_last, loop.u_last, t)
        return True, f"mode run ({modes.controller_name})"
    if command.duty:
        u = _fit(command.duty, loop.n_inputs, "manual duty")
        if np.any(u < loop.u_min) or np.any(u > loop.u_max):
            return False, "manual duty outside the operating limits"
        modes.manual_u = u
    modes.enter(State.MANUAL, loop.y_last, loop.u_last, t)
    assert modes.manual_u is not None
    return True, f"mode manual, duty {', '.join(f'{x:g}' for x in modes.manual_u)}"


def _apply_controller(loop: Loop, command: SelectController) -> Reply:
    modes, name = loop.modes, command.name
    if name not in modes.controllers:
        return False, f"no controller {name!r} (configured: {', '.join(sorted(modes.controllers))})"
    if name == modes.controller_name:
        return True, f"controller {name} already active"
    if modes.state is State.RUN and loop.y_last is None:
        return False, "no valid measurement to start the controller from"
    modes.switch(name, loop.y_last, loop.u_last)
    return True, f"controller {name}"


def _apply_program(loop: Loop, command: ProgramAction) -> Reply:
    setpoints, action = loop.setpoints, command.action
    if action == "start":
        programs = setpoints.programs
        name = command.name if command.name is not None else next(iter(programs), "")
        if name not in programs:
            return False, f"no program {name!r} (configured: {', '.join(programs)})"
        setpoints.start_program(name, loop.t_last, loop.y_last)
        return True, f"program {name} started"
    runner = setpoints.program
    if runner is None:
        return False, "no program is running"
    if action == "stop":
        setpoints.stop_program()
        return True, "program stopped; holding the set-point"
    if action == "pause":
        runner.pause()
        return True, "program paused"
    if action == "resume":
        runner.resume()
        return True, "program resumed"
    runner.skip()
    return True, "program skipped to its next segment"


def _apply_reset_alarm(loop: Loop, command: ResetAlarm) -> Reply:
    # Judged on the latest reading: a sensor that still reads NaN keeps its alarm.
    ok, why = loop.safety.reset(loop.y_read if loop.y_read is not None else loop.y_last)
    if ok and loop.modes.state is State.SAFE:
        loop.modes.enter(State.MONITOR, loop.y_last, loop.u_last, loop.t_last)
        return True, "alarms reset; mode monitor"
    return ok, why


def apply(loop: Loop, command: Command) -> Reply:
    """Apply a parsed command to the loop (its lock held): (accepted, message)."""
    match command:
        case SetPoint():
            return _apply_setpoint(loop, command)
        case Mode():
            return _apply_mode(loop, command)
        case SelectController():
            return _apply_controller(loop, command)
        case ProgramAction():
            return _apply_program(loop, command)
        case ResetAlarm():
            return _apply_reset_alarm(loop, command)


__all__ = [
    "MAX_CHANNELS",
    "MAX_PAYLOAD",
    "MODES",
    "PROGRAM_ACTIONS",
    "VERBS",
    "Command",
    "CommandError",
    "Mode",
    "ProgramAction",
    "ResetAlarm",
    "SelectController",
    "SetPoint",
    "apply",
    "decode",
    "parse",
    "parse_payload",
    "refusal",
]
