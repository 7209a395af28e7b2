"""What `chamber.config.load` checks itself, so that every command refuses it alike
(docs/contract.md §2.1, §2.8, §2.9, §2.11): the renamed `[driver] timeout`, the
calibrations of analog inputs, the programs.

Each bad file is refused by `load` with its one-line ConfigError and by `chamber
check-config` with the same line, exit 2.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest
from support import DEPLOY
from support.cli_run import edit_once, one_error_line, run_main, write_config

from chamber.config import ConfigError, RenamedKeyWarning, SerialSection, load

TCLAB = (DEPLOY / "tclab.toml").read_text(encoding="utf-8")
USB6009 = (DEPLOY / "usb6009.toml").read_text(encoding="utf-8")
EMULATED = (DEPLOY / "emulated.toml").read_text(encoding="utf-8")
FRAMED = (DEPLOY / "serial-board.toml").read_text(encoding="utf-8")


def _refused_alike(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, key: str, problem: str
) -> None:
    """``text`` is refused by ``load`` and by ``check-config`` with ``FILE: key: problem``."""
    cfg = write_config(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load(cfg)
    assert (exc.value.key, exc.value.problem) == (key, problem)
    rc, out, err = run_main(capsys, "check-config", str(cfg))
    assert rc == 2 and out == []
    assert one_error_line(err) == f"chamber: {cfg}: {key}: {problem}"


# ------------------------------------------------------------------ [driver] timeout_s


@pytest.mark.parametrize("text", [TCLAB, FRAMED], ids=["tclab", "framed"])
def test_the_old_name_timeout_is_read_as_timeout_s_with_a_warning(
    tmp_path: Path, text: str
) -> None:
    cfg = write_config(tmp_path, edit_once(text, "timeout_s = 0.2", "timeout = 0.3"))
    with pytest.warns(RenamedKeyWarning) as said:
        section = load(cfg).driver
    assert isinstance(section, SerialSection) and section.timeout_s == 0.3
    (warning,) = said
    assert str(warning.message) == (
        f"{cfg}: driver.timeout: renamed timeout_s; the old name is read until the next release"
    )


def test_timeout_s_is_read_without_a_warning(tmp_path: Path) -> None:
    cfg = write_config(tmp_path, TCLAB)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        section = load(cfg).driver
    assert isinstance(section, SerialSection) and section.timeout_s == 0.2


def test_check_config_prints_the_warning_as_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = write_config(tmp_path, edit_once(TCLAB, "timeout_s = 0.2", "timeout = 0.2"))
    rc, out, err = run_main(capsys, "check-config", str(cfg))
    assert rc == 0 and len(out) == 1 and out[0].startswith(f"{cfg}: ok")
    assert err == [
        f"chamber: warning: RenamedKeyWarning: {cfg}: driver.timeout: renamed timeout_s; "
        "the old name is read until the next release"
    ]


def test_a_bad_value_under_the_old_name_names_the_key_as_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = edit_once(TCLAB, "timeout_s = 0.2", "timeout = 0")
    with pytest.warns(RenamedKeyWarning):
        _refused_alike(tmp_path, capsys, text, "driver.timeout", "Input should be greater than 0")


# ------------------------------------------------------------------ refused at load

RAMP = '{ type = "ramp", to = 30.0, rate = 0.5 }'
LM35 = 'calibration = { type = "lm35" }'


def _calibration(spec: str) -> str:
    return edit_once(USB6009, LM35, f"calibration = {spec}")


def _segment(segment: str) -> str:
    return edit_once(EMULATED, RAMP, segment)


REFUSED = [
    pytest.param(
        edit_once(TCLAB, "timeout_s = 0.2", "timeout_s = 0.2\ntimeout = 0.5"),
        "driver.timeout",
        "the old name of timeout_s, which is given too: keep timeout_s",
        id="timeout-and-timeout_s",
    ),
    pytest.param(
        _calibration('{ type = "linear" }'),
        "channels[0].calibration",
        "calibration type 'linear' is missing key 'gain'",
        id="calibration-missing-key",
    ),
    pytest.param(
        _calibration('{ type = "linear", gain = 0.0 }'),
        "channels[0].calibration",
        "calibration type 'linear': gain must be non-zero (a zero gain maps every voltage "
        "to offset)",
        id="calibration-zero-gain",
    ),
    pytest.param(
        _calibration('{ type = "lm35", gain = 2.0 }'),
        "channels[0].calibration",
        "calibration type 'lm35' has unknown key 'gain' (allowed: ['offset'])",
        id="calibration-key-of-another-type",
    ),
    pytest.param(
        _calibration('{ type = "polynomial", coeffs = [] }'),
        "channels[0].calibration",
        "calibration type 'polynomial': coeffs must hold at least one coefficient",
        id="calibration-no-coefficients",
    ),
    pytest.param(
        _calibration('{ type = "hih", supply_v = -5.0 }'),
        "channels[0].calibration",
        "calibration type 'hih': supply_v must be > 0 V, got -5.0",
        id="calibration-negative-supply",
    ),
    pytest.param(
        # The emulated chamber reads no volts, but a file is judged as a whole.
        edit_once(EMULATED, 'unit = "°C"', 'unit = "°C"\ncalibration = { type = "linear" }'),
        "channels[0].calibration",
        "calibration type 'linear' is missing key 'gain'",
        id="calibration-whatever-the-driver",
    ),
    pytest.param(
        edit_once(USB6009, LM35 + "\n", ""),
        "channels[0].calibration",
        "an analog input needs a calibration",
        id="analog-input-without-calibration",
    ),
    pytest.param(
        _segment('{ type = "ramp", to = 30.0 }'),
        "programs.anneal.segments[0].rate",
        "a ramp needs a rate or a duration",
        id="program-ramp-without-rate",
    ),
    pytest.param(
        _segment('{ type = "jump", to = 30.0 }'),
        "programs.anneal.segments[0].type",
        "unknown segment type 'jump' (known: step, ramp, soak, hold)",
        id="program-unknown-segment",
    ),
    pytest.param(
        _segment('{ type = "ramp", to = [30.0, "-"], rate = 0.5 }'),
        "programs.anneal.segments[0].to",
        "needs 1 value(s) (one per channel), got 2",
        id="program-values-per-channel",
    ),
    pytest.param(
        _segment('{ type = "ramp", to = nan, rate = 0.5 }'),
        "programs.anneal.segments[0].to",
        "must be finite",
        id="program-nan",
    ),
    pytest.param(
        _segment('{ type = "step", to = 95.0 }'),
        "programs.anneal.segments[0].to",
        "set-point 95 for channel 1 is at or above its high limit 45",
        id="program-above-the-high-limit",
    ),
]


@pytest.mark.parametrize(("text", "key", "problem"), REFUSED)
def test_refused_at_load_and_by_check_config_alike(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, key: str, problem: str
) -> None:
    _refused_alike(tmp_path, capsys, text, key, problem)
