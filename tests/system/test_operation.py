"""Operating the service: modes, bumpless switching, programs, rate limits, MIMO loops,
operator commands and power-fail resume — on virtual time, through the same composition
as `chamber run`."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from support.service_loop import composed_loop, deploy_config
from support.service_run import run_args, unclean_state

from chamber.runtime.clock import VirtualClock
from chamber.runtime.loop import Loop, Tick
from chamber.runtime.state import PowerFailPolicy, StateStore, decide_start
from chamber.service import run as service

_cfg = deploy_config
_loop = composed_loop


def _u(ticks: list[Tick]) -> np.ndarray:
    return np.array([float(t.u_applied[0]) for t in ticks])


def test_manual_and_back_to_run_is_bumpless() -> None:
    def to_setpoint_y(loop: Loop) -> Any:
        assert loop.last is not None
        return loop.command("setpoint", float(loop.last.y[0]))

    actions = {
        100: lambda lp: lp.command("mode", "manual"),  # holds the duty it had
        150: lambda lp: lp.command("mode", "manual 0.5"),
        249: to_setpoint_y,  # the operator puts the set-point where the chamber is
        250: lambda lp: lp.command("mode", "run"),
    }
    # Without the set-point rate limit, so that r = y holds exactly at the switch.
    cfg = _cfg()
    cfg = cfg.model_copy(update={"service": cfg.service.model_copy(update={"setpoint_rate": None})})
    loop, ticks, replies = _loop(cfg, actions)
    loop.run(80.0)
    assert all(ok for ok, _ in replies), replies
    u = _u(ticks)
    modes = [t.mode for t in ticks]
    assert modes[100] == "run" and modes[101:251] == ["manual"] * 150
    assert np.all(u[101:151] == u[100])  # manual took over at the duty in force
    assert np.all(u[151:251] == 0.5)
    assert modes[251] == "run"
    # Back in RUN from r = y at u = 0.5: the SDTC starts where manual left it, moved only
    # by the change of y over the last tick (a reset at u = 0 would drop it to 0).
    assert abs(u[251] - 0.5) < 0.05
    assert np.max(np.abs(np.diff(u[251:260]))) < 0.02  # smooth control action, no step


def test_switching_controllers_at_run_time_is_bumpless() -> None:
    # At 180 min the chamber has long settled at 26 °C: the controller taking over must
    # carry on at the same duty.
    loop, ticks, replies = _loop(_cfg(), {899: lambda lp: lp.command("controller", "robust")})
    loop.run(200.0)
    assert replies == [(True, "controller robust")]
    assert ticks[899].controller == "main" and ticks[900].controller == "robust"
    u = _u(ticks)
    assert abs(u[900] - u[899]) < 1e-3
    # ... and the new controller still holds the set-point.
    assert abs(float(ticks[-1].y[0]) - 26.0) < 0.1


def test_the_setpoint_rate_limit_applies_to_operator_steps() -> None:
    loop, ticks, _ = _loop(_cfg(), {200: lambda lp: lp.command("setpoint", 30.0)})
    loop.run(70.0)
    r = np.array([float(t.r[0]) for t in ticks])
    assert np.max(np.abs(np.diff(r))) <= 1.0 * 0.2 + 1e-12  # 1 °C/min at Ts = 0.2 min
    assert r[201] == pytest.approx(r[200] + 0.2)
    assert r[-1] == 30.0


def test_a_program_ramps_and_soaks_in_the_loop() -> None:
    loop, ticks, replies = _loop(_cfg(), {0: lambda lp: lp.command("program", "start anneal")})
    loop.run(120.0)
    assert replies == [(True, "program anneal started")]
    r = np.array([float(t.r[0]) for t in ticks])
    # The ramp to 30 °C at 0.5 °C/min from the 20.7 °C set-point in force at the start.
    assert r[1] == pytest.approx(20.7 + 0.1)
    k30 = int(np.argmax(r >= 30.0 - 1e-9))
    assert k30 == pytest.approx((30.0 - 20.7) / 0.5 / 0.2, abs=1)
    assert ticks[k30 + 5].program is not None
    assert ticks[-1].program is not None and ticks[-1].mode == "run"


def test_bad_commands_change_nothing() -> None:
    cases = [
        ("setpoint", [25.0, 26.0]),
        ("setpoint", float("nan")),
        ("setpoint", "warm"),
        ("setpoint", 60.0),  # above the 45 °C high limit
        ("mode", "turbo"),
        ("mode", "manual 1.5"),  # outside the operating limits
        ("controller", "nonesuch"),
        ("program", "start nonesuch"),
        ("program", "pause"),  # none running
        ("launch", 1),
    ]
    results: list[tuple[bool, str]] = []

    def fire(lp: Loop) -> None:
        for verb, value in cases:
            results.append(lp.command(verb, value))

    loop, ticks, _ = _loop(_cfg(), {50: fire})
    reference, ref_ticks, _ = _loop(_cfg())
    loop.run(30.0)
    reference.run(30.0)
    assert [ok for ok, _ in results] == [False] * len(cases)
    assert all(msg for _, msg in results)
    np.testing.assert_array_equal(_u(ticks), _u(ref_ticks))
    assert [t.mode for t in ticks] == [t.mode for t in ref_ticks]


def test_safe_mode_latches_until_reset() -> None:
    actions = {
        10: lambda lp: lp.command("mode", "safe"),
        11: lambda lp: lp.command("mode", "run"),  # refused: SAFE needs a reset first
        12: lambda lp: lp.command("reset-alarm"),
        13: lambda lp: lp.command("mode", "run"),
    }
    loop, ticks, replies = _loop(_cfg(), actions)
    loop.run(5.0)
    assert [ok for ok, _ in replies] == [True, False, True, True]
    assert [t.mode for t in ticks[11:14]] == ["safe", "safe", "monitor"]
    assert ticks[14].mode == "run"
    assert np.all(_u(ticks)[11:14] == 0.0)


def test_the_mimo_chamber_tracks_both_outputs() -> None:
    cfg = _cfg("emulated-mimo.toml")
    out, err = io.StringIO(), io.StringIO()
    assert service.run(cfg, "<mimo>", run_args(), clock=VirtualClock(), out=out, err=err) == 0
    loop, ticks, _ = _loop(cfg)
    loop.run(75.0)
    last = ticks[-1]
    np.testing.assert_allclose(last.y, [52.0, 25.0], atol=0.1)
    assert np.all(last.u_applied >= 0.0) and np.all(last.u_applied <= 1.0)


def test_resume_after_a_short_outage_restores_the_saved_state(tmp_path: Path) -> None:
    store = StateStore(tmp_path / "state.json")
    saved = unclean_state(24.0, 0.3, 0.0, controller="robust", t=100.0, wall_time=1000.0)
    store.save(saved)
    policy = PowerFailPolicy("resume", 300.0)
    decision = decide_start(store.load(), "monitor", policy, wall=lambda: 1060.0)
    assert decision.mode == "run" and decision.alarm is None and decision.outage_s == 60.0
    loop, ticks, _ = _loop(_cfg(), decision=decision)
    loop.run(10.0)
    assert ticks[0].controller == "robust" and ticks[0].mode == "run"
    assert float(ticks[-1].r[0]) == 24.0
    # A longer outage than the policy allows starts SAFE with the reason.
    late = decide_start(store.load(), "monitor", policy, wall=lambda: 2000.0)
    assert late.mode == "safe" and late.alarm is not None and "1000 s" in late.alarm
    loop2, ticks2, _ = _loop(_cfg(), decision=late)
    summary = loop2.run(2.0)
    assert {t.mode for t in ticks2} == {"safe"} and np.all(_u(ticks2) == 0.0)
    assert [a.code for a in summary.alarms] == ["power_fail"]
