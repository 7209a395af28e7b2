"""`chamber safe-off`: the emulated chamber ends at u = 0, and every fault path says so.

Each fault path ends with safe() tried, exit 1 and one line on stderr naming the cause.
"""

from __future__ import annotations

import contextlib
import io
import threading
import time
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from chamber.cli import main as cli
from chamber.cli.main import load_default
from chamber.config import ConfigError
from chamber.service import safe_off
from drivers.base import Driver, DriverClosedError, Reading, Vec
from drivers.emulated import EmulatedDriver


def _run(**kwargs: object) -> tuple[int, str, str]:
    cfg, source = load_default()
    out, err = io.StringIO(), io.StringIO()
    rc = safe_off.safe_off(cfg, source, out=out, err=err, **kwargs)  # type: ignore[arg-type]
    return rc, out.getvalue(), err.getvalue()


def test_emulated_config_is_made_safe_in_one_line() -> None:
    rc, out, err = _run()
    assert (rc, err) == (0, "")
    assert out.count("\n") == 1
    assert out.startswith("chamber: safe-off <embedded defaults/demo.toml>: made safe: ")
    assert out.endswith(": made safe: emulated driver (heater = 0)\n")


def test_a_heater_left_on_ends_at_zero_and_closed() -> None:
    cfg, source = load_default()
    drv = safe_off.build_target(cfg, source).driver
    assert isinstance(drv, EmulatedDriver)
    drv.open()
    np.testing.assert_array_equal(drv.write(np.array([1.0]), 0.0), [1.0])  # full heat
    calls = drv.safe_calls
    rc, _, err = _run(driver=drv)
    assert (rc, err) == (0, "")
    np.testing.assert_array_equal(drv.outputs, [0.0])
    assert drv.safe_calls > calls
    with pytest.raises(DriverClosedError):
        drv.read(0.0)


class _Scripted:
    """A driver whose calls fail, hang or work as told; it records what was called."""

    def __init__(self, *, open_: str = "ok", safe: str = "ok", close: str = "ok") -> None:
        self.plan = {"open": open_, "safe": safe, "close": close}
        self.calls: list[str] = []
        self.u_safe = np.zeros(2)
        self.release = threading.Event()

    def _do(self, name: str) -> None:
        self.calls.append(name)
        what = self.plan[name]
        if what == "raise":
            raise OSError(f"{name}: no such device")
        if what == "hang":
            self.release.wait()

    def open(self) -> None:
        self._do("open")

    def read(self, now: float) -> Reading:
        raise AssertionError("safe-off never reads")

    def write(self, u: Vec, now: float) -> Vec:
        raise AssertionError("safe-off never writes")

    def safe(self) -> None:
        self._do("safe")

    def close(self) -> None:
        self._do("close")


def test_scripted_driver_is_a_driver() -> None:
    assert isinstance(_Scripted(), Driver)


def test_an_unopenable_driver_is_still_sent_safe_and_fails() -> None:
    drv = _Scripted(open_="raise")
    rc, out, err = _run(driver=drv)
    assert (rc, out) == (1, "")
    assert drv.calls == ["open", "safe", "close"]
    assert err.count("\n") == 1
    assert "cannot open the driver (OSError: open: no such device)" in err
    assert "safe() sent anyway" in err
    assert "the actuators may be on" in err
    assert err.startswith(
        "chamber: safe-off <embedded defaults/demo.toml>: _Scripted (u1 = 0, u2 = 0): "
    )


def test_safe_failing_after_a_failed_open_is_reported_too() -> None:
    drv = _Scripted(open_="raise", safe="raise")
    rc, _, err = _run(driver=drv)
    assert rc == 1
    assert "safe() failed (OSError: safe: no such device)" in err


def test_a_failing_safe_fails() -> None:
    drv = _Scripted(safe="raise")
    rc, out, err = _run(driver=drv)
    assert (rc, out) == (1, "")
    assert drv.calls == ["open", "safe", "close"]
    assert "safe() failed (OSError: safe: no such device); the actuators may be on" in err


def test_a_failing_close_fails_without_claiming_the_outputs_are_on() -> None:
    rc, out, err = _run(driver=_Scripted(close="raise"))
    assert (rc, out) == (1, "")
    assert "safe() done, but close() failed (OSError: close: no such device)" in err
    assert "may be on" not in err


@pytest.mark.realtime
def test_a_hanging_open_is_given_up_on_and_safe_still_tried() -> None:
    drv = _Scripted(open_="hang")
    try:
        start = time.monotonic()
        rc, _, err = _run(driver=drv, timeout_s=0.05)
        elapsed = time.monotonic() - start
    finally:
        drv.release.set()
    assert rc == 1
    assert elapsed < 2.0
    assert "cannot open the driver (no answer within 0.05 s); safe() sent anyway" in err
    assert drv.calls[:3] == ["open", "safe", "close"]


def test_a_driver_that_cannot_be_built_is_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(cfg: object, source: str) -> safe_off.Target:
        raise RuntimeError("no DAQ library")

    monkeypatch.setattr(safe_off, "build_target", broken)
    rc, out, err = _run()
    assert (rc, out) == (1, "")
    assert err.count("\n") == 1
    assert "cannot build the driver (RuntimeError: no DAQ library)" in err


def test_a_bad_config_is_a_config_error(monkeypatch: pytest.MonkeyPatch) -> None:
    def bad(cfg: object, source: str) -> safe_off.Target:
        raise ConfigError(source, "controller.u_max", "must be above u_min")

    monkeypatch.setattr(safe_off, "build_target", bad)
    with pytest.raises(ConfigError):
        _run()


def test_timeout_must_be_positive() -> None:
    with pytest.raises(ValueError):
        _run(timeout_s=0.0)


def _cli_has_safe_off() -> bool:
    try:
        with contextlib.redirect_stderr(io.StringIO()):
            cli.parser().parse_args(["safe-off", "chamber.toml"])
    except SystemExit:
        return False
    return True


@pytest.mark.skipif(not _cli_has_safe_off(), reason="cli.py has no safe-off subcommand yet")
def test_cli_safe_off(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "chamber.toml"
    cfg.write_text(
        resources.files("chamber").joinpath("defaults/demo.toml").read_text(encoding="utf-8"),
        encoding="utf-8",
    )
    assert cli.main(["safe-off", str(cfg)]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""
    assert captured.out == f"chamber: safe-off {cfg}: made safe: emulated driver (heater = 0)\n"
    assert cli.main(["safe-off", str(tmp_path / "missing.toml")]) == 2
