"""Fixtures of the driver tests."""

from __future__ import annotations

import pytest

from drivers.serial_emulators import ManualClock


@pytest.fixture
def clock() -> ManualClock:
    """The emulated devices' clock: it moves only when a test sets ``clock.t``."""
    return ManualClock()
