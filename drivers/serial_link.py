"""Error book-keeping shared by the serial drivers (reconnect is drivers.reconnect).

``ErrorBook`` counts every rejected reply by kind (``timeout``, ``partial``,
``checksum``, ``garbage``, ``wrong_type``, ``bad_field``, ``stale``, ``device_error``,
``link``) and the run of consecutive failed exchanges that turns into a fault.
"""

from __future__ import annotations

from collections import Counter


class ErrorBook:
    """Rejected replies by kind, and the run of consecutive failed exchanges."""

    def __init__(self, fault_after: int) -> None:
        if fault_after < 1:
            raise ValueError("fault_after must be >= 1")
        self.fault_after = fault_after
        self.counts: Counter[str] = Counter()
        self.consecutive_failures = 0
        self.last_error: str | None = None

    def reject(self, kind: str, detail: str) -> None:
        self.counts[kind] += 1
        self.last_error = f"{kind}: {detail}"

    def exchange_ok(self) -> None:
        self.consecutive_failures = 0

    def exchange_failed(self) -> bool:
        """Record a failed exchange; True when the run has reached ``fault_after``."""
        self.consecutive_failures += 1
        return self.consecutive_failures >= self.fault_after

    @property
    def total(self) -> int:
        return sum(self.counts.values())


__all__ = ["ErrorBook"]
