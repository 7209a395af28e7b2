"""SIGTERM and SIGINT while the service runs: its one signal handler.

The first signal sets the stop flag: the loop finishes its tick and stops the clean way
(outputs safe, logs closed), and the signal's name goes into the summary line. A second
one while stopping raises KeyboardInterrupt; the outputs are made safe on that path too.
Python delivers signals to the main thread only, so elsewhere (a test running the service
in a thread) installing does nothing.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


class Signals:
    """The stop flag the signals set, and the name of the first that came."""

    def __init__(self, stop: threading.Event) -> None:
        self.stop = stop
        self.name: str | None = None

    def handle(self, signum: int, frame: FrameType | None) -> None:
        if self.stop.is_set():
            raise KeyboardInterrupt
        self.name = signal.Signals(signum).name
        self.stop.set()

    @contextmanager
    def installed(self) -> Iterator[None]:
        """The handler for the block; the previous handlers again after it."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        previous = {s: signal.signal(s, self.handle) for s in STOP_SIGNALS}
        try:
            yield
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)


__all__ = ["STOP_SIGNALS", "Signals"]
