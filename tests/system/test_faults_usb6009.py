"""The NI USB-6009 in an error storm (its USB link gone, every nidaqmx call failing with
changing kinds of error, or only its reads): the outputs go off at the device at the first
failure, the reconnects are bounded, the fault is latched, and the first write that gets
through after the storm turns the device off.

The device is support/fake_daq.py's ``FakeBackend``: it holds AO volts and DO levels as a
USB-6009 does, and raises real nidaqmx error objects.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np
from nidaqmx.errors import DaqNotFoundError, DaqReadError
from support.fake_daq import TRANSFER_ABORTED, FakeBackend, device_gone, errors_in_turn
from support.fault_rig import Hold

from chamber.runtime.clock import VirtualClock
from chamber.runtime.loop import Guards, Hooks, Loop, Plant, Tick
from chamber.runtime.modes import Controllers
from chamber.runtime.safety import Safety, SafetyLimits
from chamber.runtime.setpoints import SetpointSources
from drivers.calibration import Lm35
from drivers.reconnect import LinkState, ReconnectPolicy
from drivers.usb6009 import (
    AnalogInput,
    AnalogOutputDuty,
    DigitalTimeProportioned,
    Usb6009Driver,
)

# Every call fails, and the errors take turns: the USB link is gone.
ALL_KINDS = errors_in_turn(
    device_gone,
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


def _daq_rig(daq: FakeBackend) -> DaqRig:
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
        plant=Plant(drv, 0.2, np.zeros(2), np.ones(2), seconds_per_unit=60.0),
        controllers=Controllers(Hold([0.8, 0.5], 0.2)),
        clock=VirtualClock(),
        setpoints=SetpointSources(lambda t: np.array([30.0])),
        guards=Guards(
            Safety(SafetyLimits(valid_min=[-10.0], valid_max=[90.0]), 1), max_bad_readings=2
        ),
        hooks=Hooks(on_tick=on_tick),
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


def test_a_daq_error_storm_faults_after_bounded_reconnects_then_sits_safe(
    fake_daq: FakeBackend,
) -> None:
    # From tick 3 every nidaqmx call fails (the USB link is gone); at tick 12 the device
    # answers again, still powered and still holding its last AO value.
    daq = fake_daq
    rig = _daq_rig(daq)
    storm_from, back_at = 3, 12

    def weather(tick: Tick) -> None:
        if tick.k == storm_from - 1:
            daq.weather = ALL_KINDS
        if tick.k == back_at - 1:
            daq.weather = None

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
    assert daq.attempts("create_ai") == 1  # no reconnect ever got as far as the inputs
    # While the device was unreachable it held what it had; the driver kept trying off.
    assert device[storm_from : back_at - 1] == [ON] * (back_at - 1 - storm_from)
    assert any(f.op.startswith("safe") for f in drv.faults)
    # The first SAFE rewrite after the device answers puts it off with fresh tasks,
    # without reconnecting (the fault stays latched), and it stays off.
    assert device[back_at:] == [OFF] * (len(device) - back_at)
    assert (daq.ao_v, daq.do_level) == OFF
    assert drv.state is LinkState.CLOSED  # the run's end closed it


def test_a_storm_of_read_errors_turns_the_outputs_off_at_the_first_one(
    fake_daq: FakeBackend,
) -> None:
    # The AI fails on every read (DaqReadError, DaqNotFoundError in turn) while the
    # outputs still answer: each lost link, and each reconnect, drives AO to 0 V and the
    # DO line low before anything else.
    daq = fake_daq
    rig = _daq_rig(daq)
    reads = errors_in_turn(
        lambda: DaqReadError("Transfer aborted.", TRANSFER_ABORTED, samps_per_chan_read=0),
        lambda: DaqNotFoundError("Could not find an installation of NI-DAQmx."),
    )

    def weather(tick: Tick) -> None:
        if tick.k == 2:
            daq.weather = lambda op: reads(op) if op == "ai.read" else None

    rig.callbacks.append(weather)
    summary = rig.loop.run(2.0)
    assert rig.device[:3] == [ON] * 3
    assert rig.device[3:] == [OFF] * (len(rig.device) - 3)
    assert [t.mode for t in rig.ticks[3:7]] == ["run", "run", "safe", "safe"]
    assert [a.code for a in summary.alarms] == ["sensor_failed", "driver_fault"]
    assert "no reconnect attempt is left" in summary.alarms[1].message
    assert daq.attempts("create_ai") == 1 + 3  # three reconnects, each connected, then none
    assert (daq.ao_v, daq.do_level) == OFF
    assert rig.driver.state is LinkState.CLOSED
