"""The chamber board's framed protocol: the codec, the driver byte by byte against a
ScriptedPort, and the driver over a pty to the emulated board with faults injected."""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import serial
from support.serial_rigs import opened, over_pty, scripted

from drivers.faults import DriverFault, HandshakeError
from drivers.reconnect import LinkState, ReconnectPolicy
from drivers.serial_emulators import EmulatedChamberBoard, EmulatedTclab, ManualClock
from drivers.serial_framed import (
    MAX_FRAME,
    FramedBoardDriver,
    FrameError,
    checksum,
    decode_rd,
    format_frame,
    frame_bytes,
    parse_frame,
)
from drivers.serial_port import ScriptedPort

ID_REPLY = frame_bytes("ID", "CHB-1", "2.1.0", "1", "5")
OFF_REPLY = frame_bytes("OFF", "0.0000", "0.0000")


def rd(seq: int, t: str = "23.50", rh: str = "41.25") -> bytes:
    return frame_bytes("RD", str(seq), t, rh)


def bad_checksum(frame: bytes) -> bytes:
    """The same frame with its checksum off by one bit."""
    star = frame.rindex(b"*")
    return frame[: star + 1] + b"%02X\r\n" % (int(frame[star + 1 : star + 3], 16) ^ 0x20)


# ------------------------------------------------------------------------------ codec


def test_checksum_matches_published_nmea_sentences() -> None:
    # NMEA 0183 example sentences (SiRF receiver log quoted in en.wikipedia.org/wiki/NMEA_0183),
    # the same XOR-of-the-body rule.
    gga = b"GPGGA,092750.000,5321.6802,N,00630.3372,W,1,8,1.03,61.7,M,55.2,M,,"
    rmc = b"GPRMC,092750.000,A,5321.6802,N,00630.3372,W,0.02,31.66,280511,,,A"
    assert checksum(gga) == 0x76
    assert checksum(rmc) == 0x43


def test_frames_on_the_wire() -> None:
    # By hand: 'R' 0x52 ^ 'D' 0x44 = 0x16 (the module docstring's worked example),
    # 'I' 0x49 ^ 'D' 0x44 = 0x0D, 'O' 0x4F ^ 'F' 0x46 ^ 'F' 0x46 = 0x4F; the SD frames'
    # checksums from functools.reduce(operator.xor, body).
    assert frame_bytes("RD") == b"$RD*16\r\n"
    assert format_frame("ID") == "$ID*0D"
    assert format_frame("OFF") == "$OFF*4F"
    assert format_frame("SD", "0.5000", "0.2500") == "$SD,0.5000,0.2500*15"
    with pytest.raises(ValueError):
        format_frame("SD", "1,2")
    with pytest.raises(ValueError):
        format_frame("sd")


def test_parse_round_trip_and_lower_case_checksum() -> None:
    f = parse_frame(format_frame("RD", "7", "23.50", "41.25").encode())
    assert (f.cmd, f.fields, f.noise) == ("RD", ("7", "23.50", "41.25"), b"")
    assert parse_frame(b"$SD,0.5000,0.2500*15").fields == ("0.5000", "0.2500")
    lower = format_frame("RD", "10", "1.00", "2.00").encode()
    assert parse_frame(lower[:-2] + lower[-2:].lower()).cmd == "RD"


@pytest.mark.parametrize(
    ("line", "kind"),
    [
        (b"$RD,7,23.50,41.25*00", "checksum"),
        (b"hello world", "garbage"),
        (b"", "garbage"),
        (b"$RD,7,23.50,41.25", "garbage"),  # no checksum: a cut frame
        (b"$RD,7,23.50,41.25*1", "garbage"),
        (b"$RD,7,23.50,41.25*GG", "garbage"),
        (b"$RD,7,23.50,41.25*16junk", "garbage"),
        (b"$R\xffD*16", "garbage"),
        (b"$" + b"A" * MAX_FRAME + b"*00", "garbage"),
        (b"$rd*16", "garbage"),  # valid checksum, lower-case command
    ],
)
def test_invalid_lines_are_rejected_by_kind(line: bytes, kind: str) -> None:
    with pytest.raises(FrameError) as info:
        parse_frame(line)
    assert info.value.kind == kind


def test_noise_before_a_frame_is_split_off_and_the_frame_judged_alone() -> None:
    f = parse_frame(b"\x13#$RD,1,2" + rd(9).rstrip(b"\r\n"))
    assert (f.cmd, f.fields[0], f.noise) == ("RD", "9", b"\x13#$RD,1,2")


@pytest.mark.parametrize(
    "fields",
    [
        ("1", "23.50"),
        ("65536", "23.50", "41.25"),
        ("-1", "23.50", "41.25"),
        ("1", "nan", "41.25"),
        ("1", "2e1", "41.25"),
        ("1", "151.00", "41.25"),
        ("1", "23.50", "100.01"),
        ("1", "23.50", ""),
    ],
)
def test_rd_fields_are_validated(fields: tuple[str, ...]) -> None:
    with pytest.raises(FrameError) as info:
        decode_rd(parse_frame(format_frame("RD", *fields).encode()))
    assert info.value.kind == "bad_field"


# ------------------------------------------------------------------------------ scripted


def _handshake(port: ScriptedPort) -> ScriptedPort:
    return port.expect(b"$ID*0D\r\n", ID_REPLY).expect(b"$OFF*4F\r\n", OFF_REPLY)


# The driver on a scripted port; and opened, after the handshake above.
_driver = functools.partial(scripted, FramedBoardDriver)
_opened = functools.partial(opened, FramedBoardDriver, _handshake)


def test_open_identifies_the_board_then_turns_it_off() -> None:
    port = ScriptedPort(name="/dev/ttyUSB0")
    d = _opened(port)
    port.assert_done()
    assert port.opens[0]["baudrate"] == 115200
    assert d.board is not None
    assert (d.board.model, d.board.firmware, d.board.protocol) == ("CHB-1", "2.1.0", "1")
    assert d.board.watchdog_s == 5.0


def test_read_and_write_byte_by_byte() -> None:
    port = ScriptedPort()
    d = _opened(port)
    port.expect(b"$RD*16\r\n", rd(1))
    r = d.read(3.0)
    assert r.ok and r.t == 3.0
    np.testing.assert_array_equal(r.y, [23.5, 41.25])
    port.expect(b"$SD,1.0000,0.0000*16\r\n", frame_bytes("SD", "1.0000", "0.0000"))
    np.testing.assert_array_equal(d.write(np.array([1.3, np.nan]), 3.0), [1.0, 0.0])
    port.expect(b"$SD,0.1235,0.0000*12\r\n", frame_bytes("SD", "0.1235", "0.0000"))
    np.testing.assert_array_equal(d.write(np.array([0.123456, -2.0]), 4.0), [0.1235, 0.0])
    port.assert_done()


@pytest.mark.parametrize(
    ("bad", "kind"),
    [
        (bad_checksum(rd(5)), "checksum"),
        (b"\x8f\x00#%&!\r\n", "garbage"),
        (rd(5)[:10], "partial"),
        (OFF_REPLY, "wrong_type"),
        (frame_bytes("RD", "5", "23.50"), "bad_field"),
        (frame_bytes("ER", "4", "sensor failure"), "device_error"),
        (b"", "timeout"),
    ],
)
def test_each_bad_frame_is_rejected_counted_and_never_data(bad: bytes, kind: str) -> None:
    port = ScriptedPort()
    d = _opened(port)
    port.expect(b"$RD*16\r\n", bad).expect(b"$RD*16\r\n", rd(6, "30.00", "50.00"))
    r = d.read(0.0)
    port.assert_done()
    assert r.ok
    np.testing.assert_array_equal(r.y, [30.0, 50.0])
    assert d.errors.counts == {kind: 1}


def test_a_repeated_sample_counter_is_stale_data() -> None:
    port = ScriptedPort()
    d = _opened(port)
    port.expect(b"$RD*16\r\n", rd(41))
    assert d.read(0.0).ok
    port.expect(b"$RD*16\r\n", rd(41, "99.00")).expect(b"$RD*16\r\n", rd(42, "24.00"))
    r = d.read(1.0)
    port.assert_done()
    assert r.ok and r.y[0] == 24.0
    assert d.errors.counts == {"stale": 1}


def test_noise_before_a_good_frame_is_counted_but_the_frame_is_used() -> None:
    port = ScriptedPort()
    d = _opened(port)
    port.expect(b"$RD*16\r\n", b"\x00\x13" + rd(3))
    assert d.read(0.0).ok
    assert d.errors.counts == {"garbage": 1}


def test_n_bad_frames_give_not_ok_and_persisting_a_fault_with_outputs_off() -> None:
    port = ScriptedPort()
    d = _opened(port, bad_frame_limit=3, fault_after=2)
    for _ in range(2):
        for _ in range(3):
            port.expect(b"$RD*16\r\n", bad_checksum(rd(7)))
    port.expect(b"$OFF*4F\r\n", OFF_REPLY)
    r = d.read(0.0)
    assert not r.ok and np.all(np.isnan(r.y))
    with pytest.raises(DriverFault, match=r"2 failed exchanges in a row; last: checksum"):
        d.read(1.0)
    port.assert_done()
    assert d.errors.counts == {"checksum": 6}
    assert d.link.state is LinkState.FAILED


def test_a_good_frame_resets_the_run_of_failures() -> None:
    port = ScriptedPort()
    d = _opened(port, bad_frame_limit=1, fault_after=2)
    port.expect(b"$RD*16\r\n", b"junk\r\n").expect(b"$RD*16\r\n", rd(1))
    port.expect(b"$RD*16\r\n", b"junk\r\n")
    assert not d.read(0.0).ok
    assert d.read(1.0).ok
    assert not d.read(2.0).ok  # one failure again, not two
    port.assert_done()


def test_write_keeps_the_last_confirmed_duties_when_the_echo_is_bad() -> None:
    port = ScriptedPort()
    d = _opened(port, bad_frame_limit=1)
    port.expect(b"$SD,0.5000,0.5000*17\r\n", frame_bytes("SD", "0.5000", "0.5000"))
    d.write(np.array([0.5, 0.5]), 0.0)
    port.expect(b"$SD,0.9000,0.9000*17\r\n", frame_bytes("ER", "3", "bad argument"))
    np.testing.assert_array_equal(d.write(np.array([0.9, 0.9]), 1.0), [0.5, 0.5])
    assert d.errors.counts == {"device_error": 1}


def test_safe_sends_off_is_idempotent_and_close_leaves_outputs_off() -> None:
    from drivers.base import DriverClosedError

    port = ScriptedPort()
    d = _opened(port)
    port.expect(b"$OFF*4F\r\n", OFF_REPLY).expect(b"$OFF*4F\r\n", OFF_REPLY)
    d.safe()
    d.safe()
    port.expect(b"$OFF*4F\r\n", OFF_REPLY)
    d.close()
    d.close()
    port.assert_done()
    assert d.safe_failures == 0
    with pytest.raises(DriverClosedError):
        d.read(0.0)


@pytest.mark.parametrize(
    ("reply", "match"),
    [
        (b"TCLab Firmware 1.4.3 Arduino Uno\r\n", "not a chamber board"),
        (b"$ID*0D\r\n", "not a chamber board"),  # a device echoing what it cannot parse
        (frame_bytes("ID", "CHB-2", "3.0.0", "2", "5"), "speaks protocol 2"),
        (frame_bytes("ER", "2", "unknown command"), "ID answered"),
    ],
)
def test_handshake_wrong_reply_fails_at_once_naming_the_port(reply: bytes, match: str) -> None:
    port = ScriptedPort(name="/dev/ttyUSB4").expect(b"$ID*0D\r\n", reply)
    d = _driver(port, handshake_timeout_s=5.0)
    with pytest.raises(HandshakeError, match=f"/dev/ttyUSB4: .*{match}"):
        d.open()
    assert port.now < 0.2
    assert not port.is_open


def test_handshake_retries_line_noise_and_times_out_on_silence() -> None:
    port = ScriptedPort(name="/dev/ttyUSB5")
    port.expect(b"$ID*0D\r\n", bad_checksum(ID_REPLY))
    port.expect(b"$ID*0D\r\n", frame_bytes("ER", "1", "checksum"))
    port.expect(b"$ID*0D\r\n")
    d = _driver(port, handshake_timeout_s=0.3)
    with pytest.raises(HandshakeError, match=r"/dev/ttyUSB5: no valid ID reply within 0\.3 s"):
        d.open()
    port.assert_done()


def test_unplug_then_reconnect_with_backoff_resets_the_sample_counter() -> None:
    port = ScriptedPort()
    d = _opened(port, reconnect=ReconnectPolicy(backoff_s=0.5, max_attempts=4))
    port.expect(b"$RD*16\r\n", rd(100))
    assert d.read(0.0).ok
    port.expect_error(b"$RD*16\r\n")
    assert not d.read(1.0).ok
    np.testing.assert_array_equal(d.write(np.array([0.7, 0.7]), 1.2), [0.0, 0.0])
    assert not d.read(1.5).ok  # attempt at 1.5: still unplugged, next at 2.5
    port.replug()
    assert not d.read(2.4).ok
    _handshake(port).expect(b"$RD*16\r\n", rd(100))  # a restarted board may repeat a seq
    assert d.read(2.5).ok
    port.assert_done()
    assert d.link.reconnects == 1


# ------------------------------------------------------------------------------ over a pty


@pytest.fixture
def board(clock: ManualClock) -> Iterator[EmulatedChamberBoard]:
    with EmulatedChamberBoard(clock=clock) as dev:
        yield dev


def _pty_driver(dev: EmulatedChamberBoard, **kw: Any) -> FramedBoardDriver:
    return over_pty(FramedBoardDriver, dev.port, **kw)


def test_driver_runs_the_emulated_board_over_a_pty(
    board: EmulatedChamberBoard, clock: ManualClock
) -> None:
    d = _pty_driver(board)
    d.open()
    try:
        r0 = d.read(0.0)
        np.testing.assert_array_equal(r0.y, [22.0, 45.0])
        for k in range(1, 601):
            # One tick a second, like the loop: the watchdog (5 s) never trips.
            if k == 1:
                assert list(d.write(np.array([1.0, 0.5]), 0.0)) == [1.0, 0.5]
            clock.t = float(k)
            r = d.read(clock.t)
            assert r.ok
            if k == 10:
                # heater -> T has 10 s of dead time: the temperature has not risen yet
                # (the humidifier's 5 s have passed: RH is rising, T dips a little).
                assert r.y[0] <= 22.0 and r.y[1] > 45.0
        np.testing.assert_allclose(r.y, np.round(board.true_outputs(), 2), atol=1e-9)
        assert r.y[0] > 35.0
        assert board.watchdog_trips == 0
    finally:
        d.close()
    assert board.duties == (0.0, 0.0)


@pytest.mark.parametrize("kind", ["bad_checksum", "garbage", "noise", "wrong_type"])
def test_injected_bad_frames_are_rejected_over_a_pty(
    board: EmulatedChamberBoard, kind: str
) -> None:
    d = _pty_driver(board)
    d.open()
    board.inject(kind)
    r = d.read(0.0)
    expected = {"bad_checksum": "checksum", "noise": "garbage"}.get(kind, kind)
    assert r.ok
    assert d.errors.counts == {expected: 1}
    assert board.seq == (1 if kind == "noise" else 2)
    d.close()


@pytest.mark.realtime
def test_a_partial_frame_over_a_pty_times_out_and_is_counted(
    board: EmulatedChamberBoard,
) -> None:
    d = _pty_driver(board, reply_timeout_s=0.1)
    d.open()
    board.inject("partial")
    start = time.monotonic()
    assert d.read(0.0).ok
    assert time.monotonic() - start < 0.5
    assert d.errors.counts == {"partial": 1}
    d.close()


def test_a_stuck_board_is_stale_then_a_fault_with_outputs_off(
    board: EmulatedChamberBoard,
) -> None:
    d = _pty_driver(board, bad_frame_limit=2, fault_after=2)
    d.open()
    d.write(np.array([0.8, 0.8]), 0.0)
    assert d.read(0.0).ok
    board.set_stuck(True)
    assert not d.read(1.0).ok
    with pytest.raises(DriverFault, match="stale"):
        d.read(2.0)
    assert d.errors.counts == {"stale": 4}
    assert board.duties == (0.0, 0.0)
    d.close()


def test_a_sensor_failure_is_a_device_error(board: EmulatedChamberBoard) -> None:
    d = _pty_driver(board, bad_frame_limit=2)
    d.open()
    board.sensor_failed = True
    assert not d.read(0.0).ok
    assert d.errors.counts == {"device_error": 2}
    board.sensor_failed = False
    assert d.read(1.0).ok
    d.close()


def test_the_board_watchdog_turns_outputs_off_when_the_host_goes_quiet(
    board: EmulatedChamberBoard, clock: ManualClock
) -> None:
    d = _pty_driver(board)
    d.open()
    d.write(np.array([1.0, 1.0]), 0.0)
    clock.t = 4.9
    assert d.read(4.9).ok and board.duties == (1.0, 1.0)
    clock.t = 10.0
    board.true_outputs()  # the board notices on its own, no command needed
    assert board.duties == (0.0, 0.0) and board.watchdog_trips == 1
    d.close()


def test_unplug_and_replug_over_a_pty(board: EmulatedChamberBoard) -> None:
    d = _pty_driver(board, reconnect=ReconnectPolicy(backoff_s=1.0, max_attempts=3))
    d.open()
    assert d.read(0.0).ok
    board.unplug()
    assert not d.read(1.0).ok
    assert not os.path.exists(board.port)  # the device node is gone
    board.replug()
    r = d.read(2.0)
    assert r.ok and d.link.reconnects == 1
    d.close()


def test_the_docstring_session_byte_for_byte_against_the_emulated_board() -> None:
    # drivers/serial_framed.py's example session, spoken by a plain serial.Serial client.
    session = [
        (b"$ID*0D", b"$ID,CHB-1,2.1.0,1,5*6F"),
        (b"$OFF*4F", b"$OFF,0.0000,0.0000*4F"),
        (b"$SD,1.3,0.2500*22", b"$SD,1.0000,0.2500*11"),
        (b"$XX*00", b"$ER,2,unknown command*0A"),
        (b"$RD*17", b"$ER,1,checksum*2B"),
    ]
    with EmulatedChamberBoard(clock=ManualClock(), board_model="CHB-1", firmware="2.1.0") as b:
        with serial.Serial(b.port, 115200, timeout=1.0) as ser:
            for request, reply in session:
                ser.write(request + b"\r\n")
                assert ser.readline() == reply + b"\r\n"
            ser.write(b"line noise\r\n$RD*16\r\n")  # noise gets no reply, RD does
            assert ser.readline() == b"$RD,1,22.00,45.00*0A\r\n"
            b.send_raw(b"\xff\x00unprompted\r\n")  # the raw-bytes fault hook
            assert ser.readline() == b"\xff\x00unprompted\r\n"


def test_a_tclab_is_not_taken_for_a_chamber_board(clock: ManualClock) -> None:
    # The TCLab firmware echoes an unknown command: "$ID*0D" comes straight back.
    with EmulatedTclab(clock=clock) as kit:
        d = FramedBoardDriver(kit.port, reply_timeout_s=0.5)
        with pytest.raises(HandshakeError, match=f"{kit.port}: not a chamber board"):
            d.open()
