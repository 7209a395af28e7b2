"""The Controller protocol shared by every control law (STYLE.md).

``step`` is pure: given the same state and inputs it returns the same output, with no
I/O, no clock and no logging. SISO and MIMO share one signature with 1-D arrays.
``u_applied`` is the input the actuators actually delivered in the previous tick; every
dead-time model inside a controller is driven by it, never by the request.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol, runtime_checkable

import numpy as np

Vec = np.ndarray


@runtime_checkable
class Controller(Protocol):
    ts: float

    def reset(self, y0: Vec, u0: Vec) -> None: ...

    def step(self, r: Vec, y: Vec, u_applied: Vec) -> Vec: ...

    def snapshot(self) -> Mapping[str, float]: ...


def channel_keys(name: str, count: int) -> list[str]:
    """Snapshot keys of a quantity per channel: ``name`` for one channel, ``name_1`` ..
    ``name_<count>`` for several (how chamber/loop.py and the telemetry read them)."""
    return [name] if count == 1 else [f"{name}_{i + 1}" for i in range(count)]
