"""systemd's service notification protocol (sd_notify(3)), without python-systemd.

Under ``Type=notify`` systemd passes the address of its notification socket in
``NOTIFY_SOCKET``: a filesystem path, or an abstract socket name written with a leading
'@' (the '@' stands for the NUL byte that starts an abstract address). A notification is
one AF_UNIX datagram of newline-separated ``KEY=VALUE`` assignments:

    READY=1      start-up is complete (the unit becomes "active"; the watchdog is armed)
    STATUS=...   a one-line status shown by ``systemctl status``
    WATCHDOG=1   the service is alive; systemd kills it if none arrives in WatchdogSec
    STOPPING=1   the service is shutting down

``WATCHDOG_USEC`` is the watchdog timeout in microseconds and ``WATCHDOG_PID`` the
process it is meant for (a child that inherited the environment must not pet it).

Without ``NOTIFY_SOCKET`` (a terminal, a test, a plain ``Type=simple`` unit) every call is
a no-op. A notification never raises into the caller: a failed send is counted, the first
failure is logged once, and the next call simply tries again. No locks are taken, so the
methods may be called from any thread and from a signal handler.

``WatchdogGate`` decides when to pet: only while the loop completes ticks.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping
from typing import Protocol

_log = logging.getLogger(__name__)

# A datagram to systemd is queued at once; the timeout only bounds a full receive queue
# (systemd busy), so a notification never holds up a tick for long.
DEFAULT_SEND_TIMEOUT_S = 0.5


def socket_address(value: str) -> str | None:
    """The AF_UNIX address for a ``NOTIFY_SOCKET`` value, or None when unsupported.

    '@name' is the abstract name "\\0name"; an absolute path is used as it is. Anything
    else (a relative path, the ``vsock:`` addresses of newer systemd) is not supported.
    """
    if value.startswith("@") and len(value) > 1:
        return "\0" + value[1:]
    if value.startswith("/"):
        return value
    return None


def watchdog_timeout(env: Mapping[str, str], pid: int) -> float | None:
    """The watchdog timeout in seconds that ``env`` asks ``pid`` to honour, or None.

    As sd_watchdog_enabled(3): ``WATCHDOG_USEC`` must be a positive integer, and when
    ``WATCHDOG_PID`` is set it must be ``pid``. A malformed value disables the watchdog
    (and is logged): petting a watchdog nobody asked for is harmless, but guessing a
    timeout is not.
    """
    raw_usec = env.get("WATCHDOG_USEC")
    if raw_usec is None:
        return None
    raw_pid = env.get("WATCHDOG_PID")
    if raw_pid is not None:
        try:
            if int(raw_pid) != pid:
                return None
        except ValueError:
            _log.warning("sd_notify: ignoring the watchdog: WATCHDOG_PID=%r", raw_pid)
            return None
    try:
        usec = int(raw_usec)
    except ValueError:
        usec = 0
    if usec <= 0:
        _log.warning("sd_notify: ignoring the watchdog: WATCHDOG_USEC=%r", raw_usec)
        return None
    return usec / 1e6


class Notifier:
    """Sends notifications to the socket named by ``NOTIFY_SOCKET`` (read once, here).

    ``environ`` defaults to ``os.environ`` and ``pid`` to this process (for
    ``WATCHDOG_PID``); both are parameters so that tests need not touch either.
    Every sending method returns True when the datagram went out, False otherwise
    (no socket configured, or the send failed).
    """

    def __init__(
        self,
        environ: Mapping[str, str] | None = None,
        *,
        pid: int | None = None,
        send_timeout_s: float = DEFAULT_SEND_TIMEOUT_S,
    ) -> None:
        env = os.environ if environ is None else environ
        raw = env.get("NOTIFY_SOCKET", "")
        self.socket_name: str | None = raw or None
        self._address = socket_address(raw) if raw else None
        self._pid = os.getpid() if pid is None else pid
        self._timeout_s = float(send_timeout_s)
        self._sock: socket.socket | None = None
        self._watchdog_s = watchdog_timeout(env, self._pid) if self._address is not None else None
        self.sent = 0
        self.failures = 0
        self.last_error: str | None = None
        self._logged = False
        if raw and self._address is None:
            self._fail(f"NOTIFY_SOCKET={raw!r} is neither an absolute path nor '@name'")

    @property
    def enabled(self) -> bool:
        """True when there is a socket to notify."""
        return self._address is not None

    def watchdog_interval(self) -> float | None:
        """The watchdog timeout in seconds, or None when systemd runs no watchdog for us.

        The service must send ``watchdog()`` more often than this (sd_watchdog_enabled
        advises every half of it).
        """
        return self._watchdog_s

    def ready(self) -> bool:
        return self.send("READY=1")

    def status(self, text: str) -> bool:
        # One assignment per line: a newline in the text would start a new one.
        return self.send("STATUS=" + " ".join(text.splitlines()))

    def watchdog(self) -> bool:
        return self.send("WATCHDOG=1")

    def stopping(self) -> bool:
        return self.send("STOPPING=1")

    def send(self, state: str) -> bool:
        """Send ``state`` (one or more KEY=VALUE lines) as one datagram; never raises."""
        address = self._address
        if address is None:
            return False
        try:
            sock = self._sock
            if sock is None:
                # Not inheritable (Python's default): a child never holds the socket.
                sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
                sock.settimeout(self._timeout_s)
                self._sock = sock
            data = state.encode("utf-8")
            n = sock.sendto(data, address)
            if n != len(data):
                raise OSError(f"short send: {n} of {len(data)} bytes")
        except Exception as exc:
            # A broken socket is dropped and made afresh on the next call.
            self._drop_socket()
            self._fail(f"cannot send {state.split('=', 1)[0]}: {type(exc).__name__}: {exc}")
            return False
        self.sent += 1
        return True

    def close(self) -> None:
        self._drop_socket()

    def _drop_socket(self) -> None:
        sock, self._sock = self._sock, None
        if sock is not None:
            try:
                sock.close()
            except OSError:
                pass

    def _fail(self, problem: str) -> None:
        self.failures += 1
        self.last_error = problem
        if not self._logged:
            self._logged = True
            try:
                _log.warning(
                    "sd_notify: %s (socket %s); later failures are counted, not logged",
                    problem,
                    self.socket_name,
                )
            except Exception:
                pass


class Watchdog(Protocol):
    """What WatchdogGate needs from a Notifier."""

    def watchdog(self) -> bool: ...

    def watchdog_interval(self) -> float | None: ...


class WatchdogGate:
    """Pets the watchdog only while the loop completes ticks.

    The loop calls ``tick_completed(now)`` after every tick it finishes (its output
    written); ``now`` is a monotonic wall-clock time in seconds, the scale of
    ``WATCHDOG_USEC``, never plant time. The gate sends WATCHDOG=1 when a tick has
    completed since the last pet and at least half the timeout has passed since it (the
    first completed tick pets at once). Nothing pets from a timer or a thread, so a loop
    stuck inside a tick stops petting, and systemd kills and restarts it.

    Pets then come at most ``interval/2 + tick period`` apart, which is why the tick
    period must stay below half the timeout (``covers_period``).
    ``poll(now)`` pets under the same rule without a new tick, for a caller that wakes up
    between ticks; it never pets twice for one tick.
    """

    def __init__(self, notifier: Watchdog, interval_s: float | None = None) -> None:
        self.notifier = notifier
        self.interval_s = notifier.watchdog_interval() if interval_s is None else interval_s
        if self.interval_s is not None and not self.interval_s > 0:
            raise ValueError("the watchdog interval must be > 0")
        self.pet_every_s = None if self.interval_s is None else self.interval_s / 2
        self.pets = 0
        self._last_pet: float | None = None
        self._completed = False

    @property
    def enabled(self) -> bool:
        return self.pet_every_s is not None

    def covers_period(self, period_s: float) -> bool:
        """True when ticks every ``period_s`` wall seconds keep the watchdog fed."""
        return self.interval_s is None or period_s < self.interval_s / 2

    def tick_completed(self, now: float) -> bool:
        """Record a completed tick; True when this call pet the watchdog."""
        self._completed = True
        return self.poll(now)

    def poll(self, now: float) -> bool:
        """Pet if a tick completed since the last pet and a pet is due; True if it did."""
        if self.pet_every_s is None or not self._completed:
            return False
        last = self._last_pet
        # A clock that went backwards (a caller mixing time bases) must not silence the
        # watchdog until it catches up: treat it as due.
        if last is not None and last <= now < last + self.pet_every_s:
            return False
        self._last_pet = now
        self._completed = False
        self.pets += 1
        self.notifier.watchdog()
        return True


__all__ = [
    "DEFAULT_SEND_TIMEOUT_S",
    "Notifier",
    "Watchdog",
    "WatchdogGate",
    "socket_address",
    "watchdog_timeout",
]
