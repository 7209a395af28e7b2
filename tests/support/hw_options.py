"""Command-line options that name real devices, for the hardware tests
(docs/architecture.md: hardware tests run only when an option names the device, and the
suite never needs them).

A pytest plugin: register it from tests/conftest.py with

    pytest_plugins = ["support.hw_options"]

(tests/ has no __init__.py, so pytest puts tests/ itself on sys.path and the module is
importable as ``hw_options`` however pytest is started).

    --usb6009=DEV        run tests/test_usb6009_hw.py against the NI-DAQmx device DEV
    --usb6009-loopback   also run the loopback tests: AO0 wired to AI0 and P0.0 wired
                         to AI1 (both single-ended, referred to GND)
    --tclab=PORT         run tests/drivers/test_serial_tclab_hw.py against the kit on PORT
"""

from __future__ import annotations

import pytest


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("hardware", "tests against real devices")
    group.addoption(
        "--usb6009",
        metavar="DEV",
        default=None,
        help="run the NI USB-6009 hardware tests against this NI-DAQmx device (e.g. Dev1)",
    )
    group.addoption(
        "--usb6009-loopback",
        action="store_true",
        default=False,
        help="with --usb6009: AO0 is wired to AI0 and P0.0 to AI1; run the loopback tests",
    )
    group.addoption(
        "--tclab",
        metavar="PORT",
        default=None,
        help="run the TCLab hardware tests against the kit on this serial port",
    )
