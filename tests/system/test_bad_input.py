"""Bad numbers and shapes in a config never reach the heater.

Every number in a file is finite and in range unless its key says otherwise (README, "A
config file"): a NaN limit compares false with everything, so a NaN high limit would be a
disabled trip. Each case goes through `chamber.cli.main.main` as a user would; `check-config`,
`design`, `simulate` and `run` refuse it alike, in one line naming the file and the key.
Set-points from every source (scenario, program, operator) obey one rule
(`chamber.runtime.safety.setpoint_problem`).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from support import DEPLOY

from chamber.cli import main as cli
from chamber.config import load, parse
from chamber.runtime.clock import VirtualClock
from chamber.runtime.safety import setpoint_problem
from chamber.service import run as service

EMULATED = (DEPLOY / "emulated.toml").read_text(encoding="utf-8")
GPC_DTC = (DEPLOY / "emulated-gpc-dtc.toml").read_text(encoding="utf-8")
MIMO = (DEPLOY / "emulated-mimo.toml").read_text(encoding="utf-8")


def _sub(text: str, old: str, new: str) -> str:
    assert text.count(old) >= 1, f"{old!r} not in the example"
    return text.replace(old, new, 1)


def _refused(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    text: str,
    key: str,
    problem: str,
    commands: tuple[str, ...] = ("check-config", "design", "run"),
) -> str:
    cfg = tmp_path / "loop.toml"
    cfg.write_text(text, encoding="utf-8")
    before = sorted(p.name for p in tmp_path.iterdir())
    line = ""
    for command in commands:
        argv = [command, str(cfg)]
        if command == "design":
            argv.append("--json")
        if command == "run":
            argv += ["--duration", "1", "--log-dir", str(tmp_path / "logs")]
        rc = cli.main(argv)
        cap = capsys.readouterr()
        assert rc == 2, (command, cap.err)
        assert cap.out == "", (command, cap.out)
        assert cap.err.count("\n") == 1 and "Traceback" not in cap.err, cap.err
        assert str(cfg) in cap.err and key in cap.err and problem in cap.err, cap.err
        line = cap.err
    assert sorted(p.name for p in tmp_path.iterdir()) == before, "a refused file wrote something"
    return line


# --------------------------------------------------------------------- class 1: safety

SAFETY_KEYS = [
    # (key in the message, text in deploy/emulated.toml, the template with {v})
    ("channels[0].high_limit", "high_limit = 45.0", "high_limit = {v}"),
    ("channels[0].valid[1]", "valid = [-10.0, 90.0]", "valid = [-10.0, {v}]"),
    ("channels[0].valid[0]", "valid = [-10.0, 90.0]", "valid = [{v}, 90.0]"),
    ("safety.hysteresis", "hysteresis = 2.0", "hysteresis = {v}"),
    ("safety.stuck_ticks", "stuck_ticks = 25", "stuck_ticks = {v}"),
    ("safety.max_bad_readings", "max_bad_readings = 2", "max_bad_readings = {v}"),
    ("safety.stale_after", "max_bad_readings = 2", "max_bad_readings = 2\nstale_after = {v}"),
    ("safety.heater_check[0].min_duty", "min_duty = 0.9", "min_duty = {v}"),
    ("safety.heater_check[0].window", "window = 6.0", "window = {v}"),
    ("safety.heater_check[0].min_rise", "min_rise = 0.3", "min_rise = {v}"),
    ("service.max_overruns", "max_overruns = 3", "max_overruns = {v}"),
    ("service.power_fail.max_outage", "max_outage = 5.0", "max_outage = {v}"),
    ("actuators[0].safe", "safe = 0.0", "safe = {v}"),
    ("controller.u_max", "u_max = 1.0", "u_max = {v}"),
]


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
@pytest.mark.parametrize(("key", "old", "new"), SAFETY_KEYS, ids=[k for k, _, _ in SAFETY_KEYS])
def test_a_safety_number_must_be_finite(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    key: str,
    old: str,
    new: str,
    value: str,
) -> None:
    text = _sub(EMULATED, old, new.format(v=value))
    _refused(tmp_path, capsys, text, key, "number")


NEGATIVE_REFUSED = [k for k in SAFETY_KEYS if not k[0].startswith(("channels", "actuators"))]
NEGATIVE_REFUSED = [k for k in NEGATIVE_REFUSED if k[0] != "controller.u_max"]


@pytest.mark.parametrize(
    ("key", "old", "new"), NEGATIVE_REFUSED, ids=[k for k, _, _ in NEGATIVE_REFUSED]
)
def test_a_safety_number_must_be_in_range(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], key: str, old: str, new: str
) -> None:
    text = _sub(EMULATED, old, new.format(v="-1"))
    _refused(tmp_path, capsys, text, key, "")


def test_a_nan_high_limit_no_longer_runs_past_the_trip(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The reported defect: set-point 40 with high_limit = nan reached 40.05 °C unalarmed."""
    text = _sub(EMULATED, "high_limit = 45.0", "high_limit = nan")
    text = _sub(text, "[1.0, 26.0]", "[1.0, 40.0]")
    _refused(tmp_path, capsys, text, "channels[0].high_limit", "not nan")


def test_a_high_limit_under_the_valid_range_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = _sub(EMULATED, "high_limit = 45.0", "high_limit = -20.0")
    _refused(tmp_path, capsys, text, "channels[0].high_limit", "every plausible reading")


# ------------------------------------------------- class 7: accepted silently, now refused

SILENT = [
    (
        "filter_complex sigma inf",
        EMULATED,
        "filter_poles = [0.9, 0.95]\nu_min",
        "filter_complex = { beta = 0.9, sigma = inf, omega = 0.5 }\nu_min",
        "controller.filter_complex.sigma",
        "finite",
    ),
    (
        "filter_complex omega above pi",
        EMULATED,
        "filter_poles = [0.9, 0.95]\nu_min",
        "filter_complex = { beta = 0.9, sigma = 0.4, omega = 4.0 }\nu_min",
        "controller.filter_complex.omega",
        "3.14",
    ),
    (
        "empty filter_poles",
        EMULATED,
        "filter_poles = [0.9, 0.95]",
        "filter_poles = []",
        "controller.filter_poles",
        "at least 1",
    ),
    (
        "empty closed_loop_poles",
        EMULATED,
        "closed_loop_poles = [0.9]",
        "closed_loop_poles = []",
        "controller.closed_loop_poles",
        "at least one",
    ),
    (
        "unstable closed_loop_poles",
        EMULATED,
        "closed_loop_poles = [0.9]",
        "closed_loop_poles = [1.2]",
        "controller.closed_loop_poles",
        "(-1, 1)",
    ),
    (
        "gpc-dtc horizon zero",
        GPC_DTC,
        "horizon = [6, 10]",
        "horizon = [0, 0]",
        "controller.horizon",
        "at least one p_i must be >= 1",
    ),
    (
        "heater_check window inf",
        EMULATED,
        "window = 6.0",
        "window = inf",
        "safety.heater_check[0].window",
        "finite",
    ),
    (
        "program ramp above the high limit",
        EMULATED,
        "to = 30.0, rate = 0.5",
        "to = 300.0, rate = 0.5",
        "programs.anneal.segments[0].to",
        "high limit 45",
    ),
    (
        "program step below the valid range",
        EMULATED,
        '{ type = "hold" }',
        '{ type = "step", to = -50.0 }',
        "programs.anneal.segments[3].to",
        "valid range",
    ),
    (
        "scenario set-point above the high limit",
        EMULATED,
        "[1.0, 26.0]",
        "[1.0, 46.0]",
        "scenario.setpoint[1]",
        "high limit 45",
    ),
    (
        "noise seed negative",
        EMULATED,
        "seed = 7",
        "seed = -1",
        "scenario.noise.seed",
        "greater than or equal to 0",
    ),
    ("plant y0 nan", EMULATED, "y0 = 20.7", "y0 = nan", "plant.y0", "not nan"),
    (
        "plant y0 count",
        EMULATED,
        "y0 = 20.7",
        "y0 = [20.7, 21.0]",
        "plant.y0",
        "one output",
    ),
    (
        "setpoint_rate count",
        EMULATED,
        "setpoint_rate = 1.0",
        "setpoint_rate = [1.0, 2.0]",
        "service.setpoint_rate",
        "one output",
    ),
    (
        "ragged MIMO num",
        GPC_DTC,
        "num = [[[10.6], [-7.099]], [[-1.123], [23.66]]]",
        "num = [[[10.6], [-7.099]], [[-1.123]]]",
        "model.num[1]",
        "same number",
    ),
    (
        "mixed MIMO num",
        GPC_DTC,
        "num = [[[10.6], [-7.099]], [[-1.123], [23.66]]]",
        "num = [[[10.6], [-7.099]], [[-1.123], 23.66]]",
        "model.num[1][1]",
        "list of coefficients",
    ),
    (
        "a whole number given as a float",
        EMULATED,
        "stuck_ticks = 25",
        "stuck_ticks = 25.5",
        "safety.stuck_ticks",
        "whole number",
    ),
    (
        "a whole number given as text",
        EMULATED,
        "max_overruns = 3",
        'max_overruns = "3"',
        "service.max_overruns",
        "whole number",
    ),
    (
        "an empty state_file",
        EMULATED,
        '# state_file = "/var/lib/chamber/state.json"',
        'state_file = ""',
        "service.state_file",
        "at least 1",
    ),
    (
        "a heater check on a missing input",
        EMULATED,
        "input = 1, channel = 1",
        "input = 2, channel = 1",
        "safety.heater_check[0].input",
        "1 input",
    ),
    (
        "a sample time too small to keep digits",
        EMULATED,
        "sample_time = 0.2",
        "sample_time = 1e-300",
        "sample_time",
        "greater than or equal to",
    ),
]


@pytest.mark.parametrize(
    ("text", "old", "new", "key", "problem"),
    [c[1:] for c in SILENT],
    ids=[c[0] for c in SILENT],
)
def test_accepted_silently_before_now_refused(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    text: str,
    old: str,
    new: str,
    key: str,
    problem: str,
) -> None:
    _refused(tmp_path, capsys, _sub(text, old, new), key, problem)


def test_pid_derivative_filter_must_be_finite(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = re.sub(
        r"\[controllers\.robust\].*?u_max = 1\.0\n",
        '[controllers.robust]\ntype = "pid"\nkp = 0.5\nti = 10.0\ntd = 1.0\n'
        "derivative_filter = inf\nu_min = 0.0\nu_max = 1.0\n",
        EMULATED,
        flags=re.S,
    )
    _refused(tmp_path, capsys, text, "controllers.robust.derivative_filter", "finite")


@pytest.mark.parametrize("value", ["nan", "-inf", "0.0", "-1.0", "[1.0, nan]"])
def test_a_setpoint_rate_is_positive_or_inf(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], value: str
) -> None:
    text = _sub(EMULATED, "setpoint_rate = 1.0", f"setpoint_rate = {value}")
    _refused(tmp_path, capsys, text, "service.setpoint_rate", "")


def test_an_infinite_setpoint_rate_is_no_limit() -> None:
    """`inf` is documented for setpoint_rate (chamber.runtime.program: that output is unlimited)."""
    cfg = parse(_sub(EMULATED, "setpoint_rate = 1.0", "setpoint_rate = inf"), "<test>")
    assert cfg.service.setpoint_rate == math.inf


def test_pid_integral_time_may_be_infinite(tmp_path: Path) -> None:
    """`ti = inf` is documented (no integral action): the one kind of key that takes inf."""
    text = re.sub(
        r"\[controllers\.robust\].*?u_max = 1\.0\n",
        '[controllers.robust]\ntype = "pid"\nkp = 0.5\nti = inf\nu_min = 0.0\nu_max = 1.0\n',
        EMULATED,
        flags=re.S,
    )
    cfg = parse(text, "<test>")
    assert math.isinf(cfg.controllers["robust"].ti or 0.0)
    text_nan = text.replace("ti = inf", "ti = nan")
    with pytest.raises(Exception, match="not nan"):
        parse(text_nan, "<test>")


# ---------------------------------------------------------- class 8: messages that say it


def test_nan_poles_name_the_key(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = _sub(EMULATED, "filter_poles = [0.9, 0.95]", "filter_poles = [0.9, nan]")
    _refused(tmp_path, capsys, text, "controller.filter_poles[1]", "not nan")


def test_one_loop_for_a_two_by_two_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    start = MIMO.index("[[controller.loops]]")
    second = MIMO.index("[[controller.loops]]", start + 1)
    rest = MIMO.index("\n[", MIMO.index("\n", second + 1))
    one_loop = MIMO[:second] + MIMO[rest + 1 :]
    line = _refused(tmp_path, capsys, one_loop, "controller", "loop")
    assert "permutation of 1..1" not in line


def test_keep_poles_lists_the_model_poles(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = _sub(EMULATED, "[plant]", "[plant]")
    text = _sub(
        text,
        "closed_loop_poles = [0.9]\nfilter_poles = [0.9, 0.95]",
        "closed_loop_poles = [0.9]\nfilter_poles = [0.9, 0.95]\nkeep_poles = [1.2214]",
    )
    line = _refused(tmp_path, capsys, text, "controller", "is not a pole of the model")
    # The model 0.6 e^-2s / s has one pole, the integrator at z = 1.
    assert "its poles: 1" in line and "1e-06" in line


def test_a_utf8_bom_is_read(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "bom.toml"
    cfg.write_bytes(b"\xef\xbb\xbf" + EMULATED.encode("utf-8"))
    assert cli.main(["check-config", str(cfg)]) == 0
    assert "ok" in capsys.readouterr().out
    assert load(cfg).controller.type == "sdtc"


def test_toml_nested_thousands_deep_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = EMULATED + "\n[extra]\nx = " + "[" * 3000 + "]" * 3000 + "\n"
    _refused(tmp_path, capsys, text, "", "nested deeper than 16")


# ------------------------------------------------------ one set-point rule, every source


def test_the_set_point_rule() -> None:
    assert setpoint_problem(30.0, 0, 45.0, -10.0, 90.0) is None
    assert "high limit 45" in (setpoint_problem(45.0, 0, 45.0, -10.0, 90.0) or "")
    assert "below its valid range" in (setpoint_problem(-500.0, 0, 45.0, -10.0, 90.0) or "")
    assert "above its valid range" in (setpoint_problem(95.0, 1, None, -10.0, 90.0) or "")
    assert "channel 2" in (setpoint_problem(math.nan, 1, None, None, None) or "")
    assert setpoint_problem(1e6, 0, None, None, None) is None


@pytest.mark.parametrize(
    ("value", "problem"),
    [(-500.0, "below its valid range"), (46.0, "high limit 45"), (95.0, "high limit 45")],
)
def test_the_operator_is_held_to_the_same_rule(value: float, problem: str) -> None:
    cfg = load(DEPLOY / "emulated.toml")
    comp = service.compose(cfg, "<test>", clock=VirtualClock())
    ok, message = comp.loop.command("setpoint", value)
    assert not ok and problem in message
    expected = setpoint_problem(value, 0, 45.0, -10.0, 90.0)
    assert message == expected
    ok, _ = comp.loop.command("setpoint", 30.0)
    assert ok


def test_a_program_that_stays_inside_the_rule_loads() -> None:
    cfg = parse(_sub(EMULATED, "to = 30.0, rate", "to = 44.9, rate"), "<test>")
    assert "anneal" in cfg.programs
    np.testing.assert_equal(cfg.channels[0].high_limit, 45.0)
