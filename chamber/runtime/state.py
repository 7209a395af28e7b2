"""The service's persistent state, written atomically, and the power-fail policy.

The file says what the loop was doing (mode, set-point, controller, last applied input)
and when, by the wall clock (monotonic time does not survive a reboot). It is written to
a temporary file in the same directory, fsynced, renamed over the old one and the
directory fsynced: a crash at any point leaves either the old state or the new one,
never a torn file. A file that cannot be parsed is treated as absent, with a warning.

On start (``decide_start``): no file, or a clean exit, starts in the configured start
mode. An unclean end (power cut, SIGKILL, crash) resumes the saved mode only when the
policy is ``resume`` and the outage was at most ``max_outage``; otherwise the loop starts
SAFE with a ``power_fail`` alarm for the operator to acknowledge.
"""

from __future__ import annotations

import json
import os
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

SCHEMA = 1


class StateStore:
    """Atomic JSON state file."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.warning: str | None = None

    def load(self) -> dict[str, Any] | None:
        try:
            text = self.path.read_bytes().decode("utf-8", errors="replace")
        except FileNotFoundError:
            return None
        except OSError as exc:
            self.warning = f"{self.path}: cannot read state: {exc.strerror or exc}"
            return None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            self.warning = f"{self.path}: state file is corrupt ({exc.msg}); ignored"
            return None
        if not isinstance(data, dict) or data.get("schema") != SCHEMA:
            self.warning = f"{self.path}: state file has an unknown schema; ignored"
            return None
        return data

    def save(self, state: dict[str, Any]) -> None:
        data = dict(state, schema=SCHEMA)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", dir=self.path.parent)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                json.dump(data, fh, allow_nan=False, separators=(",", ":"))
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        try:
            dfd = os.open(self.path.parent, os.O_RDONLY)
        except OSError:
            return
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


class StateWriter:
    """Writes the latest state off the loop's thread (latest wins; never blocks a tick).

    A save that fails is counted (``errors``, ``last_error``) and, with ``report``, said:
    ``report(problem)`` after every failed save, ``report(None)`` after the first save
    that works again (chamber.runtime.health; called on the writer's thread).
    """

    def __init__(
        self,
        store: StateStore,
        min_interval_s: float = 1.0,
        *,
        report: Callable[[str | None], None] | None = None,
    ) -> None:
        self.store = store
        self.min_interval_s = min_interval_s
        self.report = report
        self._failing = False
        self._pending: dict[str, Any] | None = None
        self._cv = threading.Condition()
        self._closed = False
        self.errors = 0
        self.last_error: str | None = None
        self._thread = threading.Thread(target=self._run, name="state-writer", daemon=True)
        self._thread.start()

    def submit(self, state: dict[str, Any]) -> None:
        with self._cv:
            self._pending = state
            self._cv.notify()

    def _run(self) -> None:
        last = 0.0
        while True:
            with self._cv:
                while self._pending is None and not self._closed:
                    self._cv.wait()
                if self._pending is None and self._closed:
                    return
                wait = self.min_interval_s - (time.monotonic() - last)
                if wait > 0 and not self._closed:
                    self._cv.wait(wait)
                state, self._pending = self._pending, None
            if state is None:
                continue
            try:
                self.store.save(state)
            except (OSError, TypeError, ValueError) as exc:
                self.errors += 1
                self.last_error = str(exc)
                self._failing = True
                if self.report is not None:
                    why = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
                    self.report(f"cannot save the state to {str(self.store.path)!r}: {why}")
            else:
                if self._failing:
                    self._failing = False
                    if self.report is not None:
                        self.report(None)
            last = time.monotonic()

    def close(self, final: dict[str, Any] | None = None) -> None:
        """Flush: the final state (if given) is on disk when this returns."""
        with self._cv:
            if final is not None:
                self._pending = final
            self._closed = True
            self._cv.notify()
        self._thread.join(timeout=10.0)


@dataclass(frozen=True)
class PowerFailPolicy:
    policy: str = "safe"  # "safe" or "resume"
    max_outage_s: float = 0.0


@dataclass(frozen=True)
class StartDecision:
    mode: str  # "run", "manual", "monitor" or "safe"
    restored: dict[str, Any] | None  # the saved state to resume from, if resuming
    alarm: str | None  # why the loop starts SAFE, if it does
    outage_s: float | None


def decide_start(
    saved: dict[str, Any] | None,
    start_mode: str,
    policy: PowerFailPolicy,
    wall: Callable[[], float] = time.time,
) -> StartDecision:
    if saved is None or saved.get("clean_exit", False):
        return StartDecision(start_mode, None, None, None)
    try:
        outage = wall() - float(saved["wall_time"])
    except (KeyError, TypeError, ValueError):
        return StartDecision("safe", None, "the saved state has no time", None)
    if not outage >= -1.0:  # NaN, or the clock was set back (RTC lost, no NTP yet)
        return StartDecision("safe", None, "the outage cannot be measured", None)
    outage = max(0.0, outage)
    mode = str(saved.get("mode", "safe"))
    if mode not in ("run", "manual"):
        return StartDecision(mode if mode in ("monitor", "safe") else "safe", None, None, outage)
    if policy.policy == "resume" and outage <= policy.max_outage_s:
        return StartDecision(mode, saved, None, outage)
    why = f"the service stopped uncleanly {outage:.0f} s ago while in {mode}" + (
        f" (longer than the {policy.max_outage_s:g} s the policy resumes after)"
        if policy.policy == "resume"
        else " (the policy is to stay safe)"
    )
    return StartDecision("safe", None, why, outage)


__all__ = ["PowerFailPolicy", "StartDecision", "StateStore", "StateWriter", "decide_start"]
