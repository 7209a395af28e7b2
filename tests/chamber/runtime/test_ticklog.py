"""chamber.runtime.ticklog: the CSV tick log of `chamber run`.

What the module documents: the file's name (the chamber id and the UTC start, ``-2``,
``-3`` ... rather than overwrite), its columns (unnumbered for one input and one output,
numbered from 1 otherwise), one row per tick written and flushed as the tick ends (so the
file is complete up to the last tick even if the process dies), y the true output when
the driver knows it and else the measurement, and what it does when it cannot go on: a
directory that does not exist, too many logs of one name, a write that fails.
"""

from __future__ import annotations

import csv
import datetime as dt
import errno
import io
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from support import ROOT

from chamber.runtime.loop import Tick
from chamber.runtime.ticklog import TickLog, columns, log_name

START = dt.datetime(2025, 3, 4, 5, 6, 7, tzinfo=dt.UTC)
SISO_HEADER = "t,r,y,ym,u_req,u,saturated"


def _tick(
    k: int,
    *,
    r: list[float],
    y: list[float],
    u_req: list[float],
    u: list[float],
    saturated: list[bool],
    y_true: list[float] | None = None,
) -> Tick:
    return Tick(
        k=k,
        t=0.2 * k,
        r=np.array(r),
        y=np.array(y),
        u_req=np.array(u_req),
        u_applied=np.array(u),
        saturated=np.array(saturated, dtype=bool),
        lateness=0.0,
        overruns=0,
        y_true=None if y_true is None else np.array(y_true),
    )


def _rows(path: Path) -> list[list[str]]:
    with path.open(newline="", encoding="utf-8") as fh:
        return list(csv.reader(fh))


# --------------------------------------------------------------------------- columns


def test_one_input_and_one_output_have_unnumbered_columns() -> None:
    assert columns(1, 1) == SISO_HEADER.split(",")


@pytest.mark.parametrize(
    ("p", "m", "want"),
    [
        (
            2,
            2,
            "t,r_1,r_2,y_1,y_2,ym_1,ym_2,u_req_1,u_req_2,u_1,u_2,saturated_1,saturated_2",
        ),
        (1, 2, "t,r_1,y_1,ym_1,u_req_1,u_req_2,u_1,u_2,saturated_1,saturated_2"),
        (2, 1, "t,r_1,r_2,y_1,y_2,ym_1,ym_2,u_req_1,u_1,saturated_1"),
    ],
    ids=["2x2", "1x2", "2x1"],
)
def test_other_shapes_number_every_channel_from_1(p: int, m: int, want: str) -> None:
    assert columns(p, m) == want.split(",")


def test_columns_are_t_then_three_per_output_and_three_per_input() -> None:
    cols = columns(3, 4)
    assert len(cols) == 1 + 3 * 3 + 3 * 4
    assert cols[:4] == ["t", "r_1", "r_2", "r_3"]
    assert cols[-4:] == ["saturated_1", "saturated_2", "saturated_3", "saturated_4"]


# --------------------------------------------------------------------------- the name


def test_the_name_is_the_chamber_id_and_the_utc_start() -> None:
    assert log_name("bench1", START) == "bench1-20250304T050607Z.csv"


def test_a_start_in_another_zone_is_named_in_utc() -> None:
    # 22:30 on 3 March at UTC-5 is 03:30 on 4 March in UTC: the date moves too.
    start = dt.datetime(2025, 3, 3, 22, 30, 0, tzinfo=dt.timezone(dt.timedelta(hours=-5)))
    assert log_name("bench1", start) == "bench1-20250304T033000Z.csv"


def test_create_names_the_file_by_the_start_and_puts_it_in_the_log_dir(tmp_path: Path) -> None:
    log = TickLog.create(tmp_path, "bench1", 1, 1, start=START)
    log.close()
    assert log.path == tmp_path / "bench1-20250304T050607Z.csv"
    assert [p.name for p in tmp_path.iterdir()] == [log.path.name]


def test_without_a_start_the_log_is_named_by_the_clock_now(tmp_path: Path) -> None:
    before = dt.datetime.now(dt.UTC).replace(microsecond=0)
    log = TickLog.create(tmp_path, "bench1", 1, 1)
    after = dt.datetime.now(dt.UTC)
    log.close()
    stamp = log.path.name.removeprefix("bench1-").removesuffix(".csv")
    named = dt.datetime.strptime(stamp, "%Y%m%dT%H%M%SZ").replace(tzinfo=dt.UTC)
    assert before <= named <= after


def test_an_existing_log_is_never_overwritten(tmp_path: Path) -> None:
    taken = tmp_path / log_name("bench1", START)
    taken.write_text("somebody's run\n", encoding="utf-8")
    second = TickLog.create(tmp_path, "bench1", 1, 1, start=START)
    third = TickLog.create(tmp_path, "bench1", 1, 1, start=START)
    second.close()
    third.close()
    assert second.path.name == "bench1-20250304T050607Z-2.csv"
    assert third.path.name == "bench1-20250304T050607Z-3.csv"
    assert taken.read_text(encoding="utf-8") == "somebody's run\n"
    assert second.path.read_text(encoding="utf-8") == SISO_HEADER + "\n"


# --------------------------------------------------------------------------- rows


def test_the_header_is_on_disk_before_the_first_tick(tmp_path: Path) -> None:
    log = TickLog.create(tmp_path, "bench1", 2, 2, start=START)
    try:
        assert log.path.read_text(encoding="utf-8") == ",".join(columns(2, 2)) + "\n"
    finally:
        log.close()


def test_a_siso_row_holds_the_true_output_the_measurement_and_the_saturation(
    tmp_path: Path,
) -> None:
    log = TickLog.create(tmp_path, "bench1", 1, 1, start=START)
    log(_tick(3, r=[26.0], y=[20.6875], u_req=[1.3], u=[1.0], saturated=[True], y_true=[20.7]))
    log.close()
    header, row = _rows(log.path)
    assert header == SISO_HEADER.split(",")
    # t = 0.2 * 3 as the float it is; y the true output, ym the measurement the controller saw.
    assert row == ["0.6000000000000001", "26.0", "20.7", "20.6875", "1.3", "1.0", "1"]


def test_without_a_true_output_y_is_the_measurement(tmp_path: Path) -> None:
    log = TickLog.create(tmp_path, "bench1", 1, 1, start=START)
    log(_tick(0, r=[26.0], y=[20.6875], u_req=[0.4], u=[0.4], saturated=[False]))
    log.close()
    _, row = _rows(log.path)
    assert row == ["0.0", "26.0", "20.6875", "20.6875", "0.4", "0.4", "0"]


def test_values_round_trip_exactly(tmp_path: Path) -> None:
    values = [0.1 + 0.2, -1e-300, 1e300, 2.0 / 3.0, -0.0]
    log = TickLog.create(tmp_path, "bench1", 1, 1, start=START)
    for k, v in enumerate(values):
        log(_tick(k, r=[v], y=[-v], u_req=[v / 7.0], u=[v * 3.0], saturated=[False], y_true=[v]))
    log.close()
    rows = _rows(log.path)[1:]
    assert [float(row[1]) for row in rows] == values
    assert [float(row[3]) for row in rows] == [-v for v in values]
    assert [float(row[4]) for row in rows] == [v / 7.0 for v in values]
    assert [float(row[5]) for row in rows] == [v * 3.0 for v in values]
    assert rows[-1][1] == "-0.0"  # the sign of zero kept


def test_a_mimo_row_lists_every_channel_in_the_header_s_order(tmp_path: Path) -> None:
    log = TickLog.create(tmp_path, "bench1", 2, 2, start=START)
    log(
        _tick(
            5,
            r=[52.0, 25.0],
            y=[50.5, 24.25],
            u_req=[1.5, -0.25],
            u=[1.0, 0.0],
            saturated=[True, True],
            y_true=[50.0, 24.0],
        )
    )
    log(
        _tick(
            6,
            r=[52.0, 25.0],
            y=[51.5, 24.75],
            u_req=[0.5, 0.25],
            u=[0.5, 0.25],
            saturated=[False, False],
        )
    )
    log.close()
    header, first, second = _rows(log.path)
    assert header == columns(2, 2)
    assert dict(zip(header, first, strict=True)) == {
        "t": "1.0",
        "r_1": "52.0",
        "r_2": "25.0",
        "y_1": "50.0",
        "y_2": "24.0",
        "ym_1": "50.5",
        "ym_2": "24.25",
        "u_req_1": "1.5",
        "u_req_2": "-0.25",
        "u_1": "1.0",
        "u_2": "0.0",
        "saturated_1": "1",
        "saturated_2": "1",
    }
    # No true output on the second tick: y is the measurement there.
    assert second[1:7] == ["52.0", "25.0", "51.5", "24.75", "51.5", "24.75"]
    assert second[-2:] == ["0", "0"]


def test_one_output_two_inputs(tmp_path: Path) -> None:
    log = TickLog.create(tmp_path, "bench1", 1, 2, start=START)
    log(_tick(1, r=[26.0], y=[25.5], u_req=[0.75, 1.25], u=[0.75, 1.0], saturated=[False, True]))
    log.close()
    header, row = _rows(log.path)
    assert len(row) == len(header) == 10
    assert dict(zip(header, row, strict=True)) == {
        "t": "0.2",
        "r_1": "26.0",
        "y_1": "25.5",
        "ym_1": "25.5",
        "u_req_1": "0.75",
        "u_req_2": "1.25",
        "u_1": "0.75",
        "u_2": "1.0",
        "saturated_1": "0",
        "saturated_2": "1",
    }


def test_each_row_is_on_disk_as_its_tick_ends(tmp_path: Path) -> None:
    log = TickLog.create(tmp_path, "bench1", 1, 1, start=START)
    try:
        for k in range(5):
            log(_tick(k, r=[1.0], y=[float(k)], u_req=[0.5], u=[0.5], saturated=[False]))
            rows = _rows(log.path)  # read through another handle, the log still open
            assert [row[2] for row in rows[1:]] == [repr(float(i)) for i in range(k + 1)]
    finally:
        log.close()


@pytest.mark.realtime
def test_a_process_killed_mid_run_leaves_every_row_it_wrote(tmp_path: Path) -> None:
    code = (
        "import os, signal, sys\n"
        "from pathlib import Path\n"
        "import numpy as np\n"
        "from chamber.runtime.loop import Tick\n"
        "from chamber.runtime.ticklog import TickLog\n"
        "log = TickLog.create(Path(sys.argv[1]), 'killed', 1, 1)\n"
        "for k in range(3):\n"
        "    one = np.array([float(k)])\n"
        "    log(Tick(k, 0.2 * k, one, one, one, one, np.array([False]), 0.0, 0))\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert proc.returncode == -9, proc.stderr
    (path,) = tmp_path.glob("killed-*.csv")
    rows = _rows(path)
    assert rows[0] == SISO_HEADER.split(",")
    assert [row[1] for row in rows[1:]] == ["0.0", "1.0", "2.0"]


def test_close_closes_the_file(tmp_path: Path) -> None:
    log = TickLog.create(tmp_path, "bench1", 1, 1, start=START)
    log.close()
    with pytest.raises(ValueError, match="closed file"):
        log(_tick(0, r=[1.0], y=[1.0], u_req=[1.0], u=[1.0], saturated=[False]))
    assert log.path.read_text(encoding="utf-8") == SISO_HEADER + "\n"


# --------------------------------------------------------------------------- failures


def test_a_missing_log_dir_is_an_error_and_is_not_made(tmp_path: Path) -> None:
    missing = tmp_path / "no" / "logs"
    with pytest.raises(FileNotFoundError):
        TickLog.create(missing, "bench1", 1, 1, start=START)
    assert list(tmp_path.iterdir()) == []


def test_too_many_logs_of_one_name_is_an_error_that_names_them(tmp_path: Path) -> None:
    base = log_name("bench1", START)
    names = [base] + [base.replace(".csv", f"-{n}.csv") for n in range(2, 1000)]
    for name in names:
        (tmp_path / name).write_text("", encoding="utf-8")
    with pytest.raises(FileExistsError) as info:
        TickLog.create(tmp_path, "bench1", 1, 1, start=START)
    assert str(info.value) == f"too many logs named {base} in {tmp_path}"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(names)  # nothing new
    assert all(p.read_text(encoding="utf-8") == "" for p in tmp_path.iterdir())


class _FillingDisk(io.StringIO):
    """A text file whose writes fail with ENOSPC while ``full`` is set."""

    def __init__(self) -> None:
        super().__init__()
        self.full = False

    def write(self, s: str) -> int:
        if self.full:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return super().write(s)


def test_a_failed_write_raises_to_the_caller_and_the_log_takes_the_next_row(
    tmp_path: Path,
) -> None:
    # The service catches the error (a fault it reports) and goes on logging: the rows
    # before stay, the tick that failed is missing, the next one is appended.
    disk = _FillingDisk()
    log = TickLog(disk, tmp_path / "x.csv", 1, 1)
    ticks = [
        _tick(k, r=[1.0], y=[float(k)], u_req=[0.5], u=[0.5], saturated=[False]) for k in range(3)
    ]
    log(ticks[0])
    disk.full = True
    with pytest.raises(OSError) as info:
        log(ticks[1])
    assert info.value.errno == errno.ENOSPC
    disk.full = False
    log(ticks[2])
    lines = disk.getvalue().splitlines()
    assert lines[0] == SISO_HEADER
    assert [line.split(",")[2] for line in lines[1:]] == ["0.0", "2.0"]
