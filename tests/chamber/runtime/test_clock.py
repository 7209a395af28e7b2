"""chamber.runtime.clock: plant time on three sources, deadlines absolute, stop honoured.

``ScaledClock`` is driven here by a fake monotonic clock whose ``sleep`` advances it, so
every sleep the clock asks for is recorded and nothing waits.
"""

from __future__ import annotations

import math
import threading

import pytest

from chamber.runtime.clock import MonotonicClock, ScaledClock, VirtualClock


class FakeTime:
    """time.monotonic and time.sleep for a ScaledClock: sleeping moves the time on."""

    def __init__(self, t0: float = 1000.0) -> None:
        self.t = t0
        self.sleeps: list[float] = []
        self.on_sleep: list[threading.Event] = []  # set after the first sleep, if any

    def monotonic(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.t += s
        for event in self.on_sleep:
            event.set()


def _scaled(speed: float, slice_s: float = 0.02) -> tuple[ScaledClock, FakeTime]:
    fake = FakeTime()
    return ScaledClock(speed, slice_s=slice_s, monotonic=fake.monotonic, sleep=fake.sleep), fake


# --------------------------------------------------------------------------- VirtualClock


def test_virtual_time_jumps_to_each_deadline_and_never_back() -> None:
    clock = VirtualClock(start=5.0)
    assert clock.now() == 5.0
    assert clock.sleep_until(17.0) is True and clock.now() == 17.0
    # A deadline already passed (a slow tick) leaves the time where it is.
    assert clock.sleep_until(12.0) is True and clock.now() == 17.0


def test_virtual_time_advances_as_a_slow_computation_would_and_not_backwards() -> None:
    clock = VirtualClock()
    clock.advance(30.0)
    clock.advance(0.0)
    assert clock.now() == 30.0
    with pytest.raises(ValueError, match="backwards"):
        clock.advance(-1.0)
    assert clock.now() == 30.0


def test_virtual_sleep_with_the_stop_set_returns_false_and_keeps_the_time() -> None:
    clock = VirtualClock()
    stop = threading.Event()
    assert clock.sleep_until(12.0, stop) is True and clock.now() == 12.0
    stop.set()
    assert clock.sleep_until(24.0, stop) is False
    assert clock.now() == 12.0


# --------------------------------------------------------------------------- ScaledClock


def test_plant_time_runs_speed_times_faster_than_the_monotonic_clock() -> None:
    clock, fake = _scaled(200.0)
    assert clock.now() == 0.0  # counted from construction, not from the monotonic origin
    fake.t += 0.5
    assert clock.now() == pytest.approx(100.0)


def test_a_deadline_is_one_monotonic_instant_slept_towards_in_slices() -> None:
    clock, fake = _scaled(10.0, slice_s=0.02)
    # 1 s of plant time at 10x is 0.1 s of monotonic time: five slices of 20 ms.
    assert clock.sleep_until(1.0) is True
    assert sum(fake.sleeps) == pytest.approx(0.1)
    assert all(0.0 < s <= 0.02 + 1e-12 for s in fake.sleeps)
    assert clock.now() == pytest.approx(1.0)
    # The next deadline is absolute: time spent between them (a long tick) is not added.
    fake.t += 0.03  # 0.3 s of plant time gone in work
    fake.sleeps.clear()
    assert clock.sleep_until(2.0) is True
    assert sum(fake.sleeps) == pytest.approx(0.07)
    assert clock.now() == pytest.approx(2.0)


def test_a_deadline_already_passed_does_not_sleep() -> None:
    clock, fake = _scaled(1.0)
    fake.t += 5.0
    assert clock.sleep_until(3.0) is True
    assert fake.sleeps == []


def test_the_stop_signal_ends_a_sleep_within_one_slice() -> None:
    clock, fake = _scaled(1.0, slice_s=0.02)
    stop = threading.Event()
    fake.on_sleep.append(stop)  # the stop comes while the clock sleeps its first slice
    assert clock.sleep_until(60.0, stop) is False
    assert fake.sleeps == [0.02]
    # Set before the sleep: not even one slice.
    fake.sleeps.clear()
    assert clock.sleep_until(120.0, stop) is False
    assert fake.sleeps == []


@pytest.mark.parametrize("speed", [0.0, -2.0, math.inf, math.nan])
def test_a_speed_that_is_not_finite_and_positive_is_refused(speed: float) -> None:
    with pytest.raises(ValueError, match="speed"):
        ScaledClock(speed)


@pytest.mark.parametrize("slice_s", [0.0, -0.01])
def test_a_slice_that_is_not_positive_is_refused(slice_s: float) -> None:
    with pytest.raises(ValueError, match="slice_s"):
        ScaledClock(2.0, slice_s=slice_s)


def test_the_monotonic_clock_is_real_time() -> None:
    fake = FakeTime()
    clock = MonotonicClock(slice_s=0.5, monotonic=fake.monotonic, sleep=fake.sleep)
    assert clock.speed == 1.0 and clock.slice_s == 0.5
    fake.t += 2.5
    assert clock.now() == pytest.approx(2.5)
    assert clock.sleep_until(3.5) is True
    assert fake.sleeps == [pytest.approx(0.5), pytest.approx(0.5)]
