"""Faults in the readings: every one ends with the heater off in the tick it shows, and a
latched alarm with a code and a message.

A NaN, a reading below the sensor's range, a broken wire at full scale, a stale sample, a
frozen value, failed reads; the high-limit trip and its hysteresis; a heater that does not
heat. Each test drives a real ``Loop`` on a VirtualClock (support/fault_rig.py: the plant,
limits and settings of deploy/emulated.toml around a controller that holds the heater on)
and checks the outputs on the emulated chamber itself, not on the driver's word.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import pytest
from support.fault_rig import K_FAULT, assert_safe_from, make_rig, tick_index

from chamber.runtime.loop import State, Tick
from drivers.base import Reading
from drivers.emulated import EmulatedDriver
from sim_plant import lti
from sim_plant.plant import Actuators, DelayedLinearPlant, MeasurementNoise

Vec = np.ndarray


# --------------------------------------------------------------------------- bad readings


def _nan(k: int, r: Reading) -> Reading:
    return Reading(r.t, np.array([math.nan]), True) if k >= K_FAULT else r


def _below_range(k: int, r: Reading) -> Reading:
    return Reading(r.t, np.array([-30.0]), True) if k >= K_FAULT else r


def _full_scale(k: int, r: Reading) -> Reading:
    # A broken thermocouple wire reads the top of the scale: out of range and over limit.
    return Reading(r.t, np.array([150.0]), True) if k >= K_FAULT else r


def _stale(k: int, r: Reading) -> Reading:
    # A driver handing back a buffered sample from a minute ago (stale_after 0.5 min).
    return Reading(r.t - 1.0, r.y, True) if k >= K_FAULT else r


def _stuck() -> Callable[[int, Reading], Reading]:
    frozen: list[Vec] = []

    def fault(k: int, r: Reading) -> Reading:
        if k < K_FAULT:
            return r
        if not frozen:
            frozen.append(r.y.copy())
        return Reading(r.t, frozen[0].copy(), True)

    return fault


def _failed(k: int, r: Reading) -> Reading:
    return Reading(r.t, np.array([math.nan]), False) if k >= K_FAULT else r


@pytest.mark.parametrize(
    ("make_fault", "limits", "k_alarm", "codes", "message"),
    [
        (lambda: _nan, {}, K_FAULT, {"sensor_nan"}, "channel 1 reads nan"),
        (lambda: _below_range, {}, K_FAULT, {"sensor_range"}, "outside its range"),
        (lambda: _full_scale, {}, K_FAULT, {"sensor_range", "high_limit"}, ">= limit 45"),
        (lambda: _stale, {"stale_after": 0.5}, K_FAULT, {"sensor_stale"}, "is stale"),
        # stuck_ticks = 25: the 25th identical reading is the one that trips.
        (_stuck, {}, K_FAULT + 24, {"sensor_stuck"}, "the same reading for 25 ticks"),
        # max_bad_readings = 2: the third failed read in a row latches (the two before
        # it are ridden through with the heater off).
        (lambda: _failed, {}, K_FAULT + 2, {"sensor_failed"}, "3 failed reading(s) in a row"),
    ],
    ids=["nan", "below-range", "full-scale", "stale", "stuck", "failed-reads"],
)
def test_a_bad_reading_is_safe_in_the_same_tick(
    make_fault: Callable[[], Callable[[int, Reading], Reading]],
    limits: Mapping[str, Any],
    k_alarm: int,
    codes: set[str],
    message: str,
) -> None:
    rig = make_rig(limits=limits)
    rig.driver.on_read = make_fault()
    summary = rig.loop.run(8.0)  # ticks 0 .. 40
    assert summary.reason == "duration" and summary.ticks == 41
    off_from = K_FAULT if "sensor_failed" in codes else None
    assert_safe_from(rig, summary, k_alarm, codes, u=0.6, off_from=off_from)
    assert any(message in a.message for a in summary.alarms)
    assert rig.loop.state is State.IDLE  # made safe, then closed


def test_failed_reads_are_safe_at_once_even_before_they_latch() -> None:
    # The two failed reads the loop rides through are not run with the old measurement:
    # those ticks write the safe value (unlatched); the third latches sensor_failed.
    rig = make_rig()
    rig.driver.on_read = _failed
    rig.loop.run(2.0)
    i = tick_index(rig, K_FAULT)
    assert [t.mode for t in rig.ticks[i : i + 3]] == ["run", "run", "safe"]
    assert [float(h[0]) for h in rig.held[i - 1 : i + 3]] == [0.6, 0.0, 0.0, 0.0]


# --------------------------------------------------------------------------- latched, and reset


def test_high_limit_trip_latches_and_reset_waits_for_the_hysteresis() -> None:
    # The emulated chamber at full heat passes 30 °C after about 20 min (a limit of 30 for
    # the test: at full heat the deploy plant settles at 44.4 °C, below its 45). The trip
    # latches; reset-alarm is refused until the measurement is below 30 - 2 = 28 °C.
    rig = make_rig(u=1.0, limits={"high_limit": [30.0]})
    replies: list[tuple[int, float, bool, str]] = []
    refused_run: list[tuple[bool, str]] = []
    after: list[Tick] = []

    def operator(tick: Tick) -> None:
        if after:
            after.append(tick)
            if len(after) == 2:
                assert rig.loop.command("mode", "run")[0]
            if len(after) == 4:
                rig.stop.set()
            return
        if tick.mode != "safe":
            return
        if not refused_run:
            refused_run.append(rig.loop.command("mode", "run"))
        ok, msg = rig.loop.command("reset-alarm")
        replies.append((tick.k, float(tick.y[0]), ok, msg))
        if ok:
            after.append(tick)

    rig.callbacks.append(operator)
    summary = rig.loop.run(120.0)
    assert summary.reason == "stopped"

    trip = next(i for i, t in enumerate(rig.ticks) if t.mode == "safe")
    assert float(rig.ticks[trip].y[0]) >= 30.0 > float(rig.ticks[trip - 1].y[0])
    assert float(rig.held[trip][0]) == 0.0 and rig.ticks[trip].alarms == ("high_limit",)
    assert refused_run == [(False, "the loop is SAFE: reset the alarm first (reset-alarm)")]
    *refusals, (k_ok, y_ok, ok, msg) = replies
    assert len(refusals) > 10  # it overshoots (dead time) and takes minutes to cool
    for _, y, accepted, why in refusals:
        assert not accepted and y >= 28.0
        assert "not below the limit 30 minus the hysteresis 2" in why
    assert ok and y_ok < 28.0 and msg == "alarms reset; mode monitor"
    # While SAFE, and in MONITOR after the reset, the heater stayed off.
    k_trip = rig.ticks[trip].k
    for tick, h in zip(rig.ticks, rig.held, strict=True):
        if k_trip <= tick.k <= k_ok + 1:
            assert float(h[0]) == 0.0 and float(tick.u_applied[0]) == 0.0
    assert after[1].mode == "monitor" and after[1].alarms == ()
    # The operator's "mode run" is accepted now and the heater comes back on.
    assert after[2].mode == "run" and float(rig.held[tick_index(rig, after[2].k)][0]) == 1.0
    np.testing.assert_array_equal(rig.plant.outputs, [0.0])  # the run's end made it safe


def test_a_reset_while_the_sensor_still_reads_nan_never_powers_the_heater() -> None:
    # The operator resets and asks for RUN while the sensor is still broken. Whatever
    # the reply, the next reading re-latches the alarm before the controller is asked,
    # and the heater is never switched on.
    rig = make_rig()
    rig.driver.on_read = _nan
    replies: dict[int, tuple[bool, str]] = {}

    def operator(tick: Tick) -> None:
        if tick.k == K_FAULT + 3:
            replies[tick.k] = rig.loop.command("reset-alarm")
        if tick.k == K_FAULT + 4:
            replies[tick.k] = rig.loop.command("mode", "run")

    rig.callbacks.append(operator)
    summary = rig.loop.run(3.0)
    i = tick_index(rig, K_FAULT)
    assert all(float(h[0]) == 0.0 for h in rig.held[i:])
    assert all(float(w[0]) == 0.0 for k, w in rig.driver.written if k >= K_FAULT)
    assert all(t.mode == "safe" for t in rig.ticks[i:])
    assert replies[K_FAULT + 4][0] is False  # SAFE again: run needs another reset
    assert [a.code for a in summary.alarms] == ["sensor_nan"]
    np.testing.assert_array_equal(rig.plant.outputs, [0.0])


# --------------------------------------------------------------------------- the heater check


def _dead_heater_plant(noise_seed: int = 5) -> EmulatedDriver:
    """A chamber whose heater does nothing (gain 0), with a live, jittering sensor."""
    model = lti.DiscreteModel(
        ((lti.DiscreteTF(np.array([0.0, 0.0]), np.array([1.0, -0.9]), 1),),), 0.2
    )
    noise = MeasurementNoise(1, 0.0004, 0.0, np.random.default_rng(noise_seed))
    return EmulatedDriver(DelayedLinearPlant(model, [20.7]), Actuators([0.0], [1.0]), noise=noise)


def test_a_heater_that_does_not_heat_is_an_alarm() -> None:
    rig = make_rig(u=1.0, driver=_dead_heater_plant())
    summary = rig.loop.run(10.0)
    # The check sees u applied at >= 0.9 from tick 1 (tick 0's check sees the start's 0)
    # and alarms at the first tick a full 6 min window later.
    k_alarm = next(k for k in itertools.count(1) if k * 0.2 - 1 * 0.2 >= 6.0)
    assert_safe_from(rig, summary, k_alarm, {"heater_no_rise"}, u=1.0)
    (alarm,) = summary.alarms
    assert alarm.channel == 0 and "without channel 1 rising 0.3" in alarm.message


def test_a_heater_that_heats_passes_the_same_check() -> None:
    rig = make_rig(u=1.0)
    summary = rig.loop.run(10.0)
    assert summary.alarms == () and {t.mode for t in rig.ticks} == {"run"}
