"""The loop's mode machine and its active controller (docs/architecture.md §6).

    IDLE     nothing open
    MONITOR  the driver is read every tick; the outputs are held at their safe value
    RUN      the active controller drives the outputs
    MANUAL   the operator's duty drives the outputs
    SAFE     an alarm latched: outputs safe, rewritten every tick; the loop keeps reading
             (and the driver keeps reconnecting) until an operator resets the alarm,
             which returns it to MONITOR

    IDLE ─start─► MONITOR ⇄ RUN ⇄ MANUAL        (operator commands; the start mode)
    any mode ─alarm or `mode safe`─► SAFE ─reset-alarm─► MONITOR
    any mode ─stop─► IDLE

Only RUN and MANUAL write anything but the safe value. Every change is bumpless: entering
RUN resets the active controller at the latest valid measurement and the input applied
last, and switching controllers in RUN resets the one taking over the same way, so the
input does not jump. MANUAL starts from the duty it had (kept across a spell in RUN) or
else from the input applied last. SAFE is entered only through ``trip`` (the loop's
alarm path), never through ``enter``.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controllers.base import Controller

Vec = np.ndarray


class State(enum.Enum):
    IDLE = "idle"
    MONITOR = "monitor"
    RUN = "run"
    MANUAL = "manual"
    SAFE = "safe"


class LoopFault(RuntimeError):
    """A condition the loop refuses to run through, recorded as an alarm."""


@dataclass(frozen=True)
class Controllers:
    """The controller active at start, under ``name``, and the alternates by name."""

    active: Controller
    alternates: Mapping[str, Controller] = field(default_factory=dict)
    name: str = "main"


class ModeMachine:
    """The mode, the operator's manual duty and the active controller."""

    def __init__(self, controllers: Controllers, emit: Callable[[str, Mapping[str, Any]], None]):
        self.state = State.IDLE
        self.controllers: dict[str, Controller] = dict(controllers.alternates)
        self.controllers.setdefault(controllers.name, controllers.active)
        self.controller_name = controllers.name
        self.controller = controllers.active
        self.manual_u: Vec | None = None  # the operator's duty, once MANUAL was entered
        self._emit = emit  # an event: (kind, data)

    @property
    def powered(self) -> bool:
        """RUN or MANUAL: the outputs are driven, not held safe."""
        return self.state in (State.RUN, State.MANUAL)

    def enter(self, mode: State, y: Vec | None, u_last: Vec, t: float) -> None:
        """Change mode bumplessly at the last valid measurement ``y`` and input ``u_last``."""
        if mode is State.RUN and self.state is not State.RUN:
            if y is None:
                raise LoopFault("no valid measurement to start the controller from")
            self.controller.reset(np.asarray(y, dtype=float), u_last.copy())
        if mode is State.MANUAL and self.manual_u is None:
            self.manual_u = u_last.copy()
        if mode not in (State.MANUAL, State.RUN):
            self.manual_u = None
        old, self.state = self.state, mode
        if old is not mode:
            self._emit("mode", {"from": old.value, "to": mode.value, "t": t})

    def trip(self) -> bool:
        """Go SAFE; whether the loop was anything else before."""
        if self.state is State.SAFE:
            return False
        self.state = State.SAFE
        return True

    def switch(self, name: str, y: Vec | None, u_last: Vec) -> None:
        """Make ``name`` the active controller; in RUN reset it at (``y``, ``u_last``)."""
        new = self.controllers[name]
        if self.state is State.RUN:
            if y is None:
                raise LoopFault("no valid measurement to start the controller from")
            new.reset(y.copy(), u_last.copy())
        self.controller, self.controller_name = new, name

    def restore(self, name: str | None, manual_u: Vec | None) -> None:
        """Take back a saved controller (not reset: entering RUN does that) and duty."""
        if name is not None and name in self.controllers:
            self.controller_name, self.controller = name, self.controllers[name]
        if manual_u is not None:
            self.manual_u = manual_u


__all__ = ["Controllers", "LoopFault", "ModeMachine", "State"]
