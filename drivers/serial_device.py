"""What the serial drivers have in common: one line transport, link supervision with
reconnect (drivers.reconnect), error book-keeping (drivers.serial_link), the bounded
request/reply exchange, the open/close life cycle and the safe-off book-keeping.

A device driver adds its command set: ``_handshake(attempts)`` (identify the device, fail
early with a ``HandshakeError`` naming the port), ``_outputs_off_checked()`` (drive every
output off and confirm it), ``_reconnect()`` (what a reconnect attempt does),
``_identity()`` (what ``status`` says of the device), ``_describe()`` (the same in one line,
for ``probe``), and the Driver protocol's ``read``, ``write`` and ``safe``. Its requests go
through ``_exchange``, with a ``reply`` that reads and checks one answer and raises
``BadReply`` for one that does not do.

Reconnect: the policy is in seconds (``drivers.reconnect``), the schedule in the ``now``
the loop passes, ``time_unit_s`` seconds per unit. A reconnect attempt opens the port if
it is closed, then repeats the handshake; a port that opens but does not yet answer (an
Arduino restarting after the open) is left open, so the next attempt only repeats the
handshake. A successful handshake proves the link.

``open`` on a path that cannot be a serial port at all (missing, a regular file, a device
that is not a terminal, no permission) raises ``DeviceMissing``; every other failure to
open or identify the device is a ``HandshakeError``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TypeVar

import numpy as np

from drivers.base import DriverClosedError, Reading, Vec
from drivers.faults import DeviceMissing, DriverFault, HandshakeError
from drivers.reconnect import LinkState, LinkSupervisor, ReconnectPolicy
from drivers.serial_link import ErrorBook
from drivers.serial_port import (
    LineOverflow,
    LineTimeout,
    LineTransport,
    LinkLost,
    PortUnavailable,
    SerialLineTransport,
    TransportError,
)

T = TypeVar("T")

# A serial link's reconnect wait doubles after each failed attempt, up to this many times
# the first wait (backoff 1 s: 1, 2, 4, 8, 8, ... s), so a device that is unplugged for a
# while is still tried every few backoffs rather than ever more rarely.
BACKOFF_CAP = 8.0
DEFAULT_RECONNECT = ReconnectPolicy(max_attempts=5, backoff_s=1.0, backoff_max_s=BACKOFF_CAP)


class BadReply(ValueError):
    """A reply that arrived but will not do; ``kind`` is the error counter it belongs to."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


class SerialDevice:
    n_inputs = 2
    n_outputs = 2
    device_name = "serial device"  # in messages: "read on the <device_name> driver for ..."

    def __init__(
        self,
        port: str,
        *,
        baudrate: int,
        reply_timeout_s: float,
        handshake_timeout_s: float,
        bad_limit: int,
        bad_limit_name: str,
        fault_after: int,
        reconnect: ReconnectPolicy | None,
        transport: LineTransport | None,
        time_unit_s: float = 1.0,
    ) -> None:
        if bad_limit < 1:
            raise ValueError(f"{bad_limit_name} must be >= 1")
        if not (reply_timeout_s > 0 and handshake_timeout_s > 0):
            raise ValueError("timeouts must be positive")
        policy = DEFAULT_RECONNECT if reconnect is None else reconnect
        if not (policy.max_attempts >= 1 and policy.backoff_s > 0):
            raise ValueError("a serial link's reconnect needs max_attempts >= 1, backoff_s > 0")
        self.port = port
        self._bad_limit = int(bad_limit)
        self.reply_timeout_s = float(reply_timeout_s)
        self.handshake_timeout_s = float(handshake_timeout_s)
        self._t: LineTransport = transport or SerialLineTransport(
            port, baudrate, timeout_s=reply_timeout_s, write_timeout_s=reply_timeout_s
        )
        self.errors = ErrorBook(fault_after)
        self.link = LinkSupervisor(
            port,
            policy,
            self._reconnected,
            self._t.close,
            errors=(TransportError, OSError, DriverFault),
            time_unit_s=time_unit_s,
        )
        self._applied = np.zeros(self.n_inputs)
        self._open = False
        self.safe_calls = 0
        self.safe_failures = 0
        self.last_safe_error: str | None = None

    # ------------------------------------------------------------------ the device's part

    def _handshake(self, attempts: int) -> None:
        raise NotImplementedError

    def _outputs_off_checked(self) -> None:
        raise NotImplementedError

    def _reconnect(self) -> None:
        raise NotImplementedError

    def _identity(self) -> dict[str, object]:
        raise NotImplementedError

    def _describe(self) -> str:
        raise NotImplementedError

    def safe(self) -> None:
        raise NotImplementedError

    # ------------------------------------------------------------------ life cycle

    def open(self) -> None:
        if self._open:
            return
        self._open_port()
        try:
            self._identify()
            self._outputs_off_checked()
        except (HandshakeError, LinkLost, LineTimeout, LineOverflow) as exc:
            self._t.close()
            if isinstance(exc, HandshakeError):
                raise
            raise HandshakeError(f"{self.port}: handshake failed: {exc}", device=self.port) from exc
        self._applied[:] = 0.0
        self._open = True
        self.link.opened()

    def probe(self) -> str:
        """Open the port, identify the device, close the port; one line on what answered.

        Read only: the identification request (TCLab ``VER``, the board's ``ID``) is all
        that is sent; no output is written, the safe state included, so a device that
        holds its outputs keeps them. Opening the port of an Arduino-based device (the
        TCLab kit) restarts it, and it restarts with its heaters off: that is the port's
        doing, not a command, and the line says so. A port the service holds is refused
        (it is opened exclusively), so a probe never talks to a device in use. Raises
        like ``open``.
        """
        if self._open:
            return self._describe()
        self._open_port()
        try:
            self._identify()
        except (LinkLost, LineTimeout, LineOverflow) as exc:
            raise HandshakeError(f"{self.port}: handshake failed: {exc}", device=self.port) from exc
        finally:
            self._t.close()
        return self._describe()

    def _open_port(self) -> None:
        try:
            self._t.open()
        except PortUnavailable as exc:
            raise DeviceMissing(str(exc), device=self.port) from exc
        except LinkLost as exc:
            raise HandshakeError(
                f"{self.port}: cannot open the port: {exc}", device=self.port
            ) from exc

    def _reconnected(self) -> None:
        """One reconnect attempt: the device's own, whose handshake proves the link."""
        self._reconnect()
        self.link.proven()

    def _identify(self) -> None:
        attempts = max(1, math.ceil(self.handshake_timeout_s / self.reply_timeout_s - 1e-9))
        self._handshake(attempts)

    def close(self) -> None:
        if self._open or self._t.is_open:
            self.safe()
        self._t.close()
        self._open = False
        self.link.closed()

    @property
    def applied(self) -> Vec:
        """The duties the device last confirmed (a copy)."""
        return self._applied.copy()

    def status(self) -> dict[str, object]:
        """Link and error counters for telemetry (configuration-like, not per sample)."""
        return {
            "port": self.port,
            **self._identity(),
            "link": self.link.state.value,
            "losses": self.link.losses,
            "reconnects": self.link.reconnects,
            "errors": dict(self.errors.counts),
            "last_error": self.errors.last_error,
            "fault": self.link.fault_reason,
            "safe_failures": self.safe_failures,
        }

    # ------------------------------------------------------------------ helpers

    def _require_open(self, what: str) -> None:
        if not self._open:
            raise DriverClosedError(
                f"{what} on the {self.device_name} driver for {self.port}, not open"
            )

    def _no_reading(self, now: float) -> Reading:
        return Reading(now, np.full(self.n_outputs, np.nan), False)

    def _link_available(self, now: float) -> bool:
        try:
            return self.link.available(now)
        except DriverFault:
            self.safe()
            raise

    def _safe_begins(self, not_open: str) -> bool:
        """The book-keeping every ``safe`` starts with; False when the port is not open,
        so there is nothing to send: never opened or closed normally, nothing of ours is
        powered; lost, that is recorded as a failure (``not_open`` says what still holds)."""
        self.safe_calls += 1
        self._applied[:] = 0.0
        if self._t.is_open:
            return True
        if self.link.state in (LinkState.DOWN, LinkState.FAILED):
            self._record_safe_failure(f"port not open; nothing sent{not_open}")
        return False

    def _ask(self, line: str, what: str) -> bytes | None:
        """One handshake request and its reply line; None (counted) when the reply timed
        out or overflowed, so the caller asks again."""
        self._t.flush_input()
        self._t.send_line(line)
        try:
            return self._t.read_line(self.reply_timeout_s)
        except LineTimeout as exc:
            self.errors.reject("partial" if exc.partial else "timeout", f"{what}: {exc}")
        except LineOverflow as exc:
            self.errors.reject("garbage", f"{what}: {exc}")
        return None

    def _exchange(self, request: str, what: str, reply: Callable[[], T], now: float) -> T | None:
        """Send ``request`` until ``reply`` returns a value, at most the device's bad-reply
        limit of times; None when the exchange failed (every rejected reply is counted
        under ``what``). A lost port is a lost link (None); a run of ``fault_after``
        failed exchanges makes the outputs safe and raises DriverFault."""
        for _ in range(self._bad_limit):
            try:
                self._t.flush_input()
                self._t.send_line(request)
                value = reply()
            except LinkLost as exc:
                self.errors.reject("link", str(exc))
                self.link.lost(now, str(exc))
                return None
            except LineTimeout as exc:
                self.errors.reject("partial" if exc.partial else "timeout", f"{what}: {exc}")
                continue
            except LineOverflow as exc:
                self.errors.reject("garbage", f"{what}: {exc}")
                continue
            except BadReply as exc:
                self.errors.reject(exc.kind, str(exc))
                continue
            self.errors.exchange_ok()
            return value
        if self.errors.exchange_failed():
            self.safe()  # while the port is still open
            raise self.link.fail(
                f"{self.port}: {self.errors.consecutive_failures} failed exchanges in a row; "
                f"last: {self.errors.last_error}"
            )
        return None

    def _record_safe_failure(self, why: str) -> None:
        self.safe_failures += 1
        self.last_safe_error = why


__all__ = ["BACKOFF_CAP", "DEFAULT_RECONNECT", "BadReply", "SerialDevice"]
