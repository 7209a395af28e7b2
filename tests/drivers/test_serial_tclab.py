"""The TCLab driver: byte by byte against a ScriptedPort, then over a pty to the emulated kit,
and the ``tclab`` package from PyPI driving the same emulated kit.

Protocol reference: the TCLab firmware (github.com/jckantor/TCLab-sketch, TCLab-sketch.ino,
``dispatchCommand``) and the ``tclab`` 1.0.0 client (tclab/tclab.py).
"""

from __future__ import annotations

import functools
import time
import types
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from support.serial_rigs import opened, over_pty, scripted

from drivers.faults import DriverFault, HandshakeError
from drivers.reconnect import LinkState, ReconnectPolicy
from drivers.serial_emulators import EmulatedChamberBoard, EmulatedTclab, ManualClock
from drivers.serial_port import ScriptedPort
from drivers.serial_tclab import TclabDriver, parse_number

VER = b"TCLab Firmware 1.4.3 Arduino Uno\r\n"


def _handshake(port: ScriptedPort) -> ScriptedPort:
    return (
        port.expect(b"VER\r\n", VER)
        .expect(b"Q1 0\r\n", b"0.00\r\n")
        .expect(b"Q2 0\r\n", b"0.00\r\n")
    )


# The driver on a scripted port; and opened, after the handshake above.
_driver = functools.partial(scripted, TclabDriver)
_opened = functools.partial(opened, TclabDriver, _handshake)


# ------------------------------------------------------------------------------ scripted


def test_open_is_ver_then_both_heaters_off_at_115200() -> None:
    port = ScriptedPort(name="/dev/ttyACM0")
    d = _opened(port)
    port.assert_done()
    assert bytes(port.written) == b"VER\r\nQ1 0\r\nQ2 0\r\n"
    assert port.opens[0]["baudrate"] == 115200
    assert d.firmware == "TCLab Firmware 1.4.3 Arduino Uno"


def test_read_asks_t1_then_t2_and_returns_degrees_at_now() -> None:
    port = ScriptedPort()
    d = _opened(port)
    port.expect(b"T1\r\n", b"25.10\r\n").expect(b"T2\r\n", b"-3.22\r\n")
    r = d.read(12.5)
    port.assert_done()
    assert r.ok and r.t == 12.5
    np.testing.assert_array_equal(r.y, [25.10, -3.22])


def test_write_sends_percent_and_returns_the_kits_echo_as_duty() -> None:
    port = ScriptedPort()
    d = _opened(port)
    # Firmware 2.x echoes three decimals; the echo, not the request, is what was applied.
    port.expect(b"Q1 50.00\r\n", b"50.00\r\n").expect(b"Q2 12.35\r\n", b"12.350\r\n")
    applied = d.write(np.array([0.5, 0.123456]), 0.0)
    port.assert_done()
    np.testing.assert_allclose(applied, [0.5, 0.1235])


def test_write_clamps_to_the_kits_range_and_nan_is_off() -> None:
    port = ScriptedPort()
    d = _opened(port)
    port.expect(b"Q1 100.00\r\n", b"100.00\r\n").expect(b"Q2 0.00\r\n", b"0.00\r\n")
    np.testing.assert_array_equal(d.write(np.array([1.7, -0.4]), 0.0), [1.0, 0.0])
    # A NaN reaching the firmware would be full power (its min() macro); it is sent as 0.
    port.expect(b"Q1 0.00\r\n", b"0.00\r\n").expect(b"Q2 30.00\r\n", b"30.00\r\n")
    np.testing.assert_array_equal(d.write(np.array([np.nan, 0.3]), 1.0), [0.0, 0.3])
    port.assert_done()
    with pytest.raises(ValueError, match="2 heater duties"):
        d.write(np.array([0.1]), 2.0)


def test_a_garbled_write_reads_the_heaters_back() -> None:
    # "Q2 30.00" reached the firmware as "Q@ 30.00": unknown, so both heaters went off and
    # the command came back; the retry set Q2, but Q1 is off now (TCLab-sketch.ino,
    # dispatchCommand's last branch). R1/R2 report the truth.
    port = ScriptedPort()
    d = _opened(port)
    port.expect(b"Q1 50.00\r\n", b"50.00\r\n")
    port.expect(b"Q2 30.00\r\n", b"Q@\r\n").expect(b"Q2 30.00\r\n", b"30.00\r\n")
    port.expect(b"R1\r\n", b"0.00\r\n").expect(b"R2\r\n", b"30.00\r\n")
    np.testing.assert_array_equal(d.write(np.array([0.5, 0.3]), 0.0), [0.0, 0.3])
    port.assert_done()
    # A garbled read-back means the heaters are off again: report 0.
    port.expect(b"Q1 50.00\r\n", b"50.00\r\n")
    port.expect(b"Q2 30.00\r\n", b"Q@\r\n").expect(b"Q2 30.00\r\n", b"30.00\r\n")
    port.expect(b"R1\r\n", b"50.00\r\n").expect(b"R2\r\n", b"R\x922\r\n")
    port.expect(b"R2\r\n", b"0.00\r\n")
    np.testing.assert_array_equal(d.write(np.array([0.5, 0.3]), 1.0), [0.0, 0.0])
    port.assert_done()


def test_safe_is_x_accepts_stop_or_the_old_echo_and_is_idempotent() -> None:
    port = ScriptedPort()
    d = _opened(port)
    port.expect(b"X\r\n", b"Stop\r\n").expect(b"X\r\n", b"X\r\n")
    d.safe()
    d.safe()
    port.assert_done()
    assert d.safe_failures == 0
    np.testing.assert_array_equal(d.applied, [0.0, 0.0])


def test_close_leaves_heaters_off_then_closed_calls_raise() -> None:
    from drivers.base import DriverClosedError

    port = ScriptedPort()
    d = _opened(port)
    port.expect(b"X\r\n", b"Stop\r\n")
    d.close()
    d.close()  # idempotent, sends nothing more
    d.safe()  # any state; closed normally, there is nothing to send
    port.assert_done()
    assert d.safe_failures == 0
    with pytest.raises(DriverClosedError):
        d.read(0.0)
    with pytest.raises(DriverClosedError):
        d.write(np.zeros(2), 0.0)


def test_handshake_wrong_reply_fails_at_once_naming_the_port() -> None:
    port = ScriptedPort(name="/dev/ttyUSB9").expect(b"VER\r\n", b"$ID,CHB-1,1.0,1,5*3A\r\n")
    d = _driver(port, handshake_timeout_s=5.0)
    with pytest.raises(HandshakeError, match="/dev/ttyUSB9: not a TCLab") as info:
        d.open()
    assert info.value.device == "/dev/ttyUSB9"
    assert port.now < 0.2  # no waiting out the 5 s budget
    assert not port.is_open


def test_handshake_silence_fails_after_the_budget() -> None:
    port = ScriptedPort(name="/dev/ttyACM3")
    for _ in range(3):
        port.expect(b"VER\r\n")
    d = _driver(port, handshake_timeout_s=0.3)
    with pytest.raises(HandshakeError, match=r"/dev/ttyACM3: no reply to VER within 0\.3 s"):
        d.open()
    port.assert_done()
    assert 0.3 <= port.now < 0.4


def test_handshake_retries_an_echoed_fragment_of_ver_from_a_booting_kit() -> None:
    port = ScriptedPort().expect(b"VER\r\n", b"ER\r\n")
    d = _driver(_handshake(port))
    d.open()
    port.assert_done()
    assert d.firmware is not None


def test_open_on_a_missing_port_is_a_handshake_error_naming_it() -> None:
    port = ScriptedPort(name="/dev/ttyACM5")
    port.unplug()
    with pytest.raises(HandshakeError, match="/dev/ttyACM5: cannot open"):
        _driver(port).open()


def test_garbage_and_partial_replies_are_counted_and_retried() -> None:
    port = ScriptedPort()
    d = _opened(port)
    port.expect(b"T1\r\n", b"\x8f\x00#%\r\n").expect(b"T1\r\n", b"24.50\r\n")
    port.expect(b"T2\r\n", b"2").expect(b"T2\r\n", b"23.90\r\n")
    r = d.read(0.0)
    port.assert_done()
    assert r.ok
    np.testing.assert_array_equal(r.y, [24.5, 23.9])
    assert d.errors.counts == {"garbage": 1, "partial": 1}


def test_persistent_bad_replies_give_not_ok_then_a_fault_with_heaters_off() -> None:
    port = ScriptedPort()
    d = _opened(port, bad_reply_limit=2, fault_after=2)
    for _ in range(2):
        port.expect(b"T1\r\n", b"nan\r\n").expect(b"T1\r\n", b"999.00\r\n")
    port.expect(b"X\r\n", b"Stop\r\n")
    r = d.read(0.0)
    assert not r.ok and np.all(np.isnan(r.y))
    with pytest.raises(DriverFault, match="2 failed exchanges in a row"):
        d.read(1.0)
    port.assert_done()  # X went out before the fault was raised
    assert d.errors.counts["garbage"] == 4
    with pytest.raises(DriverFault):
        d.read(2.0)  # the fault persists


def test_unplug_then_reconnect_after_backoff_in_loop_time() -> None:
    port = ScriptedPort()
    d = _opened(port, reconnect=ReconnectPolicy(backoff_s=2.0, max_attempts=3))
    port.expect_error(b"T1\r\n")
    r = d.read(10.0)
    assert not r.ok and d.link.state is LinkState.DOWN
    # Before the backoff: no I/O at all, and the heaters of an unplugged kit are off.
    assert not d.read(11.0).ok
    np.testing.assert_array_equal(d.write(np.array([0.5, 0.5]), 11.5), [0.0, 0.0])
    port.replug()
    _handshake(port).expect(b"T1\r\n", b"30.00\r\n").expect(b"T2\r\n", b"29.00\r\n")
    r = d.read(12.0)
    port.assert_done()
    assert r.ok and d.link.reconnects == 1
    assert d.errors.counts["link"] == 1


def test_unplug_for_good_is_a_fault_after_bounded_attempts() -> None:
    port = ScriptedPort(name="/dev/ttyACM1")
    d = _opened(port, reconnect=ReconnectPolicy(backoff_s=1.0, backoff_max_s=4.0, max_attempts=3))
    port.expect_error(b"T1\r\n")
    assert not d.read(0.0).ok
    # attempts at 1 (then wait 2), 3 (then wait 4), 7: the third fails for good
    assert not d.read(1.0).ok
    assert not d.read(2.9).ok
    assert not d.read(3.0).ok
    with pytest.raises(DriverFault, match=r"/dev/ttyACM1: link lost .*3 reconnect attempts"):
        d.read(7.0)
    with pytest.raises(DriverFault):
        d.write(np.zeros(2), 8.0)
    d.safe()  # never raises, records
    d.close()
    assert d.safe_failures >= 1


def test_parse_number_accepts_only_arduino_decimals() -> None:
    assert parse_number(b"25.10") == 25.1
    assert parse_number(b" -0.32 ") == -0.32
    assert parse_number(b"50") == 50.0
    for bad in (b"", b"nan", b"inf", b"1e3", b"25.1x", b"Stop", b"\xff"):
        assert parse_number(bad) is None


# ------------------------------------------------------------------------------ over a pty


@pytest.fixture
def kit(clock: ManualClock) -> Iterator[EmulatedTclab]:
    with EmulatedTclab(clock=clock) as dev:
        yield dev


def _pty_driver(dev: EmulatedTclab, **kw: Any) -> TclabDriver:
    return over_pty(TclabDriver, dev.port, **kw)


def test_read_heaters_asks_the_kit() -> None:
    port = ScriptedPort()
    d = _opened(port)
    port.expect(b"R1\r\n", b"42.50\r\n").expect(b"R2\r\n", b"0.00\r\n")
    np.testing.assert_array_equal(d.read_heaters(0.0), [0.425, 0.0])
    port.assert_done()


def test_driver_heats_the_emulated_kit_over_a_pty(kit: EmulatedTclab, clock: ManualClock) -> None:
    d = _pty_driver(kit)
    d.open()
    try:
        r0 = d.read(0.0)
        assert r0.ok and 20.0 < r0.y[0] < 22.0
        np.testing.assert_array_equal(d.write(np.array([1.0, 0.0]), 0.0), [1.0, 0.0])
        assert kit.heater_pct == (100.0, 0.0)
        clock.t = 600.0
        r = d.read(600.0)
        assert r.ok
        # Heater 1 (200 pwm limit) at full power warms T1 by tens of degrees in 10 min,
        # T2 only through the coupling; both read at the ADC's 0.3223 °C resolution.
        assert r.y[0] > r0.y[0] + 20.0
        assert r0.y[1] < r.y[1] < r.y[0]
        np.testing.assert_allclose(r.y, kit.true_temperatures(), atol=0.3223 / 2 + 0.006)
        np.testing.assert_array_equal(d.read_heaters(600.0), [1.0, 0.0])
        d.safe()
        np.testing.assert_array_equal(d.read_heaters(601.0), [0.0, 0.0])
    finally:
        d.close()
    assert kit.heater_pct == (0.0, 0.0)
    assert kit.received[-1] == b"X"


def test_unplug_and_replug_over_a_pty(kit: EmulatedTclab) -> None:
    d = _pty_driver(kit, reconnect=ReconnectPolicy(backoff_s=1.0, max_attempts=3))
    d.open()
    try:
        d.write(np.array([0.4, 0.4]), 0.0)
        kit.unplug()
        assert not d.read(1.0).ok
        assert kit.heater_pct == (0.0, 0.0)
        assert not d.read(1.5).ok  # not yet due
        kit.replug()
        r = d.read(2.0)
        assert r.ok and d.link.reconnects == 1
        np.testing.assert_array_equal(d.applied, [0.0, 0.0])  # restarted kit: heaters off
    finally:
        d.close()


def test_unplugged_for_good_over_a_pty_faults(kit: EmulatedTclab) -> None:
    d = _pty_driver(kit, reconnect=ReconnectPolicy(backoff_s=1.0, max_attempts=2))
    d.open()
    kit.unplug()
    assert not d.read(0.0).ok
    assert not d.read(1.0).ok
    with pytest.raises(DriverFault, match=kit.port):
        d.read(3.0)
    d.close()


@pytest.mark.realtime
def test_a_hung_kit_gives_bounded_not_ok_readings(kit: EmulatedTclab) -> None:
    d = _pty_driver(kit, reply_timeout_s=0.02, bad_reply_limit=2, fault_after=2)
    d.open()
    kit.set_answering(False)
    start = time.monotonic()
    assert not d.read(0.0).ok
    with pytest.raises(DriverFault):
        d.read(1.0)
    # Two failed exchanges of two 20 ms attempts each, plus the X that got no answer.
    assert time.monotonic() - start < 0.5
    assert d.errors.counts["timeout"] == 4
    d.close()


@pytest.mark.realtime
def test_partial_and_garbage_replies_over_a_pty(kit: EmulatedTclab) -> None:
    d = _pty_driver(kit, reply_timeout_s=0.1, bad_reply_limit=3)
    d.open()
    kit.inject("partial")
    kit.inject("garbage")
    r = d.read(0.0)
    assert r.ok
    assert d.errors.counts == {"partial": 1, "garbage": 1}
    d.close()


def test_a_chamber_board_is_not_taken_for_a_tclab(clock: ManualClock) -> None:
    # The board ignores lines without "$": the TCLab handshake hears nothing back.
    with EmulatedChamberBoard(clock=clock) as board:
        d = TclabDriver(board.port, reply_timeout_s=0.02, handshake_timeout_s=0.04)
        with pytest.raises(HandshakeError, match=f"{board.port}: no reply to VER"):
            d.open()


# ------------------------------------------------------------------------------ tclab (PyPI)


@pytest.mark.realtime
def test_the_tclab_package_drives_the_emulated_kit(
    kit: EmulatedTclab, monkeypatch: pytest.MonkeyPatch
) -> None:
    import tclab
    import tclab.tclab as tclab_mod

    # Two things a pty cannot offer: a USB VID:PID for tclab's port discovery, and the
    # Arduino's restart on open that tclab sleeps 2 s for. The protocol itself is unpatched
    # (tclab still waits out its own 2 s readline after connecting).
    monkeypatch.setattr(tclab_mod, "find_arduino", lambda port="": (port, "Emulated TCLab"))
    monkeypatch.setattr(tclab_mod, "time", types.SimpleNamespace(sleep=lambda s: None))
    monkeypatch.setattr(tclab_mod, "_connected", False)
    lab = tclab.TCLab(port=kit.slave_name)
    try:
        assert lab.version == "TCLab Firmware 1.4.3 Arduino Uno"
        t1 = lab.T1
        assert isinstance(t1, float) and 15.0 < t1 < 30.0
        assert lab.Q1(50) == 50.0
        assert lab.Q1() == 50.0  # R1 reads it back
        assert kit.heater_pct[0] == 50.0
        assert lab.Q2(150) == 100.0  # the firmware's clip
        assert 15.0 < lab.T2 < 30.0
    finally:
        lab.close()
    assert kit.heater_pct == (0.0, 0.0)
    assert kit.received[-3:] == [b"Q1 0", b"Q2 0", b"X"]
