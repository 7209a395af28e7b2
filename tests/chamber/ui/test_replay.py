"""``chamber replay``: an MCAP log shown as it was recorded.

The session's ``run`` (conftest.py) is logged by the MCAP sink as the service logs it and
replayed into an .rrd, which must hold the run's values at their plant times; a file
that is no log, or none at all, is refused before anything is written.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from support import CHAMBER
from support.rrd import expect_series, plant_ns, read_rrd
from support.telemetry_run import Run

from chamber.cli import main as cli
from chamber.telemetry import records
from chamber.telemetry.mcap.reader import iter_records
from chamber.telemetry.mcap.writer import McapSink

PROC_TIMEOUT_S = 60.0


def test_replay_of_a_file_that_is_no_mcap_log_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "notes.mcap"
    log.write_text("not a log\n")
    out = tmp_path / "x.rrd"
    assert cli.main(["replay", str(log), "--save", str(out)]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    assert not out.exists()


def test_replay_of_a_missing_file_is_bad_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["replay", str(tmp_path / "none.mcap"), "--save", str(tmp_path / "x.rrd")]) == 2
    assert capsys.readouterr().err.strip() == f"chamber: {tmp_path / 'none.mcap'}: no such file"
    assert not (tmp_path / "x.rrd").exists()


def test_replay_shows_an_mcap_log_as_it_was_recorded(run: Run, tmp_path: Path) -> None:
    # The log the service writes: the MCAP sink fed the run's ticks and events in order.
    sink = McapSink(tmp_path / "logs", "chamber1", run.meta, config_payload=run.config)
    sink.open()
    for item in run.items():
        sink.write(item)
    sink.close()
    [log] = sink.files
    logged = list(iter_records(log))
    tel = [r for r in logged if r["schema"] == records.TELEMETRY_SCHEMA]
    assert len(tel) == len(run.ticks)

    out = tmp_path / "replay.rrd"
    res = subprocess.run(
        [CHAMBER, "replay", str(log), "--save", str(out)],
        capture_output=True,
        text=True,
        timeout=PROC_TIMEOUT_S,
    )
    assert res.returncode == 0, res.stderr
    assert f"{len(logged)} records" in res.stderr
    rrd = read_rrd(out)
    # The names come from the config at the head of the log; values from the ticks.
    expect_series(rrd, "/temperature/setpoint", tel, "r", 0, run.cfg)
    expect_series(rrd, "/temperature/measured", tel, "y", 0, run.cfg)
    expect_series(rrd, "/duty/heater/applied", tel, "u", 0, run.cfg)
    assert [v for *_, v in rrd.scalars("/temperature/measured")] == [
        float(t.y[0]) for t in run.ticks
    ]
    alarm = next(data for kind, data in run.events if kind == "alarm")
    assert rrd.texts("/alarms") == [
        (plant_ns(alarm["t"], run.cfg), "ERROR", f"ALARM high_limit: {alarm['message']}")
    ]
