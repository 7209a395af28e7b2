"""The NI USB-6009 behind the Driver protocol (drivers/base.py).

Outputs: ``read`` returns one value per ``AnalogInput``, in order, in engineering units
(volts averaged over ``samples_per_read`` software-timed samples, then calibrated).
Inputs: ``write`` takes one duty per output, in order, clamps it to the physical range
[0, 1] (NaN → 0) and returns what it applied:

    AnalogOutputDuty          ao_v = duty · v_full                 (the 6009's AO is 0–5 V)
    DigitalTimeProportioned   line on for duty · period_s, then off, every period_s

Hardware facts the driver relies on (NI USB-6008/6009 User Guide and Specifications):
- AI: 8 single-ended (RSE) or 4 differential channels (ai0..ai3 pair with ai4..ai7).
  RSE has one range, ±10 V; differential has ±20, ±10, ±5, ±4, ±2.5, ±2, ±1.25, ±1 V.
  DAQmx would silently pick the smallest range enclosing [min_val, max_val]; here the
  requested range must be one the terminal mode has, so the configured range is the one
  the hardware uses. nidaqmx's own defaults (terminal DEFAULT, ±5 V) are never relied on.
- AO: 2 channels, 0–5 V, software-timed; the value holds until changed or power is lost.
- DIO: P0.0–P0.7 and P1.0–P1.3, software-timed only (no hardware PWM), hence the
  driver's switching thread. At power-on and reset every line is an input with a 4.7 kΩ
  pull-up, i.e. it reads high until this driver configures it; an actuator that must be
  off at power-up should be wired active-low (``active_low=True``).

Time. The loop tells the driver the time (``now``, in its own unit; ``time_unit_s``
seconds per unit) and the reconnect schedule (drivers.reconnect, its policy in seconds)
runs on that time alone, so a test or a
fast-forward run sees the same retries as a real one. The one exception is the switching
thread of the time-proportioned outputs: it must act between ticks, so it reads a
monotonic clock (injected, ``time.monotonic`` by default) and uses it for nothing else.

Faults. Every ``nidaqmx.errors.Error`` (DaqError and its read/write subclasses, and also
DaqNotFoundError, which is not a DaqError) is a lost link: the driver records it, stops
the switching thread, commands every actuator off (best effort), closes its tasks and
returns ``Reading(ok=False)`` / an all-off ``applied``. It retries on a later call once
the backoff has passed on the ``now`` it is given — it never sleeps — and after
``ReconnectPolicy.max_attempts`` reconnects raises ``drivers.faults.DriverFault``
(``HandshakeError`` when ``open`` finds no device), so the loop goes SAFE. ``open`` raises
the ``DeviceMissing`` kind of HandshakeError when what it needs is not there at all: no
NI-DAQmx installed (``DaqNotFoundError``), no device of that name (-200220) or one that
cannot be accessed (-201003, unplugged): a problem of the installation or the config.

``probe`` asks NI-DAQmx, through the backend's ``describe``, for its version and the
device's product type and serial number; it creates no task, so nothing is written.

All access to nidaqmx goes through ``DaqBackend``; ``NidaqmxBackend`` is the real one and
imports nidaqmx only when it creates a task or describes a device.
"""

from __future__ import annotations

import math
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np

from drivers.base import DriverClosedError, Reading, Vec
from drivers.calibration import Calibration, HihHumidity
from drivers.faults import DeviceMissing, DriverFault, HandshakeError
from drivers.reconnect import LinkState, LinkSupervisor, ReconnectPolicy

Terminal = Literal["rse", "diff"]
DriveType = Literal["open_collector", "active"]

# Symmetric input ranges, ± volts (NI USB-6008/6009 User Guide, "Analog Input").
RANGES_V: dict[str, tuple[float, ...]] = {
    "rse": (10.0,),
    "diff": (20.0, 10.0, 5.0, 4.0, 2.5, 2.0, 1.25, 1.0),
}
AO_MAX_V = 5.0
_AI_CHANNELS = {"rse": 8, "diff": 4}
_DIO_LINES = {0: 8, 1: 4}  # port: number of lines
_DIFF_PAIR_OFFSET = 4  # differential aiN is the pair AI N (+) / AI N+4 (−)

# How long safe() waits for the switching thread to finish a DO write in progress.
_THREAD_STOP_TIMEOUT_S = 2.0
_RANGE_TOL_V = 1e-9
_EDGE_TOL_S = 1e-9


# ---------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class AnalogInput:
    """One AI channel. ``v_min``/``v_max`` must be one of the terminal mode's ranges.

    ``temp_from`` names another input whose value (°C) compensates this one; only a
    ``HihHumidity`` calibration takes it.
    """

    name: str
    channel: str  # "ai0" … "ai7" (RSE), "ai0" … "ai3" (differential)
    terminal: Terminal
    v_min: float
    v_max: float
    calibration: Calibration
    temp_from: str | None = None

    def __post_init__(self) -> None:
        if self.terminal not in RANGES_V:
            raise ValueError(
                f"input {self.name!r}: terminal must be 'rse' or 'diff', got {self.terminal!r}"
            )
        n = _channel_index(self.channel, "ai")
        if n is None or n >= _AI_CHANNELS[self.terminal]:
            last = _AI_CHANNELS[self.terminal] - 1
            raise ValueError(
                f"input {self.name!r}: channel must be ai0 … ai{last} in "
                f"{self.terminal} mode, got {self.channel!r}"
            )
        ranges = RANGES_V[self.terminal]
        if not any(
            math.isclose(self.v_min, -r, abs_tol=_RANGE_TOL_V)
            and math.isclose(self.v_max, r, abs_tol=_RANGE_TOL_V)
            for r in ranges
        ):
            allowed = ", ".join(f"±{r:g}" for r in ranges)
            raise ValueError(
                f"input {self.name!r}: range [{self.v_min:g}, {self.v_max:g}] V is not one "
                f"the USB-6009 has in {self.terminal} mode ({allowed} V)"
            )

    @property
    def pins(self) -> tuple[int, ...]:
        """The AI terminals this channel occupies."""
        n = _channel_index(self.channel, "ai")
        assert n is not None  # checked in __post_init__
        return (n, n + _DIFF_PAIR_OFFSET) if self.terminal == "diff" else (n,)


@dataclass(frozen=True)
class AnalogOutputDuty:
    """A duty 0..1 on an AO channel as 0..v_full volts (v_full ≤ 5 V)."""

    name: str
    channel: str  # "ao0" or "ao1"
    v_full: float = AO_MAX_V

    def __post_init__(self) -> None:
        if self.channel not in ("ao0", "ao1"):
            raise ValueError(
                f"output {self.name!r}: channel must be ao0 or ao1, got {self.channel!r}"
            )
        if not (0.0 < self.v_full <= AO_MAX_V):
            raise ValueError(
                f"output {self.name!r}: v_full must be in (0, {AO_MAX_V:g}] V, got {self.v_full}"
            )


@dataclass(frozen=True)
class DigitalTimeProportioned:
    """A duty 0..1 on a digital line: on for duty·period_s in every period_s window.

    ``active_low``: the actuator is on when the line is low (off = line high). ``drive``
    is set explicitly on the channel; "open_collector" is the device's default.
    """

    name: str
    line: str  # "port0/line0" … "port0/line7", "port1/line0" … "port1/line3"
    period_s: float
    active_low: bool = False
    drive: DriveType = "open_collector"

    def __post_init__(self) -> None:
        m = re.fullmatch(r"port(\d)/line(\d)", self.line)
        if m is None or int(m[1]) not in _DIO_LINES or int(m[2]) >= _DIO_LINES[int(m[1])]:
            raise ValueError(
                f"output {self.name!r}: line must be port0/line0…7 or port1/line0…3, "
                f"got {self.line!r}"
            )
        if not (math.isfinite(self.period_s) and self.period_s > 0.0):
            raise ValueError(f"output {self.name!r}: period_s must be > 0, got {self.period_s}")
        if self.drive not in ("open_collector", "active"):
            raise ValueError(
                f"output {self.name!r}: drive must be 'open_collector' or 'active', "
                f"got {self.drive!r}"
            )

    @property
    def port(self) -> str:
        return self.line.split("/")[0]

    def level(self, on: bool) -> bool:
        """The line level that puts the actuator ``on``."""
        return on != self.active_low


Output = AnalogOutputDuty | DigitalTimeProportioned


# ---------------------------------------------------------------------- the seam


class AiTask(Protocol):
    def read(self) -> Sequence[float]: ...  # one on-demand sample per channel, in order

    def close(self) -> None: ...


class AoTask(Protocol):
    def write(self, volts: Sequence[float], /) -> None: ...  # one value per channel

    def close(self) -> None: ...


class DoTask(Protocol):
    def write(self, levels: Sequence[bool], /) -> None: ...  # one line level per channel

    def close(self) -> None: ...


@dataclass(frozen=True)
class DaqDeviceInfo:
    """What NI-DAQmx says of a device (``DaqBackend.describe``)."""

    driver_version: str  # NI-DAQmx's, e.g. "23.5.0"
    product_type: str  # e.g. "USB-6009"
    serial_number: str  # as NI MAX shows it, e.g. "0x1A2B3C4D"


class DaqBackend(Protocol):
    """Everything the driver does to nidaqmx. Tasks are created with every channel."""

    def describe(self, device: str) -> DaqDeviceInfo: ...  # no task: touches no output

    def create_ai_task(self, device: str, inputs: Sequence[AnalogInput]) -> AiTask: ...

    def create_ao_task(self, device: str, outputs: Sequence[AnalogOutputDuty]) -> AoTask: ...

    def create_do_task(self, device: str, lines: Sequence[DigitalTimeProportioned]) -> DoTask: ...


class NidaqmxBackend:
    """The real backend: one nidaqmx.Task per kind, every setting explicit.

    ``timeout_s`` bounds each on-demand read and write (nidaqmx's default is 10 s; a
    healthy 6009 answers in milliseconds). A device that hangs rather than vanishes can
    therefore hold one driver call for about three timeouts: the failing read, then the
    AO and DO off commands that follow it.
    """

    def __init__(self, *, timeout_s: float = 0.5) -> None:
        self.timeout_s = timeout_s

    def describe(self, device: str) -> DaqDeviceInfo:
        import nidaqmx.system

        v = nidaqmx.system.System.local().driver_version
        dev = nidaqmx.system.Device(device)
        return DaqDeviceInfo(
            f"{v.major_version}.{v.minor_version}.{v.update_version}",
            str(dev.product_type),
            f"0x{int(dev.serial_num):08X}",
        )

    def create_ai_task(self, device: str, inputs: Sequence[AnalogInput]) -> AiTask:
        import nidaqmx
        from nidaqmx.constants import TerminalConfiguration, VoltageUnits

        terminal = {"rse": TerminalConfiguration.RSE, "diff": TerminalConfiguration.DIFF}
        task = nidaqmx.Task()
        try:
            for inp in inputs:
                task.ai_channels.add_ai_voltage_chan(
                    f"{device}/{inp.channel}",
                    terminal_config=terminal[inp.terminal],
                    min_val=float(inp.v_min),
                    max_val=float(inp.v_max),
                    units=VoltageUnits.VOLTS,
                )
        except BaseException:
            task.close()
            raise
        return _NiAiTask(task, self.timeout_s)

    def create_ao_task(self, device: str, outputs: Sequence[AnalogOutputDuty]) -> AoTask:
        import nidaqmx
        from nidaqmx.constants import VoltageUnits

        task = nidaqmx.Task()
        try:
            for out in outputs:
                task.ao_channels.add_ao_voltage_chan(
                    f"{device}/{out.channel}",
                    min_val=0.0,
                    max_val=AO_MAX_V,
                    units=VoltageUnits.VOLTS,
                )
        except BaseException:
            task.close()
            raise
        return _NiWriteTask(task, self.timeout_s, float)

    def create_do_task(self, device: str, lines: Sequence[DigitalTimeProportioned]) -> DoTask:
        import nidaqmx
        from nidaqmx.constants import DigitalDriveType, LineGrouping

        drive = {
            "open_collector": DigitalDriveType.OPEN_COLLECTOR,
            "active": DigitalDriveType.ACTIVE_DRIVE,
        }
        task = nidaqmx.Task()
        try:
            for ln in lines:
                chan = task.do_channels.add_do_chan(
                    f"{device}/{ln.line}", line_grouping=LineGrouping.CHAN_PER_LINE
                )
                chan.do_output_drive_type = drive[ln.drive]
        except BaseException:
            task.close()
            raise
        # nidaqmx accepts only bool samples for one-line channels.
        return _NiWriteTask(task, self.timeout_s, bool)


class _NiAiTask:
    def __init__(self, task: Any, timeout_s: float) -> None:
        self._task = task
        self._timeout_s = timeout_s

    def read(self) -> list[float]:
        # With the sample count unset nidaqmx returns a float for one channel and a list
        # of floats (one per channel) for several.
        data = self._task.read(timeout=self._timeout_s)
        return [float(x) for x in data] if isinstance(data, list) else [float(data)]

    def close(self) -> None:
        self._task.close()


class _NiWriteTask:
    def __init__(self, task: Any, timeout_s: float, kind: type) -> None:
        self._task = task
        self._timeout_s = timeout_s
        self._kind = kind

    def write(self, values: Sequence[Any], /) -> None:
        data = [self._kind(v) for v in values]
        # A list for a one-channel task means "that many samples"; pass a scalar.
        self._task.write(
            data[0] if len(data) == 1 else data, auto_start=True, timeout=self._timeout_s
        )

    def close(self) -> None:
        self._task.close()


# ---------------------------------------------------------------------- time proportioning


def tp_level(duty: float, period_s: float, phase_s: float) -> bool:
    """On iff the phase within the current window is before duty·period_s.

    Windows start at phase 0, period_s, 2·period_s, …; so at a constant duty the line is
    on for exactly duty·period_s of every window (always off at 0, always on at 1).
    """
    if duty <= 0.0:
        return False
    if duty >= 1.0:
        return True
    return phase_s % period_s < duty * period_s


def tp_next_edge(duty: float, period_s: float, phase_s: float) -> float:
    """Seconds from ``phase_s`` to the next change of ``tp_level`` (inf if none)."""
    if duty <= 0.0 or duty >= 1.0:
        return math.inf
    ph = phase_s % period_s
    on = duty * period_s
    return on - ph if ph < on else period_s - ph


class TimeProportioner:
    """Switches digital lines in software: the thread behind DigitalTimeProportioned.

    ``step(now)`` is the whole switching logic (levels from the duties at that instant,
    one write when a level changes) and returns how long until the next edge; the thread
    only calls it and waits. A duty change takes effect at once, within the current window.
    ``write`` receives logical levels (True = actuator on).
    """

    def __init__(
        self,
        periods_s: Sequence[float],
        write: Callable[[list[bool]], None],
        clock: Callable[[], float] = time.monotonic,
        *,
        max_wait_s: float = 0.25,
        min_wait_s: float = 1e-4,
        initial: Sequence[bool] | None = None,
    ) -> None:
        self.periods_s = tuple(float(p) for p in periods_s)
        self._write = write
        self._clock = clock
        self._max_wait_s = max_wait_s
        self._min_wait_s = min_wait_s
        self._duties = [0.0] * len(self.periods_s)
        # The logical levels the lines hold (None: unknown, so the next step writes).
        self._last: list[bool] | None = None if initial is None else [bool(x) for x in initial]
        self._t0 = 0.0
        self._lock = threading.Lock()  # one writer at a time; _stopping is checked under it
        self._wake = threading.Event()
        self._stopping = False
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None  # what ended the thread, if anything

    @property
    def duties(self) -> tuple[float, ...]:
        return tuple(self._duties)

    @property
    def levels(self) -> tuple[bool, ...] | None:
        """The logical levels last written (None before the first write)."""
        return None if self._last is None else tuple(self._last)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def set_duty(self, duties: Sequence[float]) -> None:
        if len(duties) != len(self._duties):
            raise ValueError(f"expected {len(self._duties)} duties, got {len(duties)}")
        self._duties = [float(d) for d in duties]  # one assignment: the thread sees old or new
        self._wake.set()

    def step(self, now: float) -> float:
        """Bring the lines to their levels at ``now``; return seconds to the next edge."""
        duties = self._duties
        # A wake-up aimed at an edge may land a hair before it in floating point: the
        # levels are those just after now + tol, and the wait aims tol past the edge.
        phase = now - self._t0 + _EDGE_TOL_S
        levels = [tp_level(d, p, phase) for d, p in zip(duties, self.periods_s, strict=True)]
        with self._lock:
            if not self._stopping and levels != self._last:
                self._last = None  # unknown until the write has succeeded
                self._write(levels)
                self._last = levels
        wait = min(
            (tp_next_edge(d, p, phase) for d, p in zip(duties, self.periods_s, strict=True)),
            default=math.inf,
        )
        return min(max(wait + _EDGE_TOL_S, self._min_wait_s), self._max_wait_s)

    def start(self) -> None:
        if self.running:
            return
        self._stopping = False
        self.error = None
        self._wake.clear()
        self._t0 = self._clock()
        self._thread = threading.Thread(target=self._run, name="usb6009-time-prop", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = _THREAD_STOP_TIMEOUT_S) -> bool:
        """Stop the thread; True when it has ended. No write happens after this returns
        True, and none starts after it returns at all."""
        # Not under the lock: a hung write holds it. The flag is checked under the lock
        # before every write, so once the thread has ended, or a write in progress has
        # finished, no further write starts.
        self._stopping = True
        self._wake.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout_s)
        return not self.running

    def drive_off(self, timeout_s: float = _THREAD_STOP_TIMEOUT_S) -> None:
        """Write every line off now (raises what the write raises)."""
        if not self._lock.acquire(timeout=timeout_s):
            raise TimeoutError("the switching thread holds the DO task (a write is hung)")
        try:
            self._duties = [0.0] * len(self._duties)
            off = [False] * len(self._duties)
            self._last = None
            self._write(off)
            self._last = off
        finally:
            self._lock.release()

    def _run(self) -> None:
        try:
            while not self._stopping:
                wait = self.step(self._clock())
                self._wake.wait(wait)
                self._wake.clear()
        except BaseException as exc:  # recorded; the driver acts on it at its next call
            self.error = exc


# ---------------------------------------------------------------------- the driver


@dataclass(frozen=True)
class DaqFault:
    """One recorded error: the driver time it happened (NaN before any call), where."""

    t: float
    op: str
    error: str
    code: int | None = None


def _daq_error_types() -> tuple[type[BaseException], ...]:
    # nidaqmx.errors is plain Python: importing it needs no NI runtime.
    import nidaqmx.errors

    return (nidaqmx.errors.Error,)


# NI-DAQmx error codes (nidaqmx.error_codes.DAQmxErrors) that mean "no such device here".
_INVALID_DEVICE_ID = -200220
_DEV_CANNOT_BE_ACCESSED = -201003


def _first_line(exc: BaseException) -> str:
    # NI-DAQmx appends "Device Specified: ...", "Task Name: ...", "Status Code: ..." lines.
    lines = str(exc).strip().splitlines()
    return lines[0].strip() if lines else type(exc).__name__


def missing_reason(exc: BaseException) -> str | None:
    """Why the device is not there at all, when a nidaqmx error says so; else None."""
    import nidaqmx.errors

    if isinstance(exc, nidaqmx.errors.DaqNotFoundError):
        return "NI-DAQmx is not installed on this machine (nidaqmx found no NI-DAQmx runtime)"
    code = getattr(exc, "error_code", None)
    if code == _INVALID_DEVICE_ID:
        return f"NI-DAQmx knows no such device ({_first_line(exc)})"
    if code == _DEV_CANNOT_BE_ACCESSED:
        return f"the device is not connected ({_first_line(exc)})"
    return None


class Usb6009Driver:
    """An NI USB-6009 with analog inputs, AO duty outputs and time-proportioned DO lines."""

    def __init__(
        self,
        inputs: Sequence[AnalogInput],
        outputs: Sequence[Output],
        *,
        device: str = "Dev1",
        reconnect: ReconnectPolicy | None = None,
        samples_per_read: int = 1,
        backend: DaqBackend | None = None,
        time_unit_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
        fault_log_size: int = 100,
    ) -> None:
        self.inputs = tuple(inputs)
        self.outputs = tuple(outputs)
        _validate(self.inputs, self.outputs)
        if samples_per_read < 1:
            raise ValueError(f"samples_per_read must be ≥ 1, got {samples_per_read}")
        if not (math.isfinite(time_unit_s) and time_unit_s > 0.0):
            raise ValueError(f"time_unit_s must be > 0, got {time_unit_s}")
        self.device = device
        self.reconnect = ReconnectPolicy() if reconnect is None else reconnect
        self.samples_per_read = samples_per_read
        self.backend: DaqBackend = NidaqmxBackend() if backend is None else backend
        self.time_unit_s = time_unit_s
        self._clock = clock
        self._errors = _daq_error_types()
        # The link is proven by a read or write that works, not by creating the tasks.
        self.link = LinkSupervisor(
            device,
            self.reconnect,
            self._reconnect,
            self._drop_tasks,
            errors=self._errors,
            time_unit_s=time_unit_s,
            spent_reason=self._spent_reason,
        )

        self._ao_idx = [i for i, o in enumerate(self.outputs) if isinstance(o, AnalogOutputDuty)]
        self._do_idx = [
            i for i, o in enumerate(self.outputs) if isinstance(o, DigitalTimeProportioned)
        ]
        self._ao_outs = [o for o in self.outputs if isinstance(o, AnalogOutputDuty)]
        self._do_outs = [o for o in self.outputs if isinstance(o, DigitalTimeProportioned)]
        names = [inp.name for inp in self.inputs]
        self._temp_idx = [
            None if inp.temp_from is None else names.index(inp.temp_from) for inp in self.inputs
        ]

        self._ai: AiTask | None = None
        self._ao: AoTask | None = None
        self._do: DoTask | None = None
        self._tp: TimeProportioner | None = None
        self._touched = False  # has the driver ever configured the device's outputs?
        self._off_confirmed = True  # the last off command reached the device
        self._t = math.nan
        self._applied = np.zeros(len(self.outputs))
        self._faults: deque[DaqFault] = deque(maxlen=fault_log_size)
        self.safe_calls = 0

    # ------------------------------------------------------------------ Driver protocol

    def open(self) -> None:
        """Create the tasks (once), drive every output off, start the switching thread.

        One attempt, no retry: a device that is absent at start is a DriverFault.
        """
        if self.link.state is LinkState.UP:
            return
        self._drop_tasks()
        self._touched = True
        try:
            self._connect()
        except self._errors as exc:
            self._record("open", exc)
            self.link.fail(f"USB-6009 {self.device!r} could not be opened: {exc}")
            raise self._open_error(exc) from exc
        self.link.opened()

    def probe(self) -> str:
        """NI-DAQmx's version and the device's product type and serial number, in one line.

        Read only: no task is created, so nothing is written to the device and whatever
        its outputs hold stays as it is. Raises ``DeviceMissing`` (no NI-DAQmx, no such
        device) or ``HandshakeError`` like ``open``.
        """
        try:
            info = self.backend.describe(self.device)
        except self._errors as exc:
            raise self._open_error(exc) from exc
        return (
            f"NI-DAQmx {info.driver_version}, device {self.device!r}: "
            f"{info.product_type}, serial {info.serial_number}"
        )

    def _open_error(self, exc: BaseException) -> HandshakeError:
        why = missing_reason(exc)
        if why is not None:
            return DeviceMissing(f"cannot open USB-6009 {self.device!r}: {why}", device=self.device)
        return HandshakeError(
            f"USB-6009 {self.device!r} could not be opened: {_first_line(exc)}", device=self.device
        )

    def read(self, now: float) -> Reading:
        self._t = now
        if not self._link(now, "read"):
            return self._bad_reading(now)
        try:
            volts = self._sample()
        except self._errors as exc:
            self._lose(now, "ai.read", exc)
            return self._bad_reading(now)
        self.link.proven()
        y = self._to_units(volts)
        return Reading(now, y, bool(np.all(np.isfinite(y))))

    def write(self, u: Vec, now: float) -> Vec:
        self._t = now
        req = np.asarray(u, dtype=float).reshape(-1)
        if req.size != len(self.outputs):
            raise ValueError(f"write needs {len(self.outputs)} value(s), got {req.size}")
        applied = np.clip(np.nan_to_num(req, nan=0.0), 0.0, 1.0)
        if not self._link(now, "write"):
            self._applied = np.zeros(len(self.outputs))
            return self._applied.copy()
        try:
            if self._ao is not None:
                self._ao.write(
                    [
                        float(applied[i]) * o.v_full
                        for i, o in zip(self._ao_idx, self._ao_outs, strict=True)
                    ]
                )
                self._off_confirmed = False
        except self._errors as exc:
            self._lose(now, "ao.write", exc)
            self._applied = np.zeros(len(self.outputs))
            return self._applied.copy()
        if self._tp is not None:
            self._tp.set_duty([float(applied[i]) for i in self._do_idx])
            self._tp.start()  # after a safe(), a write resumes switching
            self._off_confirmed = False
        self.link.proven()
        self._applied = applied
        return applied.copy()

    def safe(self) -> None:
        """Every actuator off, from any state; never raises (errors are recorded)."""
        self.safe_calls += 1
        self._applied = np.zeros(len(self.outputs))
        if self._ao is None and self._do is None:
            if self._touched and not self._off_confirmed:
                self._off_via_fresh_tasks()
            return
        self._command_off("safe")

    def close(self) -> None:
        self.safe()
        self._drop_tasks()
        self.link.closed()

    # ------------------------------------------------------------------ extras

    @property
    def state(self) -> LinkState:
        return self.link.state

    @property
    def faults(self) -> tuple[DaqFault, ...]:
        """Recorded errors, oldest first (the last ``fault_log_size``)."""
        return tuple(self._faults)

    @property
    def applied(self) -> Vec:
        """The duties last applied (zeros after safe() or while disconnected)."""
        return self._applied.copy()

    @property
    def failed_attempts(self) -> int:
        """Reconnect attempts since the link last worked."""
        return self.link.attempts

    @property
    def switching(self) -> TimeProportioner | None:
        """The time-proportioning engine of the current connection (None without DO)."""
        return self._tp

    # ------------------------------------------------------------------ internals

    def _link(self, now: float, what: str) -> bool:
        """True when the tasks are usable now; reconnects when a retry is due."""
        state = self.link.state
        if state is LinkState.CLOSED:
            raise DriverClosedError(f"{what} on a USB-6009 driver that is not open")
        if state is LinkState.UP:
            err = None if self._tp is None else self._tp.error
            if err is not None:
                if not isinstance(err, self._errors):
                    self._record("do.thread", err)
                    self._give_up(f"the switching thread failed: {err!r}", err)
                self._lose(now, "do.write", err)
                return False
            return True
        return self.link.available(now)

    def _reconnect(self) -> None:
        try:
            self._connect()
        except self._errors as exc:
            self._record("reconnect", exc)
            self._drop_tasks()
            raise

    def _spent_reason(self, link: LinkSupervisor, exc: BaseException) -> str:
        return f"USB-6009 {self.device!r}: {link.attempts} reconnect attempt(s) failed: {exc}"

    def _connect(self) -> None:
        ai: AiTask | None = None
        ao: AoTask | None = None
        do: DoTask | None = None
        try:
            # Outputs first: they go to off before anything else happens.
            if self._ao_outs:
                ao = self.backend.create_ao_task(self.device, self._ao_outs)
                ao.write([0.0] * len(self._ao_outs))
            if self._do_outs:
                do = self.backend.create_do_task(self.device, self._do_outs)
                do.write([o.level(False) for o in self._do_outs])
            if self.inputs:
                ai = self.backend.create_ai_task(self.device, self.inputs)
        except BaseException:
            for task, op in ((ai, "ai.close"), (ao, "ao.close"), (do, "do.close")):
                if task is not None:
                    self._close_quietly(task, op)
            raise
        self._ai, self._ao, self._do = ai, ao, do
        self._off_confirmed = True
        if do is not None:
            outs = self._do_outs

            def write_levels(on: list[bool], task: DoTask = do) -> None:
                task.write([o.level(v) for o, v in zip(outs, on, strict=True)])

            self._tp = TimeProportioner(
                [o.period_s for o in outs], write_levels, self._clock, initial=[False] * len(outs)
            )
            self._tp.start()

    def _lose(self, now: float, op: str, exc: BaseException) -> None:
        """The link is lost: record, actuators off, tasks closed, a retry scheduled."""
        self._record(op, exc)
        self._command_off(f"{op}: off")
        self.link.lost(now, f"{op}: {exc}")  # closes the tasks
        self._applied = np.zeros(len(self.outputs))
        if self.link.spent:
            self._give_up(f"{op} failed and no reconnect attempt is left: {exc}", exc)

    def _give_up(self, why: str, exc: BaseException) -> None:
        self._command_off("fault: off")
        raise self.link.fail(f"USB-6009 {self.device!r}: {why}") from exc

    def _command_off(self, op: str) -> None:
        """Best effort: thread stopped, AO at 0 V, DO lines off. Errors are recorded."""
        if self._ao is None and self._tp is None:
            return  # nothing to command: what the device holds is unchanged
        ok = True
        if self._tp is not None and not self._tp.stop():
            self._record(op, TimeoutError("the switching thread did not stop"))
            ok = False
        if self._ao is not None:
            try:
                self._ao.write([0.0] * len(self._ao_outs))
            except Exception as exc:
                self._record(f"{op} ao.write", exc)
                ok = False
        if self._tp is not None:
            try:
                self._tp.drive_off()
            except Exception as exc:
                self._record(f"{op} do.write", exc)
                ok = False
        self._off_confirmed = ok

    def _off_via_fresh_tasks(self) -> None:
        # The tasks were closed after an off command that may not have reached the
        # device (AO holds its last value for as long as the device is powered), so try
        # once with short-lived tasks; an absent device simply fails fast.
        ok = True
        for kind, outs in (("ao", self._ao_outs), ("do", self._do_outs)):
            if not outs:
                continue
            try:
                task: AoTask | DoTask
                if kind == "ao":
                    task = self.backend.create_ao_task(self.device, self._ao_outs)
                    task.write([0.0] * len(outs))
                else:
                    task = self.backend.create_do_task(self.device, self._do_outs)
                    task.write([o.level(False) for o in self._do_outs])
            except Exception as exc:
                self._record(f"safe {kind}", exc)
                ok = False
                continue
            self._close_quietly(task, f"safe {kind}.close")
        self._off_confirmed = ok

    def _drop_tasks(self) -> None:
        if self._tp is not None:
            self._tp.stop()
            self._tp = None
        for task, op in ((self._ai, "ai.close"), (self._ao, "ao.close"), (self._do, "do.close")):
            if task is not None:
                self._close_quietly(task, op)
        self._ai = self._ao = self._do = None

    def _close_quietly(self, task: AiTask | AoTask | DoTask, op: str) -> None:
        try:
            task.close()
        except Exception as exc:
            self._record(op, exc)

    def _record(self, op: str, exc: BaseException) -> None:
        code = getattr(exc, "error_code", None)
        self._faults.append(
            DaqFault(
                self._t, op, f"{type(exc).__name__}: {exc}", code if isinstance(code, int) else None
            )
        )

    def _sample(self) -> Vec:
        if self._ai is None:
            return np.zeros(0)
        n = len(self.inputs)
        acc = np.zeros(n)
        for _ in range(self.samples_per_read):
            s = np.asarray(self._ai.read(), dtype=float).reshape(-1)
            if s.size != n:
                raise RuntimeError(f"the AI task returned {s.size} value(s) for {n} channel(s)")
            acc += s
        return acc / self.samples_per_read

    def _to_units(self, volts: Vec) -> Vec:
        y = np.array(
            [inp.calibration.to_units(float(v)) for inp, v in zip(self.inputs, volts, strict=True)]
        )
        for i, (inp, j) in enumerate(zip(self.inputs, self._temp_idx, strict=True)):
            if j is not None:
                cal = inp.calibration
                assert isinstance(cal, HihHumidity)  # checked in _validate
                y[i] = cal.to_units(float(volts[i]), temp_c=float(y[j]))
        return y

    def _bad_reading(self, now: float) -> Reading:
        return Reading(now, np.full(len(self.inputs), np.nan), ok=False)


def _validate(inputs: Sequence[AnalogInput], outputs: Sequence[Output]) -> None:
    names = [x.name for x in inputs] + [x.name for x in outputs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"names must be unique, repeated: {dup}")
    pins: dict[int, str] = {}
    for inp in inputs:
        for p in inp.pins:
            if p in pins:
                raise ValueError(
                    f"input {inp.name!r} ({inp.channel}, {inp.terminal}) uses terminal AI{p}, "
                    f"already used by {pins[p]!r}"
                )
            pins[p] = inp.name
    by_name = {inp.name: inp for inp in inputs}
    for inp in inputs:
        if inp.temp_from is None:
            continue
        if not isinstance(inp.calibration, HihHumidity):
            raise ValueError(
                f"input {inp.name!r}: temp_from needs a temperature-compensated (hih) "
                f"calibration, not {type(inp.calibration).__name__}"
            )
        src = by_name.get(inp.temp_from)
        if src is None or src is inp:
            raise ValueError(
                f"input {inp.name!r}: temp_from {inp.temp_from!r} names no other input"
            )
        if src.temp_from is not None:
            raise ValueError(f"input {inp.name!r}: temp_from {src.name!r} is itself compensated")
    for kind, chans in (
        ("AO channel", [o.channel for o in outputs if isinstance(o, AnalogOutputDuty)]),
        ("DO line", [o.line for o in outputs if isinstance(o, DigitalTimeProportioned)]),
    ):
        dup = sorted({c for c in chans if chans.count(c) > 1})
        if dup:
            raise ValueError(f"each {kind} may be used once, repeated: {dup}")
    # Whether the 6009 sets the drive type per line or per port is not documented
    # unambiguously; one type per port is valid either way.
    drives: dict[str, str] = {}
    for o in outputs:
        if isinstance(o, DigitalTimeProportioned):
            if drives.setdefault(o.port, o.drive) != o.drive:
                raise ValueError(f"output {o.name!r}: all lines on {o.port} need one drive type")


def _channel_index(channel: str, prefix: str) -> int | None:
    m = re.fullmatch(rf"{prefix}(\d+)", channel)
    return None if m is None else int(m[1])


__all__ = [
    "RANGES_V",
    "AiTask",
    "AnalogInput",
    "AnalogOutputDuty",
    "AoTask",
    "DaqBackend",
    "DaqDeviceInfo",
    "DaqFault",
    "DigitalTimeProportioned",
    "DoTask",
    "DriverFault",
    "NidaqmxBackend",
    "Output",
    "TimeProportioner",
    "Usb6009Driver",
    "tp_level",
    "tp_next_edge",
]
