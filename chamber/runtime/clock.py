"""Clocks injected into the loop: the loop owns time, but not the source of it.

Every clock counts seconds of *plant* time from its own origin. Deadlines are absolute
times on that scale, so a loop that sleeps until t0 + k·Ts never drifts, however long a
tick takes.

- ``MonotonicClock``: real time, on ``time.monotonic``.
- ``ScaledClock``: plant time runs ``speed`` times faster than the monotonic clock; the
  deadline t in plant seconds is the monotonic instant m0 + t / speed.
- ``VirtualClock``: no waiting at all; ``sleep_until`` jumps to the deadline. For tests
  and fast-forward: hours of plant time take milliseconds.

``sleep_until`` returns False as soon as the stop signal is set (checked at least every
``slice_s`` of wall time, so SIGTERM stops a loop within a fraction of a tick), True when
the deadline is reached.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Protocol


class StopSignal(Protocol):
    """Anything with ``is_set()``: a threading.Event, for one."""

    def is_set(self) -> bool: ...


class Clock(Protocol):
    def now(self) -> float: ...

    def sleep_until(self, deadline: float, stop: StopSignal | None = None) -> bool: ...


class ScaledClock:
    """Plant time = speed × (monotonic time since construction)."""

    def __init__(
        self,
        speed: float = 1.0,
        *,
        slice_s: float = 0.02,
        monotonic: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError("speed must be a finite number > 0")
        if not slice_s > 0:
            raise ValueError("slice_s must be > 0")
        self.speed = float(speed)
        self.slice_s = float(slice_s)
        self._monotonic = monotonic
        self._sleep = sleep
        self._m0 = monotonic()

    def now(self) -> float:
        return (self._monotonic() - self._m0) * self.speed

    def sleep_until(self, deadline: float, stop: StopSignal | None = None) -> bool:
        # Converted once to a monotonic instant, never accumulated from sleep lengths.
        target = self._m0 + deadline / self.speed
        while True:
            # A plain flag check: the stop signal may be set by a signal handler, which
            # must never wait on a lock the interrupted code holds.
            if stop is not None and stop.is_set():
                return False
            remaining = target - self._monotonic()
            if remaining <= 0.0:
                return True
            self._sleep(min(remaining, self.slice_s))


class MonotonicClock(ScaledClock):
    """Real time."""

    def __init__(
        self,
        *,
        slice_s: float = 0.02,
        monotonic: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        super().__init__(1.0, slice_s=slice_s, monotonic=monotonic, sleep=sleep)


class VirtualClock:
    """Time advances only when told to: by ``sleep_until`` (instantly) or ``advance``."""

    def __init__(self, start: float = 0.0) -> None:
        self._t = float(start)

    def now(self) -> float:
        return self._t

    def sleep_until(self, deadline: float, stop: StopSignal | None = None) -> bool:
        if stop is not None and stop.is_set():
            return False
        self._t = max(self._t, float(deadline))
        return True

    def advance(self, dt: float) -> None:
        """Let dt seconds pass, as a slow computation would."""
        if dt < 0:
            raise ValueError("a clock does not run backwards")
        self._t += dt


__all__ = ["Clock", "MonotonicClock", "ScaledClock", "StopSignal", "VirtualClock"]
