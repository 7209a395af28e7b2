"""chamber.runtime.health: a runtime fault is said when it starts, repeated at most once a
``repeat_s`` while it is still reported, and said again when it clears; ``active()`` and
``sources()`` are what the status payload and the status line show.

The clock is a list the test moves; the wall clock a fixed number.
"""

from __future__ import annotations

import threading
from typing import Any

import pytest

from chamber.runtime.health import REPEAT_S, Health

WALL = 1_750_000_000.0


def _health(**kw: Any) -> tuple[Health, list[str], list[list[dict[str, Any]]], list[float]]:
    said: list[str] = []
    changes: list[list[dict[str, Any]]] = []
    t = [0.0]
    health = Health(
        said.append, clock=lambda: t[0], wall=lambda: WALL + t[0], on_change=changes.append, **kw
    )
    return health, said, changes, t


def test_health_says_a_fault_once_repeats_it_at_most_once_a_period_and_clears_it() -> None:
    said: list[str] = []
    changes: list[list[dict[str, Any]]] = []
    t = [0.0]
    health = Health(
        said.append,
        effects={"a": "it costs"},
        repeat_s=60.0,
        clock=lambda: t[0],
        on_change=changes.append,
    )
    for second in range(0, 200, 10):
        t[0] = float(second)
        health.set("a", "broken")
    assert said == [
        "warning: a: broken; it costs",
        "warning: a: broken (for 60 s); it costs",
        "warning: a: broken (for 2 min); it costs",
        "warning: a: broken (for 3 min); it costs",
    ]
    assert health.sources() == ["a"] and len(changes) == 1
    health.set("a", None)
    health.set("a", None)  # nothing to clear any more: nothing said
    assert said[-1] == "cleared: a works again (after 3 min)"
    assert health.active() == [] and changes[-1] == []


def test_the_default_repeat_is_a_minute() -> None:
    assert REPEAT_S == 60.0
    health, said, _, t = _health()
    assert health.repeat_s == REPEAT_S
    health.set("disk", "full")
    t[0] = 59.0
    health.set("disk", "full")
    t[0] = 60.0
    health.set("disk", "full")
    assert said == ["warning: disk: full", "warning: disk: full (for 60 s)"]


def test_a_fault_no_longer_reported_is_not_repeated() -> None:
    # Repeats are driven by the reports: a part that stopped trying says nothing more.
    health, said, _, t = _health(repeat_s=10.0)
    health.set("a", "broken")
    t[0] = 3600.0
    assert said == ["warning: a: broken"]
    health.set("a", "broken")  # reported again, an hour on: one repeat, with its age
    assert said == ["warning: a: broken", "warning: a: broken (for 60 min)"]


def test_a_clear_of_a_source_that_never_failed_says_nothing() -> None:
    health, said, changes, _ = _health()
    health.set("a", None)
    assert said == [] and changes == [] and health.lines == 0


def test_each_source_has_its_own_effect_and_its_own_age() -> None:
    health, said, _, t = _health(effects={"mcap": "the log misses it", "state": ""})
    health.set("mcap", "no space")
    t[0] = 30.0
    health.set("state", "read-only")  # an empty effect adds nothing
    t[0] = 8000.0
    health.set("mcap", None)
    health.set("state", None)
    assert said == [
        "warning: mcap: no space; the log misses it",
        "warning: state: read-only",
        "cleared: mcap works again (after 2.2 h)",
        "cleared: state works again (after 2.2 h)",
    ]


def test_active_lists_the_faults_oldest_first_with_their_latest_problem() -> None:
    health, _, changes, t = _health()
    health.set("zenoh", "port taken")
    t[0] = 5.0
    health.set("mcap", "no space")
    t[0] = 7.0
    health.set("zenoh", "address in use")  # the same fault, reworded: no change event
    assert health.sources() == ["zenoh", "mcap"]
    assert health.active() == [
        {"source": "zenoh", "problem": "address in use", "since": WALL},
        {"source": "mcap", "problem": "no space", "since": WALL + 5.0},
    ]
    # on_change: once per start and once per clear, with the new active() each time.
    assert [[f["source"] for f in c] for c in changes] == [["zenoh"], ["zenoh", "mcap"]]
    health.set("zenoh", None)
    assert [f["source"] for f in changes[-1]] == ["mcap"]
    assert (health.started, health.lines) == (2, 3)


@pytest.mark.parametrize(
    ("seconds", "age"),
    [(0.0, "0 s"), (119.0, "119 s"), (120.0, "2 min"), (7199.0, "120 min"), (7200.0, "2.0 h")],
)
def test_ages_are_said_in_seconds_minutes_or_hours(seconds: float, age: str) -> None:
    health, said, _, t = _health()
    health.set("a", "broken")
    t[0] = seconds
    health.set("a", None)
    assert said[-1] == f"cleared: a works again (after {age})"


def test_on_change_may_report_again_without_a_deadlock() -> None:
    # Publishing a change may itself fail and report: on_change runs outside the lock.
    said: list[str] = []
    health: Health

    def publish(active: list[dict[str, Any]]) -> None:
        if active and active[0]["source"] == "a":
            health.set("zenoh", "cannot publish")

    health = Health(said.append, clock=lambda: 0.0, on_change=publish)
    done = threading.Event()

    def report() -> None:
        health.set("a", "broken")
        done.set()

    threading.Thread(target=report, daemon=True).start()
    assert done.wait(5.0), "Health.set deadlocked when on_change reported"
    assert health.sources() == ["a", "zenoh"]
