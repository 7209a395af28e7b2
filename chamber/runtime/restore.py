"""What the loop saves for a restart, and how it takes it back after a power cut.

``snapshot`` is the loop's part of the state file (chamber.runtime.state): the mode, the
set-point in force, the active controller, the input applied last, the operator's manual
duty, the running program's name and the plant time. ``chamber.runtime.state.decide_start``
reads the file back and decides how the loop starts (``Start``): in the configured mode,
resuming the saved state, or SAFE with a ``power_fail`` alarm.

Resuming (``resume``) takes back the set-point (as the operator's), the controller (when it
is still configured; it is reset bumplessly when RUN is entered), the manual duty (when the
loop was in MANUAL) and the applied input, clipped to the operating limits, as the input the
controller is told was applied last. A saved entry of the wrong shape is ignored. A program
is not resumed: the set-point it had reached is held instead.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from chamber.runtime.modes import ModeMachine, State
from chamber.runtime.setpoints import Setpoints

Vec = np.ndarray


@dataclass(frozen=True)
class Start:
    """How the loop starts: the mode it enters after its first reading, the power-fail
    alarm to raise instead (the loop then starts SAFE), and the saved state to resume."""

    mode: State = State.RUN
    alarm: str | None = None
    restored: Mapping[str, Any] | None = None


def _floats(x: Vec | None) -> list[float] | None:
    return None if x is None else [float(v) for v in x]


def snapshot(modes: ModeMachine, setpoints: Setpoints, u_last: Vec, t: float) -> dict[str, Any]:
    """What a restart needs to resume."""
    return {
        "mode": modes.state.value,
        "setpoint": _floats(setpoints.held),
        "controller": modes.controller_name,
        "u_applied": _floats(u_last),
        "manual_u": _floats(modes.manual_u),
        "program": setpoints.program_name or None,
        "t": t,
    }


def resume(
    saved: Mapping[str, Any],
    modes: ModeMachine,
    setpoints: Setpoints,
    u0: Vec,
    u_min: Vec,
    u_max: Vec,
) -> Vec:
    """Take back a saved state; the input to start from (``u0`` when none was saved)."""
    sp = saved.get("setpoint")
    if isinstance(sp, list) and sp:
        setpoints.operator = np.asarray(sp, dtype=float)
    name = saved.get("controller")
    manual = saved.get("manual_u")
    resumed_manual = saved.get("mode") == "manual" and isinstance(manual, list)
    modes.restore(
        name if isinstance(name, str) else None,
        np.asarray(manual, dtype=float) if resumed_manual else None,
    )
    u = saved.get("u_applied")
    if isinstance(u, list) and len(u) == u_min.size:
        u0 = np.clip(np.asarray(u, dtype=float), u_min, u_max)
    return u0


__all__ = ["Start", "resume", "snapshot"]
