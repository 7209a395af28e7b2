"""The service's runtime faults in one registry: what fails without stopping the loop.

The loop keeps control whatever its outputs do, so a telemetry session that cannot
listen, a full disk under the MCAP or CSV log, or a state file that cannot be written
(power-fail recovery then silently off) does not stop it. Counting such a failure is not
enough: it must be said. Every part that can fail this way reports into one ``Health``:
``set(source, problem)`` each time it fails, ``set(source, None)`` once it works again.
The telemetry bus reports for every sink and for its queue, the state writer for the
state file, the service for its CSV tick log.

What it says, through ``say`` (the service prefixes ``chamber: <id>: `` and writes it to
stderr, that is the journal):

    warning: SOURCE: PROBLEM; EFFECT                   when a fault starts
    warning: SOURCE: PROBLEM (for 3 min); EFFECT       again while it is still reported,
                                                       at most once every ``repeat_s``
    cleared: SOURCE works again (after 3 min)          when it clears

Repeats are driven by the reports themselves: a failing part reports on every attempt
(every tick for the sinks), so a fault that lasts is repeated once a ``repeat_s`` and one
that is no longer reported is not. ``active()`` is what the status payload carries as
``faults``, ``sources()`` what the status line shows; ``on_change`` is called with the
new ``active()`` after a fault starts or clears (outside the lock: it may publish, and
publishing may report).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

# At most one line a minute for a fault that lasts.
REPEAT_S = 60.0


@dataclass
class _Fault:
    problem: str
    started: float  # on ``clock``
    said: float  # on ``clock``: when the last line about it went out
    since: float  # wall time (epoch seconds), for the status payload


def _ago(seconds: float) -> str:
    if seconds < 120.0:
        return f"{seconds:.0f} s"
    if seconds < 7200.0:
        return f"{seconds / 60.0:.0f} min"
    return f"{seconds / 3600.0:.1f} h"


class Health:
    """Active faults by source, with the lines that announce, repeat and clear them.

    ``clock`` measures how long a fault lasts and when to repeat it (monotonic wall time
    by default; a test passes its own). ``effects`` says, per source, what the fault
    costs (appended to its warning lines). Thread-safe: sources report from the loop,
    the telemetry thread and the state writer's thread.
    """

    def __init__(
        self,
        say: Callable[[str], None],
        *,
        effects: Mapping[str, str] | None = None,
        repeat_s: float = REPEAT_S,
        clock: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
        on_change: Callable[[list[dict[str, Any]]], None] | None = None,
    ) -> None:
        self._say = say
        self.effects = dict(effects or {})
        self.repeat_s = float(repeat_s)
        self._clock = clock
        self._wall = wall
        self.on_change = on_change
        self._faults: dict[str, _Fault] = {}
        self._lock = threading.Lock()
        self.started = 0  # faults begun, over the run
        self.lines = 0  # lines said

    def set(self, source: str, problem: str | None) -> None:
        """``source`` failed just now with ``problem``, or (None) works again."""
        line: str | None = None
        changed = False
        with self._lock:
            now = self._clock()
            fault = self._faults.get(source)
            if problem is None:
                if fault is not None:
                    del self._faults[source]
                    line = f"cleared: {source} works again (after {_ago(now - fault.started)})"
                    changed = True
            elif fault is None:
                self._faults[source] = _Fault(problem, now, now, self._wall())
                self.started += 1
                line = f"warning: {source}: {problem}{self._effect(source)}"
                changed = True
            else:
                fault.problem = problem
                if now - fault.said >= self.repeat_s:
                    fault.said = now
                    line = (
                        f"warning: {source}: {problem} (for {_ago(now - fault.started)})"
                        f"{self._effect(source)}"
                    )
            if line is not None:
                self.lines += 1
        if line is not None:
            self._say(line)
        if changed and self.on_change is not None:
            self.on_change(self.active())

    def _effect(self, source: str) -> str:
        effect = self.effects.get(source)
        return f"; {effect}" if effect else ""

    def active(self) -> list[dict[str, Any]]:
        """The faults now, oldest first: ``{"source", "problem", "since"}`` (epoch s)."""
        with self._lock:
            items = sorted(self._faults.items(), key=lambda kv: kv[1].started)
            return [{"source": k, "problem": f.problem, "since": f.since} for k, f in items]

    def sources(self) -> list[str]:
        """The failing sources, oldest first."""
        return [f["source"] for f in self.active()]


__all__ = ["REPEAT_S", "Health"]
