"""The line transport, byte by byte: ScriptedPort for the logic, a raw pty for the real tty."""

from __future__ import annotations

import os
import pty
import time
import tty
from collections.abc import Iterator

import pytest

from drivers.serial_port import (
    LineOverflow,
    LineTimeout,
    LinkLost,
    ScriptedPort,
    ScriptMismatch,
    SerialLineTransport,
    scripted_transport,
)


def _open(port: ScriptedPort, **kw: object) -> SerialLineTransport:
    t = scripted_transport(port, 115200, **kw)  # type: ignore[arg-type]
    t.open()
    return t


def test_open_names_port_baud_8n1_and_bounded_timeouts() -> None:
    port = ScriptedPort(name="/dev/ttyACM7")
    t = SerialLineTransport(
        "/dev/ttyACM7",
        9600,
        timeout_s=0.3,
        write_timeout_s=0.4,
        poll_s=0.02,
        serial_factory=port.factory,
        clock=port.clock,
    )
    t.open()
    (kw,) = port.opens
    assert kw["port"] == "/dev/ttyACM7"
    assert kw["baudrate"] == 9600
    assert (kw["bytesize"], kw["parity"], kw["stopbits"]) == (8, "N", 1)
    # The port's own read timeout is the poll step; the line deadline is the transport's.
    assert kw["timeout"] == 0.02
    assert kw["write_timeout"] == 0.4
    assert t.is_open and t.port == "/dev/ttyACM7"


def test_send_line_writes_text_and_terminator_in_one_write() -> None:
    port = ScriptedPort().expect(b"Q1 50.00\r\n")
    t = _open(port)
    t.send_line("Q1 50.00")
    port.assert_done()
    assert bytes(port.written) == b"Q1 50.00\r\n"


def test_send_line_rejects_a_write_the_script_does_not_expect() -> None:
    port = ScriptedPort().expect(b"T1\r\n")
    t = _open(port)
    with pytest.raises(ScriptMismatch):
        t.send_line("T2")


def test_read_line_splits_crlf_and_lf_lines_in_order() -> None:
    port = ScriptedPort().expect(b"SCAN\r\n", b"21.00\r\n22.50\n\r\n0.00\r\n")
    t = _open(port)
    t.send_line("SCAN")
    assert [t.read_line() for _ in range(4)] == [b"21.00", b"22.50", b"", b"0.00"]


def test_a_partial_line_times_out_is_reported_and_never_glued_to_the_next() -> None:
    port = ScriptedPort().expect(b"T1\r\n", b"25.1").expect(b"T1\r\n", b"26.00\r\n")
    t = _open(port, timeout_s=0.1)
    t.send_line("T1")
    start = port.now
    with pytest.raises(LineTimeout) as info:
        t.read_line()
    assert info.value.partial == b"25.1"
    # Bounded: the deadline, overrun by at most one poll step.
    assert 0.1 <= port.now - start <= 0.1 + t.poll_s + 1e-9
    t.send_line("T1")
    assert t.read_line() == b"26.00"


def test_silence_times_out_with_nothing_partial() -> None:
    port = ScriptedPort().expect(b"VER\r\n")
    t = _open(port)
    t.send_line("VER")
    with pytest.raises(LineTimeout) as info:
        t.read_line(0.05)
    assert info.value.partial == b""


def test_endless_noise_without_terminator_overflows() -> None:
    port = ScriptedPort().expect(b"T1\r\n", b"\xff" * 300)
    t = _open(port, max_line=64)
    t.send_line("T1")
    with pytest.raises(LineOverflow):
        t.read_line()


def test_flush_input_discards_stale_bytes() -> None:
    port = ScriptedPort().expect(b"T1\r\n", b"stale\r\n").expect(b"T2\r\n", b"fresh\r\n")
    t = _open(port)
    t.send_line("T1")
    t.flush_input()
    t.send_line("T2")
    assert t.read_line() == b"fresh"


def test_unplug_is_link_lost_on_every_call_and_reopen_needs_the_device() -> None:
    port = ScriptedPort(name="/dev/ttyUSB3").expect_error(b"T1\r\n")
    t = _open(port)
    with pytest.raises(LinkLost, match="/dev/ttyUSB3"):
        t.send_line("T1")
    assert not t.is_open
    with pytest.raises(LinkLost):
        t.read_line()
    with pytest.raises(LinkLost, match="cannot open /dev/ttyUSB3"):
        t.open()
    port.replug()
    t.open()
    assert t.is_open


def test_close_never_raises_and_is_idempotent() -> None:
    port = ScriptedPort()
    t = _open(port)
    port.unplug()
    t.close()
    t.close()
    assert not t.is_open


# ------------------------------------------------------------------------------ a real tty


@pytest.fixture
def raw_pty() -> Iterator[tuple[int, str]]:
    master, slave = pty.openpty()
    tty.setraw(slave)
    try:
        yield master, os.ttyname(slave)
    finally:
        os.close(master)
        os.close(slave)


@pytest.mark.realtime
def test_line_endings_survive_a_raw_pty_both_ways(raw_pty: tuple[int, str]) -> None:
    master, path = raw_pty
    t = SerialLineTransport(path, 115200, timeout_s=0.5)
    t.open()
    try:
        t.send_line("VER")
        got = b""
        deadline = time.monotonic() + 1.0
        while not got.endswith(b"\n") and time.monotonic() < deadline:
            got += os.read(master, 64)
        assert got == b"VER\r\n"
        os.write(master, b"a\r\nb\n")
        assert (t.read_line(), t.read_line()) == (b"a", b"b")
        start = time.monotonic()
        with pytest.raises(LineTimeout):
            t.read_line(0.05)
        assert time.monotonic() - start < 0.5
    finally:
        t.close()


@pytest.mark.realtime
def test_a_vanished_pty_is_link_lost() -> None:
    master, slave = pty.openpty()
    tty.setraw(slave)
    t = SerialLineTransport(os.ttyname(slave), 115200, timeout_s=0.2)
    t.open()
    try:
        os.close(master)  # the far end goes away, as an unplugged adapter does
        with pytest.raises(LinkLost):
            t.read_line()
        assert not t.is_open
    finally:
        t.close()
        os.close(slave)
