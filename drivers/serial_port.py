"""A line-oriented serial transport, separate from any instrument's command set.

The transport knows bytes, lines and deadlines; it knows nothing of TCLab commands or
checksummed frames. A driver is built on a ``LineTransport`` and can therefore be tested
byte by byte against ``ScriptedPort`` (a stand-in for ``serial.Serial``) with no hardware
and no wall-clock waiting (docs/architecture.md: the transport is separate from the command set).

Lines. ``send_line`` writes the text, ASCII-encoded, followed by the write terminator
(``\\r\\n`` by default) in a single ``write`` call. ``read_line`` returns the bytes of the
next line without its terminator: a line ends at ``\\n``, and a ``\\r`` just before it is
dropped, so devices that end lines with ``\\r\\n`` (Arduino's ``println``) or ``\\n`` both
work.

Deadlines. Every read is bounded. ``read_line(timeout_s)`` raises ``LineTimeout`` when no
complete line arrived before the deadline; the bytes received so far (a partial line) are
carried by the exception and discarded from the buffer, so they are never glued onto the
next line. The underlying port is opened with a short read timeout (``poll_s``) and read one
available chunk at a time, so a call can overrun its deadline by at most ``poll_s``. Writes
are bounded by the port's ``write_timeout``; ``flush()`` (tcdrain) is deliberately never
called, because on a pseudo-terminal or a stalled USB adapter it can block without bound.

Errors. ``serial.SerialException`` and ``OSError`` from the port (an unplugged adapter, a
path that does not exist, an I/O error, a write timeout) become ``LinkLost``; the transport
closes itself, and ``open`` may be called again later. An ``open`` that fails because the
path cannot be a serial port at all (it does not exist, is a regular file, a directory or
a device that is not a terminal, or may not be opened by this user) raises the subclass
``PortUnavailable``, whose ``reason`` says which, so that a caller can tell a wrong
configuration from a device that is there and failing (busy, hung, unplugged mid-open).
"""

from __future__ import annotations

import errno
import os
import stat
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import serial

try:  # POSIX: tcflush/tcsetattr on a vanished tty raise termios.error, not OSError
    from termios import error as _TermiosError
except ImportError:  # pragma: no cover - not POSIX

    class _TermiosError(Exception):  # type: ignore[no-redef]
        pass


_PORT_ERRORS: tuple[type[BaseException], ...] = (serial.SerialException, OSError, _TermiosError)
# ------------------------------------------------------------------------------ errors


class TransportError(Exception):
    """Base of everything the transport raises."""


class LinkLost(TransportError):
    """The port could not be opened, or failed on read or write (unplugged, I/O error)."""


class PortUnavailable(LinkLost):
    """``open`` found nothing that can be a serial port at that path; ``reason`` says why
    ("No such file or directory", "not a serial port (a regular file)", ...)."""

    def __init__(self, message: str, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


# Errors of open(2) and of the first termios call that mean "not a serial port we may use"
# rather than "a serial port that failed": the path, its kind or its permissions.
_NOT_A_PORT = {
    errno.ENOENT,
    errno.ENOTDIR,
    errno.EISDIR,
    errno.ENOTTY,
    errno.ENXIO,
    errno.ENODEV,
    errno.EACCES,
    errno.EPERM,
}


def _errno_of(exc: BaseException) -> int | None:
    """The errno behind a pyserial error: its own, or that of the OSError or termios.error
    it was raised from (pyserial re-raises both as SerialException)."""
    seen: BaseException | None = exc
    for _ in range(4):
        if seen is None:
            return None
        code = getattr(seen, "errno", None)
        if isinstance(code, int):
            return code
        args = getattr(seen, "args", ())
        if isinstance(seen, _TermiosError) and args and isinstance(args[0], int):
            return int(args[0])
        seen = seen.__cause__ or seen.__context__
    return None


def _kind(path: str) -> str:
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return "unknown"
    if stat.S_ISREG(mode):
        return "a regular file"
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISCHR(mode):
        return "a character device that is not a terminal"
    return "not a device"


def unavailable_reason(path: str, exc: BaseException) -> str | None:
    """Why ``path`` cannot be a serial port, when ``exc`` (from opening it) says so; None
    for a failure of a port that is there (busy, an I/O error)."""
    code = _errno_of(exc)
    if code not in _NOT_A_PORT:
        return None
    assert code is not None
    if code in (errno.ENOTTY, errno.EISDIR):
        return f"not a serial port ({_kind(path)})"
    if code in (errno.EACCES, errno.EPERM):
        return f"{os.strerror(code)} (is the user in the port's group, e.g. dialout?)"
    return os.strerror(code)


class LineTimeout(TransportError):
    """No complete line before the deadline; ``partial`` holds any bytes that did arrive."""

    def __init__(self, message: str, partial: bytes = b"") -> None:
        super().__init__(message)
        self.partial = partial


class LineOverflow(TransportError):
    """More than ``max_line`` bytes without a line terminator: line noise, discarded."""

    def __init__(self, message: str, data: bytes) -> None:
        super().__init__(message)
        self.data = data


# ------------------------------------------------------------------------------ interfaces


@runtime_checkable
class BytePort(Protocol):
    """The part of ``serial.Serial`` the transport uses (so a test double can stand in)."""

    @property
    def is_open(self) -> bool: ...

    @property
    def in_waiting(self) -> int: ...

    def read(self, size: int = 1) -> bytes: ...

    def write(self, data: bytes) -> int | None: ...

    def reset_input_buffer(self) -> None: ...

    def close(self) -> None: ...


class LineTransport(Protocol):
    """What a line-protocol driver needs from its link."""

    @property
    def port(self) -> str: ...

    @property
    def is_open(self) -> bool: ...

    def open(self) -> None: ...

    def close(self) -> None: ...

    def send_line(self, line: str) -> None: ...

    def read_line(self, timeout_s: float | None = None) -> bytes: ...

    def flush_input(self) -> None: ...


SerialFactory = Callable[..., BytePort]


def _open_serial(**kwargs: Any) -> BytePort:
    port: BytePort = serial.Serial(**kwargs)
    return port


# ------------------------------------------------------------------------------ transport


class SerialLineTransport:
    """Lines over a ``serial.Serial`` on an explicit port path, with bounded timeouts."""

    def __init__(
        self,
        port: str,
        baudrate: int,
        *,
        timeout_s: float = 0.2,
        write_timeout_s: float = 0.2,
        poll_s: float = 0.01,
        write_terminator: bytes = b"\r\n",
        max_line: int = 256,
        exclusive: bool = True,
        serial_factory: SerialFactory = _open_serial,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not port:
            raise ValueError("a serial transport needs an explicit port path")
        if baudrate <= 0:
            raise ValueError("baudrate must be positive")
        if not (timeout_s > 0 and write_timeout_s > 0 and poll_s > 0):
            raise ValueError("timeouts must be positive")
        self._port = port
        self.baudrate = int(baudrate)
        self.timeout_s = float(timeout_s)
        self.write_timeout_s = float(write_timeout_s)
        self.poll_s = float(poll_s)
        self.write_terminator = bytes(write_terminator)
        self.max_line = int(max_line)
        self.exclusive = exclusive
        self._factory = serial_factory
        self._clock = clock
        self._ser: BytePort | None = None
        self._buf = bytearray()

    # -------------------------------------------------------------- lifecycle

    @property
    def port(self) -> str:
        return self._port

    @property
    def is_open(self) -> bool:
        return self._ser is not None

    def open(self) -> None:
        """Open the port (8N1, no flow control) and discard anything already waiting."""
        if self._ser is not None:
            return
        try:
            ser = self._factory(
                port=self._port,
                baudrate=self.baudrate,
                bytesize=serial.EIGHTBITS,
                parity=serial.PARITY_NONE,
                stopbits=serial.STOPBITS_ONE,
                timeout=self.poll_s,
                write_timeout=self.write_timeout_s,
                exclusive=self.exclusive,
            )
            ser.reset_input_buffer()
        except _PORT_ERRORS as exc:
            reason = unavailable_reason(self._port, exc)
            if reason is not None:
                raise PortUnavailable(f"cannot open {self._port!r}: {reason}", reason) from exc
            raise LinkLost(f"cannot open {self._port}: {exc}") from exc
        self._ser = ser
        self._buf.clear()

    def close(self) -> None:
        """Close the port; never raises (closing a vanished port is not an error)."""
        ser, self._ser = self._ser, None
        self._buf.clear()
        if ser is not None:
            try:
                ser.close()
            except _PORT_ERRORS:
                pass

    # -------------------------------------------------------------- lines

    def send_line(self, line: str) -> None:
        data = line.encode("ascii") + self.write_terminator
        ser = self._require_open()
        try:
            ser.write(data)
        except _PORT_ERRORS as exc:
            self.close()
            raise LinkLost(f"write to {self._port} failed: {exc}") from exc

    def read_line(self, timeout_s: float | None = None) -> bytes:
        """The next line without its terminator, or LineTimeout after ``timeout_s``."""
        ser = self._require_open()
        budget = self.timeout_s if timeout_s is None else float(timeout_s)
        deadline = self._clock() + budget
        while True:
            line = self._take_line()
            if line is not None:
                return line
            if len(self._buf) > self.max_line:
                data = bytes(self._buf)
                self._buf.clear()
                raise LineOverflow(
                    f"{len(data)} bytes from {self._port} without a line terminator", data
                )
            if self._clock() >= deadline:
                partial = bytes(self._buf)
                self._buf.clear()
                what = f"a partial line {partial!r}" if partial else "nothing"
                raise LineTimeout(
                    f"no complete line from {self._port} within {budget:g} s ({what})", partial
                )
            try:
                waiting = ser.in_waiting
                chunk = ser.read(waiting if waiting > 0 else 1)
            except _PORT_ERRORS as exc:
                self.close()
                raise LinkLost(f"read from {self._port} failed: {exc}") from exc
            if chunk:
                self._buf += chunk

    def flush_input(self) -> None:
        """Discard buffered input (stale replies, noise) before a new request."""
        ser = self._require_open()
        self._buf.clear()
        try:
            ser.reset_input_buffer()
        except _PORT_ERRORS as exc:
            self.close()
            raise LinkLost(f"flush of {self._port} failed: {exc}") from exc

    # -------------------------------------------------------------- internals

    def _require_open(self) -> BytePort:
        if self._ser is None:
            raise LinkLost(f"{self._port} is not open")
        return self._ser

    def _take_line(self) -> bytes | None:
        i = self._buf.find(b"\n")
        if i < 0:
            return None
        line = bytes(self._buf[:i])
        del self._buf[: i + 1]
        return line[:-1] if line.endswith(b"\r") else line


# ------------------------------------------------------------------------------ test double


class ScriptMismatch(AssertionError):
    """A driver wrote bytes the script did not expect."""


@dataclass(frozen=True)
class Step:
    """One expected write and what the device does in answer.

    ``reply`` is queued for reading once ``write`` has been seen byte for byte; ``error``
    (for example ``serial.SerialException``) is raised from that write instead, as an
    unplugged adapter would.
    """

    write: bytes
    reply: bytes = b""
    error: BaseException | None = None


class ScriptedPort:
    """A byte-exact stand-in for ``serial.Serial``: expected writes → scripted replies.

    Used through ``factory`` as a transport's ``serial_factory`` and ``clock`` as its
    clock. ``read`` never blocks: when nothing is queued it advances the virtual clock by
    the port's read timeout, as a real read would have waited, so deadline and
    partial-line paths run in no wall-clock time. ``unplug`` makes every later call (and
    every open) raise ``SerialException``; ``replug`` lets ``open`` succeed again.
    """

    def __init__(self, steps: Iterable[Step] = (), *, name: str = "/dev/scripted0") -> None:
        self.name = name
        self._steps: deque[Step] = deque(steps)
        self._rx = bytearray()
        self.written = bytearray()
        self.opens: list[dict[str, Any]] = []
        self.now = 0.0
        self.timeout = 0.01
        self.present = True
        self._open = False

    # -------------------------------------------------------------- scripting

    def expect(self, write: bytes, reply: bytes = b"") -> ScriptedPort:
        self._steps.append(Step(write, reply))
        return self

    def expect_error(self, write: bytes, error: BaseException | None = None) -> ScriptedPort:
        self._steps.append(Step(write, b"", error or serial.SerialException("write failed")))
        return self

    def feed(self, data: bytes) -> None:
        """Bytes the device sends unprompted (noise, a late reply)."""
        self._rx += data

    def unplug(self) -> None:
        self.present = False

    def replug(self) -> None:
        self.present = True

    @property
    def pending(self) -> list[Step]:
        return list(self._steps)

    def assert_done(self) -> None:
        if self._steps:
            raise ScriptMismatch(f"script not finished; next expected write {self._steps[0]}")

    # -------------------------------------------------------------- transport hooks

    def factory(self, **kwargs: Any) -> ScriptedPort:
        if not self.present:
            raise serial.SerialException(f"could not open port {self.name}: unplugged")
        self.opens.append(dict(kwargs))
        self.timeout = float(kwargs.get("timeout") or 0.01)
        self._open = True
        self._rx.clear()
        return self

    def clock(self) -> float:
        return self.now

    # -------------------------------------------------------------- serial.Serial subset

    @property
    def is_open(self) -> bool:
        return self._open

    @property
    def in_waiting(self) -> int:
        self._check()
        return len(self._rx)

    def read(self, size: int = 1) -> bytes:
        self._check()
        if not self._rx:
            self.now += self.timeout
            return b""
        data = bytes(self._rx[:size])
        del self._rx[:size]
        return data

    def write(self, data: bytes) -> int:
        self._check()
        data = bytes(data)
        if not self._steps:
            raise ScriptMismatch(f"unexpected write {data!r}: the script is finished")
        step = self._steps[0]
        if data != step.write:
            raise ScriptMismatch(f"wrote {data!r}, script expected {step.write!r}")
        self._steps.popleft()
        self.written += data
        if step.error is not None:
            self.present = False
            raise step.error
        self._rx += step.reply
        return len(data)

    def reset_input_buffer(self) -> None:
        self._check()
        self._rx.clear()

    def close(self) -> None:
        self._open = False

    def _check(self) -> None:
        if not self.present:
            raise serial.SerialException(f"{self.name}: device disconnected")
        if not self._open:
            raise serial.PortNotOpenError()


def scripted_transport(
    port: ScriptedPort, baudrate: int, *, timeout_s: float = 0.1, **kwargs: Any
) -> SerialLineTransport:
    """A ``SerialLineTransport`` over a ScriptedPort, sharing its virtual clock."""
    return SerialLineTransport(
        port.name,
        baudrate,
        timeout_s=timeout_s,
        serial_factory=port.factory,
        clock=port.clock,
        **kwargs,
    )


__all__ = [
    "BytePort",
    "LineOverflow",
    "LineTimeout",
    "LineTransport",
    "LinkLost",
    "PortUnavailable",
    "ScriptMismatch",
    "ScriptedPort",
    "SerialLineTransport",
    "Step",
    "TransportError",
    "scripted_transport",
    "unavailable_reason",
]
