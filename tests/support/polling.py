"""Waiting on the wall clock for something another thread or process does (a zenoh sample
arriving, a liveliness token going away): poll a condition until it holds or the time is
up. For realtime tests only."""

from __future__ import annotations

import time
from collections.abc import Callable

WAIT_S = 5.0  # how long a loopback exchange may take before the test gives up


def wait_for(predicate: Callable[[], bool], timeout_s: float = WAIT_S) -> bool:
    """Whether ``predicate()`` came to hold within ``timeout_s`` (polled every 10 ms)."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True
