"""Start-up and runtime failures are said, in one line, and a failed start leaves nothing.

- A device that cannot be opened: one line naming the key and why; exit 2 when it is not
  there at all (no such port, not a serial port, no NI-DAQmx, no such DAQ device), exit 1
  when it is there but fails; no log file, no state file afterwards.
- `check-config` and `run` give the same verdict on the same file: they run one check
  (chamber.service.run.check).
- `check-config --probe` opens the device read only, says what answered in one line,
  drives nothing and closes the device; a failed probe is one line, exit 2.
- A runtime fault (a telemetry port already taken, a full disk under the MCAP log, the
  CSV tick log or the state file): a warning line when it starts, repeated while it
  lasts (not every tick), a line when it clears, and the failing source in the status
  line and the status payload's ``faults`` (the registry's own rules are in
  tests/chamber/runtime/test_health.py).

The service runs in-process: on a virtual clock, or at a very high --speed through
chamber.cli.main.main. Nothing here sleeps; the longest wait is the board's one-second
handshake in the probe of a device that does not answer.
"""

from __future__ import annotations

import dataclasses
import errno
import io
import itertools
import os
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, ClassVar

import pytest
import serial
from nidaqmx.errors import DaqError, DaqNotFoundError
from support import DEPLOY
from support.cli_run import edit_once, one_error_line, run_main, write_config
from support.disk import DiskFile
from support.fake_daq import FakeBackend
from support.net import free_endpoint
from support.service_run import run_args

import drivers.usb6009
from chamber.config import load
from chamber.runtime.clock import VirtualClock
from chamber.runtime.loop import Loop, Tick
from chamber.runtime.sdnotify import Notifier
from chamber.runtime.state import StateStore
from chamber.runtime.ticklog import TickLog
from chamber.service import run as service
from chamber.service import sinks as service_sinks
from chamber.telemetry import records
from chamber.telemetry.mcap import codec as mcap_sink
from chamber.telemetry.mcap.writer import McapSink
from chamber.telemetry.zenoh import session as zenoh_session
from chamber.telemetry.zenoh import sink as zenoh_sink
from chamber.telemetry.zenoh.sink import ZenohSink
from drivers.serial_emulators import EmulatedChamberBoard, EmulatedTclab
from drivers.serial_framed import format_frame

# 12 s ticks 100000 times faster than real time: a run of 0.4 min takes a few ms.
FAST = ["--speed", "100000", "--duration", "0.4"]


def _after(text: str, header: str, line: str) -> str:
    """``line`` as the first key of the section ``header`` (which must be there)."""
    return edit_once(text, f"{header}\n", f"{header}\n{line}\n")


def _write(tmp_path: Path, text: str, name: str = "chamber.toml") -> Path:
    return write_config(tmp_path, text, name)


def _emulated(tmp_path: Path) -> str:
    """deploy/emulated.toml, its zenoh session on a free loopback port."""
    text = (DEPLOY / "emulated.toml").read_text(encoding="utf-8")
    return text + f'\n[telemetry]\nlisten = ["{free_endpoint()}"]\n'


def _listen(text: str, endpoint: str) -> str:
    """``_emulated``'s text listening on ``endpoint`` instead."""
    head, sep, _ = text.rpartition("\n[telemetry]\nlisten = [")
    assert sep
    return f'{head}\n[telemetry]\nlisten = ["{endpoint}"]\n'


def _leftovers(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir()) if directory.exists() else []


# --------------------------------------------------------------------------- devices

SERIAL = [("tclab.toml", "/dev/ttyACM0"), ("serial-board.toml", "/dev/chamber/serial")]


def _serial_config(tmp_path: Path, name: str, old_port: str, port: str) -> Path:
    text = (DEPLOY / name).read_text(encoding="utf-8")
    text = edit_once(text, f'port = "{old_port}"', f'port = "{port}"')
    text = text.replace('"/var/lib/chamber/state.json"', f'"{tmp_path}/state.json"')
    return _write(tmp_path, text, name)


def _not_a_port(tmp_path: Path, kind: str) -> tuple[str, str]:
    """A port path of the given kind and the reason the service must give for it."""
    if kind == "missing":
        return str(tmp_path / "ttyGONE"), "No such file or directory"
    if kind == "dev-null":
        return "/dev/null", "not a serial port (a character device that is not a terminal)"
    path = tmp_path / "regular"
    path.write_text("not a tty\n")
    return str(path), "not a serial port (a regular file)"


@pytest.mark.parametrize("kind", ["missing", "dev-null", "regular-file"])
@pytest.mark.parametrize(("name", "old_port"), SERIAL, ids=["tclab", "framed"])
def test_a_serial_port_that_is_not_there_is_one_line_exit_2_and_leaves_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str, old_port: str, kind: str
) -> None:
    port, why = _not_a_port(tmp_path, kind)
    cfg = _serial_config(tmp_path, name, old_port, port)
    logs = tmp_path / "logs"
    rc, out, err = run_main(capsys, "run", str(cfg), *FAST, "--log-dir", str(logs))
    assert rc == 2 and out == []
    line = one_error_line(err)
    assert line == f"chamber: {cfg}: driver.port: cannot open {port!r}: {why}"
    assert _leftovers(logs) == [] and not (tmp_path / "state.json").exists()
    # The probe opens the same way and fails the same way; plain check-config opens nothing.
    rc, out, err = run_main(capsys, "check-config", str(cfg), "--probe")
    assert rc == 2 and out == [] and one_error_line(err) == line
    rc, out, err = run_main(capsys, "check-config", str(cfg))
    assert rc == 0 and err == [] and out[0].startswith(f"{cfg}: ok")


def test_a_serial_device_that_answers_wrongly_is_one_line_exit_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # A TCLab where the chamber board should be: it echoes the ID request back.
    with EmulatedTclab() as kit:
        cfg = _serial_config(tmp_path, "serial-board.toml", "/dev/chamber/serial", kit.port)
        logs = tmp_path / "logs"
        rc, out, err = run_main(capsys, "run", str(cfg), *FAST, "--log-dir", str(logs))
        line = one_error_line(err)
        assert rc == 1 and out == []
        assert line.startswith(f"chamber: {cfg}: driver.port: {kit.port}: not a chamber board")
        assert _leftovers(logs) == [] and not (tmp_path / "state.json").exists()
        assert kit.heater_pct == (0.0, 0.0)


def _usb6009_config(tmp_path: Path) -> Path:
    text = (DEPLOY / "usb6009.toml").read_text(encoding="utf-8")
    text = edit_once(text, '"/var/lib/chamber/state.json"', f'"{tmp_path}/state.json"')
    text = edit_once(text, '"/var/log/chamber"', f'"{tmp_path}/logs"')
    return _write(tmp_path, text, "usb6009.toml")


NI_MISSING = "NI-DAQmx is not installed on this machine"


@pytest.mark.parametrize(
    ("error", "rc", "why"),
    [
        (lambda: DaqNotFoundError("Could not find an installation of NI-DAQmx."), 2, NI_MISSING),
        (
            lambda: DaqError("Device identifier is invalid.\nDevice Specified: Dev1", -200220),
            2,
            "NI-DAQmx knows no such device (Device identifier is invalid.)",
        ),
        (
            lambda: DaqError("Transfer aborted.\nStatus Code: -50405", -50405),
            1,
            "could not be opened: Transfer aborted.",
        ),
    ],
    ids=["no-ni-daqmx", "no-such-device", "device-fails"],
)
def test_a_usb6009_that_cannot_be_opened_is_one_line_and_leaves_nothing(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    fake_nidaqmx: FakeBackend,
    error: Callable[[], BaseException],
    rc: int,
    why: str,
) -> None:
    cfg = _usb6009_config(tmp_path)
    fake_nidaqmx.storm = error()
    got, out, err = run_main(capsys, "run", str(cfg), *FAST)
    line = one_error_line(err)
    assert got == rc and out == []
    assert line.startswith(f"chamber: {cfg}: driver.device: ") and why in line
    assert (rc == 2) == ("cannot open USB-6009 'Dev1': " in line)
    # Before the fix the run left an empty CSV tick log and an MCAP file here.
    assert _leftovers(tmp_path / "logs") == [] and not (tmp_path / "state.json").exists()
    assert fake_nidaqmx.open_tasks() == 0


def test_without_ni_daqmx_installed_run_and_probe_say_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # The real backend: NI-DAQmx is not installed where the tests run.
    try:
        drivers.usb6009.NidaqmxBackend().describe("Dev1")
    except DaqNotFoundError:
        pass
    else:  # pragma: no cover - a machine with NI-DAQmx
        pytest.skip("NI-DAQmx is installed here")
    cfg = _usb6009_config(tmp_path)
    for argv in (["run", str(cfg), *FAST], ["check-config", str(cfg), "--probe"]):
        rc, out, err = run_main(capsys, *argv)
        assert rc == 2 and out == [] and NI_MISSING in one_error_line(err)
    assert _leftovers(tmp_path / "logs") == []


# --------------------------------------------------------------------------- probe


def test_probe_asks_the_tclab_for_its_version_only(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with EmulatedTclab() as kit:
        kit.q = [50.0, 0.0]  # a heater on: the probe must leave it so
        cfg = _serial_config(tmp_path, "tclab.toml", "/dev/ttyACM0", kit.port)
        rc, out, err = run_main(capsys, "check-config", str(cfg), "--probe")
        assert rc == 0 and err == []
        assert out[0].startswith(f"{cfg}: ok")
        assert out[1:] == [
            f"{cfg}: probe: TCLab on {kit.port}: TCLab Firmware 1.4.3 Arduino Uno (opening "
            "the port restarts an Arduino kit, which starts with its heaters off)"
        ]
        assert kit.received == [b"VER"] and kit.heater_pct == (50.0, 0.0)
        _assert_closed(kit.port)


def test_probe_asks_the_board_for_its_identity_only(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with EmulatedChamberBoard(board_model="CHB-1", firmware="2.1.0") as board:
        board.duty = [0.5, 0.25]
        cfg = _serial_config(tmp_path, "serial-board.toml", "/dev/chamber/serial", board.port)
        rc, out, err = run_main(capsys, "check-config", str(cfg), "--probe")
        assert rc == 0 and err == []
        assert out[1:] == [
            f"{cfg}: probe: chamber board on {board.port}: CHB-1, firmware 2.1.0, "
            "protocol 1, watchdog 5 s"
        ]
        assert board.received == [format_frame("ID").encode()]
        assert board.duties == (0.5, 0.25)
        _assert_closed(board.port)


def _assert_closed(port: str) -> None:
    # The drivers open their port exclusively (flock): this open fails while one is held.
    with serial.Serial(port, 115200, timeout=0.01, exclusive=True):
        pass


def test_probe_of_a_device_that_does_not_answer_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with EmulatedChamberBoard() as board:
        board.set_answering(False)
        path = _serial_config(tmp_path, "serial-board.toml", "/dev/chamber/serial", board.port)
        cfg = _write(tmp_path, edit_once(path.read_text(), "timeout_s = 0.2", "timeout_s = 0.05"))
        rc, out, err = run_main(capsys, "check-config", str(cfg), "--probe")
        assert rc == 2 and out == []
        assert f"driver.port: {board.port}: no valid ID reply" in one_error_line(err)
        _assert_closed(board.port)


def test_probe_reports_ni_daqmx_and_the_device_without_a_task(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], fake_nidaqmx: FakeBackend
) -> None:
    cfg = _usb6009_config(tmp_path)
    rc, out, err = run_main(capsys, "check-config", str(cfg), "--probe")
    assert rc == 0 and err == []
    assert out[1:] == [f"{cfg}: probe: NI-DAQmx 23.5.0, device 'Dev1': USB-6009, serial 0x01F2A3B4"]
    assert (
        fake_nidaqmx.calls == [("describe", "Dev1")] and fake_nidaqmx.creates == 0
    )  # nothing written


def test_probe_of_the_emulated_driver_names_the_plant(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc, out, err = run_main(capsys, "check-config", str(DEPLOY / "emulated.toml"), "--probe")
    assert rc == 0 and err == []
    assert out[1].startswith(f"{DEPLOY / 'emulated.toml'}: probe: emulated plant: ")
    assert "1 output(s) x 1 input(s)" in out[1] and "output now 20.7" in out[1]


# --------------------------------------------------------------------------- one verdict

Edit = Callable[[str, Path], str]


def _telemetry_key(line: str) -> Edit:
    return lambda text, tmp: _after(text, "[telemetry]", line)


def _replace(old: str, new: str) -> Edit:
    return lambda text, tmp: edit_once(text, old, new)


def _afile(tmp: Path) -> Path:
    path = tmp / "afile"
    path.write_text("not a directory\n")
    return path


SECOND_CHANNEL = '\n[[channels]]\nname = "humidity"\nunit = "%"\n'
SECOND_ACTUATOR = '\n[[actuators]]\nname = "fan"\nrange = [0.0, 1.0]\nsafe = 0.0\n'
HEATER_CHECK = "heater_check = [{ input = 1, channel = 1,"
RATE = "setpoint_rate = 1.0             # °C/min"

# id, the edit, the key the error names (None: the file is good).
VERDICTS: list[tuple[str, Edit, str | None]] = [
    ("good", lambda text, tmp: text, None),
    ("setpoint_rate-negative", _replace(RATE, "setpoint_rate = -1.0"), "setpoint_rate"),
    ("setpoint_rate-nan", _replace(RATE, "setpoint_rate = nan"), "setpoint_rate"),
    ("setpoint_rate-count", _replace(RATE, "setpoint_rate = [1.0, 2.0]"), "setpoint_rate"),
    (
        "program-rate",
        _replace("rate = 0.5 }", "rate = -0.5 }"),
        "programs.anneal",
    ),
    ("program-type", _replace('{ type = "hold" }', '{ type = "bogus" }'), "programs.anneal"),
    ("channels-count", lambda text, tmp: text + SECOND_CHANNEL, "channels"),
    ("actuators-count", lambda text, tmp: text + SECOND_ACTUATOR, "actuators"),
    (
        "heater_check-input",
        _replace(HEATER_CHECK, "heater_check = [{ input = 2, channel = 1,"),
        "heater_check",
    ),
    (
        "heater_check-channel",
        _replace(HEATER_CHECK, "heater_check = [{ input = 1, channel = 3,"),
        "heater_check",
    ),
    (
        "alternate-limits",
        _replace(
            "filter_poles = [0.95, 0.97]\nu_min = 0.0", "filter_poles = [0.95, 0.97]\nu_min = 2.0"
        ),
        "u_min",  # named controller.u_min by chamber.compose.app, not controllers.robust.u_min
    ),
    (
        "alternate-poles",
        _replace("filter_poles = [0.95, 0.97]", "filter_poles = [1.5, 0.97]"),
        "controllers.robust",
    ),
    (
        "alternate-limits-differ",
        _replace(
            "filter_poles = [0.95, 0.97]\nu_min = 0.0\nu_max = 1.0",
            "filter_poles = [0.95, 0.97]\nu_min = 0.0\nu_max = 0.8",
        ),
        "controllers.robust.u_min",
    ),
    ("listen-garbage", lambda text, tmp: _listen(text, "garbage://nope"), "telemetry.listen"),
    ("listen-port", lambda text, tmp: _listen(text, "tcp/127.0.0.1:99999"), "telemetry.listen"),
    ("client-without-router", _telemetry_key('mode = "client"'), "telemetry.connect"),
    (
        "auth-password-file-missing",
        lambda text, tmp: (
            text + f'\n[telemetry.auth]\nuser = "chamber1"\n'
            f'password_file = "{tmp}/missing.password"\n'
        ),
        "telemetry.auth.password_file",
    ),
]

# [service] paths the start must be able to use: (key, case, the path for a test's
# tmp_path, refused).
SERVICE_PATHS: list[tuple[str, str, Callable[[Path], str], bool]] = [
    ("state_file", "directory-missing", lambda tmp: f"{tmp}/nope/state.json", True),
    ("state_file", "is-a-directory", lambda tmp: f"{tmp}", True),
    ("state_file", "directory-takes-no-file", lambda tmp: "/sys/chamber-state.json", True),
    ("state_file", "new", lambda tmp: f"{tmp}/state.json", False),
    ("log_dir", "is-a-file", lambda tmp: f"{_afile(tmp)}", True),
    ("log_dir", "under-a-file", lambda tmp: f"{_afile(tmp)}/logs", True),
    ("log_dir", "takes-no-file", lambda tmp: "/sys/chamber-logs", True),
    ("log_dir", "new", lambda tmp: f"{tmp}/new/logs", False),
]


def _service_path(key: str, where: Callable[[Path], str]) -> Edit:
    return lambda text, tmp: _after(text, "[service]", f'{key} = "{where(tmp)}"')


VERDICTS += [
    (f"{key}-{case}", _service_path(key, where), f"service.{key}" if refused else None)
    for key, case, where, refused in SERVICE_PATHS
]


@pytest.mark.parametrize(
    ("edit", "key"), [(e, k) for _, e, k in VERDICTS], ids=[i for i, _, _ in VERDICTS]
)
def test_check_config_and_run_give_the_same_verdict(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], edit: Edit, key: str | None
) -> None:
    text = edit(_emulated(tmp_path), tmp_path)
    cfg = _write(tmp_path, text)
    # The log directory: the file's own when it names one, else one the run would make.
    flag = [] if "\nlog_dir = " in text else ["--log-dir", str(tmp_path / "runlogs")]

    checked, check_out, check_err = run_main(capsys, "check-config", str(cfg))
    assert not (tmp_path / "new").exists()  # check-config creates nothing
    ran, run_out, run_err = run_main(capsys, "run", str(cfg), *FAST, *flag)
    if key is None:
        assert (checked, ran) == (0, 0), run_err
        assert check_err == [] and check_out[0].startswith(f"{cfg}: ok")
        assert run_err[-1].endswith("; outputs safe")
        return
    assert (checked, ran) == (2, 2)
    line = one_error_line(check_err)
    assert one_error_line(run_err) == line and check_out == [] and run_out == []
    assert key in line, line
    assert _leftovers(tmp_path / "runlogs") == []
    assert not (tmp_path / "state.json").exists()


# --------------------------------------------------------------------------- runtime faults


class _Notifier(Notifier):
    """The systemd notifier with no socket, keeping every STATUS= line."""

    lines: ClassVar[list[str]] = []

    def __init__(self) -> None:
        super().__init__({})

    def status(self, text: str) -> bool:
        type(self).lines.append(text)
        return False


@pytest.fixture
def status_lines(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    lines: list[str] = []
    monkeypatch.setattr(_Notifier, "lines", lines)
    monkeypatch.setattr(service, "Notifier", _Notifier)
    return lines


def _counting_clock(step_s: float) -> Callable[[], float]:
    """A fault clock that moves ``step_s`` at every reading: one report, ``step_s`` on."""
    counter = itertools.count()
    return lambda: next(counter) * step_s


def _run(path: Path, duration: float, *, log_dir: Path | None = None) -> tuple[int, list[str]]:
    """service.run on a virtual clock, the fault clock counting reports; (rc, stderr)."""
    err = io.StringIO()
    rc = service.run(
        load(path),
        str(path),
        run_args(duration, log_dir=log_dir),
        clock=VirtualClock(),
        out=io.StringIO(),
        err=err,
        fault_clock=_counting_clock(10.0),
    )
    return rc, err.getvalue().splitlines()


def _warnings(err: list[str], source: str) -> tuple[list[str], list[str], list[str]]:
    """The first warning, its repeats and the cleared lines about ``source``."""
    prefix = "chamber: chamber1: "
    mine = [x for x in err if x.startswith(f"{prefix}warning: {source}: ")]
    cleared = [x for x in err if x.startswith(f"{prefix}cleared: {source} works again")]
    return mine[:1], mine[1:], cleared


@pytest.fixture
def zenoh_blocker() -> Iterator[tuple[str, list[Any]]]:
    """A zenoh session already listening on a loopback port (multicast scouting off)."""
    endpoint = free_endpoint()
    session = zenoh_session.open_session(listen=[endpoint])
    held = [session]
    try:
        yield endpoint, held
    finally:
        zenoh_session.close_quietly(*held)


def test_a_telemetry_port_already_taken_is_warned_repeated_shown_and_cleared(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    status_lines: list[str],
    zenoh_blocker: tuple[str, list[Any]],
) -> None:
    endpoint, held = zenoh_blocker
    monkeypatch.setattr(zenoh_sink, "REOPEN_AFTER_S", 0.0)  # retry at every item
    # The other session lets go of the port after the sink's 12th failed attempt: counted
    # in attempts, not in ticks, so the outcome does not depend on how far the telemetry
    # thread lags the loop.
    attempts = itertools.count(1)
    released = threading.Event()
    open_session = ZenohSink.open

    def open_(self: ZenohSink) -> None:
        try:
            open_session(self)
        except RuntimeError:
            if next(attempts) == 12:
                zenoh_session.close_quietly(held.pop())
                released.set()
            raise

    monkeypatch.setattr(ZenohSink, "open", open_)
    text = _listen(_emulated(tmp_path), endpoint)
    rc, err = _run(_write(tmp_path, text), 10.0)
    assert rc == 0 and released.is_set()
    first, repeats, cleared = _warnings(err, "telemetry.zenoh")
    assert len(first) == 1 and "Address already in use" in first[0], err
    assert first[0].endswith("no telemetry, status or operator commands over zenoh until it clears")
    # Repeated while it lasts, once per minute of the fault clock (12 reports, 10 s apart,
    # a few more should the released port take a moment): not once per tick.
    assert 1 <= len(repeats) <= 2 and "(for 60 s)" in repeats[0], err
    assert len(cleared) == 1, err
    assert err.index(cleared[0]) > err.index(first[0])
    # From the first tick, `systemctl status` shows it.
    assert status_lines[0].endswith(", faults: telemetry.zenoh"), status_lines[0]
    assert err[-1].endswith("; outputs safe") and "still failing" not in err[-1]


def test_a_port_taken_for_the_whole_run_is_still_failing_at_the_end(
    tmp_path: Path, status_lines: list[str], zenoh_blocker: tuple[str, list[Any]]
) -> None:
    endpoint, _ = zenoh_blocker
    rc, err = _run(_write(tmp_path, _listen(_emulated(tmp_path), endpoint)), 2.0)
    assert rc == 0
    first, _, cleared = _warnings(err, "telemetry.zenoh")
    assert len(first) == 1 and cleared == []
    assert all(x.endswith(", faults: telemetry.zenoh") for x in status_lines)
    assert err[-1].endswith("; still failing: telemetry.zenoh; outputs safe"), err[-1]


def _full_disk(counter: Iterator[int], first: int, last: int) -> Callable[[Path], DiskFile]:
    """MCAP files whose writes number ``first`` .. ``last`` (counted over every file of the
    run) fail as on a full disk: keyed to the writes, not to time, so the outcome does not
    depend on how far the telemetry thread lags the loop."""
    return lambda path: DiskFile(path, lambda: first <= next(counter) <= last)


def test_a_full_disk_under_the_mcap_log_is_warned_published_and_cleared(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    counter = itertools.count(1)

    class FullDiskMcap(McapSink):
        def __init__(self, *args: Any, **kw: Any) -> None:
            super().__init__(*args, **kw, open_file=_full_disk(counter, 10, 30))  # type: ignore[arg-type]

    statuses: list[dict[str, Any]] = []
    publish = ZenohSink._publish_status

    def recorded(self: ZenohSink) -> None:
        statuses.append(self._status())
        publish(self)

    monkeypatch.setattr(service_sinks, "McapSink", FullDiskMcap)
    monkeypatch.setattr(ZenohSink, "_publish_status", recorded)
    rc, err = _run(_write(tmp_path, _emulated(tmp_path)), 10.0, log_dir=tmp_path / "logs")
    assert rc == 0
    first, repeats, cleared = _warnings(err, "telemetry.mcap")
    assert len(first) == 1 and "No space left on device" in first[0], err
    assert first[0].endswith("the MCAP log misses what comes meanwhile")
    assert 1 <= len(repeats) < 20 and len(cleared) == 1, err
    # The status payload: its schema and keys as before, plus the faults.
    failing = [s for s in statuses if s["faults"]]
    assert failing and failing[0]["faults"][0]["source"] == "telemetry.mcap"
    assert "No space left" in failing[0]["faults"][0]["problem"]
    assert statuses[-1]["faults"] == []  # cleared, and published so
    for s in statuses:
        assert s["schema"] == records.STATUS_SCHEMA
        assert {"id", "wall_time", "mode", "alarms", "faults"} <= set(s)
    # The MCAP log goes on in a new file once the disk has room again.
    assert len(list((tmp_path / "logs").glob("*.mcap"))) >= 2


def test_a_full_disk_under_the_csv_log_is_warned_shown_and_cleared(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, status_lines: list[str]
) -> None:
    write = TickLog.__call__

    def flaky(self: TickLog, tick: Tick) -> None:
        if 3 <= tick.k <= 20:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        write(self, tick)

    monkeypatch.setattr(TickLog, "__call__", flaky)
    text = edit_once(_emulated(tmp_path), "[telemetry]\n", "[telemetry]\nmcap = false\n")
    rc, err = _run(_write(tmp_path, text), 10.0, log_dir=tmp_path / "logs")
    assert rc == 0
    first, repeats, cleared = _warnings(err, "service.log_dir")
    assert len(first) == 1 and "No space left on device" in first[0], err
    assert 1 <= len(repeats) <= 3 and len(cleared) == 1, err
    # The status line shows it for exactly the ticks it lasted (the CSV log is written on
    # the loop's own thread, before the status line of the same tick).
    marked = [i for i, x in enumerate(status_lines) if x.endswith(", faults: service.log_dir")]
    assert marked == list(range(3, 21)), marked
    (log,) = (tmp_path / "logs").glob("*.csv")
    assert len(log.read_text().splitlines()) == 1 + 51 - 18  # header, the ticks it kept


def test_a_state_file_that_cannot_be_saved_is_warned_and_cleared(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    save = StateStore.save
    tried = threading.Event()

    def flaky(self: StateStore, state: dict[str, Any]) -> None:
        if not state["clean_exit"]:  # the disk is full while it runs, not at the stop
            tried.set()
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        save(self, state)

    class Waiting(Loop):
        """The writer's thread tries a save while the loop runs (on a virtual clock the
        loop could otherwise be done before that thread first wakes)."""

        def __init__(self, **kw: Any) -> None:
            inner = kw["hooks"].on_tick

            def on_tick(tick: Tick) -> None:
                if tick.k == 1:
                    assert tried.wait(5.0)
                inner(tick)

            kw["hooks"] = dataclasses.replace(kw["hooks"], on_tick=on_tick)
            super().__init__(**kw)

    monkeypatch.setattr(StateStore, "save", flaky)
    monkeypatch.setattr(service, "Loop", Waiting)
    text = _after(_emulated(tmp_path), "[service]", f'state_file = "{tmp_path}/state.json"')
    rc, err = _run(_write(tmp_path, text), 2.0)
    assert rc == 0
    first, _, cleared = _warnings(err, "service.state_file")
    assert len(first) == 1, err
    assert "cannot save the state to" in first[0] and "No space left on device" in first[0]
    assert first[0].endswith("power-fail recovery is off until it clears")
    assert len(cleared) == 1 and (tmp_path / "state.json").exists()


# --------------------------------------------------------------------------- the MCAP log


def test_mcap_logs_the_faults_event_as_a_warning() -> None:
    assert mcap_sink.EVENT_LEVELS["faults"] == mcap_sink.Log.WARNING
