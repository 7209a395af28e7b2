"""The real-time loop: read → check → update → limit → write on absolute deadlines.

Lifecycle (docs/architecture.md, after ros2_control): IDLE → MONITOR → RUN → SAFE, plus MANUAL.

    IDLE     nothing open
    MONITOR  the driver is read every tick; the outputs are held at their safe value
    RUN      the active controller drives the outputs
    MANUAL   the operator's duty drives the outputs
    SAFE     an alarm latched: outputs safe, rewritten every tick; the loop keeps reading
             (and the driver keeps reconnecting) until an operator resets the alarm,
             which returns it to MONITOR

Only RUN and MANUAL write anything but the safe value. Every exit path (the end of the
run, a stop request, any exception) leaves through ``driver.safe()`` and
``driver.close()``.

Start: the driver is opened (outputs safe), the first reading y_0 is taken in MONITOR and
the controller is reset bumplessly at (y_0, u_0), u_0 the safe value or, when resuming
after a power cut, the saved applied input. That reading is tick 0's measurement, so the
driver is read exactly once per sample, as ``chamber simulate`` does.

Tick k, due at the clock time t0 + k·Ts_s (Ts_s = Ts in seconds at the clock's scale):

    y_k  = driver.read(t_k).y                   t_k = k·Ts in the config's time unit
    alarms = safety.check(y_k)                  any alarm: SAFE now, this very tick
    r_k  = rate_limit(set-point source at t_k)  scenario, operator value or program
    u_c  = controller.step(r_k, y_k, a_(k-1))   told the input applied last tick
    u_k  = clip(u_c, u_min, u_max)              the configured operating limits
    a_k  = driver.write(u_k, t_k)               clamped to the physical range: applied

which is ``chamber simulate``'s step (docs/contract.md §3) with the plant behind a driver.

Deadlines are absolute, never the sum of sleeps. When a tick's deadline has already passed
by more than one period (the next one is due too), it is skipped and counted as an
overrun: the loop runs the latest due tick, never a burst of stale ones, and the actuators
hold the last applied input meanwhile. ``max_overruns`` consecutive skips put the loop in
SAFE: a loop that cannot keep time cannot control.

Operator commands (``command``) come from other threads; they are validated, applied
under the loop's lock between ticks and answered at once. A mode or controller change is
bumpless: the controller taking over is reset at the latest measurement and the input
applied last.
"""

from __future__ import annotations

import bisect
import enum
import math
import threading
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from chamber.common.jsonready import jsonready
from chamber.runtime.clock import Clock, StopSignal
from chamber.runtime.safety import Alarm, Safety, SafetyLimits
from controllers.base import Controller
from drivers.base import Driver, Reading

Vec = np.ndarray

# Lateness p99 is over this many most recent ticks (mean and max are since the start).
LATENESS_WINDOW = 1000


class State(enum.Enum):
    IDLE = "idle"
    MONITOR = "monitor"
    RUN = "run"
    MANUAL = "manual"
    SAFE = "safe"


class LoopFault(RuntimeError):
    """A condition the loop refuses to run through, recorded as an alarm."""


@dataclass(frozen=True)
class Lateness:
    mean: float
    p99: float
    max: float


@dataclass(frozen=True)
class Tick:
    """One executed tick. Times: ``t`` in the config's unit, lateness in clock seconds."""

    k: int
    t: float
    r: Vec
    y: Vec  # the measurement the controller saw
    u_req: Vec  # the request before any saturation (the safe value outside RUN/MANUAL)
    u_applied: Vec
    saturated: np.ndarray  # bool per input: the request was outside [u_min, u_max]
    lateness: float
    overruns: int  # ticks skipped so far
    y_true: Vec | None = None  # the noise-free output, when the driver can tell
    mode: str = "run"
    alarms: tuple[str, ...] = ()
    stats: Lateness = field(default_factory=lambda: Lateness(0.0, 0.0, 0.0))
    controller: str = ""
    program: Mapping[str, Any] | None = None
    internals: Mapping[str, float] = field(default_factory=dict)
    y_pred: Vec | None = None  # the controller's predicted output (``prediction()``), if any


@dataclass(frozen=True)
class RunSummary:
    ticks: int  # ticks executed
    overruns: int  # ticks skipped
    last: Tick | None
    reason: str  # "duration", "stopped" or "fault: ..."
    alarms: tuple[Alarm, ...] = ()


class ProgramRunner(Protocol):
    """What the loop needs of a set-point program (chamber.runtime.program)."""

    def start(self, t: float, y: Vec, setpoint: Vec) -> None: ...

    def update(self, t: float, y: Vec) -> Vec: ...

    def pause(self) -> None: ...

    def resume(self) -> None: ...

    def skip(self) -> None: ...

    def stop(self) -> None: ...

    def describe(self) -> Mapping[str, Any]: ...

    @property
    def finished(self) -> bool: ...


class RateLimit(Protocol):
    def reset(self, t: float, value: Vec) -> None: ...

    def update(self, t: float, target: Vec) -> Vec: ...


class _LatenessStats:
    """Mean and max since the start; p99 over the last LATENESS_WINDOW ticks.

    The window is kept sorted as well (bisect), so the p99 costs a list lookup per tick
    rather than a percentile computation.
    """

    def __init__(self) -> None:
        self.n = 0
        self.total = 0.0
        self.max = 0.0
        self.recent: deque[float] = deque()
        self.ordered: list[float] = []

    def add(self, x: float) -> Lateness:
        self.n += 1
        self.total += x
        self.max = max(self.max, x)
        self.recent.append(x)
        bisect.insort(self.ordered, x)
        if len(self.recent) > LATENESS_WINDOW:
            old = self.recent.popleft()
            del self.ordered[bisect.bisect_left(self.ordered, old)]
        # Nearest rank: the smallest value with at least 99 % of the window at or below.
        p99 = self.ordered[max(math.ceil(0.99 * len(self.ordered)) - 1, 0)]
        return Lateness(self.total / self.n, p99, self.max)


class Loop:
    """Runs the active controller against one driver on an injected clock."""

    def __init__(
        self,
        *,
        driver: Driver,
        controller: Controller,
        clock: Clock,
        ts: float,
        u_min: Vec,
        u_max: Vec,
        setpoint: Callable[[float], Vec],
        seconds_per_unit: float = 1.0,
        u_safe: Vec | None = None,
        stop: StopSignal | None = None,
        on_tick: Callable[[Tick], None] | None = None,
        truth: Callable[[], Vec] | None = None,
        controllers: Mapping[str, Controller] | None = None,
        controller_name: str = "main",
        safety: Safety | None = None,
        max_overruns: int | None = None,
        start_mode: State = State.RUN,
        start_alarm: str | None = None,
        restored: Mapping[str, Any] | None = None,
        rate_limit: RateLimit | None = None,
        programs: Mapping[str, Callable[[], ProgramRunner]] | None = None,
        on_event: Callable[[str, Mapping[str, Any]], None] | None = None,
        max_bad_readings: int = 0,
        hold_first: bool = False,
    ) -> None:
        if not ts > 0 or not seconds_per_unit > 0:
            raise ValueError("ts and seconds_per_unit must be > 0")
        self.driver = driver
        self.controllers: dict[str, Controller] = dict(controllers or {})
        self.controllers.setdefault(controller_name, controller)
        self.controller_name = controller_name
        self.controller = controller
        self.clock = clock
        self.ts = float(ts)
        self.period_s = float(ts) * float(seconds_per_unit)
        self.u_min = np.asarray(u_min, dtype=float).reshape(-1)
        self.u_max = np.asarray(u_max, dtype=float).reshape(-1)
        if self.u_min.shape != self.u_max.shape or np.any(self.u_min >= self.u_max):
            raise ValueError("u_min must be below u_max for every input")
        self.n_inputs = self.u_min.size
        default_safe = np.clip(np.zeros(self.n_inputs), self.u_min, self.u_max)
        self.u_safe = default_safe if u_safe is None else np.asarray(u_safe, dtype=float)
        self.setpoint = setpoint
        self.stop = stop
        self.on_tick = on_tick
        self.on_event = on_event
        self.truth = truth
        # Without configured limits the loop still latches alarms (NaN, faults).
        n_out = int(np.asarray(setpoint(0.0)).size)
        self.safety = safety if safety is not None else Safety(SafetyLimits(), n_out)
        self.max_overruns = max_overruns
        self.max_bad_readings = max_bad_readings
        # No set-point source (a real chamber without a scenario): hold the first valid
        # measurement until the operator sets one, so that starting moves nothing.
        self.hold_first = hold_first
        self._bad_readings = 0
        self.start_mode = start_mode
        self.start_alarm = start_alarm
        self.restored = restored
        self.rate_limit = rate_limit
        self.programs = dict(programs or {})
        self.state = State.IDLE
        self.reason = ""
        self.ticks = 0
        self.overruns = 0
        self.consecutive_overruns = 0
        self.last: Tick | None = None
        self.lock = threading.RLock()
        self._stats = _LatenessStats()
        self._operator_sp: Vec | None = None
        self._program: ProgramRunner | None = None
        self._program_name = ""
        self._manual_u: Vec | None = None
        self._y_last: Vec | None = None  # the last valid measurement
        self._y_read: Vec | None = None  # the last reading, valid or not
        self._u_last = self.u_safe.copy()
        self._t_last = 0.0
        self._r_last: Vec | None = None
        self._safe_written = False
        self._opened = False

    # ------------------------------------------------------------------ run

    def k_end(self, duration: float | None) -> int | None:
        """The last tick of a run lasting ``duration`` (config unit), as in simulate."""
        return None if duration is None else round(duration / self.ts)

    def open(self) -> None:
        """Open the driver (its outputs safe), before ``run``: the service opens it ahead
        of everything else that starts with a run (logs, telemetry), so that a device
        that is not there stops the start before anything exists. Whether it raised or
        not, a loop that is then not run must be ``close``d (outputs safe, the driver
        closed, whatever it got as far as). ``run`` opens the driver itself when this was
        not called.
        """
        with self.lock:
            if not self._opened:
                self.driver.open()
                self._opened = True

    def close(self) -> None:
        """Outputs safe and the driver closed: for a loop opened but never run."""
        with self.lock:
            self._shutdown()

    def run(self, duration: float | None = None) -> RunSummary:
        """Run until ``duration`` of plant time has passed or the stop signal is set.

        With a duration the ticks are k = 0 .. round(duration / Ts), the last at
        t = duration. Alarms do not end the run (the loop sits in SAFE); an exception
        that escapes leaves the actuators safe and propagates.
        """
        k_end = self.k_end(duration)
        self.reason = "fault: unexpected exception"
        try:
            with self.lock:
                self.open()
                self.state = State.MONITOR
                first = self._read(0.0)
                u0 = self.u_safe.copy()
                if self.restored is not None:
                    u0 = self._restore(self.restored, u0)
                self._u_last = u0
                y0 = np.asarray(first.y, dtype=float).reshape(-1)
                valid = first.ok and bool(np.all(np.isfinite(y0)))
                if valid:
                    self._y_last = y0
                    if self.hold_first and self._operator_sp is None:
                        self._operator_sp = y0.copy()
                        if self.rate_limit is not None:
                            self.rate_limit.reset(0.0, y0)
                    elif self.restored is not None and self.rate_limit is not None:
                        self.rate_limit.reset(0.0, y0)  # resume: a ramp, never a step back
                if self.start_alarm is not None:
                    self._alarm(Alarm("power_fail", self.start_alarm, 0.0))
                elif self.state is not State.SAFE and valid:
                    # An invalid first reading leaves the loop in MONITOR: tick 0's
                    # checks raise the alarm and the loop goes SAFE from there.
                    self._enter(self.start_mode, y0, 0.0)
            self.reason = self._run(first, k_end)
        except BaseException as exc:
            self.reason = f"fault: {type(exc).__name__}: {exc}"
            raise
        finally:
            self._shutdown()
        alarms = tuple(self.safety.active())
        return RunSummary(self.ticks, self.overruns, self.last, self.reason, alarms)

    def _run(self, first: Reading | None, k_end: int | None) -> str:
        clock, period = self.clock, self.period_s
        t0 = clock.now()
        reading = first
        k = 0
        while k_end is None or k <= k_end:
            if self._stopped():
                return "stopped"
            deadline = t0 + k * period
            if k > 0 and not clock.sleep_until(deadline, self.stop):
                return "stopped"
            lateness = max(clock.now() - deadline, 0.0) if k > 0 else 0.0
            t = k * self.ts
            with self.lock:
                if reading is None:
                    reading = self._read(t)
                self._tick(k, t, reading, lateness)
            reading = None
            # The next tick is the latest one due: older ones whose period has fully
            # passed are skipped, not run in a burst.
            k += 1
            now = clock.now()
            skipped = 0
            while now > t0 + (k + 1) * period and (k_end is None or k <= k_end):
                k += 1
                skipped += 1
            self.overruns += skipped
            self.consecutive_overruns = self.consecutive_overruns + skipped if skipped else 0
            if (
                self.max_overruns is not None
                and self.consecutive_overruns >= self.max_overruns
                and self.state is not State.SAFE
            ):
                with self.lock:
                    self._alarm(
                        Alarm(
                            "overruns",
                            f"{self.consecutive_overruns} ticks in a row could not be kept",
                            t,
                        )
                    )
        return "duration"

    def _read(self, t: float) -> Reading:
        try:
            reading = self.driver.read(t)
        except Exception as exc:  # any driver failure is an alarm, never a crash
            self._alarm(Alarm("driver_fault", f"read failed: {type(exc).__name__}: {exc}", t))
            return Reading(t, np.full(max(self._n_outputs(), 1), np.nan), ok=False)
        return reading

    def _n_outputs(self) -> int:
        return 0 if self._y_last is None else self._y_last.size

    def _tick(self, k: int, t: float, reading: Reading, lateness: float) -> None:
        y = np.asarray(reading.y, dtype=float).reshape(-1)
        self._y_read = y if reading.ok else np.full(y.size, np.nan)
        degraded = False
        if not reading.ok:
            # The driver could not read (link down, reconnecting): outputs safe this tick;
            # SAFE, latched, once more than max_bad_readings fail in a row.
            self._bad_readings += 1
            self._event("bad_reading", {"t": t, "count": self._bad_readings})
            if self._bad_readings > self.max_bad_readings:
                self._alarm(
                    Alarm(
                        "sensor_failed",
                        f"{self._bad_readings} failed reading(s) in a row",
                        t,
                    )
                )
            degraded = True
        elif self._bad_readings:
            self._bad_readings = 0
            if self.state is State.RUN:
                # Back from a gap with the outputs at their safe value: restart bumplessly.
                self.controller.reset(y, self._u_last.copy())
        for alarm in self.safety.check(t, y, reading.ok, reading.t, self._u_last):
            self._alarm(alarm)
        valid = reading.ok and bool(np.all(np.isfinite(y)))
        if valid:
            self._y_last = y
        r = self._setpoint(t, y if valid else self._y_last)
        u_req = self.u_safe
        internals: Mapping[str, float] = {}
        y_pred: Vec | None = None
        powered = not degraded and self.state in (State.RUN, State.MANUAL)
        if powered and self.state is State.RUN:
            u_req, internals, y_pred = self._control(t, r, y)
        elif powered:
            u_req = self._manual_u if self._manual_u is not None else self._u_last
        if powered:
            u_lim = np.minimum(np.maximum(u_req, self.u_min), self.u_max)
            applied = self._write(u_lim, t)
        else:
            u_lim = self.u_safe
            applied = self._write_safe(t)
        saturated = (u_req < self.u_min) | (u_req > self.u_max) | (applied != u_lim)
        self._u_last = applied
        self._t_last = t
        self._r_last = r
        y_true = None if self.truth is None else self.truth()
        self.ticks += 1
        tick = Tick(
            k,
            t,
            r,
            y,
            np.asarray(u_req, dtype=float),
            applied,
            saturated,
            lateness,
            self.overruns,
            y_true,
            mode=self.state.value,
            alarms=tuple(a.code for a in self.safety.active()),
            stats=self._stats.add(lateness),
            controller=self.controller_name,
            program=None if self._program is None else self._program.describe(),
            internals=internals,
            y_pred=y_pred,
        )
        self.last = tick
        if self.on_tick is not None:
            self.on_tick(tick)

    def _control(self, t: float, r: Vec, y: Vec) -> tuple[Vec, Mapping[str, float], Vec | None]:
        try:
            u_out = np.asarray(self.controller.step(r, y, self._u_last), dtype=float).reshape(-1)
            if u_out.size != self.n_inputs:
                raise LoopFault(f"returned {u_out.size} input(s), expected {self.n_inputs}")
            if not np.all(np.isfinite(u_out)):
                raise LoopFault(f"returned a non-finite input {u_out}")
            snap = self.controller.snapshot()
            # The request before the controller's own saturation, and its prediction.
            u_req = np.asarray(self.controller.requested(), dtype=float).reshape(-1)
            if u_req.size != self.n_inputs:
                raise LoopFault(f"requested {u_req.size} input(s), expected {self.n_inputs}")
            pred = self.controller.prediction()
        except Exception as exc:
            self._alarm(Alarm("controller_fault", f"{self.controller_name}: {exc}", t))
            return self.u_safe, {}, None
        return u_req, snap, None if pred is None else np.asarray(pred, dtype=float).reshape(-1)

    def _write(self, u: Vec, t: float) -> Vec:
        try:
            applied = np.asarray(self.driver.write(u, t), dtype=float).reshape(-1)
        except Exception as exc:
            self._alarm(Alarm("actuator_fault", f"write failed: {type(exc).__name__}: {exc}", t))
            return self.u_safe.copy()
        self._safe_written = False
        return applied

    def _write_safe(self, t: float) -> Vec:
        # Rewritten every tick: a device that holds its last output (the USB-6009 does)
        # must be told again if anything else ever changed it.
        try:
            applied = np.asarray(self.driver.write(self.u_safe, t), dtype=float).reshape(-1)
        except Exception:
            try:
                self.driver.safe()
            except Exception as exc:
                self._event("safe_failed", {"error": f"{type(exc).__name__}: {exc}"})
            return self.u_safe.copy()
        return applied

    def _setpoint(self, t: float, y: Vec | None) -> Vec:
        if self._program is not None:
            target = np.asarray(
                self._program.update(t, y if y is not None else self._fallback_y()), dtype=float
            )
        elif self._operator_sp is not None:
            target = self._operator_sp
        else:
            target = np.asarray(self.setpoint(t), dtype=float)
        if self.rate_limit is None:
            return target
        return np.asarray(self.rate_limit.update(t, target), dtype=float)

    def _fallback_y(self) -> Vec:
        # No valid measurement: NaN, so that a program's guaranteed soak waits.
        n = np.asarray(self.setpoint(0.0)).size
        return np.full(n, np.nan)

    # ------------------------------------------------------------------ state changes

    def _enter(self, mode: State, y: Vec | None, t: float) -> None:
        """Change mode bumplessly; SAFE is entered only through ``_alarm`` or a command."""
        if mode is State.RUN and self.state is not State.RUN:
            y0 = y if y is not None and np.all(np.isfinite(y)) else self._y_last
            if y0 is None:
                raise LoopFault("no valid measurement to start the controller from")
            self.controller.reset(np.asarray(y0, dtype=float), self._u_last.copy())
        if mode is State.MANUAL and self._manual_u is None:
            self._manual_u = self._u_last.copy()
        if mode is not State.MANUAL:
            self._manual_u = None if mode is not State.RUN else self._manual_u
        old = self.state
        self.state = mode
        if old is not mode:
            self._event("mode", {"from": old.value, "to": mode.value, "t": t})

    def _alarm(self, alarm: Alarm) -> None:
        self.safety.raise_alarm(alarm)
        if self.state is not State.SAFE:
            self.state = State.SAFE
            try:
                self.driver.safe()
            except Exception as exc:
                self._event("safe_failed", {"error": f"{type(exc).__name__}: {exc}"})
            self._u_last = self.u_safe.copy()
            self.reason = f"alarm: {alarm.code}: {alarm.message}"
        self._event("alarm", alarm.as_dict())

    def _restore(self, saved: Mapping[str, Any], u0: Vec) -> Vec:
        sp = saved.get("setpoint")
        if isinstance(sp, list) and sp:
            self._operator_sp = np.asarray(sp, dtype=float)
        name = saved.get("controller")
        if isinstance(name, str) and name in self.controllers:
            self.controller_name = name
            self.controller = self.controllers[name]
        u = saved.get("u_applied")
        if isinstance(u, list) and len(u) == self.n_inputs:
            u0 = np.clip(np.asarray(u, dtype=float), self.u_min, self.u_max)
        mode = saved.get("mode")
        if mode == "manual" and isinstance(saved.get("manual_u"), list):
            self._manual_u = np.asarray(saved["manual_u"], dtype=float)
        return u0

    def _event(self, kind: str, data: Mapping[str, Any]) -> None:
        if self.on_event is not None:
            self.on_event(kind, data)

    def _stopped(self) -> bool:
        return self.stop is not None and self.stop.is_set()

    def _shutdown(self) -> None:
        self.state = State.SAFE
        try:
            self.driver.safe()
        finally:
            self._opened = False
            self.driver.close()
            self.state = State.IDLE

    # ------------------------------------------------------------------ commands

    def persistent_state(self) -> dict[str, Any]:
        """What a restart needs to resume (see chamber.runtime.state)."""
        with self.lock:
            sp = self._operator_sp if self._operator_sp is not None else self._r_last
            return {
                "mode": self.state.value,
                "setpoint": None if sp is None else [float(x) for x in sp],
                "controller": self.controller_name,
                "u_applied": [float(x) for x in self._u_last],
                "manual_u": None if self._manual_u is None else [float(x) for x in self._manual_u],
                "program": self._program_name or None,
                "t": self._t_last,
            }

    def command(self, verb: str, value: Any = None) -> tuple[bool, str]:
        """Apply an operator command; (accepted, message). Invalid input changes nothing."""
        with self.lock:
            handler = _COMMANDS.get(verb)
            if handler is None:
                return False, f"unknown command {verb!r} (known: {', '.join(sorted(_COMMANDS))})"
            try:
                ok, msg = handler(self, value)
            except (TypeError, ValueError, ArithmeticError) as exc:
                return False, f"{verb}: {exc}"
            self._event(
                "command", {"verb": verb, "value": jsonready(value), "ok": ok, "reply": msg}
            )
            return ok, msg

    def _channels(self, value: Any, n: int, what: str) -> Vec:
        vals = value if isinstance(value, list | tuple) else [value]
        if any(isinstance(v, bool) for v in vals):
            raise ValueError(f"{what} must be numbers, not true/false")
        if len(vals) != n:
            raise ValueError(f"{what} needs {n} value(s), got {len(vals)}")
        arr = np.array([float(v) for v in vals], dtype=float)
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{what} must be finite numbers")
        return arr

    def _cmd_setpoint(self, value: Any) -> tuple[bool, str]:
        n = self._r_last.size if self._r_last is not None else np.asarray(self.setpoint(0.0)).size
        sp = self._channels(value, n, "setpoint")
        why = self.safety.setpoint_problem(sp)
        if why is not None:
            return False, why
        if self._program is not None:
            self._program.stop()
            self._program = None
            self._program_name = ""
        self._operator_sp = sp
        return True, f"setpoint {', '.join(f'{x:g}' for x in sp)}"

    def _cmd_mode(self, value: Any) -> tuple[bool, str]:
        text = value if isinstance(value, str) else None
        parts = text.split() if text is not None else []
        if isinstance(value, Mapping):
            parts = [str(value.get("mode", ""))]
            if "u" in value:
                parts += [str(x) for x in np.atleast_1d(value["u"]).tolist()]
        if not parts:
            raise ValueError("mode needs one of run, manual [duty...], monitor, safe")
        name, args = parts[0].lower(), parts[1:]
        t = self._t_last
        if name == "safe":
            self._alarm(Alarm("operator_safe", "the operator put the loop in SAFE", t))
            return True, "mode safe"
        if self.state is State.SAFE:
            return False, "the loop is SAFE: reset the alarm first (reset-alarm)"
        if name == "monitor":
            self._enter(State.MONITOR, self._y_last, t)
            self._write_safe(t)
            self._u_last = self.u_safe.copy()
            return True, "mode monitor"
        if name == "run":
            self._enter(State.RUN, self._y_last, t)
            return True, f"mode run ({self.controller_name})"
        if name == "manual":
            if args:
                u = self._channels([float(a) for a in args], self.n_inputs, "manual duty")
                if np.any(u < self.u_min) or np.any(u > self.u_max):
                    return False, "manual duty outside the operating limits"
                self._manual_u = u
            self._enter(State.MANUAL, self._y_last, t)
            assert self._manual_u is not None
            return True, f"mode manual, duty {', '.join(f'{x:g}' for x in self._manual_u)}"
        raise ValueError(f"unknown mode {name!r} (run, manual, monitor, safe)")

    def _cmd_controller(self, value: Any) -> tuple[bool, str]:
        name = str(value)
        if name not in self.controllers:
            known = ", ".join(sorted(self.controllers))
            return False, f"no controller {name!r} (configured: {known})"
        if name == self.controller_name:
            return True, f"controller {name} already active"
        new = self.controllers[name]
        if self.state is State.RUN:
            if self._y_last is None:
                return False, "no valid measurement to start the controller from"
            new.reset(self._y_last.copy(), self._u_last.copy())
        self.controller, self.controller_name = new, name
        return True, f"controller {name}"

    def _cmd_program(self, value: Any) -> tuple[bool, str]:
        parts = str(value).split()
        if not parts:
            raise ValueError("program needs start [NAME], stop, pause, resume or skip")
        verb = parts[0].lower()
        if verb == "start":
            name = parts[1] if len(parts) > 1 else (next(iter(self.programs), ""))
            if name not in self.programs:
                return False, f"no program {name!r} (configured: {', '.join(self.programs)})"
            runner = self.programs[name]()
            sp = self._r_last if self._r_last is not None else np.asarray(self.setpoint(0.0))
            runner.start(self._t_last, self._y_last if self._y_last is not None else sp, sp)
            self._program, self._program_name = runner, name
            return True, f"program {name} started"
        if self._program is None:
            return False, "no program is running"
        if verb == "stop":
            self._program.stop()
            self._operator_sp = self._r_last
            self._program, self._program_name = None, ""
            return True, "program stopped; holding the set-point"
        if verb == "pause":
            self._program.pause()
            return True, "program paused"
        if verb == "resume":
            self._program.resume()
            return True, "program resumed"
        if verb == "skip":
            self._program.skip()
            return True, "program skipped to its next segment"
        raise ValueError(f"unknown program action {verb!r}")

    def _cmd_reset_alarm(self, value: Any) -> tuple[bool, str]:
        # Judged on the latest reading: a sensor that still reads NaN keeps its alarm.
        ok, why = self.safety.reset(self._y_read if self._y_read is not None else self._y_last)
        if ok and self.state is State.SAFE:
            self._enter(State.MONITOR, self._y_last, self._t_last)
            return True, "alarms reset; mode monitor"
        return ok, why


_COMMANDS: dict[str, Callable[[Loop, Any], tuple[bool, str]]] = {
    "setpoint": Loop._cmd_setpoint,
    "mode": Loop._cmd_mode,
    "controller": Loop._cmd_controller,
    "program": Loop._cmd_program,
    "reset-alarm": Loop._cmd_reset_alarm,
}


__all__ = [
    "Lateness",
    "Loop",
    "LoopFault",
    "ProgramRunner",
    "RateLimit",
    "RunSummary",
    "SafetyLimits",
    "State",
    "Tick",
]
