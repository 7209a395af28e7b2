"""Set-point programs and the set-point rate limit, on virtual time: no clock, no sleeping.

Expected values are worked out by hand from the segment definitions in chamber/program.py
(a ramp at rate v from r0 is r0 + v·t until it arrives; a soak ends once its in-band time
reaches its duration). Ticks are k·Ts with Ts = 0.2 min, as the loop computes them.
"""

from __future__ import annotations

import math
import textwrap
import tomllib
from collections.abc import Callable, Sequence

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from chamber.runtime import program as program_module
from chamber.runtime.program import (
    Hold,
    Program,
    ProgramRunner,
    ProgramSpecError,
    Ramp,
    RateLimiter,
    Segment,
    Soak,
    Step,
    from_spec,
)

TS = 0.2


def runner(
    segments: Sequence[Segment],
    r0: float | list[float] = 20.0,
    *,
    n: int = 1,
    repeat: int = 1,
    t0: float = 0.0,
) -> ProgramRunner:
    run = ProgramRunner(Program(segments, n, repeat=repeat))
    run.start(t0, None, np.atleast_1d(np.asarray(r0, dtype=float)))
    return run


def ticks(t_end: float, t0: float = 0.0) -> list[float]:
    """The loop's tick instants t0 + k·Ts up to t_end."""
    return [t0 + k * TS for k in range(1, round((t_end - t0) / TS) + 1)]


# ---------------------------------------------------------------------- ramps


@pytest.mark.parametrize(
    ("r0", "target", "rate", "t_arrive"),
    [(20.0, 30.0, 0.5, 20.0), (30.0, 20.0, 0.5, 20.0), (25.0, -15.0, 2.0, 20.0)],
)
def test_ramp_at_rate_hits_target_exactly_on_time_and_stays(
    r0: float, target: float, rate: float, t_arrive: float
) -> None:
    run = runner([Ramp(target, rate=rate), Hold()], r0)
    sign = math.copysign(1.0, target - r0)
    for t in ticks(t_arrive + 10.0):
        r = run.update(t)[0]
        if t < t_arrive - 1e-9:
            assert r == pytest.approx(r0 + sign * rate * t, abs=1e-12)
            assert (r - target) * sign < 0  # not yet there, never past it
            assert run.state().kind == "ramp"
        else:
            assert r == target  # exactly, not r0 + v·T rounded
            assert run.state().kind == "hold"


def test_ramp_by_duration_hits_target_exactly_on_time() -> None:
    run = runner([Ramp(25.0, duration=10.0)], 20.0)
    assert run.update(5.0)[0] == pytest.approx(22.5)
    assert not run.state().finished
    assert run.state().remaining == pytest.approx(5.0)
    # The tick computed as 10 - ulp ends the ramp too (the Schedule tolerance).
    r = run.update(math.nextafter(10.0, 0.0))[0]
    assert r == 25.0
    assert run.state().finished
    assert run.update(50.0)[0] == 25.0


def test_ramp_to_the_current_setpoint_by_rate_takes_no_time() -> None:
    run = runner([Ramp(20.0, rate=1.0), Step(21.0)], 20.0)
    assert run.setpoint[0] == 21.0
    assert run.state().finished


def test_ramp_starts_from_wherever_the_setpoint_is() -> None:
    # The program composes: the second ramp starts at the first's target, and a ramp
    # started at 27 (say, after an operator change) starts there.
    run = runner([Ramp(30.0, rate=1.0), Ramp(20.0, duration=5.0)], 27.0)
    assert run.update(3.0)[0] == 30.0
    assert run.update(5.5)[0] == pytest.approx(25.0)
    assert run.update(8.0)[0] == 20.0


# ---------------------------------------------------------------------- soak


def test_soak_without_band_holds_for_its_duration() -> None:
    run = runner([Step(25.0), Soak(10.0), Ramp(35.0, duration=10.0)])
    assert run.update(9.8)[0] == 25.0
    assert run.state().soaked == pytest.approx(9.8)
    assert run.update(15.0)[0] == pytest.approx(30.0)


def test_soak_timer_pauses_out_of_band_and_program_ends_later_by_exactly_that() -> None:
    def y_of(t: float) -> float:
        # In band except for the intervals ending in (3, 7]: 4 min out of band.
        return 26.0 if 3.0 + 1e-9 < t <= 7.0 + 1e-9 else 25.1

    segments: list[Segment] = [Soak(10.0, band=0.3), Ramp(35.0, duration=10.0)]
    guarded = runner(segments, 25.0)
    plain = runner([Soak(10.0), Ramp(35.0, duration=10.0)], 25.0)
    for t in ticks(30.0):
        r = guarded.update(t, [y_of(t)])[0]
        r_plain = plain.update(t)[0]
        # The guarded program is the unguarded one delayed by the 4 min out of band.
        expected = 25.0 if t <= 14.0 + 1e-9 else min(25.0 + (t - 14.0), 35.0)
        assert r == pytest.approx(expected, abs=1e-9)
        assert r_plain == pytest.approx(
            25.0 if t <= 10.0 + 1e-9 else min(25.0 + (t - 10.0), 35.0), abs=1e-9
        )
        if 3.0 + 1e-9 < t <= 7.0 + 1e-9:
            state = guarded.state()
            assert state.in_band is False
            assert state.soaked == pytest.approx(3.0)
            assert state.remaining == pytest.approx(7.0)
    assert guarded.state().finished


def test_soak_with_coarse_ticks_counts_an_interval_by_the_measurement_at_its_end() -> None:
    run = runner([Soak(10.0, band=0.5), Ramp(30.0, duration=10.0)], 20.0)
    run.update(6.0, [25.0])  # [0, 6] out of band: not counted
    assert run.state().soaked == 0.0
    run.update(12.0, [20.2])  # [6, 12] in band: 6 counted
    assert run.state().soaked == pytest.approx(6.0)
    # [12, 20] in band: the soak completes at 16, the ramp then runs for 4 min.
    assert run.update(20.0, [20.0])[0] == pytest.approx(24.0)
    assert run.state().kind == "ramp"
    assert run.state().remaining == pytest.approx(6.0)


def test_soak_band_is_out_for_a_non_finite_measurement() -> None:
    run = runner([Soak(1.0, band=0.5)], 20.0)
    run.update(2.0, [math.nan])
    assert run.state().in_band is False
    assert not run.state().finished


def test_soak_with_band_needs_the_measurement() -> None:
    run = runner([Soak(1.0, band=0.5)], 20.0)
    with pytest.raises(ValueError, match="measurement"):
        run.update(0.2)


# ---------------------------------------------------------------------- hold, step, control


def test_hold_never_ends_until_skip() -> None:
    run = runner([Step(25.0), Hold(), Step(30.0)])
    assert run.setpoint[0] == 25.0
    for t in (1.0, 100.0, 1e6):
        assert run.update(t)[0] == 25.0
        state = run.state()
        assert (state.kind, state.index, state.finished) == ("hold", 1, False)
        assert state.remaining == math.inf
    run.skip()
    assert run.setpoint[0] == 30.0
    assert run.state().finished
    assert run.update(2e6)[0] == 30.0


def test_step_takes_no_time_and_following_segments_start_at_once() -> None:
    run = runner([Step(25.0), Ramp(26.0, rate=1.0)], 20.0)
    assert run.setpoint[0] == 25.0
    assert run.update(0.5)[0] == pytest.approx(25.5)


def test_skip_ends_a_ramp_where_it_got_to() -> None:
    run = runner([Ramp(30.0, rate=1.0), Soak(5.0), Ramp(20.0, duration=2.0)], 20.0)
    run.update(4.0)
    run.skip()
    assert run.state().kind == "soak"
    assert run.update(9.0)[0] == 24.0  # the soak holds 24, where the ramp was
    assert run.update(10.0)[0] == pytest.approx(22.0)  # from 24 to 20 in 2 min


def test_pause_freezes_setpoint_and_delays_the_program() -> None:
    run = runner([Ramp(30.0, rate=1.0)], 20.0)
    run.update(4.0)
    run.pause()
    assert run.update(9.0)[0] == 24.0
    assert run.state().paused
    assert run.state().remaining == pytest.approx(6.0)
    run.resume()
    assert run.update(10.0)[0] == pytest.approx(25.0)
    assert run.update(15.0)[0] == 30.0
    assert run.state().finished


def test_skip_while_paused_applies_the_next_step_on_resume() -> None:
    run = runner([Hold(), Step(30.0), Hold()])
    run.update(1.0)
    run.pause()
    run.skip()
    assert run.update(2.0)[0] == 20.0
    run.resume()
    assert run.setpoint[0] == 30.0
    assert run.state().kind == "hold"


def test_stop_ends_the_program_and_keeps_the_setpoint() -> None:
    run = runner([Ramp(30.0, rate=1.0), Step(40.0)], 20.0)
    run.update(3.0)
    run.stop()
    state = run.state()
    assert (state.finished, state.stopped, state.kind) == (True, True, "end")
    assert run.update(100.0)[0] == 23.0


def test_state_for_telemetry() -> None:
    run = runner([Ramp(30.0, rate=1.0), Soak(5.0, band=0.5)], 20.0)
    assert not run.finished
    run.update(4.0)
    assert run.describe() == {
        "index": 0,
        "kind": "ramp",
        "cycle": 0,
        "remaining": pytest.approx(6.0),
        "soaked": 0.0,
        "in_band": None,
        "paused": False,
        "finished": False,
        "stopped": False,
    }
    run.update(12.0, [30.1])
    state = run.state()
    assert (state.index, state.kind, state.in_band) == (1, "soak", True)
    assert (state.soaked, state.remaining) == (pytest.approx(2.0), pytest.approx(3.0))
    run.update(20.0, [30.1])
    assert run.finished
    assert run.state().kind == "end"


def test_time_moving_backwards_raises() -> None:
    run = runner([Hold()])
    run.update(5.0)
    run.update(5.0)  # the same instant is fine
    with pytest.raises(ValueError, match="backwards"):
        run.update(4.9)


def test_runner_must_be_started() -> None:
    run = ProgramRunner(Program([Hold()], 1))
    with pytest.raises(RuntimeError):
        run.update(0.0)


def test_start_setpoint_overrides_the_setpoint_in_force_per_channel() -> None:
    prog = Program([Ramp([30.0, None], rate=[1.0, None])], 2, start_setpoint=[25.0, None])
    run = ProgramRunner(prog)
    run.start(0.0, None, np.array([20.0, 50.0]))
    assert run.setpoint.tolist() == [25.0, 50.0]
    assert run.update(2.0).tolist() == pytest.approx([27.0, 50.0])


# ---------------------------------------------------------------------- several channels


def test_multichannel_none_keeps_the_channel() -> None:
    run = runner(
        [
            Ramp([30.0, None], rate=[1.0, None]),
            Step([None, 80.0]),
            Ramp([20.0, 60.0], rate=[1.0, 4.0]),
        ],
        [20.0, 50.0],
        n=2,
    )
    assert run.update(5.0).tolist() == pytest.approx([25.0, 50.0])
    assert run.update(10.0).tolist() == [30.0, 80.0]
    # Humidity arrives after 5 min and waits; temperature needs 10.
    assert run.update(15.0).tolist() == pytest.approx([25.0, 60.0])
    assert run.state().remaining == pytest.approx(5.0)
    assert run.update(20.0).tolist() == [20.0, 60.0]
    assert run.state().finished


def test_multichannel_soak_checks_only_banded_channels() -> None:
    run = runner([Soak(2.0, band=[0.5, None])], [30.0, 50.0], n=2)
    run.update(1.0, [30.2, 10.0])  # humidity far off: not checked
    run.update(2.0, [29.6, 90.0])
    assert run.state().finished

    both = runner([Soak(2.0, band=[0.5, 3.0])], [30.0, 50.0], n=2)
    both.update(1.0, [30.2, 10.0])
    assert both.state().in_band is False
    assert both.state().soaked == 0.0


def test_multichannel_measurement_must_match_the_channel_count() -> None:
    run = runner([Soak(2.0, band=[0.5, 3.0])], [30.0, 50.0], n=2)
    with pytest.raises(ValueError, match="2 value"):
        run.update(1.0, [30.0])


# ---------------------------------------------------------------------- repeat


def test_repeat_runs_the_cycle_again_from_where_it_ended() -> None:
    run = runner([Ramp(30.0, duration=10.0), Ramp(20.0, duration=10.0)], 20.0, repeat=2)
    assert run.update(15.0)[0] == pytest.approx(25.0)
    assert run.state().cycle == 0
    assert run.update(25.0)[0] == pytest.approx(25.0)
    assert run.state().cycle == 1
    assert run.update(39.0)[0] == pytest.approx(21.0)
    assert run.update(40.0)[0] == 20.0
    assert run.state().finished
    assert run.state().cycle == 1


def test_repeat_forever_never_ends() -> None:
    run = runner([Ramp(30.0, rate=1.0), Step(20.0)], 20.0, repeat=0)
    assert run.update(10_005.0)[0] == pytest.approx(25.0)
    assert run.state().cycle == 1000
    assert not run.state().finished


def test_repeat_forever_of_a_cycle_that_takes_no_time_ends_instead_of_spinning() -> None:
    run = runner([Ramp(30.0, rate=1.0)], 20.0, repeat=0)
    assert run.update(5.0)[0] == 25.0
    assert run.update(20.0)[0] == 30.0
    assert run.state().finished


# ---------------------------------------------------------------------- skipped ticks


def test_skipped_ticks_give_the_setpoint_an_unskipped_run_gives() -> None:
    segments: list[Segment] = [
        Ramp(30.0, rate=0.5),
        Soak(5.0),
        Ramp(20.0, duration=10.0),
        Step(22.0),
    ]
    every = runner(segments)
    sparse = runner(segments)
    for t in ticks(40.0):
        r = every.update(t)[0]
        if round(t / TS) % 37 == 0 or t > 39.9:  # most ticks skipped
            assert sparse.update(t)[0] == pytest.approx(r, abs=1e-9)
    one_jump = runner(segments)
    assert one_jump.update(27.0)[0] == pytest.approx(28.0)  # 2 min into the down ramp
    assert one_jump.update(36.0)[0] == 22.0
    assert one_jump.state().finished


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.floats(0.0, 60.0, allow_nan=False), min_size=1, max_size=30),
    st.floats(0.0, 60.0),
)
def test_property_setpoint_is_a_function_of_time_not_of_the_calls(
    times: list[float], t_end: float
) -> None:
    segments: list[Segment] = [
        Ramp(30.0, rate=0.7),
        Soak(3.3),
        Ramp(15.0, duration=11.0),
        Step(18.0),
        Ramp(25.0, rate=2.5),
    ]
    fine = runner(segments)
    for t in sorted([*times, t_end]):
        fine.update(t)
    coarse = runner(segments)
    assert coarse.update(max([*times, t_end]))[0] == pytest.approx(fine.setpoint[0], abs=1e-9)


# ---------------------------------------------------------------------- rate limiter


def test_rate_limiter_limits_both_directions_and_reaches_the_target_exactly() -> None:
    lim = RateLimiter(0.5, [20.0], t=0.0)
    for t in ticks(25.0):
        r = lim.update(t, [30.0])[0]
        assert r == pytest.approx(min(20.0 + 0.5 * t, 30.0), abs=1e-9)
    assert r == 30.0
    assert not lim.limiting[0]
    for t in ticks(70.0, 25.0):
        r = lim.update(t, [10.0])[0]
        assert r == pytest.approx(max(30.0 - 0.5 * (t - 25.0), 10.0), abs=1e-9)
    assert r == 10.0


@pytest.mark.parametrize(("r0", "target", "rate"), [(20.0, 26.0, 0.3), (85.0, -40.0, 6.25)])
def test_rate_limiter_arrives_on_the_tick_it_is_due(r0: float, target: float, rate: float) -> None:
    lim = RateLimiter(rate, [r0], t=0.0)
    due = round(abs(target - r0) / rate / TS)  # 100 ticks: 20 min
    for k in range(1, due + 1):
        r = lim.update(k * TS, [target])[0]
        assert (r == target) == (k == due)
    assert not lim.limiting[0]


def test_rate_limiter_handles_a_skipped_tick_by_the_elapsed_time() -> None:
    lim = RateLimiter(0.5, [20.0], t=0.0)
    lim.update(0.2, [30.0])
    assert lim.update(1.2, [30.0])[0] == pytest.approx(20.6)  # 1 min skipped: 0.5 more
    assert lim.limiting[0]


def test_rate_limiter_first_update_without_a_start_time_moves_nothing() -> None:
    lim = RateLimiter(1.0, [20.0])
    assert lim.update(7.0, [30.0])[0] == 20.0
    assert lim.update(8.0, [30.0])[0] == 21.0


def test_rate_limiter_is_bumpless_after_reset() -> None:
    lim = RateLimiter(1.0, [20.0], t=0.0)
    lim.update(1.0, [30.0])
    lim.reset(5.0, [26.3])  # take over from wherever the set-point is now
    assert lim.value[0] == 26.3
    assert lim.update(5.2, [30.0])[0] == pytest.approx(26.5)
    assert lim.update(5.4, [26.5])[0] == 26.5


def test_rate_limiter_unlimited_and_per_channel() -> None:
    assert RateLimiter(None, [20.0], t=0.0).update(0.2, [80.0])[0] == 80.0
    lim = RateLimiter([1.0, math.inf], [20.0, 50.0], t=0.0)
    assert lim.update(0.2, [30.0, 85.0]).tolist() == pytest.approx([20.2, 85.0])
    assert lim.limiting.tolist() == [True, False]
    lim2 = RateLimiter([None, 2.0], [20.0, 50.0], t=0.0)
    assert lim2.update(0.5, [30.0, 40.0]).tolist() == pytest.approx([30.0, 49.0])


def test_rate_limiter_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="> 0"):
        RateLimiter(0.0, [20.0])
    with pytest.raises(ValueError, match="> 0"):
        RateLimiter([1.0, -1.0], [20.0, 50.0])
    with pytest.raises(ValueError, match="2 values"):
        RateLimiter(1.0, [20.0, 50.0])
    lim = RateLimiter(1.0, [20.0], t=1.0)
    with pytest.raises(ValueError, match="backwards"):
        lim.update(0.5, [20.0])
    with pytest.raises(ValueError, match="finite"):
        lim.update(2.0, [math.nan])


@settings(max_examples=200, deadline=None)
@given(
    rate=st.floats(0.01, 10.0),
    r0=st.floats(-100.0, 100.0),
    targets=st.lists(
        st.tuples(st.floats(0.0, 3.0), st.floats(-100.0, 100.0)), min_size=1, max_size=40
    ),
)
def test_property_rate_limited_output_never_outruns_the_rate_and_settles(
    rate: float, r0: float, targets: list[tuple[float, float]]
) -> None:
    lim = RateLimiter(rate, [r0], t=0.0)
    t, r = 0.0, r0
    for dt, target in targets:
        t += dt
        new = lim.update(t, [target])[0]
        # The limiter's arrival tolerance, 1e-9 of the target, and one rounding allowed.
        slack = 1e-9 * max(1.0, abs(target)) + 1e-12 * max(1.0, abs(r))
        assert abs(new - r) <= rate * dt * (1 + 1e-12) + slack
        assert min(r, target) <= new <= max(r, target)
        r = new
    # A constant target is reached exactly once enough time has passed, and kept.
    target = targets[-1][1]
    t += abs(target - r) / rate + 1e-6
    assert lim.update(t, [target])[0] == target
    assert lim.update(t + 1.0, [target])[0] == target


# ---------------------------------------------------------------------- composition


def test_program_step_obeys_the_rate_limit_and_a_guaranteed_soak_waits_for_it() -> None:
    """Program → limiter → ideal chamber (y = the limited set-point), as the loop composes.

    The step to 30 becomes a 1 °C/min ramp, r(t) = 20 + t; the chamber follows it one tick
    late, y(t) = r(t − 0.2). The soak's band is ±0.3 around the program's 30, first met at
    the tick t = 10.0 (y = 29.8), which counts its interval [9.8, 10.0]; 5 min of soak then
    end at 14.8, where the ramp down begins.
    """
    run = runner([Step(30.0), Soak(5.0, band=0.3), Ramp(25.0, rate=1.0)], 20.0)
    lim = RateLimiter(1.0, [20.0], t=0.0)
    y = np.array([20.0])
    r_prev = 20.0
    finished_at = None
    for t in ticks(30.0):
        r_prog = run.update(t, y)
        r = lim.update(t, r_prog)[0]
        assert abs(r - r_prev) <= 1.0 * TS + 1e-9
        if run.state().kind == "ramp" and finished_at is None:
            finished_at = t
        y = np.array([r])  # the measurement the next tick sees
        r_prev = r
    assert finished_at == pytest.approx(14.8)
    assert r == 25.0


# ---------------------------------------------------------------------- specs


def test_from_spec_builds_every_segment_type() -> None:
    prog = from_spec(
        [
            {"type": "step", "to": 25.0},
            {"type": "ramp", "to": 30.0, "rate": 0.5},
            {"type": "ramp", "to": 20.0, "duration": 10.0},
            {"type": "soak", "duration": 20.0, "band": 0.3},
            {"type": "soak", "duration": 5.0},
            {"type": "hold"},
        ],
        1,
        repeat=2,
    )
    assert prog.segments == (
        Step(25.0),
        Ramp(30.0, rate=0.5),
        Ramp(20.0, duration=10.0),
        Soak(20.0, band=0.3),
        Soak(5.0),
        Hold(),
    )
    assert prog.repeat == 2


def test_from_spec_reads_the_none_token_per_channel() -> None:
    prog = from_spec(
        [
            {"type": "ramp", "to": [40.0, "-"], "rate": [0.5, "-"]},
            {"type": "soak", "duration": 1.0, "band": [0.5, "-"]},
        ],
        2,
        start_setpoint=["-", 50.0],
    )
    assert prog.segments[0] == Ramp((40.0, None), rate=(0.5, None))
    assert prog.segments[1] == Soak(1.0, band=(0.5, None))
    assert prog.start_setpoint == (None, 50.0)


def _docstring_tables() -> list[str]:
    doc = program_module.__doc__ or ""
    return [
        textwrap.dedent(chunk)
        for chunk in doc.split("\n\n")
        if textwrap.dedent(chunk).startswith("[service]")
    ]


def test_the_toml_examples_in_the_module_docstring_build() -> None:
    tables = _docstring_tables()
    assert len(tables) == 2
    for text in tables:
        config = tomllib.loads(text)
        rate = config["service"]["setpoint_rate"]
        n = 1 if isinstance(rate, float) else len(rate)
        (table,) = config["programs"].values()
        prog = from_spec(table["segments"], n, repeat=table.get("repeat", 1))
        lim = RateLimiter(rate, np.full(n, 20.0), t=0.0)
        run = ProgramRunner(prog)
        run.start(0.0, None, np.full(n, 20.0))
        r = run.setpoint
        for t in ticks(200.0):
            r = run.update(t, r)
            lim.update(t, r)
        assert np.all(np.isfinite(lim.value))


BAD_SPECS: list[tuple[list[dict[str, object]], int, str]] = [
    (
        [{"type": "hold"}, {"type": "dwell", "duration": 1.0}],
        1,
        r"segments\[1\]\.type: unknown segment type 'dwell'",
    ),
    (
        [{"type": "ramp", "to": 30.0, "rate": 0.5, "duration": 10.0}],
        1,
        r"segments\[0\]\.rate: give either rate or duration, not both",
    ),
    ([{"type": "ramp", "to": 30.0}], 1, r"segments\[0\]\.rate: a ramp needs"),
    (
        [{"type": "step", "to": 1.0}, {"type": "soak", "duration": -5.0}],
        1,
        r"segments\[1\]\.duration: must be >= 0",
    ),
    (
        [{"type": "ramp", "to": 30.0, "duration": -1.0}],
        1,
        r"segments\[0\]\.duration: must be >= 0",
    ),
    (
        [{"type": "step", "to": [25.0, 50.0, 1.0]}],
        2,
        r"segments\[0\]\.to: needs 2 value\(s\) \(one per channel\), got 3",
    ),
    ([{"type": "step", "to": 25.0}], 2, r"segments\[0\]\.to: needs 2 values"),
    (
        [{"type": "hold"}, {"type": "hold"}, {"type": "ramp", "to": 30.0, "rate": 0.0}],
        1,
        r"segments\[2\]\.rate: must be > 0",
    ),
    (
        [{"type": "ramp", "to": [30.0, 60.0], "rate": [1.0, -2.0]}],
        2,
        r"segments\[0\]\.rate\[1\]: must be > 0",
    ),
    (
        [{"type": "ramp", "to": [30.0, 60.0], "rate": [1.0, "-"]}],
        2,
        r"segments\[0\]\.rate\[1\]: channel 1 has a target but no rate",
    ),
    ([{"type": "soak", "duration": 5.0, "band": 0.0}], 1, r"segments\[0\]\.band: must be > 0"),
    (
        [{"type": "soak", "duration": 5.0, "band": [0.3]}],
        2,
        r"segments\[0\]\.band: needs 2 value",
    ),
    ([{"type": "soak", "duration": 5.0, "to": 3.0}], 1, r"segments\[0\]\.to: unknown key"),
    ([{"type": "step"}], 1, r"segments\[0\]\.to: missing"),
    ([{"type": "soak"}], 1, r"segments\[0\]\.duration: missing"),
    ([{"to": 3.0}], 1, r"segments\[0\]\.type: missing"),
    ([{"type": "step", "to": True}], 1, r"segments\[0\]\.to: must be a number"),
    ([{"type": "step", "to": math.inf}], 1, r"segments\[0\]\.to: must be finite"),
    ([{"type": "step", "to": [1.0, "x"]}], 2, r"segments\[0\]\.to\[1\]: must be a number"),
    ([], 1, r"segments: a program needs at least one segment"),
]


@pytest.mark.parametrize(("segments", "n", "message"), BAD_SPECS)
def test_bad_specs_name_the_segment_and_key(
    segments: list[dict[str, object]], n: int, message: str
) -> None:
    with pytest.raises(ProgramSpecError, match=message) as info:
        from_spec(segments, n)
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: from_spec([{"type": "step", "to": 1.0}], 1, repeat=0), "repeat: a program"),
        (lambda: from_spec([{"type": "hold"}], 1, repeat=-1), "repeat: must be"),
        (lambda: from_spec([{"type": "hold"}], 0), "n_channels: must be"),
        (
            lambda: from_spec([{"type": "hold"}], 2, start_setpoint=[1.0]),
            r"start_setpoint: needs 2 value",
        ),
        (lambda: from_spec({"type": "hold"}, 1), "segments: must be a list"),  # type: ignore[arg-type]
    ],
)
def test_bad_program_options_name_the_key(build: Callable[[], Program], message: str) -> None:
    with pytest.raises(ProgramSpecError, match=message):
        build()


def test_segments_validate_when_built_directly() -> None:
    with pytest.raises(ValueError, match="rate: must be > 0"):
        Ramp(30.0, rate=-1.0)
    with pytest.raises(ValueError, match="segments\\[0\\]\\.target: needs 2"):
        Program([Ramp(30.0, duration=1.0)], 2)
