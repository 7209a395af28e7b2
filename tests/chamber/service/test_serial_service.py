"""`chamber run` on a serial chamber, as the service runs it: the example configs with
their port pointed at an emulated device on a pseudo-terminal."""

from __future__ import annotations

import io

import numpy as np
import pytest
from support import DEPLOY
from support.service_run import run_args

from chamber.config import parse
from chamber.runtime.clock import ScaledClock
from chamber.service import run as service
from drivers.serial_emulators import EmulatedChamberBoard, EmulatedTclab


def _config(name: str, port: str, old_port: str) -> str:
    text = (DEPLOY / name).read_text(encoding="utf-8")
    assert f'port = "{old_port}"' in text
    text = text.replace(f'port = "{old_port}"', f'port = "{port}"')
    # The service would wait for the operator; here it starts controlling at once.
    text = text.replace('start_mode = "monitor"', 'start_mode = "run"')
    return text.replace('state_file = "/var/lib/chamber/state.json"\n', "")


def _run(text: str, duration: float, speed: float) -> tuple[int, list[str], str]:
    cfg = parse(text, "<test>")
    out, err = io.StringIO(), io.StringIO()
    rc = service.run(cfg, "<test>", run_args(duration), clock=ScaledClock(speed), out=out, err=err)
    return rc, out.getvalue().splitlines(), err.getvalue()


@pytest.mark.realtime
def test_tclab_chamber_runs_and_ends_with_the_heaters_off() -> None:
    with EmulatedTclab() as kit:
        rc, lines, err = _run(_config("tclab.toml", kit.port, "/dev/ttyACM0"), 40.0, 40.0)
        assert rc == 0, err
        assert len(lines) == 1 + 11  # header, ticks at 0, 4, ..., 40 s
        # No scenario: the set-point holds the first measurement (the kit at ambient).
        first = lines[1].split()
        assert float(first[1]) == pytest.approx(float(first[2]), abs=1e-3)
        assert kit.heater_pct == (0.0, 0.0)
        assert "outputs safe" in err


@pytest.mark.realtime
def test_framed_board_chamber_runs_and_ends_with_the_outputs_off() -> None:
    with EmulatedChamberBoard() as board:
        text = _config("serial-board.toml", board.port, "/dev/chamber/serial")
        rc, lines, err = _run(text, 2.0, 120.0)
        assert rc == 0, err
        assert len(lines) == 1 + 11
        assert np.all(np.asarray(board.duties) == 0.0)
        assert "outputs safe" in err
