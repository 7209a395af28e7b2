"""A subprocess's stdout lines, read on a thread, so a test can wait for them with a
timeout (the service tests that start `chamber run` or a child process)."""

from __future__ import annotations

import queue
import subprocess
import threading
import time
from collections.abc import Callable


class ProcLines:
    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.q: queue.Queue[str | None] = queue.Queue()
        assert proc.stdout is not None
        stream = proc.stdout

        def pump() -> None:
            for line in stream:
                self.q.put(line)
            self.q.put(None)

        threading.Thread(target=pump, daemon=True).start()

    def collect(self, until: Callable[[list[str]], bool], timeout: float) -> list[str]:
        """Lines until ``until(lines so far)`` holds, the stream ends or the time is up."""
        got: list[str] = []
        end = time.monotonic() + timeout
        while not until(got):
            remaining = end - time.monotonic()
            if remaining <= 0:
                break
            try:
                # Short waits: ``until`` may be a deadline of its own.
                line = self.q.get(timeout=min(remaining, 0.05))
            except queue.Empty:
                continue
            if line is None:
                break
            got.append(line)
        return got

    def until_line(self, pred: Callable[[str], bool], timeout: float) -> list[str]:
        """Lines up to the first one ``pred`` accepts; AssertionError when none comes."""
        got = self.collect(lambda lines: bool(lines) and pred(lines[-1]), timeout)
        if not got or not pred(got[-1]):
            raise AssertionError(f"timed out; got {got!r}")
        return got

    def rest(self, timeout: float) -> list[str]:
        """Every line until the stream ends (queue.Empty if it does not within timeout)."""
        got: list[str] = []
        end = time.monotonic() + timeout
        while True:
            line = self.q.get(timeout=max(end - time.monotonic(), 0.01))
            if line is None:
                return got
            got.append(line)
