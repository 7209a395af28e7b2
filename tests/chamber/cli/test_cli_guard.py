"""The CLI's promise, for every command: exit 0 on success; on bad input one line on stderr
naming the file, key or flag and the problem, exit 2, nothing written; an unexpected
exception one line too (exit 1) with its traceback in a crash file.

Each case goes through ``chamber.cli.main.main`` in-process (a crash is made by replacing a
command function); the one exception is the spawned viewer, a real child process. No
test uses the network beyond 127.0.0.1, and none waits on the wall clock for more than
the viewer's one-second grace.
"""

from __future__ import annotations

import os
import re
import stat
import sys
import tempfile
import time
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import pytest
from rerun.chunk import RrdReader

from chamber import ui as dashboard
from chamber.cli import crash
from chamber.cli import log as cli_log
from chamber.cli import main as cli
from chamber.common import ids
from chamber.runtime.loop import Loop
from chamber.telemetry import records
from chamber.telemetry.bus import Item
from chamber.telemetry.mcap.codec import MAGIC
from chamber.telemetry.mcap.writer import McapSink
from chamber.telemetry.zenoh import session as zenoh_session
from drivers.emulated import EmulatedDriver

UNRELATED = b"time,value\n0,1\n"  # somebody's file that happens to sit where we write


@pytest.fixture(autouse=True)
def _crash_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Crash reports of these tests go to the test's directory, never to ~/.local/state."""
    path = tmp_path / "crashes"
    monkeypatch.setenv(crash.ENV_DIR, str(path))
    return path


@pytest.fixture
def work(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An empty working directory: whatever a command writes shows up here."""
    d = tmp_path / "work"
    d.mkdir()
    monkeypatch.chdir(d)
    return d


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small MCAP log as the service writes it: the config, two events."""
    d = tmp_path_factory.mktemp("log")
    meta = records.Meta("c1", "s", 1.0, ("temperature",), ("heater",), ("°C",))
    sink = McapSink(d, "c1", meta, config_payload=records.config(meta, {"controller": "sdtc"}))
    sink.open()
    for t in (0.0, 1.0):
        sink.write(Item("event", data={"kind": "command", "data": {"t": t, "verb": "setpoint"}}))
    sink.close()
    [path] = sink.files
    return path


def _one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1 and err.endswith("\n"), err
    return lines[0]


def _listing(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir())


def _unrelated(path: Path, mode: int = 0o640) -> Path:
    path.write_bytes(UNRELATED)
    path.chmod(mode)
    return path


# --------------------------------------------------------------------------- usage errors


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (
            ["simulate"],
            "chamber: simulate: the following arguments are required: file "
            "(see chamber simulate --help)",
        ),
        (
            ["log", "recover"],
            "chamber: log recover: the following arguments are required: FILE.mcap "
            "(see chamber log recover --help)",
        ),
        (
            ["simulate", "x.toml", "--bogus"],
            "chamber: simulate: unrecognized arguments: --bogus (see chamber simulate --help)",
        ),
        (["--bogus", "simulate", "x.toml"], "chamber: unrecognized arguments: --bogus"),
        ([], "chamber: the following arguments are required: COMMAND (see chamber --help)"),
        (["frobnicate"], "chamber: argument COMMAND: invalid choice: 'frobnicate'"),
        (
            ["dashboard", "--chamber", "X", "--duration", "-3", "--save", "out.rrd"],
            "chamber: dashboard: argument --duration: '-3': must be a finite number of "
            "seconds > 0 (see chamber dashboard --help)",
        ),
        (
            ["dashboard", "--chamber", "X", "--duration", "nan", "--save", "out.rrd"],
            "chamber: dashboard: argument --duration: 'nan'",
        ),
        (
            ["dashboard", "--chamber", "X", "--duration", "inf", "--save", "out.rrd"],
            "chamber: dashboard: argument --duration: 'inf'",
        ),
        (
            ["replay", "x.mcap", "--duration", "-3", "--save", "out.rrd"],
            "chamber: replay: argument --duration: '-3': must be a finite number of seconds > 0",
        ),
        (
            ["replay", "x.mcap", "--duration", "0", "--serve"],
            "chamber: replay: argument --duration: '0'",
        ),
        (
            ["dashboard", "--chamber", "X", "--serve", "--web-port", "0"],
            "chamber: dashboard: argument --web-port: '0': a port is 1..65535",
        ),
        (
            ["dashboard", "--chamber", "X", "--grpc-port", "65536"],
            "chamber: dashboard: argument --grpc-port: '65536': a port is 1..65535",
        ),
        (
            ["replay", "x.mcap", "--serve", "--web-port", "http"],
            "chamber: replay: argument --web-port: 'http' is not a port number",
        ),
        (
            ["dashboard", "--chamber", "a b", "--save", "out.rrd"],
            "chamber: dashboard: argument --chamber: 'a b': use letters, digits, '_' and '-' only",
        ),
        (
            ["dashboard", "--chamber", "", "--save", "out.rrd"],
            "chamber: dashboard: argument --chamber: '': an id must not be empty",
        ),
        (
            ["dashboard", "--chamber", "X", "--connect", "garbage", "--save", "out.rrd"],
            "chamber: dashboard: argument --connect: 'garbage' is not an endpoint like "
            "tcp/127.0.0.1:7447",
        ),
        (
            ["dashboard", "--chamber", "X", "--connect", "tcp/localhost", "--save", "out.rrd"],
            "chamber: dashboard: argument --connect: 'tcp/localhost' is not an endpoint",
        ),
        (
            ["dashboard", "--chamber", "X", "--connect", "tcp/127.0.0.1:0", "--save", "out.rrd"],
            "chamber: dashboard: argument --connect: 'tcp/127.0.0.1:0': the port must be 1..65535",
        ),
        (
            ["dashboard", "--chamber", "X", "--serve", "--save", "out.rrd"],
            "chamber: dashboard: argument --save: not allowed with argument --serve",
        ),
        (["cmd", "setpoint", "1", "--chamber", "X", "--timeout", "nan"], "chamber cmd: --timeout"),
        (
            ["cmd", "setpoint", "1", "--chamber", "X", "--timeout", "-1"],
            "chamber cmd: --timeout -1",
        ),
        (["cmd", "setpoint", "1", "--chamber", "X", "--timeout", "x"], "chamber: cmd: argument"),
        (["cmd", "setpoint", "1", "--chamber", "a b"], "chamber cmd: --chamber 'a b': use letters"),
        (["cmd", "setpoint", "1", "--chamber", ""], "chamber cmd: --chamber '': an id must not"),
        (
            ["cmd", "setpoint", "1", "--chamber", "X", "--connect", "garbage"],
            "chamber cmd: --connect: 'garbage' is not an endpoint",
        ),
        (["cmd", "setpoint", "abc", "--chamber", "X"], "chamber cmd: setpoint: 'abc' is not a"),
        (["cmd", "setpoint", "1e999", "--chamber", "X"], "chamber cmd: setpoint: '1e999' is not"),
        (["cmd", "mode", "manual nan", "--chamber", "X"], "chamber cmd: mode: manual duty: 'nan'"),
        (["cmd", "fire", "1", "--chamber", "X"], "chamber cmd: unknown command 'fire'"),
    ],
)
def test_bad_usage_is_one_line_exit_2_and_writes_nothing(
    argv: list[str], line: str, work: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(argv) == 2
    assert _one_line(capsys).startswith(line)
    assert _listing(work) == []


def test_help_is_as_it_was(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["simulate", "--help"]) == 0
    out = capsys.readouterr()
    assert out.out.startswith("usage: chamber simulate") and out.err == ""
    assert cli.main(["--help"]) == 0
    assert "--debug" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv",
    [
        ["--debug", "log", "info", "missing.mcap"],
        ["log", "info", "missing.mcap", "--debug"],
        ["log", "--debug", "info", "missing.mcap"],
    ],
)
def test_debug_goes_before_or_after_the_command(
    argv: list[str], work: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(argv) == 2
    assert _one_line(capsys) == "chamber: missing.mcap: no such file"


# --------------------------------------------------------------------------- run flags


@pytest.fixture
def run_config(tmp_path: Path) -> Path:
    """The embedded demo without zenoh: `chamber run` on it opens no port."""
    text = resources.files("chamber").joinpath("defaults/demo.toml").read_text(encoding="utf-8")
    path = tmp_path / "chamber.toml"
    path.write_text(text + "\n[telemetry]\nzenoh = false\n", encoding="utf-8")
    return path


@pytest.mark.parametrize(
    ("flags", "line"),
    [
        (["--id", ""], "chamber: --id: '': an id must not be empty"),
        (["--id", "a b"], "chamber: --id: 'a b': use letters, digits, '_' and '-' only"),
        (["--id", "x\n"], "chamber: --id: 'x\\n': use letters"),
        (["--log-dir", ""], "chamber: --log-dir: an empty path"),
        (["--duration", "-3"], "chamber: --duration: must be a finite number > 0"),
    ],
)
def test_run_refuses_an_empty_id_or_log_dir(
    flags: list[str],
    line: str,
    run_config: Path,
    work: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert cli.main(["run", str(run_config), *flags]) == 2
    assert _one_line(capsys).startswith(line)
    assert _listing(work) == []


def test_one_id_rule() -> None:
    assert ids.problem("chamber_1-A") is None
    assert ids.problem("x" * ids.MAX_LENGTH) is None
    for bad in ("", "a b", "a/b", "a*", "x\n", "é", "x" * (ids.MAX_LENGTH + 1)):
        problem = ids.problem(bad)
        assert problem is not None and "\n" not in problem


@pytest.mark.parametrize(
    "endpoint",
    [
        "tcp/127.0.0.1:7447",
        "tcp/localhost:7447",
        "tcp/[::1]:7447",
        "udp/224.0.0.224:7446",
        "tls/router.lab:7447",
        "quic/10.0.0.5:7447",
        "ws/127.0.0.1:8080",
        "tcp/127.0.0.1:7447#iface=lo",
        "unixsock-stream//run/chamber.sock",
    ],
)
def test_endpoints_of_the_grammar_pass(endpoint: str) -> None:
    assert zenoh_session.check_endpoint(endpoint) is None


@pytest.mark.parametrize(
    "endpoint",
    ["garbage", "tcp/localhost", "foo/bar:1", "tcp/a b:1", "tcp/h:0", "tcp/h:65536", "", "TCP/h:1"],
)
def test_endpoints_outside_the_grammar_fail(endpoint: str) -> None:
    problem = zenoh_session.check_endpoint(endpoint)
    assert problem is not None and problem.startswith(repr(endpoint))
    assert zenoh_session.check_endpoint("tcp/127.0.0.1:0", listen=True) is None


# --------------------------------------------------------------------------- --save


@pytest.mark.parametrize("command", ["dashboard", "replay"])
def test_save_refuses_an_unrelated_file_and_leaves_it_as_it_was(
    command: str, log: Path, work: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = _unrelated(work / "notes.rrd")
    head = ["dashboard", "--chamber", "X"] if command == "dashboard" else ["replay", str(log)]
    assert cli.main([*head, "--save", str(target)]) == 2
    assert _one_line(capsys) == (
        f"chamber: --save: {str(target)!r} exists and is not a file this command writes; "
        "give --force to replace it"
    )
    assert target.read_bytes() == UNRELATED and stat.S_IMODE(target.stat().st_mode) == 0o640
    assert _listing(work) == ["notes.rrd"]


@pytest.mark.parametrize(
    ("make", "problem"),
    [
        (lambda d: d / "sub", "is a directory"),
        (lambda d: d / "file" / "x.rrd", "Not a directory"),
        (lambda d: d / "missing" / "x.rrd", "does not exist"),
        (lambda d: Path("/proc/version"), "exists and is not a file this command writes"),
    ],
    ids=["directory", "under-a-file", "missing-directory", "proc"],
)
@pytest.mark.parametrize("command", ["dashboard", "replay"])
def test_save_refuses_what_is_no_file_to_write(
    command: str,
    make: Callable[[Path], Path],
    problem: str,
    log: Path,
    work: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    (work / "sub").mkdir()
    (work / "file").write_bytes(UNRELATED)
    target = make(work)
    head = ["dashboard", "--chamber", "X"] if command == "dashboard" else ["replay", str(log)]
    assert cli.main([*head, "--save", str(target)]) == 2
    line = _one_line(capsys)
    assert line.startswith("chamber: --save: ") and problem in line
    assert _listing(work) == ["file", "sub"] and _listing(work / "sub") == []
    assert (work / "file").read_bytes() == UNRELATED


def _read_rrd(path: Path) -> list[str]:
    """The entity paths of an .rrd, read back with rerun's own reader."""
    reader = RrdReader(path)
    assert len(reader.recordings()) == 1
    return sorted({chunk.entity_path for chunk in reader.stream()})


def test_replay_saves_through_a_temporary_file_renamed_when_done(
    log: Path, work: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = work / "run.rrd"
    assert cli.main(["replay", str(log), "--save", str(out)]) == 0
    assert "records from" in capsys.readouterr().err
    assert _listing(work) == ["run.rrd"]  # no temporary file left beside it
    assert out.read_bytes().startswith(dashboard.RRD_MAGIC)
    assert "/config" in _read_rrd(out)
    # A recording of ours is replaced without --force, and keeps its permission bits.
    out.chmod(0o604)
    before = out.read_bytes()
    assert cli.main(["replay", str(log), "--save", str(out)]) == 0
    assert out.read_bytes() != before and stat.S_IMODE(out.stat().st_mode) == 0o604
    assert "/config" in _read_rrd(out)


def test_replay_force_replaces_an_unrelated_file_keeping_its_mode(
    log: Path, work: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = _unrelated(work / "notes.rrd", 0o640)
    assert cli.main(["replay", str(log), "--save", str(target), "--force"]) == 0
    assert stat.S_IMODE(target.stat().st_mode) == 0o640
    assert "/config" in _read_rrd(target)
    assert _listing(work) == ["notes.rrd"]


def test_a_failed_replay_leaves_no_recording(
    work: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bogus = work / "notes.mcap"
    bogus.write_bytes(UNRELATED)
    mine = work / "old.rrd"
    mine.write_bytes(dashboard.RRD_MAGIC + b"\0" * 16)  # an older recording of ours
    before = mine.read_bytes()
    for out in (work / "new.rrd", mine):
        assert cli.main(["replay", str(bogus), "--save", str(out)]) == 2
        assert "not an MCAP file" in _one_line(capsys)
    assert mine.read_bytes() == before
    assert _listing(work) == ["notes.mcap", "old.rrd"]


def test_an_error_while_recording_removes_the_temporary_file(
    log: Path, work: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def broken(dash: dashboard.Dashboard, recs: Any) -> int:
        for record in recs:
            dash.feed(record)
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(dashboard, "run_replay", broken)
    assert cli.main(["replay", str(log), "--save", str(work / "x.rrd")]) == 1
    assert "internal error: RuntimeError: disk on fire" in _one_line(capsys)
    assert _listing(work) == []


# --------------------------------------------------------------------------- input files


@pytest.fixture
def odd_inputs(work: Path) -> dict[str, Path]:
    (work / "dir").mkdir()
    os.mkfifo(work / "fifo")
    (work / "empty").write_bytes(b"")
    (work / "garbage").write_bytes(b"\x00\xff garbage \x01")
    return {
        "directory": work / "dir",
        "fifo": work / "fifo",
        "empty": work / "empty",
        "missing": work / "missing",
        "garbage": work / "garbage",
        "device": Path("/dev/null"),
    }


INPUT_PROBLEMS = {
    "directory": "is a directory",
    "fifo": "is not a regular file",
    "device": "is not a regular file",
    "missing": "no such file",
}


@pytest.mark.parametrize("kind", ["directory", "fifo", "empty", "missing", "garbage", "device"])
@pytest.mark.parametrize(
    "argv",
    [
        ["log", "info", "{}"],
        ["log", "recover", "{}"],
        ["replay", "{}", "--save", "out.rrd"],
        ["router", "{}"],
    ],
    ids=["log-info", "log-recover", "replay", "router"],
)
def test_odd_input_files_are_one_line(
    argv: list[str],
    kind: str,
    odd_inputs: dict[str, Path],
    work: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    path = odd_inputs[kind]
    before = _listing(work)
    t0 = time.monotonic()
    assert cli.main([a.format(path) for a in argv]) == 2
    assert time.monotonic() - t0 < 10.0  # a FIFO is refused, not opened (that would block)
    line = _one_line(capsys)
    assert line.startswith(f"chamber: {path}: ")
    if kind in INPUT_PROBLEMS:
        assert line.startswith(f"chamber: {path}: {INPUT_PROBLEMS[kind]}")
    assert _listing(work) == before


# --------------------------------------------------------------------------- log recover -o


def test_recover_refuses_to_overwrite_an_unrelated_file(
    log: Path, work: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = _unrelated(work / "settings.toml")
    assert cli.main(["log", "recover", str(log), "-o", str(target)]) == 2
    assert _one_line(capsys) == (
        f"chamber: -o: {str(target)!r} exists and is not a file this command writes; "
        "give --force to replace it"
    )
    assert target.read_bytes() == UNRELATED and stat.S_IMODE(target.stat().st_mode) == 0o640
    assert _listing(work) == ["settings.toml"]


def test_recover_s_default_output_follows_the_same_rule(
    log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = tmp_path / "own" / "run.mcap"
    src.parent.mkdir()
    src.write_bytes(log.read_bytes())
    default = _unrelated(src.with_name("run-recovered.mcap"))
    assert cli.main(["log", "recover", str(src)]) == 2
    assert "give --force" in _one_line(capsys)
    assert default.read_bytes() == UNRELATED
    assert cli.main(["log", "recover", str(src), "--force"]) == 0
    assert default.read_bytes().startswith(MAGIC)
    assert stat.S_IMODE(default.stat().st_mode) == 0o640
    assert _listing(src.parent) == ["run-recovered.mcap", "run.mcap"]


def test_recover_force_replaces_keeping_the_mode_and_an_mcap_needs_no_force(
    log: Path, work: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = _unrelated(work / "settings.toml", 0o600)
    assert cli.main(["log", "recover", str(log), "-o", str(target), "--force"]) == 0
    assert str(target) in capsys.readouterr().out
    assert target.read_bytes().startswith(MAGIC)
    assert stat.S_IMODE(target.stat().st_mode) == 0o600
    assert cli.main(["log", "recover", str(log), "-o", str(target)]) == 0  # ours now
    assert _listing(work) == ["settings.toml"]


@pytest.mark.parametrize(
    ("make", "problem"),
    [
        (lambda d: d / "file" / "x.mcap", "Not a directory"),
        (lambda d: d / "sub", "is a directory"),
        (lambda d: Path("/proc/version"), "give --force"),
    ],
    ids=["under-a-file", "directory", "proc"],
)
def test_recover_refuses_what_is_no_file_to_write(
    make: Callable[[Path], Path],
    problem: str,
    log: Path,
    work: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    (work / "file").write_bytes(UNRELATED)
    (work / "sub").mkdir()
    assert cli.main(["log", "recover", str(log), "-o", str(make(work))]) == 2
    line = _one_line(capsys)
    assert line.startswith("chamber: -o: ") and problem in line
    assert _listing(work) == ["file", "sub"] and _listing(work / "sub") == []


# --------------------------------------------------------------------------- the viewer


def test_no_display_is_reported_at_once(
    log: Path, work: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    for var in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    port = str(dashboard.free_port())
    for argv in (["replay", str(log)], ["dashboard", "--chamber", "X"]):
        t0 = time.monotonic()
        assert cli.main([*argv, "--grpc-port", port]) == 2
        assert time.monotonic() - t0 < 2.0
        line = _one_line(capsys)
        assert "no display" in line and "--serve" in line and "--save" in line
    assert _listing(work) == []


def _fake_viewer(tmp_path: Path) -> Path:
    """A `rerun` that binds its port as the real one does without a display, then exits 1."""
    script = tmp_path / "rerun"
    script.write_text(
        f"#!{sys.executable}\n"
        "import socket, sys, time\n"
        "port = int(sys.argv[sys.argv.index('--port') + 1])\n"
        "s = socket.socket()\n"
        "s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)\n"
        "s.bind(('127.0.0.1', port))\n"
        "s.listen()\n"
        "time.sleep(0.3)\n"
        "sys.exit(1)\n",
        encoding="utf-8",
    )
    script.chmod(0o755)
    return script


def test_a_viewer_that_binds_then_dies_is_reported_within_the_grace(
    log: Path,
    tmp_path: Path,
    work: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setenv("RERUN_CLI_PATH", str(_fake_viewer(tmp_path)))
    monkeypatch.setenv("DISPLAY", ":99")  # named, but nothing there
    t0 = time.monotonic()
    assert cli.main(["replay", str(log), "--grpc-port", str(dashboard.free_port())]) == 2
    # The child's own start-up on a loaded machine, then at most the grace: far from the
    # ten seconds and more of waiting for a viewer that is gone.
    assert time.monotonic() - t0 < 6.0 + dashboard.SPAWN_GRACE_S
    line = _one_line(capsys)
    assert line.startswith("chamber: the rerun viewer exited with status 1")
    assert "use --serve for a web viewer or --save FILE.rrd" in line
    assert _listing(work) == []


# --------------------------------------------------------------------------- the guard


def _crash_with(exc_factory: Callable[[], BaseException]) -> Callable[[Any], int]:
    def command(args: Any) -> int:
        raise exc_factory()

    return command


def _recurse(args: Any) -> int:
    return _recurse(args) + 1


def _crashing(monkeypatch: pytest.MonkeyPatch, func: Callable[[Any], int]) -> None:
    # parser() looks the command functions up when main() builds it.
    monkeypatch.setattr(cli_log, "cmd_log_info", func)


LINE = re.compile(
    r"chamber: log info: internal error: (?P<what>.+) "
    r"\(traceback in (?P<path>\S+); --debug prints it\)"
)


@pytest.mark.parametrize(
    ("func", "what"),
    [
        (_crash_with(lambda: RuntimeError("boom\nand a second line")), "RuntimeError: boom and"),
        (_crash_with(lambda: KeyError("k")), "KeyError: 'k'"),
        (_crash_with(MemoryError), "MemoryError"),
        (_recurse, "RecursionError: maximum recursion depth exceeded"),
    ],
    ids=["runtime", "keyerror", "memory", "recursion"],
)
def test_an_unexpected_exception_is_one_line_and_a_crash_file(
    func: Callable[[Any], int],
    what: str,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    _crash_dir: Path,
) -> None:
    _crashing(monkeypatch, func)
    assert cli.main(["log", "info", "x.mcap"]) == 1
    m = LINE.fullmatch(_one_line(capsys))
    assert m is not None and m["what"].startswith(what)
    path = Path(m["path"])
    assert path.parent == _crash_dir
    assert re.fullmatch(r"crash-\d{8}T\d{6}\.\d{6}Z-\d+\.txt", path.name)
    text = path.read_text(encoding="utf-8")
    assert "argv: chamber log info x.mcap" in text
    assert f"python: {sys.version.split()[0]}" in text and "numpy: " in text
    assert "Traceback (most recent call last):" in text
    assert "\n" + what.split(":")[0] in text.split("Traceback (most recent call last):")[-1]
    assert stat.S_IMODE(path.stat().st_mode) == 0o600


@pytest.mark.parametrize("where", ["before", "after"])
def test_debug_prints_the_traceback_too(
    where: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    _crashing(monkeypatch, _crash_with(lambda: RuntimeError("boom")))
    argv = ["log", "info", "x.mcap"]
    argv = ["--debug", *argv] if where == "before" else [*argv, "--debug"]
    assert cli.main(argv) == 1
    err = capsys.readouterr().err.splitlines()
    assert err[0] == "Traceback (most recent call last):"
    assert "RuntimeError: boom" in err
    m = LINE.fullmatch(err[-1])
    assert m is not None and Path(m["path"]).is_file()


def test_the_crash_directory_falls_back_to_the_temp_dir(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "file").write_bytes(b"")
    monkeypatch.setenv(crash.ENV_DIR, str(tmp_path / "file" / "crash"))  # cannot be created
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    _crashing(monkeypatch, _crash_with(lambda: RuntimeError("boom")))
    assert cli.main(["log", "info", "x.mcap"]) == 1
    m = LINE.fullmatch(_one_line(capsys))
    assert m is not None
    assert Path(m["path"]).parent == tmp_path / "tmp" / f"chamber-crash-{os.getuid()}"


def test_the_crash_directory_follows_xdg_state_home(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.delenv(crash.ENV_DIR)
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    _crashing(monkeypatch, _crash_with(lambda: RuntimeError("boom")))
    assert cli.main(["log", "info", "x.mcap"]) == 1
    m = LINE.fullmatch(_one_line(capsys))
    assert m is not None and Path(m["path"]).parent == tmp_path / "state" / "chamber" / "crash"
    monkeypatch.setenv("XDG_STATE_HOME", "relative/state")  # not absolute: ignored
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert crash.directories()[0] == tmp_path / "home" / ".local" / "state" / "chamber" / "crash"


def test_no_crash_file_is_still_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "file").write_bytes(b"")
    monkeypatch.setenv(crash.ENV_DIR, str(tmp_path / "file" / "a"))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "file" / "b"))
    _crashing(monkeypatch, _crash_with(lambda: RuntimeError("boom")))
    assert cli.main(["log", "info", "x.mcap"]) == 1
    line = _one_line(capsys)
    assert line.startswith("chamber: log info: internal error: RuntimeError: boom (no crash file: ")


def test_only_the_newest_crash_files_are_kept(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], _crash_dir: Path
) -> None:
    _crash_dir.mkdir()
    old = [_crash_dir / f"crash-20200101T0000{i:02d}.000000Z-1.txt" for i in range(25)]
    for p in old:
        p.write_text("old\n")
    (_crash_dir / "notes.txt").write_text("not a report\n")
    _crashing(monkeypatch, _crash_with(lambda: RuntimeError("boom")))
    assert cli.main(["log", "info", "x.mcap"]) == 1
    m = LINE.fullmatch(_one_line(capsys))
    assert m is not None
    left = sorted(_crash_dir.glob("crash-*.txt"))
    assert len(left) == crash.KEEP and left[-1] == Path(m["path"])
    assert left[0] == old[25 - crash.KEEP + 1]  # the oldest went
    assert (_crash_dir / "notes.txt").exists()


@pytest.mark.parametrize(
    ("exc", "status"),
    [(KeyboardInterrupt, 130), (BrokenPipeError, 0)],
    ids=["ctrl-c", "broken-pipe"],
)
def test_ctrl_c_and_a_closed_pipe_keep_their_status(
    exc: type[BaseException],
    status: int,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    _crash_dir: Path,
) -> None:
    _crashing(monkeypatch, _crash_with(exc))
    assert cli.main(["log", "info", "x.mcap"]) == status
    assert capsys.readouterr().err == ""
    assert not _crash_dir.exists()


def test_an_exception_escaping_run_has_made_the_outputs_safe(
    run_config: Path,
    work: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    calls: list[str] = []
    safe, close = EmulatedDriver.safe, EmulatedDriver.close

    def recording_safe(self: EmulatedDriver) -> None:
        calls.append("safe")
        safe(self)

    def recording_close(self: EmulatedDriver) -> None:
        calls.append("close")
        close(self)

    def broken_tick(self: Loop, *args: Any, **kwargs: Any) -> None:
        calls.append("tick")
        raise RuntimeError("controller bug")

    monkeypatch.setattr(EmulatedDriver, "safe", recording_safe)
    monkeypatch.setattr(EmulatedDriver, "close", recording_close)
    monkeypatch.setattr(Loop, "_tick", broken_tick)
    assert cli.main(["run", str(run_config), "--speed", "1000", "--duration", "1"]) == 1
    assert _one_line(capsys).startswith(
        "chamber: run: internal error: RuntimeError: controller bug (traceback in "
    )
    # The loop's finally block ran before main saw the exception: safe, then close.
    assert calls[0] == "tick" and calls[1:3] == ["safe", "close"]


def test_a_config_error_is_still_exit_2(work: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["router", str(work / "missing.toml")]) == 2
    assert _one_line(capsys) == f"chamber: {work / 'missing.toml'}: no such file"
