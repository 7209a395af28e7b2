"""A scripted stand-in for nidaqmx behind the USB-6009 driver's seam (``DaqBackend``).

``FakeBackend`` keeps the state a real device would hold (volts on each AO channel, the
level of each DO line), records every call, and raises real ``nidaqmx.errors`` objects
when scripted to: the next call of one kind (``fail_next``), every call (``unplug``), or
whatever a ``weather`` function says for each call (an error storm whose kinds change
from call to call, ``errors_in_turn``). Shared by the driver's own tests, the driver
contract suite, the start-up tests and the DAQ fault suite; the ``fake_daq`` and
``fake_nidaqmx`` fixtures (tests/conftest.py) hand out a fresh one.
"""

from __future__ import annotations

import itertools
import threading
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any

from nidaqmx.errors import DaqError

from drivers.usb6009 import AnalogInput, AnalogOutputDuty, DaqDeviceInfo, DigitalTimeProportioned

# Codes as NI-DAQmx reports them for a USB device that went away (nidaqmx.error_codes).
DEVICE_GONE = -201003  # DEV_CANNOT_BE_ACCESSED
TRANSFER_ABORTED = -50405  # PAL_TRANSFER_ABORTED

# What a backend operation raises, given the operation's name ("create_ai", "ai.read",
# "ao.write", "do.write", "close", "describe"); None lets the call through.
Weather = Callable[[str], BaseException | None]


def device_gone() -> DaqError:
    return DaqError("Device cannot be accessed.", DEVICE_GONE)


def errors_in_turn(*make: Callable[[], BaseException]) -> Weather:
    """Every call raises; the errors take turns (fresh nidaqmx error objects each time)."""
    turn = itertools.cycle(make)
    return lambda op: next(turn)()


# ---------------------------------------------------------------------- the fake seam


class FakeBackend:
    """A scripted DaqBackend that models the device's output state."""

    def __init__(self) -> None:
        self.calls: list[tuple[Any, ...]] = []
        self.created: Counter[str] = Counter()
        self.closed: Counter[str] = Counter()
        self.ai_volts: dict[str, float | list[float]] = {}  # channel → volts (or a sequence)
        self.ao_v: dict[str, float] = {}  # what the device's AO channels hold
        self.do_level: dict[str, bool] = {}  # what the device's DO lines hold
        self.ao_writes: list[list[float]] = []  # attempted, whether or not they failed
        self.do_writes: list[list[bool]] = []
        self.storm: BaseException | None = None  # raised by every call while set
        self.weather: Weather | None = None  # asked about every call while set
        self.info = DaqDeviceInfo("23.5.0", "USB-6009", "0x01F2A3B4")  # what describe says
        self._fail: dict[str, list[BaseException]] = {}
        self._lock = threading.Lock()

    # scripting
    def fail_next(self, op: str, exc: BaseException, times: int = 1) -> None:
        self._fail.setdefault(op, []).extend([exc] * times)

    def unplug(self, exc: BaseException | None = None) -> None:
        self.storm = device_gone() if exc is None else exc

    def replug(self) -> None:
        # A USB-6009 that lost power comes back with AO at 0 V and DIO as pulled-up inputs.
        self.storm = None
        self.ao_v = {ch: 0.0 for ch in self.ao_v}
        self.do_level = {ln: True for ln in self.do_level}

    def _check(self, op: str) -> None:
        with self._lock:
            if self.storm is not None:
                raise self.storm
            exc = None if self.weather is None else self.weather(op)
            if exc is not None:
                raise exc
            queue = self._fail.get(op)
            if queue:
                raise queue.pop(0)

    # the DaqBackend protocol
    def describe(self, device: str) -> DaqDeviceInfo:
        self.calls.append(("describe", device))
        self._check("describe")
        return self.info

    def create_ai_task(self, device: str, inputs: Sequence[AnalogInput]) -> FakeAiTask:
        self.calls.append(
            ("create_ai", device, [(i.channel, i.terminal, i.v_min, i.v_max) for i in inputs])
        )
        self._check("create_ai")
        self.created["ai"] += 1
        return FakeAiTask(self, "ai", [i.channel for i in inputs])

    def create_ao_task(self, device: str, outputs: Sequence[AnalogOutputDuty]) -> FakeAoTask:
        self.calls.append(("create_ao", device, [o.channel for o in outputs]))
        self._check("create_ao")
        self.created["ao"] += 1
        return FakeAoTask(self, "ao", [o.channel for o in outputs])

    def create_do_task(self, device: str, lines: Sequence[DigitalTimeProportioned]) -> FakeDoTask:
        self.calls.append(("create_do", device, [(ln.line, ln.drive) for ln in lines]))
        self._check("create_do")
        self.created["do"] += 1
        return FakeDoTask(self, "do", [ln.line for ln in lines])

    @property
    def creates(self) -> int:
        return sum(1 for call in self.calls if call[0].startswith("create"))

    def attempts(self, op: str) -> int:
        """How many calls of ``op`` ("create_ai", "describe" ...) were made, failed or not."""
        return sum(1 for call in self.calls if call[0] == op)

    def open_tasks(self) -> int:
        return sum(self.created.values()) - sum(self.closed.values())


class _FakeTask:
    """One task on the fake device: ``kind`` ("ai", "ao", "do") over its channels."""

    def __init__(self, be: FakeBackend, kind: str, channels: list[str]) -> None:
        self.be, self.kind, self.channels = be, kind, channels

    def close(self) -> None:
        self.be.closed[self.kind] += 1
        self.be._check("close")


class FakeAiTask(_FakeTask):
    def __init__(self, be: FakeBackend, kind: str, channels: list[str]) -> None:
        super().__init__(be, kind, channels)
        self.reads = 0

    def read(self) -> list[float]:
        self.be._check("ai.read")
        out = []
        for ch in self.channels:
            v = self.be.ai_volts.get(ch, 0.0)
            out.append(v[self.reads % len(v)] if isinstance(v, list) else v)
        self.reads += 1
        return out


class FakeAoTask(_FakeTask):
    def write(self, volts: Sequence[float], /) -> None:
        self.be.ao_writes.append(list(volts))
        self.be._check("ao.write")
        for ch, v in zip(self.channels, volts, strict=True):
            assert 0.0 <= v <= 5.0, f"{v} V is outside the AO range"
            self.be.ao_v[ch] = v


class FakeDoTask(_FakeTask):
    def write(self, levels: Sequence[bool], /) -> None:
        self.be.do_writes.append(list(levels))
        self.be._check("do.write")
        for ln, level in zip(self.channels, levels, strict=True):
            assert isinstance(level, bool)
            self.be.do_level[ln] = level
