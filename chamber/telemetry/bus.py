"""The hand-off from the loop to the sinks: a bounded queue and one thread.

The loop calls ``submit`` (never blocks: a full queue drops the item and counts it); the
bus thread hands every item to every sink in order, timing each sink. A sink that raises
is counted and kept (a full disk may empty, a router may come back); one that keeps
failing cannot slow the loop down, only fill the queue, whose overflow is dropped.

Faults are also reported, to ``report(name, problem)`` (chamber.runtime.health): after every
``open`` and ``write`` that raised (the exception's text), or while the sink's optional
``fault`` attribute names a problem it handles without raising (a zenoh session that
could not open); ``report(name, None)`` once such a sink works again. The queue reports
as ``queue`` while items are being dropped, and clears after ``drop_quiet_s`` without a
drop. Reports run on the bus thread (``open`` in ``start``'s caller).
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from chamber.runtime.loop import Tick


@dataclass(frozen=True)
class Item:
    """One thing to publish: a tick, an event, a config or status snapshot."""

    kind: str  # "tick", "event", "config", "status"
    tick: Tick | None = None
    data: dict[str, Any] = field(default_factory=dict)


class Sink(Protocol):
    name: str

    def open(self) -> None: ...

    def write(self, item: Item) -> None: ...

    def close(self) -> None: ...


Report = Callable[[str, str | None], None]

# The queue's fault clears after this long (wall seconds) without a dropped item.
DROP_QUIET_S = 60.0


@dataclass
class SinkStats:
    name: str
    items: int = 0
    errors: int = 0
    last_error: str | None = None
    fault: str | None = None  # the problem reported last, while it lasts
    cost_ns: list[int] = field(default_factory=list)  # the most recent costs

    def summary(self) -> dict[str, Any]:
        c = np.asarray(self.cost_ns[-1000:], dtype=float) / 1e3
        return {
            "name": self.name,
            "items": self.items,
            "errors": self.errors,
            "last_error": self.last_error,
            "cost_us_median": float(np.median(c)) if c.size else None,
            "cost_us_p99": float(np.percentile(c, 99)) if c.size else None,
        }


_STOP = Item("stop")


class Bus:
    def __init__(
        self,
        sinks: Sequence[Sink],
        maxsize: int = 4096,
        *,
        report: Report | None = None,
        drop_quiet_s: float = DROP_QUIET_S,
    ) -> None:
        self.sinks = list(sinks)
        self.q: queue.Queue[Item] = queue.Queue(maxsize=maxsize)
        self.maxsize = maxsize
        self.dropped = 0
        self.submitted = 0
        self.stats = [SinkStats(s.name) for s in self.sinks]
        self.report = report
        self.drop_quiet_s = float(drop_quiet_s)
        self._dropped_seen = 0
        self._dropped_at = 0.0  # monotonic time of the last drop seen
        self._drop_fault = False
        self._thread = threading.Thread(target=self._run, name="telemetry", daemon=True)
        self._started = False
        self._closing = False

    def start(self) -> None:
        for sink, st in zip(self.sinks, self.stats, strict=True):
            try:
                sink.open()
            except Exception as exc:  # a sink that cannot open does not stop the service
                st.errors += 1
                st.last_error = f"open: {type(exc).__name__}: {exc}"
                self._judge(sink, st, _text(exc))
            else:
                self._judge(sink, st, None)
        self._thread.start()
        self._started = True

    def submit(self, item: Item) -> bool:
        """Hand an item over without blocking; False (and counted) if the queue is full."""
        self.submitted += 1
        try:
            self.q.put_nowait(item)
        except queue.Full:
            self.dropped += 1
            return False
        return True

    def _run(self) -> None:
        while True:
            item = self.q.get()
            if self._closing:
                return
            if item is _STOP:
                # What was queued behind the stop, the reports' own status items among
                # them (a fault that cleared on the last items), still goes out: at most
                # a queue's worth, so that a producer that keeps going cannot hold it.
                for _ in range(self.maxsize):
                    try:
                        late = self.q.get_nowait()
                    except queue.Empty:
                        return
                    if self._closing:
                        return
                    if late is not _STOP:
                        self._deliver(late)
                return
            self._deliver(item)

    def _deliver(self, item: Item) -> None:
        for sink, st in zip(self.sinks, self.stats, strict=True):
            t0 = time.perf_counter_ns()
            raised: str | None = None
            try:
                sink.write(item)
            except Exception as exc:
                st.errors += 1
                st.last_error = f"{type(exc).__name__}: {exc}"
                raised = _text(exc)
            else:
                st.items += 1
            cost = time.perf_counter_ns() - t0
            if len(st.cost_ns) >= 4096:
                del st.cost_ns[:2048]
            st.cost_ns.append(cost)
            if self.report is not None:
                self._judge(sink, st, raised)
        if self.report is not None:
            self._judge_queue()

    def _judge(self, sink: Sink, st: SinkStats, raised: str | None) -> None:
        """Report a sink that failed now, or is known to be failing, or just recovered."""
        problem = raised if raised is not None else _fault_of(sink)
        if problem is None and st.fault is None:
            return  # healthy and was: the common case costs one attribute lookup
        st.fault = problem
        if self.report is not None:
            self.report(st.name, problem)

    def _judge_queue(self) -> None:
        assert self.report is not None
        dropped = self.dropped
        now = time.monotonic()
        if dropped != self._dropped_seen:
            self._dropped_seen, self._dropped_at, self._drop_fault = dropped, now, True
            self.report(
                "queue",
                f"{dropped} item(s) dropped so far: the queue of {self.maxsize} was full "
                "(a sink falls behind)",
            )
        elif self._drop_fault and now - self._dropped_at >= self.drop_quiet_s:
            self._drop_fault = False
            self.report("queue", None)

    def close(self, timeout_s: float = 10.0) -> None:
        """Deliver what is queued (within timeout_s), then close every sink."""
        if self._started:
            deadline = time.monotonic() + timeout_s
            while True:
                try:
                    self.q.put(_STOP, timeout=0.1)
                    break
                except queue.Full:
                    if time.monotonic() > deadline:
                        break
            self._thread.join(max(0.0, deadline - time.monotonic()))
        # A sink still stuck past the deadline gets nothing more once it returns: the
        # sinks are closed below and must not be written to after that.
        self._closing = True
        for sink, st in zip(self.sinks, self.stats, strict=True):
            try:
                sink.close()
            except Exception as exc:
                st.errors += 1
                st.last_error = f"close: {type(exc).__name__}: {exc}"


def _text(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def _fault_of(sink: Sink) -> str | None:
    fault = getattr(sink, "fault", None)
    return None if fault is None else str(fault)


__all__ = ["DROP_QUIET_S", "Bus", "Item", "Report", "Sink", "SinkStats"]
