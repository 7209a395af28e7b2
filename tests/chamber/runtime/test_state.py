"""chamber.runtime.state: the state file as it is written and read back, the writer off
the loop's thread, and the start decision of the power-fail policy.

Crashes between the write and the rename, a save that fails under a running writer and
corrupt files met by a starting service are the fault suite's
(tests/system/test_faults_state.py); here: what is written, what a load returns and why,
and every branch of ``decide_start``.
"""

from __future__ import annotations

import json
import math
import threading
from pathlib import Path
from typing import Any

import pytest

from chamber.runtime.state import (
    SCHEMA,
    PowerFailPolicy,
    StartDecision,
    StateStore,
    StateWriter,
    decide_start,
)

NOW = 1_750_000_000.0


def _unclean(mode: str = "run", ago: float = 60.0, **keys: Any) -> dict[str, Any]:
    return {"mode": mode, "setpoint": [24.0], "wall_time": NOW - ago, "clean_exit": False} | keys


# --------------------------------------------------------------------------- the file


def test_a_saved_state_loads_back_with_its_schema_in_one_compact_line(tmp_path: Path) -> None:
    store = StateStore(tmp_path / "var" / "state.json")  # the directory is made on save
    store.save({"mode": "run", "setpoint": [24.0], "u_applied": [0.25]})
    text = (tmp_path / "var" / "state.json").read_text(encoding="utf-8")
    assert "\n" not in text and " " not in text
    assert json.loads(text) == {"mode": "run", "setpoint": [24.0], "u_applied": [0.25], "schema": 1}
    assert store.load() == json.loads(text) and store.warning is None
    assert SCHEMA == 1
    assert [p.name for p in (tmp_path / "var").iterdir()] == ["state.json"]  # no temp file


def test_a_new_save_replaces_the_old_state_whole(tmp_path: Path) -> None:
    store = StateStore(tmp_path / "state.json")
    store.save({"mode": "run", "program": {"name": "anneal", "step": 3}})
    store.save({"mode": "monitor"})
    assert store.load() == {"mode": "monitor", "schema": 1}


def test_no_file_is_no_state_and_no_warning(tmp_path: Path) -> None:
    store = StateStore(tmp_path / "state.json")
    assert store.load() is None and store.warning is None


def test_a_path_that_cannot_be_read_is_no_state_with_a_warning(tmp_path: Path) -> None:
    (tmp_path / "state.json").mkdir()
    store = StateStore(tmp_path / "state.json")
    assert store.load() is None
    assert store.warning == f"{tmp_path / 'state.json'}: cannot read state: Is a directory"


def test_a_value_json_cannot_hold_is_refused_and_the_old_state_kept(tmp_path: Path) -> None:
    store = StateStore(tmp_path / "state.json")
    store.save({"mode": "run", "seq": 1})
    with pytest.raises(ValueError):
        store.save({"mode": "run", "setpoint": [math.nan]})  # strict JSON has no NaN
    assert store.load() == {"mode": "run", "seq": 1, "schema": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["state.json"]


# --------------------------------------------------------------------------- the writer


class _Store(StateStore):
    """A store whose saves are recorded, and fail while ``failing`` is set."""

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self.saved: list[dict[str, Any]] = []
        self.failing = threading.Event()
        self.gate = threading.Event()  # a save waits for it
        self.gate.set()

    def save(self, state: dict[str, Any]) -> None:
        assert self.gate.wait(5.0)
        if self.failing.is_set():
            raise OSError(28, "No space left on device")
        self.saved.append(state)
        super().save(state)


def test_the_writer_keeps_only_the_latest_state_and_close_flushes_the_final_one(
    tmp_path: Path,
) -> None:
    store = _Store(tmp_path / "state.json")
    store.gate.clear()  # the writer's first save waits: the loop goes on submitting
    writer = StateWriter(store, min_interval_s=0.0)
    writer.submit({"seq": 1})
    for seq in range(2, 50):
        writer.submit({"seq": seq})
    store.gate.set()
    writer.close({"seq": 99, "clean_exit": True})
    seqs = [s["seq"] for s in store.saved]
    assert seqs[-1] == 99 and len(seqs) <= 3  # never a backlog: latest wins
    assert seqs == sorted(seqs)
    assert store.load() == {"seq": 99, "clean_exit": True, "schema": 1}
    assert writer.errors == 0 and writer.last_error is None


def test_the_writer_reports_a_failing_save_and_once_when_it_works_again(tmp_path: Path) -> None:
    store = _Store(tmp_path / "state.json")
    store.failing.set()
    reports: list[str | None] = []
    done = threading.Event()

    def report(problem: str | None) -> None:
        reports.append(problem)
        done.set()

    writer = StateWriter(store, min_interval_s=0.0, report=report)
    for seq in (1, 2):
        done.clear()
        writer.submit({"seq": seq})
        assert done.wait(5.0)
    store.failing.clear()
    done.clear()
    writer.submit({"seq": 3})
    assert done.wait(5.0)
    writer.submit({"seq": 4})
    writer.close()
    why = f"cannot save the state to {str(tmp_path / 'state.json')!r}: No space left on device"
    assert reports == [why, why, None]  # every failure said, the recovery once
    assert writer.errors == 2 and "No space left" in (writer.last_error or "")
    assert store.load() == {"seq": 4, "schema": 1}


# --------------------------------------------------------------------------- the start


POLICY_RESUME = PowerFailPolicy("resume", 300.0)
POLICY_SAFE = PowerFailPolicy("safe")


@pytest.mark.parametrize(
    "saved",
    [None, {"mode": "run", "wall_time": NOW - 1e6, "clean_exit": True}],
    ids=["no-file", "clean-exit"],
)
def test_without_an_unclean_stop_the_configured_start_mode_applies(
    saved: dict[str, Any] | None,
) -> None:
    for policy in (POLICY_SAFE, POLICY_RESUME):
        decision = decide_start(saved, "monitor", policy, wall=lambda: NOW)
        assert decision == StartDecision("monitor", None, None, None)


@pytest.mark.parametrize("mode", ["run", "manual"])
def test_resume_within_the_outage_restores_the_saved_state(mode: str) -> None:
    saved = _unclean(mode, ago=300.0)  # exactly max_outage: still resumed
    decision = decide_start(saved, "monitor", POLICY_RESUME, wall=lambda: NOW)
    assert decision == StartDecision(mode, saved, None, 300.0)


def test_resume_after_a_longer_outage_starts_safe_saying_why() -> None:
    decision = decide_start(_unclean(ago=301.0), "run", POLICY_RESUME, wall=lambda: NOW)
    assert (decision.mode, decision.restored, decision.outage_s) == ("safe", None, 301.0)
    assert decision.alarm == (
        "the service stopped uncleanly 301 s ago while in run "
        "(longer than the 300 s the policy resumes after)"
    )


def test_the_safe_policy_starts_safe_after_any_unclean_stop() -> None:
    decision = decide_start(_unclean(ago=2.0), "run", POLICY_SAFE, wall=lambda: NOW)
    assert decision.mode == "safe" and decision.restored is None
    assert decision.alarm == (
        "the service stopped uncleanly 2 s ago while in run (the policy is to stay safe)"
    )


@pytest.mark.parametrize(
    ("saved_mode", "mode"),
    [("monitor", "monitor"), ("safe", "safe"), ("turbo", "safe"), (None, "safe")],
)
def test_an_unclean_stop_in_a_mode_that_drives_nothing_starts_in_it_without_alarm(
    saved_mode: str | None, mode: str
) -> None:
    saved = _unclean(ago=10.0)
    if saved_mode is None:
        del saved["mode"]
    else:
        saved["mode"] = saved_mode
    decision = decide_start(saved, "run", POLICY_RESUME, wall=lambda: NOW)
    assert decision == StartDecision(mode, None, None, 10.0)


@pytest.mark.parametrize(
    ("wall_time", "alarm"),
    [
        ("missing", "the saved state has no time"),
        ("yesterday", "the saved state has no time"),
        (math.nan, "the outage cannot be measured"),
        (NOW + 3600.0, "the outage cannot be measured"),  # the clock was set back an hour
    ],
    ids=["missing", "not-a-number", "nan", "clock-behind"],
)
def test_an_outage_that_cannot_be_measured_starts_safe(wall_time: Any, alarm: str) -> None:
    saved = _unclean()
    if wall_time == "missing":
        del saved["wall_time"]
    else:
        saved["wall_time"] = wall_time
    decision = decide_start(saved, "run", POLICY_RESUME, wall=lambda: NOW)
    assert decision == StartDecision("safe", None, alarm, None)


def test_a_clock_a_second_behind_counts_as_no_outage() -> None:
    # Two clocks a little apart (the state written just before a fast reboot).
    saved = _unclean(ago=-0.8)
    decision = decide_start(saved, "monitor", POLICY_RESUME, wall=lambda: NOW)
    assert decision == StartDecision("run", saved, None, 0.0)
