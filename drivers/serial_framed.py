"""The chamber interface board's framed, checksummed line protocol, and its driver.

The protocol ("CHB protocol", version 1: ``$BODY*HH\\r\\n`` frames with an XOR checksum,
ID/RD/SD/OFF requests, ER replies) and the driver's guarantees are specified in
docs/protocols.md §1; this module is that text in code. Every reply is validated before
use and each rejection is counted by kind (``checksum``, ``garbage``, ``partial``,
``timeout``, ``wrong_type``, ``bad_field``, ``stale``, ``device_error``); none is ever
parsed as data. A call blocks for at most ``bad_frame_limit`` · ``reply_timeout_s``, plus
one reconnect attempt when one is due.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from drivers.base import Reading, Vec
from drivers.faults import HandshakeError
from drivers.reconnect import LinkState, ReconnectPolicy
from drivers.serial_device import BadReply, SerialDevice
from drivers.serial_port import (
    LineOverflow,
    LineTimeout,
    LineTransport,
    LinkLost,
)

BAUDRATE = 115200
PROTOCOL_VERSION = "1"
MAX_FRAME = 82  # bytes from "$" to "\n" inclusive
TEMP_RANGE_C = (-40.0, 150.0)
RH_RANGE_PCT = (0.0, 100.0)

ER_CHECKSUM = 1
ER_UNKNOWN = 2
ER_ARGUMENT = 3
ER_SENSOR = 4
ER_MALFORMED = 5

_CMD = re.compile(r"[A-Z]{2,3}")
_FIELD_CHARS = re.compile(r"[\x20-\x7e]*")
_HEX2 = re.compile(rb"[0-9A-Fa-f]{2}")
_DECIMAL = re.compile(r"[-+]?\d+(?:\.\d+)?")
_UINT = re.compile(r"\d{1,5}")


# ------------------------------------------------------------------------------ codec


class FrameError(BadReply):
    """A line that is not a valid frame; ``kind`` is the error counter it belongs to."""


@dataclass(frozen=True)
class Frame:
    cmd: str
    fields: tuple[str, ...] = ()
    noise: bytes = b""  # bytes before the "$" this frame was resynchronised on


def checksum(body: bytes) -> int:
    """XOR of the bytes between "$" and "*"."""
    c = 0
    for b in body:
        c ^= b
    return c


def format_frame(cmd: str, *fields: str) -> str:
    """``$CMD,f1,...*HH`` without the line terminator (the transport adds it)."""
    if not _CMD.fullmatch(cmd):
        raise ValueError(f"bad command {cmd!r}")
    for f in fields:
        if not _FIELD_CHARS.fullmatch(f) or any(c in f for c in "$*,"):
            raise ValueError(f"bad field {f!r}")
    body = ",".join((cmd, *fields))
    return f"${body}*{checksum(body.encode('ascii')):02X}"


def frame_bytes(cmd: str, *fields: str) -> bytes:
    """A whole frame as it goes on the wire, ``\\r\\n`` included."""
    return format_frame(cmd, *fields).encode("ascii") + b"\r\n"


def parse_frame(line: bytes) -> Frame:
    """Validate one received line (terminator already removed) and split it.

    Raises FrameError with kind ``garbage`` (no frame, bad syntax, non-ASCII, too long)
    or ``checksum``.
    """
    line = line.rstrip(b"\r")
    start = line.rfind(b"$")
    if start < 0:
        raise FrameError("garbage", f"no frame in {line!r}")
    noise, frame = line[:start], line[start:]
    if len(frame) + 2 > MAX_FRAME:
        raise FrameError("garbage", f"frame longer than {MAX_FRAME} bytes: {frame[:20]!r}...")
    star = frame.find(b"*")
    if star < 0 or not _HEX2.fullmatch(frame[star + 1 :]):
        raise FrameError("garbage", f"no *HH checksum at the end of {frame!r}")
    body = frame[1:star]
    if any(b < 0x20 or b > 0x7E for b in body):
        raise FrameError("garbage", f"non-printable bytes in {frame!r}")
    if checksum(body) != int(frame[star + 1 :], 16):
        raise FrameError(
            "checksum",
            f"checksum {frame[star + 1 :].decode()} != {checksum(body):02X} in {frame!r}",
        )
    parts = body.decode("ascii").split(",")
    if not _CMD.fullmatch(parts[0]):
        raise FrameError("garbage", f"bad command in {frame!r}")
    return Frame(parts[0], tuple(parts[1:]), bytes(noise))


def parse_decimal(text: str, lo: float, hi: float) -> float | None:
    """A plain decimal in [lo, hi], or None (no exponents, nan, inf or spaces)."""
    if not _DECIMAL.fullmatch(text):
        return None
    value = float(text)
    return value if math.isfinite(value) and lo <= value <= hi else None


def format_duty(x: float) -> str:
    return f"{x:.4f}"


# ------------------------------------------------------------------------------ replies


@dataclass(frozen=True)
class BoardId:
    model: str
    firmware: str
    protocol: str
    watchdog_s: float


@dataclass(frozen=True)
class SensorSample:
    seq: int
    temp_c: float
    rh_pct: float


def decode_id(f: Frame) -> BoardId:
    if len(f.fields) != 4:
        raise FrameError("bad_field", f"ID needs 4 fields, got {f.fields}")
    wd = parse_decimal(f.fields[3], 0.0, 1e6)
    if wd is None:
        raise FrameError("bad_field", f"bad watchdog period {f.fields[3]!r}")
    return BoardId(f.fields[0], f.fields[1], f.fields[2], wd)


def decode_rd(f: Frame) -> SensorSample:
    if len(f.fields) != 3:
        raise FrameError("bad_field", f"RD needs 3 fields, got {f.fields}")
    seq_s, t_s, rh_s = f.fields
    if not _UINT.fullmatch(seq_s) or int(seq_s) > 0xFFFF:
        raise FrameError("bad_field", f"bad sample counter {seq_s!r}")
    t = parse_decimal(t_s, *TEMP_RANGE_C)
    rh = parse_decimal(rh_s, *RH_RANGE_PCT)
    if t is None or rh is None:
        raise FrameError("bad_field", f"bad or out-of-range sensor value in {f.fields}")
    return SensorSample(int(seq_s), t, rh)


def decode_duties(f: Frame) -> tuple[float, float]:
    if len(f.fields) != 2:
        raise FrameError("bad_field", f"{f.cmd} needs 2 fields, got {f.fields}")
    h = parse_decimal(f.fields[0], 0.0, 1.0)
    w = parse_decimal(f.fields[1], 0.0, 1.0)
    if h is None or w is None:
        raise FrameError("bad_field", f"bad duty in {f.fields}")
    return h, w


# ------------------------------------------------------------------------------ driver

T = TypeVar("T")


class FramedBoardDriver(SerialDevice):
    """Heater and humidifier (duty 0..1), temperature (°C) and humidity (%RH)."""

    device_name = "chamber-board"

    def __init__(
        self,
        port: str,
        *,
        baudrate: int = BAUDRATE,
        reply_timeout_s: float = 0.1,
        handshake_timeout_s: float = 1.0,
        bad_frame_limit: int = 3,
        fault_after: int = 3,
        reconnect: ReconnectPolicy | None = None,
        transport: LineTransport | None = None,
        time_unit_s: float = 1.0,
    ) -> None:
        super().__init__(
            port,
            baudrate=baudrate,
            reply_timeout_s=reply_timeout_s,
            handshake_timeout_s=handshake_timeout_s,
            bad_limit=bad_frame_limit,
            bad_limit_name="bad_frame_limit",
            fault_after=fault_after,
            reconnect=reconnect,
            transport=transport,
            time_unit_s=time_unit_s,
        )
        self.bad_frame_limit = int(bad_frame_limit)
        self.board: BoardId | None = None
        self.last_seq: int | None = None

    # ------------------------------------------------------------------ Driver protocol

    def read(self, now: float) -> Reading:
        self._require_open("read")
        if not self._link_available(now):
            return self._no_reading(now)
        sample = self._request(format_frame("RD"), "RD", self._accept_rd, now)
        if sample is None:
            return self._no_reading(now)
        return Reading(now, np.array([sample.temp_c, sample.rh_pct]), True)

    def write(self, u: Vec, now: float) -> Vec:
        self._require_open("write")
        duty = self.clamp(u)
        if not self._link_available(now):
            self._applied[:] = 0.0
            return self._applied.copy()
        request = format_frame("SD", format_duty(duty[0]), format_duty(duty[1]))
        echo = self._request(request, "SD", decode_duties, now)
        if self.link.state is not LinkState.UP:
            self._applied[:] = 0.0
        elif echo is not None:
            self._applied[:] = echo
        return self._applied.copy()

    def safe(self) -> None:
        # The board's watchdog turns the outputs off if OFF never reaches it.
        if not self._safe_begins(" (board watchdog applies)"):
            return
        why = "no attempt"
        for _ in range(self.bad_frame_limit):
            try:
                self._t.flush_input()
                self._t.send_line(format_frame("OFF"))
                f = parse_frame(self._t.read_line(self.reply_timeout_s))
                if f.cmd == "OFF" and decode_duties(f) == (0.0, 0.0):
                    return
                why = f"OFF answered {f}"
            except (LinkLost, OSError) as exc:
                self._record_safe_failure(str(exc))
                return
            except (LineTimeout, LineOverflow, FrameError) as exc:
                why = str(exc)
        self._record_safe_failure(why)

    # ------------------------------------------------------------------ extras

    @staticmethod
    def clamp(u: Vec) -> Vec:
        """Duties to 0..1 (NaN -> 0) at the protocol's 1e-4 resolution."""
        duty = np.asarray(u, dtype=float).reshape(-1)
        if duty.size != 2:
            raise ValueError(f"the chamber board takes 2 duties, got {duty.size}")
        return np.round(np.clip(np.where(np.isnan(duty), 0.0, duty), 0.0, 1.0), 4)

    def _identity(self) -> dict[str, object]:
        return {"board": None if self.board is None else vars(self.board)}

    def _describe(self) -> str:
        b = self.board
        if b is None:
            return f"chamber board on {self.port}: not identified"
        watchdog = f"watchdog {b.watchdog_s:g} s" if b.watchdog_s > 0 else "no watchdog"
        return (
            f"chamber board on {self.port}: {b.model}, firmware {b.firmware}, "
            f"protocol {b.protocol}, {watchdog}"
        )

    # ------------------------------------------------------------------ internals

    def _accept_rd(self, f: Frame) -> SensorSample:
        s = decode_rd(f)
        if s.seq == self.last_seq:
            raise FrameError("stale", f"sample counter still {s.seq}: stale data")
        self.last_seq = s.seq
        return s

    def _receive(self, expect: str, decode: Callable[[Frame], T]) -> T:
        """One reply line, validated; raises FrameError / transport errors."""
        f = parse_frame(self._t.read_line(self.reply_timeout_s))
        if f.noise:
            self.errors.reject("garbage", f"{len(f.noise)} noise bytes before a frame")
        if f.cmd == "ER":
            raise FrameError("device_error", f"board refused {expect}: {','.join(f.fields)}")
        if f.cmd != expect:
            raise FrameError("wrong_type", f"expected {expect}, got {f.cmd}")
        return decode(f)

    def _handshake(self, attempts: int) -> None:
        for _ in range(attempts):
            raw = self._ask(format_frame("ID"), "ID")
            if raw is None:
                continue
            try:
                f = parse_frame(raw)
            except FrameError as exc:
                self.errors.reject(exc.kind, f"ID: {exc}")
                printable = bool(raw) and all(0x20 <= b <= 0x7E for b in raw)
                if exc.kind == "checksum" or not printable:
                    continue  # line noise: ask again
                raise HandshakeError(
                    f"{self.port}: not a chamber board: ID answered {raw!r}", device=self.port
                ) from exc
            if f.cmd == "ER" and f.fields[:1] == (str(ER_CHECKSUM),):
                self.errors.reject("device_error", "ID arrived corrupted at the board")
                continue  # our request met line noise: ask again
            if f.cmd != "ID":
                raise HandshakeError(
                    f"{self.port}: ID answered {format_frame(f.cmd, *f.fields)!r}",
                    device=self.port,
                )
            try:
                board = decode_id(f)
            except FrameError as exc:
                # e.g. a device that echoes what it cannot parse: "$ID*0D" back again.
                raise HandshakeError(
                    f"{self.port}: not a chamber board: ID answered {raw!r} ({exc})",
                    device=self.port,
                ) from exc
            if board.protocol != PROTOCOL_VERSION:
                raise HandshakeError(
                    f"{self.port}: board {board.model} speaks protocol {board.protocol}, "
                    f"this driver speaks {PROTOCOL_VERSION}",
                    device=self.port,
                )
            self.board = board
            return
        raise HandshakeError(
            f"{self.port}: no valid ID reply within {attempts * self.reply_timeout_s:g} s; "
            "is the chamber board on this port?",
            device=self.port,
        )

    def _outputs_off_checked(self) -> None:
        self._t.flush_input()
        self._t.send_line(format_frame("OFF"))
        if self._receive("OFF", decode_duties) != (0.0, 0.0):
            raise HandshakeError(f"{self.port}: OFF did not turn the outputs off", device=self.port)

    def _reconnect(self) -> None:
        if not self._t.is_open:
            self._t.open()
        self._handshake(1)
        try:
            self._outputs_off_checked()
        except FrameError as exc:
            raise HandshakeError(
                f"{self.port}: OFF after reconnect: {exc}", device=self.port
            ) from exc
        self._applied[:] = 0.0
        self.last_seq = None

    def _request(
        self, request: str, expect: str, decode: Callable[[Frame], T], now: float
    ) -> T | None:
        """Send ``request`` until a valid ``expect`` reply (bounded); None on failure."""
        return self._exchange(request, expect, lambda: self._receive(expect, decode), now)


__all__ = [
    "BAUDRATE",
    "ER_ARGUMENT",
    "ER_CHECKSUM",
    "ER_MALFORMED",
    "ER_SENSOR",
    "ER_UNKNOWN",
    "MAX_FRAME",
    "PROTOCOL_VERSION",
    "BoardId",
    "Frame",
    "FrameError",
    "FramedBoardDriver",
    "SensorSample",
    "checksum",
    "decode_duties",
    "decode_id",
    "decode_rd",
    "format_duty",
    "format_frame",
    "frame_bytes",
    "parse_decimal",
    "parse_frame",
]
