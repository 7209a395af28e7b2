"""Fixtures for every test: crash reports kept in pytest's temp dir, the fake NI backend.

Plain helpers shared by several modules live in tests/support/ (test modules never import
each other); fixtures of one suite in that suite's own conftest.py (tests/system/,
tests/drivers/)."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest
from support.fake_daq import FakeBackend

import drivers.usb6009

pytest_plugins = ["support.hw_options"]


@pytest.fixture(autouse=True, scope="session")
def _crash_reports_stay_in_the_test_dirs(
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[None]:
    """A test that makes `chamber` fail unexpectedly (on purpose or not) leaves its crash
    report (chamber.cli.crash) under pytest's temp dir, not in the user's state directory;
    subprocesses inherit it."""
    old = os.environ.get("CHAMBER_CRASH_DIR")
    os.environ["CHAMBER_CRASH_DIR"] = str(tmp_path_factory.mktemp("crash-reports"))
    yield
    if old is None:
        os.environ.pop("CHAMBER_CRASH_DIR", None)
    else:
        os.environ["CHAMBER_CRASH_DIR"] = old


@pytest.fixture
def fake_daq() -> FakeBackend:
    """A fresh fake USB-6009 (support/fake_daq.py) whose AI0 reads 0.25 V: an LM35 at 25 °C."""
    be = FakeBackend()
    be.ai_volts = {"ai0": 0.25}
    return be


@pytest.fixture
def fake_nidaqmx(fake_daq: FakeBackend, monkeypatch: pytest.MonkeyPatch) -> FakeBackend:
    """``fake_daq`` as the backend of every Usb6009Driver built without one: what the
    service composes from a `type = "usb6009"` config talks to it, not to NI-DAQmx."""
    monkeypatch.setattr(drivers.usb6009, "NidaqmxBackend", lambda: fake_daq)
    return fake_daq
