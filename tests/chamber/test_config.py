"""Bad config files: exit 2, one line on stderr naming the file and the key, nothing else.

docs/contract.md §4: "on bad input a one-line error naming the file, the key and what is wrong,
exit 2, and nothing half-written". Most cases call chamber.cli.main.main in-process; a few run
the real console script.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Callable
from pathlib import Path

import pytest
from support import CHAMBER, examples
from support.cli_run import write_config

from chamber.cli import main as cli
from chamber.config import ConfigError, load, parse

# Example 3 of the thesis (3.35)-(3.38), a short scenario without noise.
GOOD = examples.example3(u_limits=(-5.0, 5.0), duration=10.0, disturbance=(5.0, -0.1), noise=False)

# GOOD's own [model] table, which the edits look for, and (5.38)'s 2x2 model, which some
# put in its place.
SISO_MODEL = "[model]\nnum = [1.0]\nden = [1.0, 1.0, 0.0]\ndelay = 4.0\n"
MIMO_MODEL = examples.mimo_538_model()

ALL = ("design", "check-config", "simulate")
SCENARIO_USERS = ("check-config", "simulate")


def sub(old: str, new: str) -> Callable[[str], str]:
    def edit(text: str) -> str:
        assert old in text, old
        return text.replace(old, new, 1)

    return edit


def add(extra: str) -> Callable[[str], str]:
    return lambda text: text + extra


# (case id, edit of GOOD, substrings the one error line must hold besides the file name,
#  commands that must reject it)
CASES: list[tuple[str, Callable[[str], str], tuple[str, ...], tuple[str, ...]]] = [
    ("bad toml", add("foo = [\n"), ("not valid TOML",), ALL),
    (
        "bad toml duplicate key",
        sub("sample_time = 0.2", "sample_time = 0.2\nsample_time = 0.5"),
        ("not valid TOML",),
        ALL,
    ),
    (
        "unknown top-level key",
        sub("sample_time", "bogus = 1\nsample_time"),
        ("bogus", "unknown key"),
        ALL,
    ),
    (
        "unknown model key",
        sub("delay = 4.0", "delay = 4.0\ngain = 2"),
        ("model.gain", "unknown key"),
        ALL,
    ),
    (
        "unknown controller key",
        sub("u_min", "bogus_gain = 3\nu_min"),
        ("controller.bogus_gain",),
        ALL,
    ),
    ("unknown noise key", add("noise = { variance = 0.1, sd = 3 }\n"), ("scenario.noise.sd",), ALL),
    ("unknown table", add("[extra]\nx = 1\n"), ("extra", "unknown key"), ALL),
    ("missing sample_time", sub("sample_time = 0.2\n", ""), ("sample_time", "missing"), ALL),
    ("missing time_unit", sub('time_unit = "s"\n', ""), ("time_unit", "missing"), ALL),
    ("missing model", sub(SISO_MODEL, ""), ("model", "missing"), ALL),
    ("missing den", sub("den = [1.0, 1.0, 0.0]\n", ""), ("model", "den"), ALL),
    ("missing controller type", sub('type = "sdtc"\n', ""), ("controller.type", "missing"), ALL),
    ("missing duration", sub("duration = 10.0\n", ""), ("scenario.duration", "missing"), ALL),
    ("wrong shape num", sub("num = [1.0]", "num = [[1.0]]"), ("model", "num"), ALL),
    ("wrong shape string num", sub("num = [1.0]", 'num = "one"'), ("model", "num"), ALL),
    ("string in num", sub("num = [1.0]", 'num = ["1.0"]'), ("model", "num"), ALL),
    ("boolean in num", sub("num = [1.0]", "num = [true]"), ("model", "num"), ALL),
    ("boolean delay", sub("delay = 4.0", "delay = true"), ("model", "delay"), ALL),
    ("string sample_time", sub("sample_time = 0.2", 'sample_time = "0.2"'), ("sample_time",), ALL),
    ("boolean sample_time", sub("sample_time = 0.2", "sample_time = true"), ("sample_time",), ALL),
    ("string in filter_poles", sub("[0.87, 0.965]", '["0.87", 0.965]'), ("filter_poles",), ALL),
    ("setpoint not a pair", sub("[[0.0, 1.0]]", "[[0.0, 1.0, 2.0]]"), ("scenario.setpoint",), ALL),
    ("setpoint not a list", sub("[[0.0, 1.0]]", "1.0"), ("scenario.setpoint",), ALL),
    (
        "wrong shape mimo delay",
        sub(SISO_MODEL, MIMO_MODEL.replace("[[0.22, 0.13], [0.0, 1.86]]", "[[0.22, 0.13]]")),
        ("model", "delay"),
        ALL,
    ),
    (
        "mimo num and den sizes differ",
        sub(SISO_MODEL, MIMO_MODEL.replace("[[2.829, 1.0], [36.71, 1.0]]]", "]")),
        ("model", "num and den"),
        ALL,
    ),
    (
        "a not square",
        sub(
            "num = [1.0]\nden = [1.0, 1.0, 0.0]",
            "a = [[0.0, 1.0]]\nb = [[0.0], [1.0]]\nc = [[1.0, 0.0]]",
        ),
        ("model.a", "must be a square"),
        ALL,
    ),
    (
        "state space and tf",
        sub("num = [1.0]", "num = [1.0]\na = [[0.0]]\nb = [[1.0]]\nc = [[1.0]]"),
        ("model", "num/den or a/b/c"),
        ALL,
    ),
    (
        "negative sample_time",
        sub("sample_time = 0.2", "sample_time = -0.2"),
        ("sample_time", "greater than or equal to"),
        ALL,
    ),
    ("zero sample_time", sub("sample_time = 0.2", "sample_time = 0"), ("sample_time",), ALL),
    ("nan sample_time", sub("sample_time = 0.2", "sample_time = nan"), ("sample_time",), ALL),
    ("bad time_unit", sub('"s"', '"h"'), ("time_unit",), ALL),
    ("negative delay", sub("delay = 4.0", "delay = -1.0"), ("model", "delay"), ALL),
    (
        "delay_steps on a continuous model",
        sub("delay = 4.0", "delay_steps = 20"),
        ("model", "delay_steps"),
        ALL,
    ),
    (
        "fractional delay_steps",
        sub(
            "num = [1.0]\nden = [1.0, 1.0, 0.0]\ndelay = 4.0",
            'domain = "z"\nnum = [0.0, 0.1]\nden = [1.0, -0.9]\ndelay_steps = 2.5',
        ),
        ("model", "delay_steps"),
        ALL,
    ),
    ("improper model", sub("num = [1.0]", "num = [1.0, 0.0, 0.0]"), ("model", "proper"), ALL),
    (
        "zero denominator",
        sub("den = [1.0, 1.0, 0.0]", "den = [0.0, 0.0]"),
        ("model.den", "all zeros"),
        ALL,
    ),
    ("infinite coefficient", sub("num = [1.0]", "num = [inf]"), ("model", "finite"), ALL),
    (
        "unknown controller type",
        sub('type = "sdtc"', 'type = "no-such-law"'),
        ("controller.type", "no-such-law"),
        ALL,
    ),
    (
        "sdtc without poles",
        sub("closed_loop_poles = [0.9, 0.5, 0.3]\n", ""),
        ("controller", "closed_loop_poles"),
        ALL,
    ),
    (
        "sdtc poles and f2",
        sub("filter_poles", "f2 = [1.0, 2.0]\nfilter_poles"),
        ("controller", "closed_loop_poles"),
        ALL,
    ),
    (
        "sdtc without filter",
        sub("filter_poles = [0.87, 0.965]\n", ""),
        ("controller", "filter_poles"),
        ALL,
    ),
    (
        "filter pole above 1",
        sub("[0.87, 0.965]", "[0.87, 1.2]"),
        ("controller", "filter_poles"),
        ALL,
    ),
    ("filter pole at 1", sub("[0.87, 0.965]", "[0.87, 1.0]"), ("controller", "filter_poles"), ALL),
    ("filter pole at -1", sub("[0.87, 0.965]", "[-1.0, 0.5]"), ("controller", "filter_poles"), ALL),
    (
        "complex filter beta",
        sub(
            "filter_poles = [0.87, 0.965]",
            "filter_complex = { beta = 1.5, sigma = 0.1, omega = 0.1 }",
        ),
        ("controller.filter_complex.beta",),
        ALL,
    ),
    (
        "complex filter sigma",
        sub(
            "filter_poles = [0.87, 0.965]",
            "filter_complex = { beta = 0.5, sigma = -0.1, omega = 0.1 }",
        ),
        ("controller.filter_complex.sigma",),
        ALL,
    ),
    (
        "keep an integrator",
        sub("filter_poles", "keep_poles = [1.0]\nfilter_poles"),
        ("controller", "keep_poles", "not stable"),
        ALL,
    ),
    (
        "keep an unstable pole",
        lambda t: sub("den = [1.0, 1.0, 0.0]", "den = [1.0, -1.0]")(
            sub("[0.9, 0.5, 0.3]", "[0.9]")(t)
        ).replace("filter_poles", "keep_poles = [1.2214027581601699]\nfilter_poles"),
        ("controller", "keep_poles", "not stable"),
        ALL,
    ),
    (
        "keep a non-pole",
        sub("filter_poles", "keep_poles = [0.5]\nfilter_poles"),
        ("controller", "keep_poles", "not a pole"),
        ALL,
    ),
    ("mimo model with sdtc", sub(SISO_MODEL, MIMO_MODEL), ("controller", "sdtc", "2 x 2"), ALL),
    (
        "too few closed_loop_poles",
        sub("[0.9, 0.5, 0.3]", "[0.9, 0.5]"),
        ("controller", "closed_loop_poles", "needs 3"),
        ALL,
    ),
    (
        "too many closed_loop_poles",
        sub("[0.9, 0.5, 0.3]", "[0.9, 0.5, 0.3, 0.2]"),
        ("controller", "closed_loop_poles", "needs 3"),
        ALL,
    ),
    (
        "unstable closed_loop_poles",
        sub("[0.9, 0.5, 0.3]", "[0.9, 0.5, 1.3]"),
        ("controller", "closed_loop_poles"),
        ALL,
    ),
    (
        "setpoint times decreasing",
        sub("[[0.0, 1.0]]", "[[5.0, 1.0], [1.0, 2.0]]"),
        ("scenario.setpoint", "increasing"),
        ALL,
    ),
    (
        "disturbance times decreasing",
        sub("[[5.0, -0.1]]", "[[5.0, -0.1], [1.0, 0.0]]"),
        ("scenario.input_disturbance", "increasing"),
        ALL,
    ),
    (
        "plant size differs from model",
        sub(
            "[controller]",
            "[plant]\nnum = [[[1.0], [2.0]]]\nden = [[[1.0, 1.0], [1.0, 1.0]]]\n\n[controller]",
        ),
        ("plant", "1 x 2", "1 x 1"),
        ALL,
    ),
    (
        "bad plant",
        sub("[controller]", "[plant]\nnum = [1.0]\nden = [0.0]\n\n[controller]"),
        ("plant",),
        ALL,
    ),
    ("u_min above u_max", sub("u_min = -5.0", "u_min = 6.0"), ("controller.u_min", "u_max"), ALL),
    ("u_min of two inputs", sub("u_min = -5.0", "u_min = [-5.0, 1.0]"), ("controller.u_min",), ALL),
    ("negative duration", sub("duration = 10.0", "duration = -1.0"), ("scenario.duration",), ALL),
    (
        "infinite duration",
        sub("duration = 10.0", "duration = inf"),
        ("scenario.duration", "finite"),
        ALL,
    ),
    (
        "negative noise variance",
        add("noise = { start = 1.0, variance = -0.1 }\n"),
        ("scenario.noise.variance",),
        ALL,
    ),
    (
        "boolean noise seed",
        add("noise = { variance = 0.1, seed = true }\n"),
        ("scenario.noise.seed",),
        ALL,
    ),
    (
        "setpoint of two outputs",
        sub("[[0.0, 1.0]]", "[[0.0, [1.0, 2.0]]]"),
        ("scenario.setpoint[0]", "needs 1"),
        ALL,  # validated at load: a file with a bad scenario is a bad file
    ),
    ("no scenario", lambda t: t.split("[scenario]")[0], ("scenario",), ("simulate",)),
]


def _args(command: str, cfg: Path, csv: Path) -> list[str]:
    if command == "design":
        return ["design", str(cfg), "--json"]
    if command == "simulate":
        return ["simulate", str(cfg), "--json", "--csv", str(csv)]
    return ["check-config", str(cfg)]


def _assert_one_error_line(err: str, out: str, cfg: Path, needles: tuple[str, ...]) -> None:
    assert out == ""
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert str(cfg) in err, err
    for needle in needles:
        assert needle in err, (needle, err)


@pytest.mark.parametrize(
    ("edit", "needles", "commands"), [c[1:] for c in CASES], ids=[c[0] for c in CASES]
)
def test_bad_config_exit_2(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    edit: Callable[[str], str],
    needles: tuple[str, ...],
    commands: tuple[str, ...],
) -> None:
    cfg = write_config(tmp_path, edit(GOOD))
    csv = tmp_path / "out.csv"
    for command in ALL:
        rc = cli.main(_args(command, cfg, csv))
        cap = capsys.readouterr()
        if command in commands:
            assert rc == 2, (command, cap.err)
            _assert_one_error_line(cap.err, cap.out, cfg, needles)
        else:
            assert rc == 0, (command, cap.err)
    # Nothing half-written: no CSV, no temporary file beside it.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["loop.toml"]


def test_good_config_passes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = write_config(tmp_path, GOOD)
    assert cli.main(["check-config", str(cfg)]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"{cfg}: ok") and out.count("\n") == 1
    csv = tmp_path / "out.csv"
    assert cli.main(["simulate", str(cfg), "--json", "--csv", str(csv)]) == 0
    assert csv.exists()


UNREADABLE: list[tuple[str, Callable[[Path], Path], tuple[str, ...]]] = [
    ("missing file", lambda d: d / "nope.toml", ("no such file",)),
    ("directory", lambda d: (d / "adir.toml").mkdir() or d / "adir.toml", ("is a directory",)),
    (
        "fifo",
        lambda d: os.mkfifo(d / "fifo.toml") or d / "fifo.toml",  # a read would block
        ("not a regular file",),
    ),
    (
        "not utf-8",
        lambda d: (
            (d / "latin1.toml").write_bytes('time_unit = "s"  # \xb0C\n'.encode("latin-1"))
            and d / "latin1.toml"
        ),
        ("UTF-8",),
    ),
]


@pytest.mark.parametrize(
    ("make", "needles"), [u[1:] for u in UNREADABLE], ids=[u[0] for u in UNREADABLE]
)
def test_unreadable_file_exit_2(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    make: Callable[[Path], Path],
    needles: tuple[str, ...],
) -> None:
    cfg = make(tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    for command in ALL:
        assert cli.main(_args(command, cfg, tmp_path / "out.csv")) == 2
        cap = capsys.readouterr()
        _assert_one_error_line(cap.err, cap.out, cfg, needles)
    assert sorted(p.name for p in tmp_path.iterdir()) == before


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads a file whatever its mode")
def test_unreadable_permissions_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = write_config(tmp_path, GOOD)
    cfg.chmod(0)
    try:
        assert cli.main(["check-config", str(cfg)]) == 2
        cap = capsys.readouterr()
        _assert_one_error_line(cap.err, cap.out, cfg, ("cannot read",))
    finally:
        cfg.chmod(0o644)


def test_csv_in_missing_directory_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = write_config(tmp_path, GOOD)
    csv = tmp_path / "no" / "such" / "out.csv"
    assert cli.main(["simulate", str(cfg), "--json", "--csv", str(csv)]) == 2
    cap = capsys.readouterr()
    # chamber.common.outputs names the flag and the missing directory
    # (tests/chamber/ui/test_dashboard.py).
    _assert_one_error_line(cap.err, cap.out, csv.parent, ("--csv", "does not exist"))
    assert not (tmp_path / "no").exists()


def test_config_error_names_file_and_key() -> None:
    with pytest.raises(ConfigError) as exc:
        parse(GOOD.replace("sample_time = 0.2", "sample_time = -1"), "x.toml")
    assert exc.value.source == "x.toml"
    assert exc.value.key == "sample_time"
    assert str(exc.value).startswith("x.toml: sample_time: ")
    with pytest.raises(ConfigError) as exc:
        load("/nonexistent/dir/x.toml")
    assert exc.value.source == "/nonexistent/dir/x.toml"


def test_config_is_frozen() -> None:
    cfg = parse(GOOD, "x.toml")
    with pytest.raises(Exception):  # noqa: B017 - pydantic's frozen-instance error
        cfg.sample_time = 1.0  # type: ignore[misc]


# ------------------------------------------------------------------ the real console script


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([CHAMBER, *args], capture_output=True, text=True, timeout=60)


def test_console_script_design_bad_file(tmp_path: Path) -> None:
    cfg = write_config(tmp_path, GOOD.replace("[0.87, 0.965]", "[0.87, 1.2]"))
    p = _run("design", str(cfg), "--json")
    assert p.returncode == 2
    _assert_one_error_line(p.stderr, p.stdout, cfg, ("controller", "filter_poles"))


def test_console_script_simulate_bad_file_writes_nothing(tmp_path: Path) -> None:
    cfg = write_config(tmp_path, GOOD.replace('type = "sdtc"', 'type = "no-such-law"'))
    csv = tmp_path / "out.csv"
    p = _run("simulate", str(cfg), "--json", "--csv", str(csv))
    assert p.returncode == 2
    _assert_one_error_line(p.stderr, p.stdout, cfg, ("controller.type",))
    assert sorted(x.name for x in tmp_path.iterdir()) == ["loop.toml"]


def test_console_script_check_config_missing_file(tmp_path: Path) -> None:
    cfg = tmp_path / "missing.toml"
    p = _run("check-config", str(cfg))
    assert p.returncode == 2
    _assert_one_error_line(p.stderr, p.stdout, cfg, ("no such file",))
