"""The USB-6009 driver on a real device, with the real NI-DAQmx runtime.

Skipped unless ``--usb6009=DEV`` names the device (the option comes from
tests/support/hw_options.py). The loopback tests also need ``--usb6009-loopback`` and this wiring:
AO0 → AI0 and P0.0 → AI1, each measured single-ended against GND. With no load on P0.0
the line's high level comes from the device's 4.7 kΩ pull-up (open collector), ≈ 5 V.

These tests use the wall clock (a real device answers in real time) and are bounded to a
few seconds.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from support.hw_options import named_device

from drivers.calibration import Linear, Lm35
from drivers.reconnect import LinkState
from drivers.usb6009 import (
    AnalogInput,
    AnalogOutputDuty,
    DigitalTimeProportioned,
    NidaqmxBackend,
    Usb6009Driver,
)

pytestmark = pytest.mark.realtime

VOLTS = Linear(1.0, 0.0)


@pytest.fixture
def device(request: pytest.FixtureRequest) -> str:
    return named_device(
        request, "--usb6009", "hardware test: pass --usb6009=DEV to run it against a USB-6009"
    )


@pytest.fixture
def loopback(request: pytest.FixtureRequest, device: str) -> str:
    if not request.config.getoption("--usb6009-loopback", default=False):
        pytest.skip("loopback test: pass --usb6009-loopback with AO0→AI0 and P0.0→AI1 wired")
    return device


def test_the_device_is_a_usb6009(device: str) -> None:
    import nidaqmx.system

    assert nidaqmx.system.Device(device).product_type == "USB-6009"


@pytest.mark.parametrize(
    "inp",
    [
        AnalogInput("v_rse", "ai0", "rse", -10.0, 10.0, VOLTS),
        AnalogInput("v_diff", "ai1", "diff", -1.0, 1.0, VOLTS),
        AnalogInput("v_diff20", "ai2", "diff", -20.0, 20.0, VOLTS),
        AnalogInput("temp_c", "ai3", "diff", -2.0, 2.0, Lm35()),
    ],
)
def test_every_terminal_mode_and_range_is_accepted_by_the_device(
    device: str, inp: AnalogInput
) -> None:
    drv = Usb6009Driver([inp], [], device=device, samples_per_read=4, backend=NidaqmxBackend())
    drv.open()
    try:
        for k in range(5):
            r = drv.read(k * 0.1)
            assert r.ok and r.y.shape == (1,)
    finally:
        drv.close()
    assert drv.faults == ()


def test_outputs_open_safe_and_close(device: str) -> None:
    drv = Usb6009Driver(
        [AnalogInput("v", "ai0", "rse", -10.0, 10.0, VOLTS)],
        [AnalogOutputDuty("heater", "ao0"), DigitalTimeProportioned("hum", "port0/line0", 0.2)],
        device=device,
    )
    drv.open()
    try:
        assert list(drv.write(np.array([0.5, 0.5]), 0.0)) == [0.5, 0.5]
        assert list(drv.write(np.array([2.0, np.nan]), 0.1)) == [1.0, 0.0]
        drv.safe()
        drv.safe()
        assert drv.state is LinkState.UP
    finally:
        drv.close()
    assert drv.faults == ()


def test_loopback_ao_volts(loopback: str) -> None:
    ai0 = AnalogInput("ao0_v", "ai0", "rse", -10.0, 10.0, VOLTS)
    drv = Usb6009Driver([ai0], [AnalogOutputDuty("ao", "ao0")], device=loopback, samples_per_read=8)
    drv.open()
    try:
        for k, duty in enumerate([0.0, 0.2, 0.5, 1.0]):
            drv.write(np.array([duty]), float(k))
            time.sleep(0.05)  # AO settling and the AI's own conversion
            # AO accuracy (~7 mV) plus RSE ±10 V resolution (2.44 mV at 13 bits) and noise
            assert drv.read(float(k)).y[0] == pytest.approx(5.0 * duty, abs=0.05)
        drv.safe()
        time.sleep(0.05)
        assert drv.read(10.0).y[0] == pytest.approx(0.0, abs=0.05)
    finally:
        drv.close()


def test_loopback_time_proportioning(loopback: str) -> None:
    period, duty = 0.2, 0.5
    ai1 = AnalogInput("p00_v", "ai1", "rse", -10.0, 10.0, VOLTS)
    line = DigitalTimeProportioned("p00", "port0/line0", period)
    drv = Usb6009Driver([ai1], [line], device=loopback)
    drv.open()
    try:
        drv.write(np.array([duty]), 0.0)
        highs = []
        t_end = time.monotonic() + 5 * period
        while time.monotonic() < t_end:
            highs.append(drv.read(0.0).y[0] > 2.5)
        # on-demand reads sample the line evenly enough for the fraction to show
        assert len(highs) > 50
        assert np.mean(highs) == pytest.approx(duty, abs=0.1)
        drv.safe()
        assert drv.read(1.0).y[0] < 0.8  # off: driven low
    finally:
        drv.close()
