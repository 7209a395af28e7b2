"""The state file under faults: a crash or a SIGKILL between the write and the rename, a
save that fails, a corrupt or foreign file, a start that fails. The previous state (or the
new one) is always whole, a bad file is a warning and the configured start mode applies,
and a failed start never marks an unclean stop as clean.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from support import ROOT
from support.service_run import emulated_with_state, run_in_process, unclean_state

from chamber.runtime.loop import Tick
from chamber.runtime.state import StateStore, StateWriter
from drivers.emulated import EmulatedDriver
from drivers.faults import HandshakeError

Vec = np.ndarray
PROC_TIMEOUT_S = 20.0


# --------------------------------------------------------------------------- the file


def test_a_crash_between_write_and_rename_keeps_the_previous_state(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    store = StateStore(tmp_path / "state.json")
    store.save({"mode": "run", "seq": 1})

    def crash(src: object, dst: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError, match="No space left"):
        store.save({"mode": "manual", "seq": 2})
    monkeypatch.undo()
    assert store.load() == {"mode": "run", "seq": 1, "schema": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.json"]  # tmp removed


def test_the_state_writer_survives_a_failed_save(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    store = StateStore(tmp_path / "state.json")
    real_replace = os.replace
    fail = threading.Event()
    fail.set()

    def replace(src: Any, dst: Any) -> None:
        if fail.is_set():
            fail.clear()
            raise OSError(5, "Input/output error")
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    writer = StateWriter(store, min_interval_s=0.0)
    writer.submit({"seq": 1})
    deadline = time.monotonic() + 5.0
    while writer.errors == 0 and time.monotonic() < deadline:
        time.sleep(0.005)
    writer.close({"seq": 2, "clean_exit": True})
    assert writer.errors == 1 and "Input/output error" in (writer.last_error or "")
    assert store.load() == {"seq": 2, "clean_exit": True, "schema": 1}


_DIE_IN_RENAME = """
import os, signal, sys
from chamber.runtime.state import StateStore
store = StateStore(sys.argv[1])
store.save({"mode": "run", "seq": 1})
os.replace = lambda src, dst: os.kill(os.getpid(), signal.SIGKILL)
store.save({"mode": "manual", "seq": 2})
"""


@pytest.mark.realtime
def test_killed_between_write_and_rename_the_temporary_file_is_ignored(tmp_path: Path) -> None:
    path = tmp_path / "state.json"
    proc = subprocess.run(
        [sys.executable, "-c", _DIE_IN_RENAME, str(path)],
        capture_output=True,
        timeout=PROC_TIMEOUT_S,
        cwd=ROOT,
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    (leftover,) = [p for p in tmp_path.iterdir() if p != path]
    assert json.loads(leftover.read_text(encoding="utf-8"))["seq"] == 2  # complete, unused
    store = StateStore(path)
    assert store.load() == {"mode": "run", "seq": 1, "schema": 1} and store.warning is None
    store.save({"mode": "run", "seq": 3})  # the next save is not confused by it either
    assert store.load() == {"mode": "run", "seq": 3, "schema": 1}


_WRITE_FOREVER = """
import sys
from chamber.runtime.state import StateStore
store = StateStore(sys.argv[1])
seq = 0
while True:
    seq += 1
    store.save({"seq": seq, "pad": "x" * (seq % 4096)})
    if seq == 3:
        print("writing", flush=True)
"""


@pytest.mark.realtime
@pytest.mark.parametrize("delay_s", [0.0, 0.013, 0.05])
def test_killed_while_saving_in_a_loop_the_state_is_whole(tmp_path: Path, delay_s: float) -> None:
    path = tmp_path / "state.json"
    proc = subprocess.Popen(
        [sys.executable, "-c", _WRITE_FOREVER, str(path)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline() == "writing\n"
        time.sleep(delay_s)
    finally:
        proc.kill()
        proc.wait(timeout=PROC_TIMEOUT_S)
        if proc.stdout is not None:
            proc.stdout.close()
    store = StateStore(path)
    data = store.load()
    assert store.warning is None and data is not None
    assert data["seq"] >= 3 and data["pad"] == "x" * (data["seq"] % 4096)


# --------------------------------------------------------------------------- the service's start


@pytest.mark.parametrize(
    ("content", "warning"),
    [
        (b'{"schema":1,"mode":"run","clean_exit":fal', "state file is corrupt"),
        (b"", "state file is corrupt"),
        (b"\x00" * 64, "state file is corrupt"),  # blocks allocated, data never written
        (b"\xff\xfe\x00{\x93", "state file is corrupt"),  # not even UTF-8
        (b'{"schema": 99, "mode": "run"}', "unknown schema"),
        (b"[1, 2, 3]", "unknown schema"),
    ],
    ids=["truncated", "empty", "zeros", "binary", "schema", "not-an-object"],
)
def test_a_corrupt_state_file_is_a_warning_and_the_start_mode_applies(
    tmp_path: Path, recorded_run: tuple[list[Tick], list[Vec]], content: bytes, warning: str
) -> None:
    cfg = emulated_with_state(tmp_path, policy="safe")
    (tmp_path / "state.json").write_bytes(content)
    ticks, _ = recorded_run
    rc, _, err = run_in_process(cfg, 0.4)
    assert rc == 0, err
    first = err.splitlines()[0]
    assert first.startswith(f"chamber: {tmp_path / 'state.json'}: ") and warning in first
    assert all(t.mode == "run" and t.alarms == () for t in ticks)  # start_mode = "run"
    after = StateStore(tmp_path / "state.json").load()
    assert after is not None and after["clean_exit"] is True  # replaced by a good one


def test_a_failed_start_does_not_mark_an_unclean_stop_as_clean(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A power cut while heating, then a start at which the device is not there yet
    # (USB still enumerating): the open fails. The state left for the next attempt must
    # still say "unclean, in run", so that attempt applies the power-fail policy.
    cfg = emulated_with_state(tmp_path, policy="safe")
    StateStore(tmp_path / "state.json").save(unclean_state(24.0, 0.7, outage_s=5.0))

    def absent(self: EmulatedDriver) -> None:
        raise HandshakeError("Dev1: no such device", device="Dev1")

    monkeypatch.setattr(EmulatedDriver, "open", absent)
    rc, _, err = run_in_process(cfg, 0.4)
    assert rc == 1 and err == f"chamber: {cfg}: driver: Dev1: no such device\n"
    after = StateStore(tmp_path / "state.json").load()
    assert after is not None
    assert after["clean_exit"] is False and after["mode"] == "run"
