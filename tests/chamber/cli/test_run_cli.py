"""`chamber run` and `chamber demo` as a user runs them: subprocesses on the wall clock.

Every test here is bounded (a few seconds at most, with timeouts) and marked realtime.
"""

from __future__ import annotations

import signal
import subprocess
import time
from importlib import resources
from pathlib import Path

import pytest
from support import CHAMBER
from support.proc_lines import ProcLines, chamber_process

TIMEOUT_S = 30.0

pytestmark = pytest.mark.realtime


def _config(tmp_path: Path) -> Path:
    text = resources.files("chamber").joinpath("defaults/demo.toml").read_text(encoding="utf-8")
    path = tmp_path / "chamber.toml"
    path.write_text(text.replace('id = "demo"', 'id = "bench1"'), encoding="utf-8")
    return path


def _tick_lines(stdout: str) -> list[str]:
    """The lines after the header (`run` prints no banner)."""
    lines = stdout.splitlines()
    assert lines[0].split()[:2] == ["t", "[min]"]
    return lines[1:]


def test_run_with_speed_and_duration(tmp_path: Path) -> None:
    cfg = _config(tmp_path)
    logs = tmp_path / "logs"
    proc = subprocess.run(
        [CHAMBER, "run", str(cfg), "--speed", "200", "--duration", "6", "--log-dir", str(logs)],
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
    )
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].split()[:2] == ["t", "[min]"]
    ticks = lines[1:]
    # One line per tick, k = 0 .. 6 min / 0.2 min, nothing else on stdout.
    assert len(ticks) == 31
    assert [float(line.split()[0]) for line in ticks] == [round(0.2 * k, 1) for k in range(31)]
    assert len({len(line) for line in lines}) == 1  # fixed width
    assert ticks[5].split()[1] == "26.000"
    files = list(logs.glob("bench1-*.csv"))
    assert len(files) == 1
    rows = files[0].read_text(encoding="utf-8").splitlines()
    assert rows[0] == "t,r,y,ym,u_req,u,saturated"
    assert len(rows) == 32
    assert [float(r.split(",")[0]) for r in rows[1:]][-1] == pytest.approx(6.0)
    assert "done at t = 6 min" in proc.stderr


def test_run_id_flag_names_the_log(tmp_path: Path) -> None:
    cfg = _config(tmp_path)
    flags = ["--speed", "1000", "--duration", "0.4", "--id", "other", "--log-dir", str(tmp_path)]
    proc = subprocess.run(
        [CHAMBER, "run", str(cfg), *flags],
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
    )
    assert proc.returncode == 0, proc.stderr
    assert len(list(tmp_path.glob("other-*.csv"))) == 1
    assert len(_tick_lines(proc.stdout)) == 3


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_stops_the_demo_cleanly(sig: signal.Signals) -> None:
    with chamber_process("demo", "--speed", "5") as proc:
        lines = ProcLines(proc)
        # Tick 0 runs at once; the next is 2.4 s away (12 s of chamber time at 5x).
        before = lines.until_line(lambda line: line.strip().startswith("0.0 "), timeout=TIMEOUT_S)
        assert any(line.startswith("chamber demo:") for line in before)
        sent = time.monotonic()
        proc.send_signal(sig)
        rc = proc.wait(timeout=5.0)
        elapsed = time.monotonic() - sent
        after = lines.rest(timeout=5.0)
        assert proc.stderr is not None
        err = proc.stderr.read()
    assert rc == 0, err
    assert elapsed < 2.0
    assert after == []  # nothing printed after the signal
    assert f"stopped by {sig.name}" in err and "outputs safe" in err


@pytest.mark.parametrize(
    ("flags", "name"),
    [
        (["--speed", "0"], "--speed"),
        (["--speed", "-2"], "--speed"),
        (["--duration", "0"], "--duration"),
        (["--duration", "nan"], "--duration"),
    ],
)
def test_bad_flags_exit_2_with_one_line(tmp_path: Path, flags: list[str], name: str) -> None:
    logs = tmp_path / "logs"
    proc = subprocess.run(
        [CHAMBER, "run", str(_config(tmp_path)), *flags, "--log-dir", str(logs)],
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
    )
    assert proc.returncode == 2
    assert proc.stdout == ""
    err = proc.stderr.splitlines()
    assert len(err) == 1 and err[0].startswith(f"chamber: {name}: ")
    assert not logs.exists()  # nothing half-written


def test_demo_bad_speed_exits_2() -> None:
    proc = subprocess.run(
        [CHAMBER, "demo", "--speed", "0"], capture_output=True, text=True, timeout=TIMEOUT_S
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and "--speed" in proc.stderr
