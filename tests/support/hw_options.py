"""Command-line options that name real devices, for the hardware tests
(docs/architecture.md: hardware tests run only when an option names the device, and the
suite never needs them).

A pytest plugin: register it from tests/conftest.py with

    pytest_plugins = ["support.hw_options"]

(tests/ has no __init__.py, so pytest puts tests/ itself on sys.path and the module is
importable as ``support.hw_options`` however pytest is started).

    --usb6009=DEV        run tests/drivers/test_usb6009_hw.py against the NI-DAQmx device DEV
    --usb6009-loopback   also run the loopback tests: AO0 wired to AI0 and P0.0 wired
                         to AI1 (both single-ended, referred to GND)
    --tclab=PORT         run tests/drivers/test_serial_tclab_hw.py against the kit on PORT

A hardware test's fixture asks for its option with ``named_device``, which skips the test,
saying which option would run it, when the option is not given.
"""

from __future__ import annotations

import pytest

# (option, metavar, help); a metavar of None is a flag.
OPTIONS: list[tuple[str, str | None, str]] = [
    (
        "--usb6009",
        "DEV",
        "run the NI USB-6009 hardware tests against this NI-DAQmx device (e.g. Dev1)",
    ),
    (
        "--usb6009-loopback",
        None,
        "with --usb6009: AO0 is wired to AI0 and P0.0 to AI1; run the loopback tests",
    ),
    ("--tclab", "PORT", "run the TCLab hardware tests against the kit on this serial port"),
]


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("hardware", "tests against real devices")
    for name, metavar, help_ in OPTIONS:
        if metavar is None:
            group.addoption(name, action="store_true", default=False, help=help_)
        else:
            group.addoption(name, metavar=metavar, default=None, help=help_)


def named_device(request: pytest.FixtureRequest, option: str, skip_reason: str) -> str:
    """The device the option names; the test is skipped with ``skip_reason`` without it."""
    value = request.config.getoption(option, default=None)
    if not value:
        pytest.skip(skip_reason)
    return str(value)
