"""The TCLab driver on a real kit.

Skipped unless ``--tclab=PORT`` names the kit's serial port (for example /dev/ttyACM0);
the option is registered in tests/support/hw_options.py.

The kit restarts when its port is opened, so the handshake budget is the driver's default
3 s; the tests use the wall clock and are bounded to a few seconds each. The heaters are
driven at 10 % for well under a second: no meaningful heating.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest
from support.hw_options import named_device

from drivers.serial_tclab import TclabDriver

pytestmark = pytest.mark.realtime


@pytest.fixture
def port(request: pytest.FixtureRequest) -> str:
    return named_device(
        request, "--tclab", "hardware test: pass --tclab=PORT to run it against a TCLab kit"
    )


@pytest.fixture
def kit(port: str) -> Iterator[TclabDriver]:
    d = TclabDriver(port)
    d.open()
    try:
        yield d
    finally:
        d.close()


def test_handshake_names_the_firmware(kit: TclabDriver) -> None:
    assert kit.firmware is not None and kit.firmware.startswith("TCLab Firmware")


def test_reads_room_temperatures(kit: TclabDriver) -> None:
    r = kit.read(time.monotonic())
    assert r.ok
    assert np.all((r.y > 5.0) & (r.y < 60.0)), r.y


def test_write_is_echoed_and_safe_turns_the_heaters_off(kit: TclabDriver) -> None:
    np.testing.assert_allclose(kit.write(np.array([0.1, 0.0]), time.monotonic()), [0.1, 0.0])
    np.testing.assert_allclose(kit.read_heaters(time.monotonic()), [0.1, 0.0])
    kit.safe()
    assert kit.safe_failures == 0
    # The firmware's own word (R1, R2), not the driver's record.
    np.testing.assert_array_equal(kit.read_heaters(time.monotonic()), [0.0, 0.0])
