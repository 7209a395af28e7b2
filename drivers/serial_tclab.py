"""The TCLab kit (Arduino + two heaters + two thermistors) behind the Driver protocol.

The firmware's line protocol (VER, T1/T2, Q1/Q2, R1/R2, X) and the driver's mapping,
handshake, bounds and unplug behaviour are in docs/protocols.md §2. In short: inputs are
the two heater duties 0..1 (sent as percent), outputs [T1, T2] in °C; a call blocks for at
most 2 · ``bad_reply_limit`` · ``reply_timeout_s`` plus one reconnect attempt; a garbled
command turns the firmware's heaters off, so a write that meets a bad reply reads R1/R2
back and returns what they report.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable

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
VERSION_PREFIX = "TCLab Firmware"
HEATER_MAX_PCT = 100.0  # the firmware clips Q1/Q2 to 0..100
# The firmware's temperature scale starts at -50 °C (ADC count 0); nothing above 200 °C
# comes from a working kit, whose alarm limit is 50 °C.
TEMP_RANGE_C = (-50.0, 200.0)

_NUMBER = re.compile(rb"[-+]?\d+(?:\.\d*)?")


def parse_number(raw: bytes) -> float | None:
    """A decimal number as Arduino prints it, or None (garbage, nan, inf, empty)."""
    text = raw.strip()
    if not _NUMBER.fullmatch(text):
        return None
    value = float(text)
    return value if math.isfinite(value) else None


class TclabDriver(SerialDevice):
    """Two heaters (duty 0..1) and two temperatures (°C) of a TCLab on a serial port."""

    device_name = "TCLab"

    def __init__(
        self,
        port: str,
        *,
        baudrate: int = BAUDRATE,
        reply_timeout_s: float = 0.1,
        handshake_timeout_s: float = 3.0,
        bad_reply_limit: int = 2,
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
            bad_limit=bad_reply_limit,
            bad_limit_name="bad_reply_limit",
            fault_after=fault_after,
            reconnect=reconnect,
            transport=transport,
            time_unit_s=time_unit_s,
        )
        self.bad_reply_limit = int(bad_reply_limit)
        self.firmware: str | None = None

    # ------------------------------------------------------------------ Driver protocol

    def read(self, now: float) -> Reading:
        self._require_open("read")
        if not self._link_available(now):
            return self._no_reading(now)
        y = np.empty(2)
        for i, cmd in enumerate(("T1", "T2")):
            value = self._query(cmd, _parse_temperature, now)
            if value is None:
                return self._no_reading(now)
            y[i] = value
        return Reading(now, y, True)

    def write(self, u: Vec, now: float) -> Vec:
        self._require_open("write")
        pct = self.duty_to_pct(u)
        if not self._link_available(now):
            self._applied[:] = 0.0
            return self._applied.copy()
        garbled = self.errors.counts["garbage"]
        for i, cmd in enumerate(("Q1", "Q2")):
            echo = self._query(f"{cmd} {pct[i]:.2f}", _parse_heater_pct, now)
            if self.link.state is not LinkState.UP:
                self._applied[:] = 0.0
                return self._applied.copy()
            if echo is not None:
                self._applied[i] = echo / 100.0
        if self.errors.counts["garbage"] > garbled:
            self._read_back(now)
        return self._applied.copy()

    def safe(self) -> None:
        # Any command reaching the firmware turns the heaters off (X by name, anything
        # garbled as an unknown command), and a kit that lost its link lost its power.
        if not self._safe_begins(""):
            return
        try:
            self._t.flush_input()
            self._t.send_line("X")
            reply = self._t.read_line(self.reply_timeout_s)
        except (LinkLost, LineTimeout, LineOverflow, OSError) as exc:
            self._record_safe_failure(str(exc))
            return
        if reply.strip() not in (b"Stop", b"X"):
            self._record_safe_failure(f"X answered {reply!r}")

    # ------------------------------------------------------------------ extras

    @staticmethod
    def duty_to_pct(u: Vec) -> Vec:
        """Duty 0..1 (NaN -> 0) as heater percent with the firmware's 0.01 % resolution."""
        duty = np.asarray(u, dtype=float).reshape(-1)
        if duty.size != 2:
            raise ValueError(f"a TCLab takes 2 heater duties, got {duty.size}")
        duty = np.clip(np.where(np.isnan(duty), 0.0, duty), 0.0, 1.0)
        return np.round(np.minimum(duty * 100.0, HEATER_MAX_PCT), 2)

    def read_heaters(self, now: float) -> Vec:
        """Ask the kit (R1, R2) what its heaters hold, as duties; 0 where it cannot say."""
        self._require_open("read_heaters")
        if self._link_available(now):
            self._read_back(now)
        else:
            self._applied[:] = 0.0
        return self._applied.copy()

    def _identity(self) -> dict[str, object]:
        return {"firmware": self.firmware}

    def _describe(self) -> str:
        # Said, because it is the one output change a probe cannot avoid: opening the
        # port of an Arduino Uno restarts it, with its heaters off.
        return (
            f"TCLab on {self.port}: {self.firmware} (opening the port restarts an "
            "Arduino kit, which starts with its heaters off)"
        )

    # ------------------------------------------------------------------ internals

    def _handshake(self, attempts: int) -> None:
        for _ in range(attempts):
            raw = self._ask("VER", "VER")
            if raw is None:
                continue
            text = raw.decode("ascii", "replace").strip()
            if text.startswith(VERSION_PREFIX):
                self.firmware = text
                return
            if text and "VER".endswith(text.upper()):
                # The firmware started part-way through our VER and echoed the tail.
                continue
            raise HandshakeError(
                f"{self.port}: not a TCLab: VER answered {text!r} "
                f"(expected {VERSION_PREFIX!r} ...)",
                device=self.port,
            )
        raise HandshakeError(
            f"{self.port}: no reply to VER within {attempts * self.reply_timeout_s:g} s; "
            "is a TCLab with its firmware on this port?",
            device=self.port,
        )

    def _outputs_off_checked(self) -> None:
        for cmd in ("Q1 0", "Q2 0"):
            self._t.flush_input()
            self._t.send_line(cmd)
            raw = self._t.read_line(self.reply_timeout_s)
            if _parse_heater_pct(raw) != 0.0:
                raise HandshakeError(
                    f"{self.port}: {cmd} answered {raw!r}, expected 0", device=self.port
                )

    def _reconnect(self) -> None:
        if not self._t.is_open:
            self._t.open()
        self._handshake(1)
        self._outputs_off_checked()
        self._applied[:] = 0.0

    def _read_back(self, now: float) -> None:
        """After a garbled reply, ask the kit what its heaters hold.

        The firmware answers an unknown command (a command garbled on its way) by turning
        both heaters off, so a Q2 that needed a retry may have switched Q1 off after its
        echo was taken. R1 and R2 tell; if they too meet a garbled reply, both are off.
        """
        held = np.zeros(2)
        for i, cmd in enumerate(("R1", "R2")):
            garbled = self.errors.counts["garbage"]
            value = self._query(cmd, _parse_heater_pct, now)
            if value is None or self.errors.counts["garbage"] > garbled:
                self._applied[:] = 0.0
                return
            held[i] = value / 100.0
        self._applied[:] = held

    def _query(self, cmd: str, parse: Callable[[bytes], float | None], now: float) -> float | None:
        """Send ``cmd`` until a reply parses (bounded); None when the exchange failed."""

        def reply() -> float:
            raw = self._t.read_line(self.reply_timeout_s)
            value = parse(raw)
            if value is None:
                raise BadReply("garbage", f"{cmd} answered {raw!r}")
            return value

        return self._exchange(cmd, cmd, reply, now)


def _parse_temperature(raw: bytes) -> float | None:
    value = parse_number(raw)
    if value is None or not TEMP_RANGE_C[0] <= value <= TEMP_RANGE_C[1]:
        return None
    return value


def _parse_heater_pct(raw: bytes) -> float | None:
    value = parse_number(raw)
    if value is None or not 0.0 <= value <= HEATER_MAX_PCT:
        return None
    return value


__all__ = ["BAUDRATE", "VERSION_PREFIX", "TclabDriver", "parse_number"]
