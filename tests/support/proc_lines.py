"""Subprocesses of the tests: `chamber` started as the service runs it (``chamber_process``;
any other command so, ``piped_process``), and a subprocess's stdout lines, read on a
thread, so that a test can wait for them with a timeout (``ProcLines``)."""

from __future__ import annotations

import contextlib
import os
import queue
import subprocess
import threading
import time
from collections.abc import Callable, Iterator

from support import CHAMBER, ROOT


def service_env() -> dict[str, str]:
    """This environment, unbuffered, without systemd's notify socket and watchdog (a test
    run under systemd must not have its children talk to the manager)."""
    env = {k: v for k, v in os.environ.items() if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC")}
    env["PYTHONUNBUFFERED"] = "1"
    return env


@contextlib.contextmanager
def piped_process(*cmd: str, timeout_s: float = 20.0) -> Iterator[subprocess.Popen[str]]:
    """``CMD`` from the repository root, stdout and stderr piped as text, in
    ``service_env()``; on the way out killed if it still runs, reaped (within
    ``timeout_s``) and its pipes closed."""
    proc = subprocess.Popen(
        list(cmd),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=service_env(),
        cwd=ROOT,
    )
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=timeout_s)
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()


def chamber_process(
    *args: str, timeout_s: float = 20.0
) -> contextlib.AbstractContextManager[subprocess.Popen[str]]:
    """`chamber ARGS` as ``piped_process`` runs a command."""
    return piped_process(CHAMBER, *args, timeout_s=timeout_s)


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
