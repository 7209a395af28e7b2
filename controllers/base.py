"""The Controller protocol shared by every control law (docs/architecture.md).

``step`` is pure: given the same state and inputs it returns the same output, with no
I/O, no clock and no logging. SISO and MIMO share one signature with 1-D arrays.
``u_applied`` is the input the actuators actually delivered in the previous tick; every
dead-time model inside a controller is driven by it, never by the request.

What the loop may ask besides ``step``: ``requested()``, the input the law asked for in
the last step before its own saturation (the loop's ``u_req`` and ``saturated``), and
``prediction()``, the output the law predicts (telemetry's ``y_pred``), or None. The
snapshot is for telemetry only. A SISO law may also be a ``ScalarController``: ``step1``
on plain floats, the same arithmetic as ``step`` (``scalar_step`` finds it).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Protocol, runtime_checkable

import numpy as np

Vec = np.ndarray


@runtime_checkable
class Controller(Protocol):
    ts: float

    def reset(self, y0: Vec, u0: Vec) -> None: ...

    def step(self, r: Vec, y: Vec, u_applied: Vec) -> Vec: ...

    def snapshot(self) -> Mapping[str, float]: ...  # internals, for telemetry only

    def requested(self) -> Vec: ...  # the last step's request before saturation

    def prediction(self) -> Vec | None: ...  # the predicted output, one per output, or None


@runtime_checkable
class ScalarController(Protocol):
    """The SISO fast path: ``step`` for one input and one output on plain floats."""

    def step1(self, r: float, y: float, u_applied: float) -> float: ...


ScalarStep = Callable[[float, float, float], float]


def scalar_step(ctrl: object) -> ScalarStep | None:
    """``ctrl.step1`` when the controller offers the scalar fast path, else None."""
    return ctrl.step1 if isinstance(ctrl, ScalarController) else None


def channel_keys(name: str, count: int) -> list[str]:
    """Snapshot keys of a quantity per channel: ``name`` for one channel, ``name_1`` ..
    ``name_<count>`` for several."""
    return [name] if count == 1 else [f"{name}_{i + 1}" for i in range(count)]
