"""Fault injection: every fault path ends with the actuators off and a recorded reason.

Each test drives a real ``Loop`` (on a VirtualClock unless it is marked realtime) into one
fault and checks, as docs/architecture.md asks of every fault path:

- the outputs are at their safe value *on the driver or the device itself* (the
  EmulatedDriver's held input, the fake USB-6009's AO volts and DO levels, the emulated
  serial device's heater duties), from the very tick the fault shows;
- a latched alarm with a code and a message (``RunSummary.alarms``,
  ``loop.safety.active()``), or the service's stop line, says why;
- nothing but the safe value is written afterwards.

The plant and limits are deploy/emulated.toml's: Ts = 0.2 min (12 s), valid [-10, 90] °C,
high limit 45 °C with 2 °C of hysteresis, stuck after 25 identical readings, heater check
(duty >= 0.9 for 6 min must raise the temperature 0.3 °C), two failed reads ride through.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import itertools
import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pytest
from nidaqmx.errors import DaqError, DaqNotFoundError, DaqReadError
from support import ROOT
from support.proc_lines import ProcLines

from chamber import config
from chamber.compose import app
from chamber.compose import drivers as hardware
from chamber.config import LoopConfig
from chamber.runtime.clock import VirtualClock
from chamber.runtime.loop import Loop, RunSummary, State, Tick
from chamber.runtime.safety import Safety, SafetyLimits
from chamber.runtime.state import PowerFailPolicy, StateStore, StateWriter, decide_start
from chamber.service import run as service
from drivers.base import Reading
from drivers.calibration import Lm35
from drivers.emulated import EmulatedDriver
from drivers.faults import HandshakeError
from drivers.reconnect import LinkState, ReconnectPolicy
from drivers.serial_emulators import EmulatedChamberBoard, EmulatedTclab
from drivers.serial_framed import FramedBoardDriver
from drivers.serial_tclab import TclabDriver
from drivers.usb6009 import (
    AnalogInput,
    AnalogOutputDuty,
    DigitalTimeProportioned,
    Usb6009Driver,
)
from sim_plant import lti
from sim_plant.plant import Actuators, DelayedLinearPlant, MeasurementNoise

Vec = np.ndarray

DEPLOY = ROOT / "deploy" / "emulated.toml"
CHAMBER = str(Path(sys.executable).with_name("chamber"))
SRC = str(DEPLOY)
PROC_TIMEOUT_S = 20.0


def _cfg() -> LoopConfig:
    return config.load(DEPLOY)


# --------------------------------------------------------------------------- test doubles


class Hold:
    """A controller that asks for the same input every step (so 'on' is unmistakable)."""

    def __init__(self, u: Sequence[float], ts: float) -> None:
        self.u = np.asarray(u, dtype=float)
        self.ts = ts
        self.resets = 0

    def reset(self, y0: Vec, u0: Vec) -> None:
        self.resets += 1

    def step(self, r: Vec, y: Vec, u_applied: Vec) -> Vec:
        return self.u.copy()

    def snapshot(self) -> Mapping[str, float]:
        return {}

    def requested(self) -> Vec:
        return self.u.copy()

    def prediction(self) -> Vec | None:
        return None


class Faulty:
    """Wraps an EmulatedDriver; ``on_read`` rewrites readings, ``on_write`` may raise.

    Read number k is tick k's (the loop reads once a tick) until a tick is skipped.
    ``read_times`` holds the clock time at which each read began; ``attempted`` every
    write asked for and ``written`` those that reached the plant, each with the number
    of the read before it (the tick's).
    """

    def __init__(self, inner: EmulatedDriver, clock: VirtualClock) -> None:
        self.inner = inner
        self.clock = clock
        self.reads = 0
        self.read_times: list[float] = []
        self.on_read: Callable[[int, Reading], Reading] | None = None
        self.on_write: Callable[[Vec], None] | None = None
        self.attempted: list[tuple[int, Vec]] = []
        self.written: list[tuple[int, Vec]] = []

    def open(self) -> None:
        self.inner.open()

    def read(self, now: float) -> Reading:
        self.read_times.append(self.clock.now())
        k = self.reads
        self.reads += 1
        r = self.inner.read(now)
        return r if self.on_read is None else self.on_read(k, r)

    def write(self, u: Vec, now: float) -> Vec:
        u = np.array(u, dtype=float)
        self.attempted.append((self.reads - 1, u))
        if self.on_write is not None:
            self.on_write(u)
        self.written.append((self.reads - 1, u))
        return self.inner.write(u, now)

    def safe(self) -> None:
        self.inner.safe()

    def close(self) -> None:
        self.inner.close()


@dataclasses.dataclass
class Rig:
    loop: Loop
    driver: Faulty
    plant: EmulatedDriver  # the emulated chamber: ``outputs`` is what its heater holds
    clock: VirtualClock
    ticks: list[Tick]
    held: list[Vec]  # the plant's held input as each tick completed
    callbacks: list[Callable[[Tick], None]]
    stop: threading.Event


def _rig(
    *,
    u: float = 0.6,
    limits: Mapping[str, Any] | None = None,
    max_overruns: int | Literal["config"] | None = "config",
    driver: EmulatedDriver | None = None,
) -> Rig:
    """deploy/emulated.toml's plant, limits and settings around a Hold(u) controller."""
    cfg = _cfg()
    built = app.build(cfg, SRC)
    parts = app.build_service(cfg, built, SRC)
    scenario = app.build_scenario(cfg, built, SRC)
    inner = driver
    if inner is None:
        made = hardware.make_driver(cfg, built, parts, scenario, SRC)
        assert isinstance(made, EmulatedDriver)
        inner = made
    clock = VirtualClock()
    faulty = Faulty(inner, clock)
    ticks: list[Tick] = []
    held: list[Vec] = []
    callbacks: list[Callable[[Tick], None]] = []
    stop = threading.Event()

    def on_tick(tick: Tick) -> None:
        ticks.append(tick)
        held.append(inner.outputs)
        for cb in callbacks:
            cb(tick)

    loop = Loop(
        driver=faulty,
        controller=Hold([u], cfg.sample_time),
        clock=clock,
        ts=cfg.sample_time,
        seconds_per_unit=cfg.seconds_per_unit,
        u_min=built.u_min,
        u_max=built.u_max,
        u_safe=parts.u_safe,
        setpoint=lambda t: np.array([26.0]),
        stop=stop,
        on_tick=on_tick,
        safety=Safety(dataclasses.replace(parts.safety, **(limits or {})), 1),
        max_overruns=cfg.service.max_overruns if max_overruns == "config" else max_overruns,
        max_bad_readings=cfg.safety.max_bad_readings,
    )
    return Rig(loop, faulty, inner, clock, ticks, held, callbacks, stop)


def _index(rig: Rig, k: int) -> int:
    return next(i for i, t in enumerate(rig.ticks) if t.k == k)


def _assert_safe_from(
    rig: Rig,
    summary: RunSummary,
    k_fault: int,
    codes: set[str],
    u: float,
    off_from: int | None = None,
) -> None:
    """Run until k_fault with the heater at u; SAFE, latched and off from k_fault on.

    ``off_from``: an earlier tick from which the heater is already off, unlatched (the
    failed reads the loop rides through).
    """
    i = _index(rig, k_fault)
    j = i if off_from is None else _index(rig, off_from)
    before, after = rig.ticks[:i], rig.ticks[i:]
    assert before, "the fault must come after some normal ticks"
    assert all(t.mode == "run" and t.alarms == () for t in before)
    assert all(float(t.u_applied[0]) == u for t in before[:j])
    assert all(float(h[0]) == u for h in rig.held[:j])  # the heater really was on
    assert all(float(t.u_applied[0]) == 0.0 for t in before[j:])
    assert all(float(h[0]) == 0.0 for h in rig.held[j:i])
    fault = rig.ticks[i]
    # The same tick: the reading that shows the fault never drives the heater.
    assert fault.mode == "safe"
    assert codes <= set(fault.alarms)
    assert float(fault.u_applied[0]) == 0.0
    assert float(rig.held[i][0]) == 0.0
    # And it stays so: every later tick SAFE, only the safe value written, heater off.
    assert all(t.mode == "safe" and float(t.u_applied[0]) == 0.0 for t in after)
    assert all(float(h[0]) == 0.0 for h in rig.held[i:])
    assert all(float(w[0]) == 0.0 for k, w in rig.driver.written if k >= k_fault)
    np.testing.assert_array_equal(rig.plant.outputs, [0.0])
    assert rig.plant.safe_calls >= 2  # at the alarm, and again at the end of the run
    # The recorded reason: latched alarms with a code, the tick's time and a message.
    got = {a.code: a for a in summary.alarms}
    assert codes <= set(got)
    for code in codes:
        assert got[code].t == fault.t and got[code].message
    assert [a.code for a in rig.loop.safety.active()] == [a.code for a in summary.alarms]


# --------------------------------------------------------------------------- 1. sensors

K_FAULT = 5  # the tick whose reading goes bad (1 min into the run)


def _nan(k: int, r: Reading) -> Reading:
    return Reading(r.t, np.array([math.nan]), True) if k >= K_FAULT else r


def _below_range(k: int, r: Reading) -> Reading:
    return Reading(r.t, np.array([-30.0]), True) if k >= K_FAULT else r


def _full_scale(k: int, r: Reading) -> Reading:
    # A broken thermocouple wire reads the top of the scale: out of range and over limit.
    return Reading(r.t, np.array([150.0]), True) if k >= K_FAULT else r


def _stale(k: int, r: Reading) -> Reading:
    # A driver handing back a buffered sample from a minute ago (stale_after 0.5 min).
    return Reading(r.t - 1.0, r.y, True) if k >= K_FAULT else r


def _stuck() -> Callable[[int, Reading], Reading]:
    frozen: list[Vec] = []

    def fault(k: int, r: Reading) -> Reading:
        if k < K_FAULT:
            return r
        if not frozen:
            frozen.append(r.y.copy())
        return Reading(r.t, frozen[0].copy(), True)

    return fault


def _failed(k: int, r: Reading) -> Reading:
    return Reading(r.t, np.array([math.nan]), False) if k >= K_FAULT else r


@pytest.mark.parametrize(
    ("make_fault", "limits", "k_alarm", "codes", "message"),
    [
        (lambda: _nan, {}, K_FAULT, {"sensor_nan"}, "channel 1 reads nan"),
        (lambda: _below_range, {}, K_FAULT, {"sensor_range"}, "outside its range"),
        (lambda: _full_scale, {}, K_FAULT, {"sensor_range", "high_limit"}, ">= limit 45"),
        (lambda: _stale, {"stale_after": 0.5}, K_FAULT, {"sensor_stale"}, "is stale"),
        # stuck_ticks = 25: the 25th identical reading is the one that trips.
        (_stuck, {}, K_FAULT + 24, {"sensor_stuck"}, "the same reading for 25 ticks"),
        # max_bad_readings = 2: the third failed read in a row latches (the two before
        # it are ridden through with the heater off).
        (lambda: _failed, {}, K_FAULT + 2, {"sensor_failed"}, "3 failed reading(s) in a row"),
    ],
    ids=["nan", "below-range", "full-scale", "stale", "stuck", "failed-reads"],
)
def test_a_bad_reading_is_safe_in_the_same_tick(
    make_fault: Callable[[], Callable[[int, Reading], Reading]],
    limits: Mapping[str, Any],
    k_alarm: int,
    codes: set[str],
    message: str,
) -> None:
    rig = _rig(limits=limits)
    rig.driver.on_read = make_fault()
    summary = rig.loop.run(8.0)  # ticks 0 .. 40
    assert summary.reason == "duration" and summary.ticks == 41
    off_from = K_FAULT if "sensor_failed" in codes else None
    _assert_safe_from(rig, summary, k_alarm, codes, u=0.6, off_from=off_from)
    assert any(message in a.message for a in summary.alarms)
    assert rig.loop.state is State.IDLE  # made safe, then closed


def test_failed_reads_are_safe_at_once_even_before_they_latch() -> None:
    # The two failed reads the loop rides through are not run with the old measurement:
    # those ticks write the safe value (unlatched); the third latches sensor_failed.
    rig = _rig()
    rig.driver.on_read = _failed
    rig.loop.run(2.0)
    i = _index(rig, K_FAULT)
    assert [t.mode for t in rig.ticks[i : i + 3]] == ["run", "run", "safe"]
    assert [float(h[0]) for h in rig.held[i - 1 : i + 3]] == [0.6, 0.0, 0.0, 0.0]


def test_high_limit_trip_latches_and_reset_waits_for_the_hysteresis() -> None:
    # The emulated chamber at full heat passes 30 °C after about 20 min (a limit of 30 for
    # the test: at full heat the deploy plant settles at 44.4 °C, below its 45). The trip
    # latches; reset-alarm is refused until the measurement is below 30 - 2 = 28 °C.
    rig = _rig(u=1.0, limits={"high_limit": [30.0]})
    replies: list[tuple[int, float, bool, str]] = []
    refused_run: list[tuple[bool, str]] = []
    after: list[Tick] = []

    def operator(tick: Tick) -> None:
        if after:
            after.append(tick)
            if len(after) == 2:
                assert rig.loop.command("mode", "run")[0]
            if len(after) == 4:
                rig.stop.set()
            return
        if tick.mode != "safe":
            return
        if not refused_run:
            refused_run.append(rig.loop.command("mode", "run"))
        ok, msg = rig.loop.command("reset-alarm")
        replies.append((tick.k, float(tick.y[0]), ok, msg))
        if ok:
            after.append(tick)

    rig.callbacks.append(operator)
    summary = rig.loop.run(120.0)
    assert summary.reason == "stopped"

    trip = next(i for i, t in enumerate(rig.ticks) if t.mode == "safe")
    assert float(rig.ticks[trip].y[0]) >= 30.0 > float(rig.ticks[trip - 1].y[0])
    assert float(rig.held[trip][0]) == 0.0 and rig.ticks[trip].alarms == ("high_limit",)
    assert refused_run == [(False, "the loop is SAFE: reset the alarm first (reset-alarm)")]
    *refusals, (k_ok, y_ok, ok, msg) = replies
    assert len(refusals) > 10  # it overshoots (dead time) and takes minutes to cool
    for _, y, accepted, why in refusals:
        assert not accepted and y >= 28.0
        assert "not below the limit 30 minus the hysteresis 2" in why
    assert ok and y_ok < 28.0 and msg == "alarms reset; mode monitor"
    # While SAFE, and in MONITOR after the reset, the heater stayed off.
    k_trip = rig.ticks[trip].k
    for tick, h in zip(rig.ticks, rig.held, strict=True):
        if k_trip <= tick.k <= k_ok + 1:
            assert float(h[0]) == 0.0 and float(tick.u_applied[0]) == 0.0
    assert after[1].mode == "monitor" and after[1].alarms == ()
    # The operator's "mode run" is accepted now and the heater comes back on.
    assert after[2].mode == "run" and float(rig.held[_index(rig, after[2].k)][0]) == 1.0
    np.testing.assert_array_equal(rig.plant.outputs, [0.0])  # the run's end made it safe


def test_a_reset_while_the_sensor_still_reads_nan_never_powers_the_heater() -> None:
    # The operator resets and asks for RUN while the sensor is still broken. Whatever
    # the reply, the next reading re-latches the alarm before the controller is asked,
    # and the heater is never switched on.
    rig = _rig()
    rig.driver.on_read = _nan
    replies: dict[int, tuple[bool, str]] = {}

    def operator(tick: Tick) -> None:
        if tick.k == K_FAULT + 3:
            replies[tick.k] = rig.loop.command("reset-alarm")
        if tick.k == K_FAULT + 4:
            replies[tick.k] = rig.loop.command("mode", "run")

    rig.callbacks.append(operator)
    summary = rig.loop.run(3.0)
    i = _index(rig, K_FAULT)
    assert all(float(h[0]) == 0.0 for h in rig.held[i:])
    assert all(float(w[0]) == 0.0 for k, w in rig.driver.written if k >= K_FAULT)
    assert all(t.mode == "safe" for t in rig.ticks[i:])
    assert replies[K_FAULT + 4][0] is False  # SAFE again: run needs another reset
    assert [a.code for a in summary.alarms] == ["sensor_nan"]
    np.testing.assert_array_equal(rig.plant.outputs, [0.0])


def _dead_heater_plant(noise_seed: int = 5) -> EmulatedDriver:
    """A chamber whose heater does nothing (gain 0), with a live, jittering sensor."""
    model = lti.DiscreteModel(
        ((lti.DiscreteTF(np.array([0.0, 0.0]), np.array([1.0, -0.9]), 1),),), 0.2
    )
    noise = MeasurementNoise(1, 0.0004, 0.0, np.random.default_rng(noise_seed))
    return EmulatedDriver(DelayedLinearPlant(model, [20.7]), Actuators([0.0], [1.0]), noise=noise)


def test_a_heater_that_does_not_heat_is_an_alarm() -> None:
    rig = _rig(u=1.0, driver=_dead_heater_plant())
    summary = rig.loop.run(10.0)
    # The check sees u applied at >= 0.9 from tick 1 (tick 0's check sees the start's 0)
    # and alarms at the first tick a full 6 min window later.
    k_alarm = next(k for k in itertools.count(1) if k * 0.2 - 1 * 0.2 >= 6.0)
    _assert_safe_from(rig, summary, k_alarm, {"heater_no_rise"}, u=1.0)
    (alarm,) = summary.alarms
    assert alarm.channel == 0 and "without channel 1 rising 0.3" in alarm.message


def test_a_heater_that_heats_passes_the_same_check() -> None:
    rig = _rig(u=1.0)
    summary = rig.loop.run(10.0)
    assert summary.alarms == () and {t.mode for t in rig.ticks} == {"run"}


# --------------------------------------------------------------------------- 2. DAQ storm

DEVICE_GONE = -201003  # DEV_CANNOT_BE_ACCESSED (nidaqmx.error_codes)
TRANSFER_ABORTED = -50405


class FakeDaq:
    """A USB-6009 behind the driver's seam: what its AO and DO hold, and an error storm.

    Like tests/test_usb6009.py's FakeBackend, cut to what a storm needs. ``storm(op)``
    returns the error for an operation, or None to let it through.
    """

    def __init__(self) -> None:
        self.ai_v = {"ai0": 0.25}  # LM35: 25 °C
        self.ao_v: dict[str, float] = {}
        self.do_level: dict[str, bool] = {}
        self.calls: Counter[str] = Counter()
        self.storm: Callable[[str], BaseException | None] | None = None
        self._lock = threading.Lock()

    def check(self, op: str) -> None:
        with self._lock:
            self.calls[op] += 1
            exc = None if self.storm is None else self.storm(op)
        if exc is not None:
            raise exc

    def create_ai_task(self, device: str, inputs: Sequence[AnalogInput]) -> _Ai:
        self.check("create_ai")
        return _Ai(self, [i.channel for i in inputs])

    def create_ao_task(self, device: str, outputs: Sequence[AnalogOutputDuty]) -> _Ao:
        self.check("create_ao")
        return _Ao(self, [o.channel for o in outputs])

    def create_do_task(self, device: str, lines: Sequence[DigitalTimeProportioned]) -> _Do:
        self.check("create_do")
        return _Do(self, [ln.line for ln in lines])


class _Ai:
    def __init__(self, be: FakeDaq, channels: list[str]) -> None:
        self.be, self.channels = be, channels

    def read(self) -> list[float]:
        self.be.check("ai.read")
        return [self.be.ai_v[ch] for ch in self.channels]

    def close(self) -> None:
        self.be.check("close")


class _Ao:
    def __init__(self, be: FakeDaq, channels: list[str]) -> None:
        self.be, self.channels = be, channels

    def write(self, volts: Sequence[float], /) -> None:
        self.be.check("ao.write")
        for ch, v in zip(self.channels, volts, strict=True):
            assert 0.0 <= v <= 5.0, f"{v} V is outside the USB-6009's AO range"
            self.be.ao_v[ch] = float(v)

    def close(self) -> None:
        self.be.check("close")


class _Do:
    def __init__(self, be: FakeDaq, lines: list[str]) -> None:
        self.be, self.lines = be, lines

    def write(self, levels: Sequence[bool], /) -> None:
        self.be.check("do.write")
        for ln, level in zip(self.lines, levels, strict=True):
            self.be.do_level[ln] = bool(level)

    def close(self) -> None:
        self.be.check("close")


def _errors(*make: Callable[[], BaseException]) -> Callable[[str], BaseException]:
    """Every call raises; the errors take turns (real nidaqmx error objects)."""
    turn = itertools.cycle(make)
    return lambda op: next(turn)()


ALL_KINDS = _errors(
    lambda: DaqError("Device cannot be accessed.", DEVICE_GONE),
    lambda: DaqNotFoundError("Could not find an installation of NI-DAQmx."),
    lambda: DaqReadError("Transfer aborted.", TRANSFER_ABORTED, samps_per_chan_read=0),
)


DeviceState = tuple[dict[str, float], dict[str, bool]]  # (AO volts, DO levels)


@dataclasses.dataclass
class DaqRig:
    loop: Loop
    driver: Usb6009Driver
    ticks: list[Tick]
    device: list[DeviceState]  # what the fake device held as each tick completed
    callbacks: list[Callable[[Tick], None]]


def _daq_rig(daq: FakeDaq) -> DaqRig:
    """A heater on AO (0.8 → 4 V) and a humidifier on a DO line (0.5), 12 s ticks."""
    drv = Usb6009Driver(
        [AnalogInput("temp_c", "ai0", "diff", -1.0, 1.0, Lm35())],
        [
            AnalogOutputDuty("heater", "ao0"),
            DigitalTimeProportioned("humidifier", "port0/line0", period_s=12.0),
        ],
        device="Dev1",
        reconnect=ReconnectPolicy(max_attempts=3, backoff_s=1.0, backoff_factor=2.0),
        backend=daq,
        time_unit_s=60.0,
        clock=lambda: 0.0,  # the switching thread's clock: frozen, so levels never change
        fault_log_size=1000,
    )
    ticks: list[Tick] = []
    device: list[DeviceState] = []
    callbacks: list[Callable[[Tick], None]] = []

    def on_tick(tick: Tick) -> None:
        ticks.append(tick)
        _settled(drv)
        device.append((dict(daq.ao_v), dict(daq.do_level)))
        for cb in callbacks:
            cb(tick)

    loop = Loop(
        driver=drv,
        controller=Hold([0.8, 0.5], 0.2),
        clock=VirtualClock(),
        ts=0.2,
        seconds_per_unit=60.0,
        u_min=np.zeros(2),
        u_max=np.ones(2),
        setpoint=lambda t: np.array([30.0]),
        on_tick=on_tick,
        safety=Safety(SafetyLimits(valid_min=[-10.0], valid_max=[90.0]), 1),
        max_bad_readings=2,
    )
    return DaqRig(loop, drv, ticks, device, callbacks)


def _settled(drv: Usb6009Driver) -> None:
    """Wait (bounded) for the switching thread to put the DO lines at their levels.

    Its clock is frozen at phase 0, where a line is on iff its duty is above 0. Turning a
    line off needs no waiting: the driver does that itself, synchronously.
    """
    tp = drv.switching
    if tp is None:
        return
    want = tuple(d > 0.0 for d in tp.duties)
    end = time.monotonic() + 2.0
    while tp.running and tp.levels != want and time.monotonic() < end:
        time.sleep(0.001)


ON = ({"ao0": 4.0}, {"port0/line0": True})  # 0.8 of 5 V; the line in its on-window
OFF = ({"ao0": 0.0}, {"port0/line0": False})


def test_a_daq_error_storm_faults_after_bounded_reconnects_then_sits_safe() -> None:
    # From tick 3 every nidaqmx call fails (the USB link is gone); at tick 12 the device
    # answers again, still powered and still holding its last AO value.
    daq = FakeDaq()
    rig = _daq_rig(daq)
    storm_from, back_at = 3, 12

    def weather(tick: Tick) -> None:
        if tick.k == storm_from - 1:
            daq.storm = ALL_KINDS
        if tick.k == back_at - 1:
            daq.storm = None

    rig.callbacks.append(weather)
    started = time.monotonic()
    summary = rig.loop.run(4.0)  # ticks 0 .. 20
    assert time.monotonic() - started < 5.0  # the driver never sleeps on the loop's time
    ticks, device, drv = rig.ticks, rig.device, rig.driver

    assert device[:storm_from] == [ON] * storm_from
    assert [t.mode for t in ticks[:storm_from]] == ["run"] * storm_from
    # Two failed reads ride through with the safe value written, the third latches
    # sensor_failed, and the fourth read finds the reconnect attempts spent: DriverFault.
    assert [t.mode for t in ticks[storm_from : storm_from + 3]] == ["run", "run", "safe"]
    assert all(t.mode == "safe" for t in ticks[storm_from + 2 :])
    assert all(float(t.u_applied.max()) == 0.0 for t in ticks[storm_from:])
    assert [a.code for a in summary.alarms] == ["sensor_failed", "driver_fault"]
    sensor_failed, driver_fault = summary.alarms
    assert sensor_failed.t == ticks[storm_from + 2].t
    assert driver_fault.t == ticks[storm_from + 3].t
    assert "read failed: DriverFault" in driver_fault.message
    assert "USB-6009 'Dev1'" in driver_fault.message
    assert "3 reconnect attempt(s) failed" in driver_fault.message
    assert [f.op for f in drv.faults].count("reconnect") == 3  # bounded, and no more
    assert daq.calls["create_ai"] == 1  # no reconnect ever got as far as the inputs
    # While the device was unreachable it held what it had; the driver kept trying off.
    assert device[storm_from : back_at - 1] == [ON] * (back_at - 1 - storm_from)
    assert any(f.op.startswith("safe") for f in drv.faults)
    # The first SAFE rewrite after the device answers puts it off with fresh tasks,
    # without reconnecting (the fault stays latched), and it stays off.
    assert device[back_at:] == [OFF] * (len(device) - back_at)
    assert (daq.ao_v, daq.do_level) == OFF
    assert drv.state is LinkState.CLOSED  # the run's end closed it


def test_a_storm_of_read_errors_turns_the_outputs_off_at_the_first_one() -> None:
    # The AI fails on every read (DaqReadError, DaqNotFoundError in turn) while the
    # outputs still answer: each lost link, and each reconnect, drives AO to 0 V and the
    # DO line low before anything else.
    daq = FakeDaq()
    rig = _daq_rig(daq)
    reads = _errors(
        lambda: DaqReadError("Transfer aborted.", TRANSFER_ABORTED, samps_per_chan_read=0),
        lambda: DaqNotFoundError("Could not find an installation of NI-DAQmx."),
    )

    def weather(tick: Tick) -> None:
        if tick.k == 2:
            daq.storm = lambda op: reads(op) if op == "ai.read" else None

    rig.callbacks.append(weather)
    summary = rig.loop.run(2.0)
    assert rig.device[:3] == [ON] * 3
    assert rig.device[3:] == [OFF] * (len(rig.device) - 3)
    assert [t.mode for t in rig.ticks[3:7]] == ["run", "run", "safe", "safe"]
    assert [a.code for a in summary.alarms] == ["sensor_failed", "driver_fault"]
    assert "no reconnect attempt is left" in summary.alarms[1].message
    assert daq.calls["create_ai"] == 1 + 3  # three reconnects, each connected, then none
    assert (daq.ao_v, daq.do_level) == OFF
    assert rig.driver.state is LinkState.CLOSED


# --------------------------------------------------------------------------- 3. actuator


def test_an_actuator_write_failure_is_an_alarm_and_the_outputs_go_safe() -> None:
    # The heater's relay board stops accepting commands at tick 5 (its bus is dead); the
    # driver's safe() still works (a separate enable line).
    rig = _rig()
    writes = itertools.count()

    def relay(u: Vec) -> None:
        if next(writes) >= K_FAULT:
            raise OSError(5, "Input/output error", "/dev/relay0")

    rig.driver.on_write = relay
    summary = rig.loop.run(4.0)
    (alarm,) = summary.alarms
    assert alarm.code == "actuator_fault" and alarm.t == rig.ticks[K_FAULT].t
    assert alarm.message.startswith("write failed: OSError")
    assert "/dev/relay0" in alarm.message
    _assert_safe_from(rig, summary, K_FAULT, {"actuator_fault"}, u=0.6)
    # The 0.6 that failed never reached the heater; after it the loop asked for 0 only.
    asked = [float(w[0]) for k, w in rig.driver.attempted if k >= K_FAULT]
    assert asked[0] == 0.6 and set(asked[1:]) == {0.0}
    assert all(k < K_FAULT for k, _ in rig.driver.written)


class DeadRelay(Faulty):
    """From tick ``k`` on, writes fail and so does safe(); close() still powers down."""

    def __init__(self, inner: EmulatedDriver, clock: VirtualClock, k: int) -> None:
        super().__init__(inner, clock)
        self.k = k
        self.closes = 0
        self.on_write = self._dead

    def _dead(self, u: Vec) -> None:
        if self.reads > self.k:
            raise OSError("relay board gone")

    def safe(self) -> None:
        if self.reads > self.k:
            raise OSError("relay board gone")
        super().safe()

    def close(self) -> None:
        self.closes += 1
        super().close()


def test_a_driver_whose_safe_also_fails_still_ends_closed_with_the_reason() -> None:
    # The worst case: writes and safe() both fail. The alarm is latched, the failure of
    # safe() is reported as an event, close() (which powers down) still runs, and the
    # run ends with the error, not a summary that would claim the outputs are safe.
    rig = _rig()
    dead = DeadRelay(rig.plant, rig.clock, K_FAULT)
    rig.loop.driver = dead
    events: list[str] = []
    rig.loop.on_event = lambda kind, data: events.append(kind)
    with pytest.raises(OSError, match="relay board gone"):
        rig.loop.run(4.0)
    assert dead.closes == 1
    np.testing.assert_array_equal(rig.plant.outputs, [0.0])  # close() left it off
    (alarm,) = rig.loop.safety.active()
    assert alarm.code == "actuator_fault" and alarm.t == rig.ticks[K_FAULT].t
    assert "safe_failed" in events
    assert all(t.mode == "safe" for t in rig.ticks[K_FAULT:])


# --------------------------------------------------------------------------- 4. serial


@pytest.fixture
def vclock() -> VirtualClock:
    return VirtualClock()


@pytest.fixture
def board(vclock: VirtualClock) -> Iterator[EmulatedChamberBoard]:
    with EmulatedChamberBoard(clock=vclock.now, watchdog_s=5.0) as dev:
        yield dev


@pytest.fixture
def kit(vclock: VirtualClock) -> Iterator[EmulatedTclab]:
    with EmulatedTclab(clock=vclock.now) as dev:
        yield dev


def _serial_loop(
    driver: FramedBoardDriver | TclabDriver,
    clock: VirtualClock,
    device: Callable[[], tuple[float, float]],
    callbacks: list[Callable[[Tick], None]],
) -> tuple[Loop, list[Tick], list[tuple[float, float]]]:
    """A 1 s tick in seconds (the serial drivers' reconnect policy is in loop time)."""
    ticks: list[Tick] = []
    seen: list[tuple[float, float]] = []

    def on_tick(tick: Tick) -> None:
        ticks.append(tick)
        seen.append(device())
        for cb in callbacks:
            cb(tick)

    loop = Loop(
        driver=driver,
        controller=Hold([0.6, 0.3], 1.0),
        clock=clock,
        ts=1.0,
        u_min=np.zeros(2),
        u_max=np.ones(2),
        setpoint=lambda t: np.array([30.0, 50.0]),
        on_tick=on_tick,
        safety=Safety(SafetyLimits(), 2),
        max_bad_readings=2,
    )
    return loop, ticks, seen


def _assert_unplug_faults(summary: RunSummary, ticks: list[Tick], k_gone: int, port: str) -> None:
    assert [t.mode for t in ticks[:k_gone]] == ["run"] * k_gone
    assert all(t.mode == "safe" for t in ticks[k_gone + 2 :])
    assert all(float(t.u_applied.max()) == 0.0 for t in ticks[k_gone:])
    # Two failed reads ride through, the third latches; the reconnects (at 1 s, then 2 s
    # later) fail on the missing port and the second one is the last: DriverFault.
    codes = [a.code for a in summary.alarms]
    assert codes == ["sensor_failed", "driver_fault"]
    fault = summary.alarms[1]
    assert port in fault.message and "2 reconnect attempts failed" in fault.message


@pytest.mark.realtime
def test_framed_board_unplugged_mid_run(board: EmulatedChamberBoard, vclock: VirtualClock) -> None:
    drv = FramedBoardDriver(
        board.port,
        reply_timeout_s=0.5,
        handshake_timeout_s=1.0,
        reconnect=ReconnectPolicy(backoff_s=1.0, backoff_max_s=2.0, max_attempts=2),
    )
    callbacks: list[Callable[[Tick], None]] = []
    loop, ticks, seen = _serial_loop(drv, vclock, lambda: board.duties, callbacks)
    k_gone = 4
    callbacks.append(lambda t: board.unplug() if t.k == k_gone - 1 else None)
    summary = loop.run(12.0)
    assert seen[:k_gone] == [(0.6, 0.3)] * k_gone
    _assert_unplug_faults(summary, ticks, k_gone, board.port)
    # Nothing can reach an unplugged board: the driver tried, and recorded that it could
    # not; the board's own watchdog (5 s without a frame) is what turns it off.
    assert drv.safe_failures >= 1 and "board watchdog" in (drv.last_safe_error or "")
    assert drv.link.state is LinkState.CLOSED
    board.true_outputs()  # the board's clock has run on past its watchdog
    assert board.duties == (0.0, 0.0) and board.watchdog_trips == 1


@pytest.mark.realtime
@pytest.mark.parametrize("kind", ["garbage", "partial", "bad_checksum", "mixed"])
def test_framed_board_bad_replies_fault_with_the_board_off(
    board: EmulatedChamberBoard, vclock: VirtualClock, kind: str
) -> None:
    # From tick 3 on every reply is bad. Each exchange tries twice; two failed exchanges
    # in a row are a DriverFault, after the driver has sent OFF (which the board obeys,
    # whatever happens to its reply).
    drv = FramedBoardDriver(
        board.port,
        reply_timeout_s=0.1,
        handshake_timeout_s=1.0,
        bad_frame_limit=2,
        fault_after=2,
    )
    callbacks: list[Callable[[Tick], None]] = []
    loop, ticks, seen = _serial_loop(drv, vclock, lambda: board.duties, callbacks)
    k_bad = 3
    kinds = ["garbage", "partial", "bad_checksum"] if kind == "mixed" else [kind]

    def inject(tick: Tick) -> None:
        if tick.k == k_bad - 1:
            for _ in range(10):
                for each in kinds:
                    board.inject(each)

    callbacks.append(inject)
    started = time.monotonic()
    summary = loop.run(8.0)
    assert time.monotonic() - started < 5.0  # every bad reply is bounded by 0.1 s
    assert seen[:k_bad] == [(0.6, 0.3)] * k_bad
    # The first bad tick: the reading failed, the safe value went out (SD 0, 0).
    assert ticks[k_bad].mode == "run" and seen[k_bad] == (0.0, 0.0)
    # That write (SD 0, 0, its echo bad too) was the second failed exchange in a row:
    # the driver sent OFF and declared the fault, which the next tick's read reports.
    # The reads keep failing, so sensor_failed latches two ticks later as well.
    assert [a.code for a in summary.alarms] == ["driver_fault", "sensor_failed"]
    alarm = summary.alarms[0]
    assert alarm.t == ticks[k_bad + 1].t
    assert "2 failed exchanges in a row" in alarm.message and board.port in alarm.message
    counted = {"bad_checksum": "checksum"}
    assert set(drv.errors.counts) == {counted.get(k, k) for k in kinds}
    assert all(t.mode == "safe" for t in ticks[k_bad + 1 :])
    assert seen[k_bad:] == [(0.0, 0.0)] * (len(seen) - k_bad)
    assert board.received[-1].startswith(b"$OFF*") and board.duties == (0.0, 0.0)


@pytest.mark.realtime
def test_tclab_unplugged_mid_run(kit: EmulatedTclab, vclock: VirtualClock) -> None:
    drv = TclabDriver(
        kit.port,
        reply_timeout_s=0.5,
        handshake_timeout_s=1.0,
        reconnect=ReconnectPolicy(backoff_s=1.0, backoff_max_s=2.0, max_attempts=2),
    )
    callbacks: list[Callable[[Tick], None]] = []
    loop, ticks, seen = _serial_loop(drv, vclock, lambda: kit.heater_pct, callbacks)
    k_gone = 4
    callbacks.append(lambda t: kit.unplug() if t.k == k_gone - 1 else None)
    summary = loop.run(12.0)
    assert seen[:k_gone] == [(60.0, 30.0)] * k_gone
    _assert_unplug_faults(summary, ticks, k_gone, kit.port)
    # The kit runs on USB power: unplugged, its heaters are off.
    assert seen[k_gone:] == [(0.0, 0.0)] * (len(seen) - k_gone)
    assert drv.safe_failures >= 1 and "port not open" in (drv.last_safe_error or "")
    assert kit.heater_pct == (0.0, 0.0)


# --------------------------------------------------------------------------- 5. a stall


def _stall(rig: Rig, at: Callable[[int], bool], seconds: float = 30.0) -> None:
    inner = rig.driver.on_read

    def read(k: int, r: Reading) -> Reading:
        if at(k):
            rig.clock.advance(seconds)  # the read blocks for 30 s of clock time
        return r if inner is None else inner(k, r)

    rig.driver.on_read = read


@pytest.mark.parametrize("max_overruns", [None, 3], ids=["no-limit", "limit-3"])
def test_a_30_s_stall_skips_the_next_tick_and_keeps_the_absolute_schedule(
    max_overruns: int | None,
) -> None:
    rig = _rig(max_overruns=max_overruns)
    k_stall = 5
    _stall(rig, lambda k: k == k_stall)  # read number k is tick k's until the skip
    summary = rig.loop.run(4.0)  # ticks 0 .. 20
    period = 12.0
    ks = [t.k for t in rig.ticks]
    # Tick 5's read ends at 5·12 + 30 = 90 s: tick 6 (due at 72 s, its whole period
    # gone) is skipped and counted; tick 7 (due at 84 s) runs at once, 6 s late; the
    # rest keep their absolute deadlines. Never a burst: one read per executed tick.
    assert ks == [*range(0, 6), *range(7, 21)]
    assert summary.overruns == 1 and summary.ticks == 20 and summary.alarms == ()
    assert rig.driver.reads == len(ks)
    late = rig.ticks[_index(rig, 7)]
    assert late.lateness == pytest.approx(6.0) and late.overruns == 1
    for tick, started in zip(rig.ticks, rig.driver.read_times, strict=True):
        assert tick.t == tick.k * 0.2  # plant time is the schedule's
        if tick.k != 7:
            assert started == pytest.approx(tick.k * period, abs=1e-9)
            assert tick.lateness == pytest.approx(0.0, abs=1e-9)
    assert rig.driver.read_times[_index(rig, 7)] == pytest.approx(90.0)
    assert {t.mode for t in rig.ticks} == {"run"}
    assert rig.plant.plant.k == 20  # the plant kept whole samples through the skip


def test_a_30_s_stall_with_max_overruns_reached_goes_safe() -> None:
    rig = _rig(max_overruns=1)
    k_stall = 5
    _stall(rig, lambda k: k == k_stall)
    summary = rig.loop.run(4.0)
    (alarm,) = summary.alarms
    assert alarm.code == "overruns" and alarm.message == "1 ticks in a row could not be kept"
    # Latched as soon as the skip was counted: the heater is off before tick 7 runs.
    i = _index(rig, 7)
    assert [t.mode for t in rig.ticks[:i]] == ["run"] * i
    assert rig.ticks[i].mode == "safe" and rig.ticks[i].alarms == ("overruns",)
    assert all(float(h[0]) == 0.0 for h in rig.held[i:])
    assert all(float(t.u_applied[0]) == 0.0 for t in rig.ticks[i:])
    np.testing.assert_array_equal(rig.plant.outputs, [0.0])


def test_a_driver_that_stalls_every_read_goes_safe_on_the_config_limit() -> None:
    # A hung bus: every read from tick 5 on takes 30 s of a 12 s period. The skips add
    # up (1, then 1, then 2 ...) until max_overruns = 3 in a row: SAFE, heater off.
    rig = _rig()
    _stall(rig, lambda k: k >= 5)
    summary = rig.loop.run(6.0)
    assert [a.code for a in summary.alarms] == ["overruns"]
    assert "ticks in a row could not be kept" in summary.alarms[0].message
    first_safe = next(i for i, t in enumerate(rig.ticks) if t.mode == "safe")
    assert all(float(h[0]) == 0.0 for h in rig.held[first_safe:])
    assert all(float(h[0]) == 0.6 for h in rig.held[:first_safe])
    executed = [t.k for t in rig.ticks]
    assert len(executed) == len(set(executed)) == rig.driver.reads  # no burst, no repeats
    np.testing.assert_array_equal(rig.plant.outputs, [0.0])


# --------------------------------------------------------------------------- service helpers


def _service_config(tmp_path: Path, *, policy: str = "resume", max_outage: float = 5.0) -> Path:
    """deploy/emulated.toml with a state file in tmp_path and the given power-fail policy."""
    text = DEPLOY.read_text(encoding="utf-8")
    state = tmp_path / "state.json"
    text, n = re.subn(r"(?m)^\[service\]$", f'[service]\nstate_file = "{state}"', text)
    assert n == 1
    text, n = re.subn(
        r"(?m)^power_fail = \{.*\}$",
        f'power_fail = {{ policy = "{policy}", max_outage = {max_outage} }}',
        text,
    )
    assert n == 1
    path = tmp_path / "chamber.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC")}
    env["PYTHONUNBUFFERED"] = "1"
    return env


@contextlib.contextmanager
def _chamber(*args: str) -> Iterator[subprocess.Popen[str]]:
    proc = subprocess.Popen(
        [CHAMBER, "run", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(),
        cwd=ROOT,
    )
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=PROC_TIMEOUT_S)
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()


def _args(duration: float | None = None) -> argparse.Namespace:
    return argparse.Namespace(speed=None, duration=duration, id=None, log_dir=None)


def _capture(monkeypatch: pytest.MonkeyPatch) -> tuple[list[Tick], list[Vec]]:
    """service.run's ticks (mode, alarms) and every value its driver was asked to write."""
    ticks: list[Tick] = []
    written: list[Vec] = []

    class Recording(Loop):
        def __init__(self, **kw: Any) -> None:
            sink = kw.get("on_tick")

            def on_tick(tick: Tick) -> None:
                ticks.append(tick)
                if sink is not None:
                    sink(tick)

            kw["on_tick"] = on_tick
            super().__init__(**kw)

    original = EmulatedDriver.write

    def write(self: EmulatedDriver, u: Vec, now: float) -> Vec:
        written.append(np.array(u, dtype=float))
        return original(self, u, now)

    monkeypatch.setattr(service, "Loop", Recording)
    monkeypatch.setattr(EmulatedDriver, "write", write)
    return ticks, written


def _run_in_process(path: Path, duration: float) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    rc = service.run(
        config.load(path), str(path), _args(duration), clock=VirtualClock(), out=out, err=err
    )
    return rc, out.getvalue(), err.getvalue()


def _tick_rows(stdout: str) -> list[dict[str, str]]:
    """The tick lines of `chamber run` by column name (chamber/console.py's header).

    Anything past the named columns (the active alarms) is under "alarms".
    """
    header, *lines = stdout.splitlines()
    names = header.split()
    assert names[:2] == ["t", "[min]"]
    names = ["t", *names[2:]]
    rows = []
    for line in lines:
        cols = line.split()
        row = dict(zip(names, cols, strict=False))
        row["alarms"] = " ".join(cols[len(names) :])
        rows.append(row)
    return rows


# --------------------------------------------------------------------------- 6. SIGTERM


@pytest.mark.realtime
def test_sigterm_stops_a_running_service_cleanly(tmp_path: Path) -> None:
    cfg = _service_config(tmp_path)
    with _chamber(str(cfg), "--speed", "200") as proc:
        lines = ProcLines(proc)
        got = lines.collect(
            lambda got: len(got) >= 1 + 5, timeout=PROC_TIMEOUT_S
        )  # the header and five ticks
        assert len(got) == 6, got
        sent = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=5.0)
        elapsed = time.monotonic() - sent
        assert proc.stderr is not None
        err = proc.stderr.read().splitlines()
    assert rc == 0, err
    assert elapsed < 2.0
    last = err[-1]
    assert re.fullmatch(
        r"chamber: chamber1: stopped by SIGTERM at t = [\d.]+ min \(\d+ ticks, \d+ skipped\); "
        r"outputs safe",
        last,
    ), last
    state = json.loads((tmp_path / "state.json").read_text(encoding="utf-8"))
    assert state["clean_exit"] is True and state["schema"] == 1
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".state")] == []


# --------------------------------------------------------------------------- 7. SIGKILL


def _kill_mid_run(tmp_path: Path, min_t: float = 3.0) -> dict[str, Any]:
    """Run a service until its state file shows it heating at t >= min_t, then SIGKILL."""
    cfg = _service_config(tmp_path)
    state = tmp_path / "state.json"
    with _chamber(str(cfg), "--speed", "200") as proc:
        end = time.monotonic() + PROC_TIMEOUT_S
        saved: dict[str, Any] = {}
        while time.monotonic() < end and proc.poll() is None:
            with contextlib.suppress(FileNotFoundError, json.JSONDecodeError):
                saved = json.loads(state.read_text(encoding="utf-8"))
            if saved.get("t", 0.0) >= min_t:
                break
            time.sleep(0.02)
        assert saved.get("t", 0.0) >= min_t, saved
        proc.kill()
        assert proc.wait(timeout=5.0) == -signal.SIGKILL
    return json.loads(state.read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def killed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One service SIGKILLed mid-run; its state file, as the next start finds it."""
    return _kill_mid_run(tmp_path_factory.mktemp("killed"))


def _restart_dir(tmp_path: Path, saved: Mapping[str, Any], policy: str) -> Path:
    cfg = _service_config(tmp_path, policy=policy)
    StateStore(tmp_path / "state.json").save(dict(saved))
    return cfg


@pytest.mark.realtime
def test_sigkill_leaves_an_unclean_state_in_run_mode(killed: dict[str, Any]) -> None:
    assert killed["clean_exit"] is False
    assert killed["mode"] == "run" and killed["controller"] == "main"
    assert 0.0 <= time.time() - killed["wall_time"] < PROC_TIMEOUT_S
    assert killed["t"] >= 3.0
    (u,) = killed["u_applied"]
    assert 0.0 < u <= 1.0  # heating towards the 26 °C step
    (sp,) = killed["setpoint"]
    assert 20.7 < sp <= 26.0  # the rate-limited set-point on its way up


@pytest.mark.realtime
def test_restart_after_sigkill_with_policy_safe_writes_only_safe(
    tmp_path: Path, killed: dict[str, Any]
) -> None:
    cfg = _restart_dir(tmp_path, killed, "safe")
    with _chamber(str(cfg), "--speed", "200", "--duration", "1") as proc:
        out, err = proc.communicate(timeout=PROC_TIMEOUT_S)
    assert proc.returncode == 1, err  # it ended with an alarm standing
    rows = _tick_rows(out)
    assert len(rows) == 6
    # The heater at 0 from the very first tick, SAFE with the power_fail alarm.
    assert [row["u"] for row in rows] == ["0.0000"] * 6
    assert [row["u%"] for row in rows] == ["0.0%"] * 6
    if "mode" in rows[0]:
        assert {row["mode"] for row in rows} == {"safe"}
        assert {row["alarms"] for row in rows} == {"power_fail"}
    last = err.splitlines()[-1]
    assert "SAFE since t = 0 min: power_fail: the service stopped uncleanly" in last
    assert "(the policy is to stay safe)" in last and last.endswith("; outputs safe")
    after = StateStore(tmp_path / "state.json").load()
    assert after is not None and after["clean_exit"] is True


@pytest.mark.realtime
@pytest.mark.parametrize("policy", ["safe", "resume"])
def test_restart_after_sigkill_in_process(
    tmp_path: Path, killed: dict[str, Any], policy: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = _restart_dir(tmp_path, killed, policy)
    ticks, written = _capture(monkeypatch)
    rc, _, err = _run_in_process(cfg, 1.0)
    assert len(ticks) == 6
    if policy == "safe":
        # SAFE from tick 0 with the power_fail alarm; the driver is asked for 0 only.
        assert rc == 1
        assert all(t.mode == "safe" and t.alarms == ("power_fail",) for t in ticks)
        assert written and all(float(w[0]) == 0.0 for w in written)
        assert "power_fail" in err
    else:
        # The outage (seconds) is within max_outage (5 min): RUN from tick 0, from the
        # saved state: its set-point held, its applied input the controller's start.
        assert rc == 0, err
        assert all(t.mode == "run" and t.alarms == () for t in ticks)
        assert float(ticks[0].u_applied[0]) > 0.0
        assert written and float(written[0][0]) > 0.0
        assert "power_fail" not in err and "SAFE" not in err
        # The saved set-point is held (the scenario's 26 °C step is not taken up again).
        held_sp = killed["setpoint"][0]
        assert all(float(t.r[0]) <= held_sp + 1e-9 for t in ticks)


def test_resume_restarts_the_set_point_where_it_was(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A real chamber (no [scenario]) is still warm after a 5 s outage; it was holding
    # 23 °C. Resuming must not drop the set-point to the 20.7 °C rest value.
    path = _service_config(tmp_path, policy="resume")
    cfg = config.load(path).model_copy(update={"scenario": None})
    warm = app.make_plant

    def still_warm(built: app.Built) -> DelayedLinearPlant:
        plant = warm(built)
        return DelayedLinearPlant(plant.model, [23.0])

    monkeypatch.setattr(app, "make_plant", still_warm)
    StateStore(tmp_path / "state.json").save(
        {
            "mode": "run",
            "setpoint": [23.0],
            "controller": "main",
            "u_applied": [0.1],
            "manual_u": None,
            "program": None,
            "t": 30.0,
            "wall_time": time.time() - 5.0,
            "clean_exit": False,
        }
    )
    ticks, _ = _capture(monkeypatch)
    rc = service.run(
        cfg, str(path), _args(1.0), clock=VirtualClock(), out=io.StringIO(), err=io.StringIO()
    )
    assert rc == 0 and ticks[0].mode == "run"
    r0, y0 = float(ticks[0].r[0]), float(ticks[0].y[0])
    assert abs(y0 - 23.0) < 0.2  # the warm chamber
    assert abs(r0 - 23.0) < 0.3, f"resumed set-point {r0:g}, chamber at {y0:g}"


def test_resume_policy_with_a_longer_outage_starts_safe(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = _service_config(tmp_path, policy="resume", max_outage=5.0)
    saved = {
        "mode": "run",
        "setpoint": [24.0],
        "controller": "main",
        "u_applied": [0.7],
        "manual_u": None,
        "program": None,
        "t": 30.0,
        "wall_time": time.time() - 600.0,  # 10 min ago, more than the 5 min allowed
        "clean_exit": False,
    }
    StateStore(tmp_path / "state.json").save(saved)
    ticks, written = _capture(monkeypatch)
    rc, _, err = _run_in_process(cfg, 0.4)
    assert rc == 1
    assert all(t.mode == "safe" and t.alarms == ("power_fail",) for t in ticks)
    assert all(float(w[0]) == 0.0 for w in written)
    assert "longer than the 5 s the policy resumes after" not in err  # minutes, not s
    assert "longer than the 300 s the policy resumes after" in err


def test_a_wall_clock_behind_the_saved_state_is_not_taken_for_a_short_outage() -> None:
    saved = {"mode": "run", "setpoint": [24.0], "u_applied": [0.7], "t": 30.0}
    saved |= {"wall_time": 1_800_000_000.0, "clean_exit": False}  # 2027
    boot = 86_400.0  # the clock of a board that lost its RTC: 2 January 1970
    decision = decide_start(saved, "run", PowerFailPolicy("resume", 300.0), wall=lambda: boot)
    assert decision.mode == "safe" and decision.alarm is not None


# --------------------------------------------------------------------------- 8. state file


def test_a_crash_between_write_and_rename_keeps_the_previous_state(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    store = StateStore(tmp_path / "state.json")
    store.save({"mode": "run", "seq": 1})

    def crash(src: object, dst: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError, match="No space left"):
        store.save({"mode": "manual", "seq": 2})
    monkeypatch.undo()
    assert store.load() == {"mode": "run", "seq": 1, "schema": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.json"]  # tmp removed


def test_the_state_writer_survives_a_failed_save(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    store = StateStore(tmp_path / "state.json")
    real_replace = os.replace
    fail = threading.Event()
    fail.set()

    def replace(src: Any, dst: Any) -> None:
        if fail.is_set():
            fail.clear()
            raise OSError(5, "Input/output error")
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    writer = StateWriter(store, min_interval_s=0.0)
    writer.submit({"seq": 1})
    deadline = time.monotonic() + 5.0
    while writer.errors == 0 and time.monotonic() < deadline:
        time.sleep(0.005)
    writer.close({"seq": 2, "clean_exit": True})
    assert writer.errors == 1 and "Input/output error" in (writer.last_error or "")
    assert store.load() == {"seq": 2, "clean_exit": True, "schema": 1}


_DIE_IN_RENAME = """
import os, signal, sys
from chamber.runtime.state import StateStore
store = StateStore(sys.argv[1])
store.save({"mode": "run", "seq": 1})
os.replace = lambda src, dst: os.kill(os.getpid(), signal.SIGKILL)
store.save({"mode": "manual", "seq": 2})
"""


@pytest.mark.realtime
def test_killed_between_write_and_rename_the_temporary_file_is_ignored(tmp_path: Path) -> None:
    path = tmp_path / "state.json"
    proc = subprocess.run(
        [sys.executable, "-c", _DIE_IN_RENAME, str(path)],
        capture_output=True,
        timeout=PROC_TIMEOUT_S,
        cwd=ROOT,
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    (leftover,) = [p for p in tmp_path.iterdir() if p != path]
    assert json.loads(leftover.read_text(encoding="utf-8"))["seq"] == 2  # complete, unused
    store = StateStore(path)
    assert store.load() == {"mode": "run", "seq": 1, "schema": 1} and store.warning is None
    store.save({"mode": "run", "seq": 3})  # the next save is not confused by it either
    assert store.load() == {"mode": "run", "seq": 3, "schema": 1}


_WRITE_FOREVER = """
import sys
from chamber.runtime.state import StateStore
store = StateStore(sys.argv[1])
seq = 0
while True:
    seq += 1
    store.save({"seq": seq, "pad": "x" * (seq % 4096)})
    if seq == 3:
        print("writing", flush=True)
"""


@pytest.mark.realtime
@pytest.mark.parametrize("delay_s", [0.0, 0.013, 0.05])
def test_killed_while_saving_in_a_loop_the_state_is_whole(tmp_path: Path, delay_s: float) -> None:
    path = tmp_path / "state.json"
    proc = subprocess.Popen(
        [sys.executable, "-c", _WRITE_FOREVER, str(path)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline() == "writing\n"
        time.sleep(delay_s)
    finally:
        proc.kill()
        proc.wait(timeout=PROC_TIMEOUT_S)
        if proc.stdout is not None:
            proc.stdout.close()
    store = StateStore(path)
    data = store.load()
    assert store.warning is None and data is not None
    assert data["seq"] >= 3 and data["pad"] == "x" * (data["seq"] % 4096)


@pytest.mark.parametrize(
    ("content", "warning"),
    [
        (b'{"schema":1,"mode":"run","clean_exit":fal', "state file is corrupt"),
        (b"", "state file is corrupt"),
        (b"\x00" * 64, "state file is corrupt"),  # blocks allocated, data never written
        (b"\xff\xfe\x00{\x93", "state file is corrupt"),  # not even UTF-8
        (b'{"schema": 99, "mode": "run"}', "unknown schema"),
        (b"[1, 2, 3]", "unknown schema"),
    ],
    ids=["truncated", "empty", "zeros", "binary", "schema", "not-an-object"],
)
def test_a_corrupt_state_file_is_a_warning_and_the_start_mode_applies(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, content: bytes, warning: str
) -> None:
    cfg = _service_config(tmp_path, policy="safe")
    (tmp_path / "state.json").write_bytes(content)
    ticks, _ = _capture(monkeypatch)
    rc, _, err = _run_in_process(cfg, 0.4)
    assert rc == 0, err
    first = err.splitlines()[0]
    assert first.startswith(f"chamber: {tmp_path / 'state.json'}: ") and warning in first
    assert all(t.mode == "run" and t.alarms == () for t in ticks)  # start_mode = "run"
    after = StateStore(tmp_path / "state.json").load()
    assert after is not None and after["clean_exit"] is True  # replaced by a good one


def test_a_failed_start_does_not_mark_an_unclean_stop_as_clean(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A power cut while heating, then a start at which the device is not there yet
    # (USB still enumerating): the open fails. The state left for the next attempt must
    # still say "unclean, in run", so that attempt applies the power-fail policy.
    cfg = _service_config(tmp_path, policy="safe")
    unclean = {
        "mode": "run",
        "setpoint": [24.0],
        "controller": "main",
        "u_applied": [0.7],
        "manual_u": None,
        "program": None,
        "t": 30.0,
        "wall_time": time.time() - 5.0,
        "clean_exit": False,
    }
    StateStore(tmp_path / "state.json").save(unclean)

    def absent(self: EmulatedDriver) -> None:
        raise HandshakeError("Dev1: no such device", device="Dev1")

    monkeypatch.setattr(EmulatedDriver, "open", absent)
    rc, _, err = _run_in_process(cfg, 0.4)
    assert rc == 1 and err == f"chamber: {cfg}: driver: Dev1: no such device\n"
    after = StateStore(tmp_path / "state.json").load()
    assert after is not None
    assert after["clean_exit"] is False and after["mode"] == "run"
