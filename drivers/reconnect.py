"""Reconnect with backoff, for every driver: one policy and one link state machine.

Nothing here reads a clock. Attempts are scheduled on the time the loop hands the driver
(``now``, in the loop's unit); the policy is in seconds and the supervisor converts it
with ``time_unit_s`` (seconds per unit of ``now``). I/O deadlines belong to the driver.

States: CLOSED (never opened, or closed) → ``opened()`` → UP. When a read or write finds
the link gone the driver calls ``lost(now, reason)``: the link is disconnected, DOWN, and
the first attempt is due ``wait_s(n)`` later, n being the attempts made since the link
last proved good (0 after a clean open). Each later ``available(now)`` at or past the due
time makes one attempt (the driver's ``connect``); a failed one waits ``wait_s(n)`` more,
and when ``max_attempts`` have been made the link is FAILED: ``available`` raises
``DriverFault`` from then on, so the loop goes SAFE.

When the link has proved good is the driver's call (``proven()``): a serial device after
the handshake of a reconnect, the USB-6009 after the first read or write that works on
the new tasks (creating them proves nothing). Until then a link that fails again keeps
counting its attempts, so a device that connects but never works is still given up on;
``spent`` says that no attempt is left when the link is lost.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass

from drivers.faults import DriverFault


@dataclass(frozen=True)
class ReconnectPolicy:
    """Attempt k + 1 is due ``wait_s(k)`` after failure k (failure 0 is the error that lost
    the link): ``backoff_s · backoff_factor^k``, never more than ``backoff_max_s``.

    Seconds: the supervisor converts them to the unit of ``now``. ``max_attempts = 0``
    makes the first error a DriverFault.
    """

    max_attempts: int = 3
    backoff_s: float = 1.0
    backoff_factor: float = 2.0
    backoff_max_s: float = math.inf

    def __post_init__(self) -> None:
        if self.max_attempts < 0:
            raise ValueError(f"max_attempts must be ≥ 0, got {self.max_attempts}")
        if not (math.isfinite(self.backoff_s) and self.backoff_s >= 0.0):
            raise ValueError(f"backoff_s must be ≥ 0, got {self.backoff_s}")
        if not (math.isfinite(self.backoff_factor) and self.backoff_factor >= 1.0):
            raise ValueError(f"backoff_factor must be ≥ 1, got {self.backoff_factor}")
        if not self.backoff_max_s >= self.backoff_s:
            raise ValueError(
                f"backoff_max_s must be ≥ backoff_s ({self.backoff_s:g}), got {self.backoff_max_s}"
            )

    def wait_s(self, k: int) -> float:
        """Seconds from the k-th failure (k = 0: the lost link) to the next attempt."""
        return min(self.backoff_s * self.backoff_factor**k, self.backoff_max_s)


class LinkState(enum.Enum):
    CLOSED = "closed"
    UP = "up"
    DOWN = "down"  # lost; retried on a later call
    FAILED = "failed"  # attempts spent; every call raises DriverFault


def _spent_reason(sup: LinkSupervisor, exc: BaseException) -> str:
    return (
        f"{sup.device}: link lost ({sup.lost_reason}); "
        f"{sup.attempts} reconnect attempts failed, the last: {exc}"
    )


class LinkSupervisor:
    """The state of one device link and its reconnect schedule.

    ``connect`` makes one attempt and raises one of ``errors`` when it fails (anything
    else propagates); ``disconnect`` releases the link and may be called in any state.
    ``spent_reason`` words the fault when the last attempt has failed.
    """

    def __init__(
        self,
        device: str,
        policy: ReconnectPolicy,
        connect: Callable[[], None],
        disconnect: Callable[[], None],
        *,
        errors: tuple[type[BaseException], ...],
        time_unit_s: float = 1.0,
        spent_reason: Callable[[LinkSupervisor, BaseException], str] = _spent_reason,
    ) -> None:
        if not (math.isfinite(time_unit_s) and time_unit_s > 0.0):
            raise ValueError(f"time_unit_s must be > 0, got {time_unit_s}")
        self.device = device
        self.policy = policy
        self.time_unit_s = float(time_unit_s)
        self._connect = connect
        self._disconnect = disconnect
        self._errors = errors
        self._spent_reason = spent_reason
        self.state = LinkState.CLOSED
        self.attempts = 0  # reconnect attempts since the link last proved good
        self.next_attempt_at = -math.inf
        self.losses = 0
        self.reconnects = 0
        self.lost_reason: str | None = None
        self.fault_reason: str | None = None

    def opened(self) -> None:
        self.state = LinkState.UP
        self.attempts = 0
        self.fault_reason = None

    def closed(self) -> None:
        self.state = LinkState.CLOSED

    def proven(self) -> None:
        """The link works: the next loss starts with the full number of attempts."""
        self.attempts = 0

    @property
    def spent(self) -> bool:
        """No reconnect attempt is left."""
        return self.attempts >= self.policy.max_attempts

    def lost(self, now: float, reason: str) -> None:
        """The link failed at ``now``: disconnect it and schedule the next attempt."""
        self._disconnect()
        if self.state is LinkState.UP:
            self.losses += 1
            self.lost_reason = reason
            self.state = LinkState.DOWN
            self._schedule(now)

    def fail(self, reason: str) -> DriverFault:
        """Declare the link failed for good; returns the fault for the caller to raise."""
        self._disconnect()
        self.state = LinkState.FAILED
        self.fault_reason = reason
        return DriverFault(reason, device=self.device)

    def available(self, now: float) -> bool:
        """Whether the link is up at ``now``, making one reconnect attempt if one is due.

        Raises DriverFault once the attempts are spent (and on every call after).
        """
        if self.state is LinkState.UP:
            return True
        if self.state is LinkState.FAILED:
            raise DriverFault(
                self.fault_reason or f"{self.device}: link failed", device=self.device
            )
        if self.state is LinkState.CLOSED or now < self.next_attempt_at:
            return False
        self.attempts += 1
        try:
            self._connect()
        except self._errors as exc:
            if self.spent:
                raise self.fail(self._spent_reason(self, exc)) from exc
            self._schedule(now)
            return False
        self.state = LinkState.UP
        self.reconnects += 1
        return True

    def _schedule(self, now: float) -> None:
        self.next_attempt_at = now + self.policy.wait_s(self.attempts) / self.time_unit_s


__all__ = ["LinkState", "LinkSupervisor", "ReconnectPolicy"]
