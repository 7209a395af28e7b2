"""Faults of the driver itself: a write that fails, a ``safe()`` that fails too, reads that
stall the loop. Each ends with the heater off and the reason recorded, or (a stall the
schedule can absorb) with the absolute schedule kept and the skip counted.

Each test drives a real ``Loop`` on a VirtualClock (support/fault_rig.py: deploy/emulated.toml's
plant, limits and settings, 12 s ticks, max_overruns = 3).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import numpy as np
import pytest
from support.fault_rig import K_FAULT, Faulty, Rig, assert_safe_from, make_rig, tick_index

from chamber.runtime.clock import VirtualClock
from drivers.base import Reading
from drivers.emulated import EmulatedDriver

Vec = np.ndarray


# --------------------------------------------------------------------------- the actuator


def test_an_actuator_write_failure_is_an_alarm_and_the_outputs_go_safe() -> None:
    # The heater's relay board stops accepting commands at tick 5 (its bus is dead); the
    # driver's safe() still works (a separate enable line).
    rig = make_rig()
    writes = itertools.count()

    def relay(u: Vec) -> None:
        if next(writes) >= K_FAULT:
            raise OSError(5, "Input/output error", "/dev/relay0")

    rig.driver.on_write = relay
    summary = rig.loop.run(4.0)
    (alarm,) = summary.alarms
    assert alarm.code == "actuator_fault" and alarm.t == rig.ticks[K_FAULT].t
    assert alarm.message.startswith("write failed: OSError")
    assert "/dev/relay0" in alarm.message
    assert_safe_from(rig, summary, K_FAULT, {"actuator_fault"}, u=0.6)
    # The 0.6 that failed never reached the heater; after it the loop asked for 0 only.
    asked = [float(w[0]) for k, w in rig.driver.attempted if k >= K_FAULT]
    assert asked[0] == 0.6 and set(asked[1:]) == {0.0}
    assert all(k < K_FAULT for k, _ in rig.driver.written)


class DeadRelay(Faulty):
    """From tick ``k`` on, writes fail and so does safe(); close() still powers down."""

    def __init__(self, inner: EmulatedDriver, clock: VirtualClock, k: int) -> None:
        super().__init__(inner, clock)
        self.k = k
        self.closes = 0
        self.on_write = self._dead

    def _dead(self, u: Vec) -> None:
        if self.reads > self.k:
            raise OSError("relay board gone")

    def safe(self) -> None:
        if self.reads > self.k:
            raise OSError("relay board gone")
        super().safe()

    def close(self) -> None:
        self.closes += 1
        super().close()


def test_a_driver_whose_safe_also_fails_still_ends_closed_with_the_reason() -> None:
    # The worst case: writes and safe() both fail. The alarm is latched, the failure of
    # safe() is reported as an event, close() (which powers down) still runs, and the
    # run ends with the error, not a summary that would claim the outputs are safe.
    rig = make_rig()
    dead = DeadRelay(rig.plant, rig.clock, K_FAULT)
    rig.loop.driver = dead
    events: list[str] = []
    rig.loop.on_event = lambda kind, data: events.append(kind)
    with pytest.raises(OSError, match="relay board gone"):
        rig.loop.run(4.0)
    assert dead.closes == 1
    np.testing.assert_array_equal(rig.plant.outputs, [0.0])  # close() left it off
    (alarm,) = rig.loop.safety.active()
    assert alarm.code == "actuator_fault" and alarm.t == rig.ticks[K_FAULT].t
    assert "safe_failed" in events
    assert all(t.mode == "safe" for t in rig.ticks[K_FAULT:])


# --------------------------------------------------------------------------- a stall


def _stall(rig: Rig, at: Callable[[int], bool], seconds: float = 30.0) -> None:
    inner = rig.driver.on_read

    def read(k: int, r: Reading) -> Reading:
        if at(k):
            rig.clock.advance(seconds)  # the read blocks for 30 s of clock time
        return r if inner is None else inner(k, r)

    rig.driver.on_read = read


@pytest.mark.parametrize("max_overruns", [None, 3], ids=["no-limit", "limit-3"])
def test_a_30_s_stall_skips_the_next_tick_and_keeps_the_absolute_schedule(
    max_overruns: int | None,
) -> None:
    rig = make_rig(max_overruns=max_overruns)
    k_stall = 5
    _stall(rig, lambda k: k == k_stall)  # read number k is tick k's until the skip
    summary = rig.loop.run(4.0)  # ticks 0 .. 20
    period = 12.0
    ks = [t.k for t in rig.ticks]
    # Tick 5's read ends at 5·12 + 30 = 90 s: tick 6 (due at 72 s, its whole period
    # gone) is skipped and counted; tick 7 (due at 84 s) runs at once, 6 s late; the
    # rest keep their absolute deadlines. Never a burst: one read per executed tick.
    assert ks == [*range(0, 6), *range(7, 21)]
    assert summary.overruns == 1 and summary.ticks == 20 and summary.alarms == ()
    assert rig.driver.reads == len(ks)
    late = rig.ticks[tick_index(rig, 7)]
    assert late.lateness == pytest.approx(6.0) and late.overruns == 1
    for tick, started in zip(rig.ticks, rig.driver.read_times, strict=True):
        assert tick.t == tick.k * 0.2  # plant time is the schedule's
        if tick.k != 7:
            assert started == pytest.approx(tick.k * period, abs=1e-9)
            assert tick.lateness == pytest.approx(0.0, abs=1e-9)
    assert rig.driver.read_times[tick_index(rig, 7)] == pytest.approx(90.0)
    assert {t.mode for t in rig.ticks} == {"run"}
    assert rig.plant.plant.k == 20  # the plant kept whole samples through the skip


def test_a_30_s_stall_with_max_overruns_reached_goes_safe() -> None:
    rig = make_rig(max_overruns=1)
    k_stall = 5
    _stall(rig, lambda k: k == k_stall)
    summary = rig.loop.run(4.0)
    (alarm,) = summary.alarms
    assert alarm.code == "overruns" and alarm.message == "1 ticks in a row could not be kept"
    # Latched as soon as the skip was counted: the heater is off before tick 7 runs.
    i = tick_index(rig, 7)
    assert [t.mode for t in rig.ticks[:i]] == ["run"] * i
    assert rig.ticks[i].mode == "safe" and rig.ticks[i].alarms == ("overruns",)
    assert all(float(h[0]) == 0.0 for h in rig.held[i:])
    assert all(float(t.u_applied[0]) == 0.0 for t in rig.ticks[i:])
    np.testing.assert_array_equal(rig.plant.outputs, [0.0])


def test_a_driver_that_stalls_every_read_goes_safe_on_the_config_limit() -> None:
    # A hung bus: every read from tick 5 on takes 30 s of a 12 s period. The skips add
    # up (1, then 1, then 2 ...) until max_overruns = 3 in a row: SAFE, heater off.
    rig = make_rig()
    _stall(rig, lambda k: k >= 5)
    summary = rig.loop.run(6.0)
    assert [a.code for a in summary.alarms] == ["overruns"]
    assert "ticks in a row could not be kept" in summary.alarms[0].message
    first_safe = next(i for i, t in enumerate(rig.ticks) if t.mode == "safe")
    assert all(float(h[0]) == 0.0 for h in rig.held[first_safe:])
    assert all(float(h[0]) == 0.6 for h in rig.held[:first_safe])
    executed = [t.k for t in rig.ticks]
    assert len(executed) == len(set(executed)) == rig.driver.reads  # no burst, no repeats
    np.testing.assert_array_equal(rig.plant.outputs, [0.0])
