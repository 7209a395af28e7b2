"""Fixtures of the system suites. Plain helpers are in tests/support/ (fault_rig.py,
service_run.py, proc_lines.py ...)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from chamber.runtime.loop import Hooks, Loop, Tick
from chamber.service import run as service
from drivers.emulated import EmulatedDriver


@pytest.fixture
def recorded_run(monkeypatch: pytest.MonkeyPatch) -> tuple[list[Tick], list[np.ndarray]]:
    """Lists that fill as `service.run` goes: its loop's ticks (mode, alarms), and every
    value its EmulatedDriver is asked to write."""
    ticks: list[Tick] = []
    written: list[np.ndarray] = []

    class Recording(Loop):
        def __init__(self, **kw: Any) -> None:
            hooks = kw.get("hooks") or Hooks()
            sink = hooks.on_tick

            def on_tick(tick: Tick) -> None:
                ticks.append(tick)
                if sink is not None:
                    sink(tick)

            kw["hooks"] = dataclasses.replace(hooks, on_tick=on_tick)
            super().__init__(**kw)

    original = EmulatedDriver.write

    def write(self: EmulatedDriver, u: np.ndarray, now: float) -> np.ndarray:
        written.append(np.array(u, dtype=float))
        return original(self, u, now)

    monkeypatch.setattr(service, "Loop", Recording)
    monkeypatch.setattr(EmulatedDriver, "write", write)
    return ticks, written
