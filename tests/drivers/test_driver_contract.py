"""One Driver contract over every implementation: the two serial drivers, each against its
emulated device over a real pty, the NI USB-6009 driver against its fake nidaqmx backend,
and the in-process EmulatedDriver (docs/architecture.md: the real device and the emulator share one
interface and one parametrised test suite).

Each rig reports the actuators as the device itself holds them (the emulated kit's heater
percent, the board's duties, the EmulatedDriver's held input), so "off" is checked at the
device, not taken from the driver's word.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import pytest
from support.fake_daq import FakeBackend
from support.serial_rigs import over_pty

from drivers.base import Driver, DriverClosedError
from drivers.calibration import Lm35
from drivers.emulated import EmulatedDriver
from drivers.serial_emulators import (
    EmulatedChamberBoard,
    EmulatedTclab,
    ManualClock,
    chamber_model,
)
from drivers.serial_framed import FramedBoardDriver
from drivers.serial_tclab import TclabDriver
from drivers.usb6009 import AnalogInput, AnalogOutputDuty, Usb6009Driver
from sim_plant.plant import Actuators, DelayedLinearPlant


@dataclass
class Rig:
    driver: Driver
    actuators: Callable[[], np.ndarray]  # duty 0..1 as the device holds it


@pytest.fixture(params=["tclab", "board", "usb6009", "emulated"])
def rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    clock = ManualClock()
    if request.param == "tclab":
        with EmulatedTclab(clock=clock) as kit:
            d = over_pty(TclabDriver, kit.port)
            yield Rig(d, lambda: np.array(kit.heater_pct) / 100.0)
            d.close()
    elif request.param == "board":
        with EmulatedChamberBoard(clock=clock) as board:
            b = over_pty(FramedBoardDriver, board.port)
            yield Rig(b, lambda: np.array(board.duties))
            b.close()
    elif request.param == "usb6009":
        fake: FakeBackend = request.getfixturevalue("fake_daq")
        fake.ai_volts["ai1"] = 0.30  # LM35: 25 °C and 30 °C
        u = Usb6009Driver(
            [
                AnalogInput("t1", "ai0", "rse", -10.0, 10.0, Lm35()),
                AnalogInput("t2", "ai1", "rse", -10.0, 10.0, Lm35()),
            ],
            [AnalogOutputDuty("heater", "ao0"), AnalogOutputDuty("humidifier", "ao1")],
            backend=fake,
        )
        yield Rig(u, lambda: np.array([fake.ao_v.get("ao0", 0.0), fake.ao_v.get("ao1", 0.0)]) / 5.0)
        u.close()
    else:
        e = EmulatedDriver(
            DelayedLinearPlant(chamber_model(), [22.0, 45.0]), Actuators([0, 0], [1, 1])
        )
        yield Rig(e, lambda: e.outputs)
        e.close()


def test_is_a_driver(rig: Rig) -> None:
    assert isinstance(rig.driver, Driver)


def test_read_is_timestamped_finite_and_ok(rig: Rig) -> None:
    rig.driver.open()
    r = rig.driver.read(0.0)
    assert r.ok and r.t == 0.0
    assert r.y.shape == (2,) and np.all(np.isfinite(r.y))


def test_write_returns_what_was_applied_clamped_to_the_physical_range(rig: Rig) -> None:
    d = rig.driver
    d.open()
    applied = d.write(np.array([0.5, 1.5]), 0.0)
    np.testing.assert_array_equal(applied, [0.5, 1.0])
    np.testing.assert_array_equal(rig.actuators(), applied)
    applied = d.write(np.array([-0.3, 0.25]), 1.0)
    np.testing.assert_array_equal(applied, [0.0, 0.25])
    np.testing.assert_array_equal(rig.actuators(), applied)


def test_a_nan_request_is_off(rig: Rig) -> None:
    d = rig.driver
    d.open()
    d.write(np.array([0.7, 0.7]), 0.0)
    applied = d.write(np.array([np.nan, 0.3]), 1.0)
    np.testing.assert_array_equal(applied, [0.0, 0.3])
    np.testing.assert_array_equal(rig.actuators(), [0.0, 0.3])


def test_safe_is_idempotent_and_leaves_every_actuator_off(rig: Rig) -> None:
    d = rig.driver
    d.open()
    d.write(np.array([0.6, 0.9]), 0.0)
    d.safe()
    np.testing.assert_array_equal(rig.actuators(), [0.0, 0.0])
    d.safe()
    np.testing.assert_array_equal(rig.actuators(), [0.0, 0.0])
    assert d.read(1.0).ok  # safe is not close


def test_close_leaves_actuators_off_and_closed_calls_raise(rig: Rig) -> None:
    d = rig.driver
    d.open()
    d.write(np.array([0.8, 0.8]), 0.0)
    d.close()
    np.testing.assert_array_equal(rig.actuators(), [0.0, 0.0])
    with pytest.raises(DriverClosedError):
        d.read(1.0)
    with pytest.raises(DriverClosedError):
        d.write(np.array([0.5, 0.5]), 1.0)
    d.close()  # idempotent
    d.safe()  # any state


def test_safe_before_open_is_harmless(rig: Rig) -> None:
    rig.driver.safe()
    np.testing.assert_array_equal(rig.actuators(), [0.0, 0.0])


def test_reopen_after_close(rig: Rig) -> None:
    d = rig.driver
    d.open()
    d.close()
    d.open()
    assert d.read(0.0).ok
    np.testing.assert_array_equal(rig.actuators(), [0.0, 0.0])
