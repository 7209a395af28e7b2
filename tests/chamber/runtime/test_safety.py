"""chamber.runtime.safety: each interlock on its own, reading by reading, without a loop.

What the loop does with an alarm (SAFE in the same tick, the heater off at the device) is
the fault suites' (tests/system/test_faults_*.py); here: which reading raises which alarm,
that alarms latch once per code and channel, and when a reset is refused.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from chamber.runtime.safety import Alarm, HeaterCheck, Safety, SafetyLimits, setpoint_problem

OFF = np.array([0.0])


def _check(safety: Safety, t: float, *y: float, ok: bool = True, u: float = 0.0) -> list[str]:
    """The codes of the alarms one reading (taken at t) raises."""
    alarms = safety.check(t, np.array(y), ok, t, np.array([u]))
    return [a.code for a in alarms]


# --------------------------------------------------------------------------- the checks


def test_the_high_limit_trips_at_the_limit_itself() -> None:
    safety = Safety(SafetyLimits(high_limit=[45.0]), 1)
    assert _check(safety, 0.0, 44.99) == []
    (alarm,) = safety.check(1.0, np.array([45.0]), True, 1.0, OFF)
    assert (alarm.code, alarm.t, alarm.channel) == ("high_limit", 1.0, 0)
    assert alarm.message == "channel 1 at 45 >= limit 45"


def test_a_non_finite_value_is_sensor_nan_and_nothing_else() -> None:
    # A NaN is not also "outside the range" or "over the limit": one alarm says it.
    safety = Safety(SafetyLimits(high_limit=[45.0], valid_min=[-10.0], valid_max=[90.0]), 1)
    for value in (math.nan, math.inf, -math.inf):
        (alarm,) = safety.check(0.0, np.array([value]), True, 0.0, OFF)
        assert alarm.code == "sensor_nan" and alarm.message == f"channel 1 reads {value}"


def test_a_reading_outside_the_valid_range_is_sensor_range() -> None:
    safety = Safety(SafetyLimits(valid_min=[-10.0], valid_max=[90.0]), 1)
    assert _check(safety, 0.0, -10.0) == [] and _check(safety, 1.0, 90.0) == []
    assert _check(safety, 2.0, -10.5) == ["sensor_range"]
    # Full scale on a broken wire: out of range, and over a high limit when there is one.
    both = Safety(SafetyLimits(high_limit=[45.0], valid_max=[90.0]), 1)
    assert _check(both, 0.0, 150.0) == ["high_limit", "sensor_range"]


def test_a_failed_reading_is_the_loops_to_judge() -> None:
    # The driver says the read failed: no alarm, nothing latched, whatever the values.
    safety = Safety(SafetyLimits(high_limit=[45.0], stuck_ticks=2), 1)
    assert _check(safety, 0.0, math.nan, ok=False) == []
    assert _check(safety, 1.0, 99.0, ok=False) == []
    assert safety.active() == []


def test_a_stale_reading_is_judged_by_its_own_timestamp() -> None:
    safety = Safety(SafetyLimits(stale_after=0.5), 1)
    assert safety.check(10.0, np.array([20.0]), True, 9.5, OFF) == []  # exactly 0.5 old
    (alarm,) = safety.check(10.2, np.array([20.0]), True, 9.6, OFF)
    assert alarm.code == "sensor_stale" and alarm.message == "reading from t = 9.6 is stale"


def test_the_same_value_for_stuck_ticks_readings_is_sensor_stuck() -> None:
    safety = Safety(SafetyLimits(stuck_ticks=3), 1)
    assert _check(safety, 0.0, 21.0) == [] and _check(safety, 1.0, 21.0) == []
    assert _check(safety, 2.0, 21.0) == ["sensor_stuck"]  # the third identical reading
    # A live ADC jitters: any change starts the count again.
    fresh = Safety(SafetyLimits(stuck_ticks=3), 1)
    for k, y in enumerate([21.0, 21.0, 21.01, 21.01, 21.0]):
        assert _check(fresh, float(k), y) == []


def test_stuck_counts_all_channels_together_and_is_off_at_zero() -> None:
    safety = Safety(SafetyLimits(stuck_ticks=2), 2)
    assert _check(safety, 0.0, 21.0, 40.0) == []
    assert _check(safety, 1.0, 21.0, 40.5) == []  # one channel moved: not stuck
    assert _check(safety, 2.0, 21.0, 40.5) == ["sensor_stuck"]
    off = Safety(SafetyLimits(), 1)
    assert all(_check(off, float(k), 21.0) == [] for k in range(100))


def test_a_heater_that_does_not_raise_its_channel_in_the_window_is_heater_no_rise() -> None:
    check = HeaterCheck(input=0, channel=0, min_duty=0.9, window=6.0, min_rise=0.3)
    safety = Safety(SafetyLimits(heater_checks=[check]), 1)
    # Full heat from t = 0, the temperature flat: the alarm once a whole window has passed.
    for t in np.arange(0.0, 6.0, 0.2):
        assert _check(safety, float(t), 20.0, u=1.0) == []
    (alarm,) = safety.check(6.0, np.array([20.1]), True, 6.0, np.array([1.0]))
    assert (alarm.code, alarm.channel) == ("heater_no_rise", 0)
    assert alarm.message == ("input 1 at >= 0.9 for 6 without channel 1 rising 0.3 (rose 0.1)")


def test_a_heater_that_heats_or_is_not_held_on_passes_the_check() -> None:
    check = HeaterCheck(input=0, channel=0, min_duty=0.9, window=6.0, min_rise=0.3)
    heating = Safety(SafetyLimits(heater_checks=[check]), 1)
    for k in range(100):  # 0.1 °C a minute at full heat: 0.6 in every window
        t = 0.2 * k
        assert _check(heating, t, 20.0 + 0.1 * t, u=1.0) == []
    # A duty below min_duty restarts the window: 0.5 now and then never lets it fill.
    dipping = Safety(SafetyLimits(heater_checks=[check]), 1)
    for k in range(100):
        assert _check(dipping, 0.2 * k, 20.0, u=0.5 if k % 20 == 19 else 1.0) == []


def test_alarms_latch_once_per_code_and_channel_keeping_the_first() -> None:
    safety = Safety(SafetyLimits(high_limit=[45.0, 80.0]), 2)
    assert _check(safety, 0.0, 46.0, 81.0) == ["high_limit", "high_limit"]
    assert _check(safety, 1.0, 47.0, 20.0) == ["high_limit"]  # raised again: still new
    assert [(a.code, a.channel, a.t) for a in safety.active()] == [
        ("high_limit", 0, 0.0),
        ("high_limit", 1, 0.0),
    ]
    safety.raise_alarm(Alarm("driver_fault", "read failed", 2.0))
    safety.raise_alarm(Alarm("driver_fault", "read failed again", 3.0))
    codes = [(a.code, a.message) for a in safety.active()]
    assert codes[-1] == ("driver_fault", "read failed") and len(codes) == 3


def test_one_limit_stands_for_every_channel_and_a_wrong_count_is_refused() -> None:
    safety = Safety(SafetyLimits(high_limit=[45.0]), 3)
    assert safety.high == [45.0, 45.0, 45.0]
    assert safety.vmin == [None, None, None]  # no values: the check is off
    with pytest.raises(ValueError, match="needs 3 values"):
        Safety(SafetyLimits(valid_max=[90.0, 90.0]), 3)
    with pytest.raises(ValueError, match="hysteresis"):
        Safety(SafetyLimits(hysteresis=-1.0), 1)


def test_an_alarm_as_a_dict() -> None:
    assert Alarm("sensor_nan", "channel 2 reads nan", 1.5, 1).as_dict() == {
        "code": "sensor_nan",
        "message": "channel 2 reads nan",
        "t": 1.5,
        "channel": 1,
    }


# --------------------------------------------------------------------------- the reset


def test_a_reset_waits_for_the_limit_minus_the_hysteresis() -> None:
    safety = Safety(SafetyLimits(high_limit=[45.0], hysteresis=2.0), 1)
    _check(safety, 0.0, 45.5)
    ok, why = safety.reset(np.array([43.0]))
    assert not ok
    assert why == "channel 1 at 43 is not below the limit 45 minus the hysteresis 2"
    assert [a.code for a in safety.active()] == ["high_limit"]
    assert safety.reset(np.array([42.9])) == (True, "alarms reset")
    assert safety.active() == []


@pytest.mark.parametrize(
    ("y", "why"),
    [
        (None, "no valid measurement yet"),
        (np.array([math.nan]), "the measurement is not valid"),
        (np.array([95.0]), "channel 1 is still outside its valid range"),
    ],
    ids=["none", "nan", "out-of-range"],
)
def test_a_reset_is_refused_without_a_valid_measurement(y: np.ndarray | None, why: str) -> None:
    safety = Safety(SafetyLimits(valid_min=[-10.0], valid_max=[90.0]), 1)
    _check(safety, 0.0, math.nan)
    assert safety.reset(y) == (False, why)
    assert [a.code for a in safety.active()] == ["sensor_nan"]


def test_a_reset_without_alarms_is_a_no_op() -> None:
    assert Safety(SafetyLimits(), 1).reset(None) == (True, "no alarm to reset")


def test_a_reset_starts_the_stuck_count_and_the_heater_window_afresh() -> None:
    check = HeaterCheck(input=0, channel=0, min_duty=0.9, window=1.0, min_rise=0.3)
    safety = Safety(SafetyLimits(stuck_ticks=3, heater_checks=[check]), 1)
    assert _check(safety, 0.0, 20.0, u=1.0) == []
    assert _check(safety, 0.5, 20.0, u=1.0) == []
    assert safety.reset(np.array([20.0])) == (True, "no alarm to reset")  # nothing latched
    assert _check(safety, 1.0, 20.0, u=1.0) == ["sensor_stuck", "heater_no_rise"]
    assert safety.reset(np.array([20.0])) == (True, "alarms reset")
    # Counted from the reset: two more identical readings and half a window are fine.
    assert _check(safety, 1.2, 20.0, u=1.0) == []
    assert _check(safety, 1.7, 20.0, u=1.0) == []


# --------------------------------------------------------------------------- set-points


def test_a_setpoint_vector_is_refused_by_its_first_bad_channel() -> None:
    safety = Safety(SafetyLimits(high_limit=[45.0, None], valid_min=[-10.0], valid_max=[90.0]), 2)
    assert safety.setpoint_problem(np.array([30.0, 60.0])) is None
    assert safety.setpoint_problem(np.array([45.0, 95.0])) == setpoint_problem(
        45.0, 0, 45.0, -10.0, 90.0
    )
    why = safety.setpoint_problem(np.array([30.0, 95.0]))
    assert why == "set-point 95 for channel 2 is above its valid range [..., 90]"
