"""The run the dashboard tests show: deploy/emulated.toml composed as `chamber run` composes
it, on a VirtualClock (support.telemetry_run)."""

from __future__ import annotations

import pytest
from support import DEPLOY
from support.telemetry_run import Run, record

from chamber.config import load


@pytest.fixture(scope="session")
def run() -> Run:
    """120 min of the emulated chamber: manual 0.5 at 20-30 min, then from 70 min manual at
    full heat, which passes a high limit of 30 °C (the file's is 45) and trips: SAFE."""
    cfg = load(DEPLOY / "emulated.toml")
    [channel] = cfg.channels
    cfg = cfg.model_copy(update={"channels": [channel.model_copy(update={"high_limit": 30.0})]})
    actions = {
        100: ("mode", "manual 0.5"),
        150: ("mode", "run"),
        350: ("mode", "manual 1.0"),
    }
    run = record(
        cfg,
        120.0,
        {k: (lambda lp, a=a: lp.command(*a)) for k, a in actions.items()},
        config_body={"controller": "sdtc"},
    )
    assert all(ok for ok, _ in run.replies), run.replies
    ticks = run.ticks
    assert [t.mode for t in ticks[:300]].count("manual") == 50
    assert any(t.alarms == ("high_limit",) for t in ticks), "full heat must trip"
    assert any(kind == "alarm" for kind, _ in run.events)
    return run
