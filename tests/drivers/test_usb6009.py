"""The USB-6009 driver against a scripted backend: no hardware, no NI runtime, no sleeping.

``FakeBackend`` (tests/support/fake_daq.py, from the ``fake_daq`` fixture) stands in for
nidaqmx behind the driver's seam. It keeps the state a real device would hold (volts on
each AO channel, the level of each DO line), records every call, and raises real
``nidaqmx.errors`` objects when scripted to.
"""

from __future__ import annotations

import itertools
import math
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

import nidaqmx
import nidaqmx.constants as c
import numpy as np
import pytest
from nidaqmx.errors import DaqError, DaqNotFoundError, DaqReadError, DaqWriteError
from support.fake_daq import DEVICE_GONE, TRANSFER_ABORTED, FakeBackend, device_gone

from drivers.base import Driver, DriverClosedError
from drivers.calibration import HihHumidity, Lm35
from drivers.faults import DriverFault, HandshakeError
from drivers.reconnect import LinkState, ReconnectPolicy
from drivers.usb6009 import (
    AnalogInput,
    AnalogOutputDuty,
    DigitalTimeProportioned,
    NidaqmxBackend,
    Output,
    TimeProportioner,
    Usb6009Driver,
    tp_level,
    tp_next_edge,
)

TEMP = AnalogInput("temp_c", "ai0", "diff", -1.0, 1.0, Lm35())
RH = AnalogInput("rh_pct", "ai1", "rse", -10.0, 10.0, HihHumidity(5.0), temp_from="temp_c")
HEATER = AnalogOutputDuty("heater_duty", "ao0")
HUMIDIFIER = DigitalTimeProportioned("humidifier_duty", "port0/line0", period_s=1.0)


class FrozenClock:
    """A thread clock that only moves when told (the thread then waits out its bound)."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def make(
    be: FakeBackend,
    inputs: Sequence[AnalogInput] = (TEMP, RH),
    outputs: Sequence[Output] = (HEATER, HUMIDIFIER),
    **kw: Any,
) -> Usb6009Driver:
    kw.setdefault("reconnect", ReconnectPolicy(max_attempts=3, backoff_s=1.0, backoff_factor=2.0))
    kw.setdefault("clock", FrozenClock())
    return Usb6009Driver(inputs, outputs, backend=be, **kw)


@pytest.fixture
def be(fake_daq: FakeBackend) -> FakeBackend:
    """The fake device (tests/conftest.py), AI1 at 2.35 V as well."""
    fake_daq.ai_volts["ai1"] = 2.35
    return fake_daq


def assert_off(be: FakeBackend) -> None:
    assert be.ao_v == {"ao0": 0.0}
    assert be.do_level == {"port0/line0": False}


# ---------------------------------------------------------------------- configuration


def test_is_a_driver(be: FakeBackend) -> None:
    assert isinstance(make(be), Driver)


def test_channels_get_explicit_terminals_and_ranges(be: FakeBackend) -> None:
    drv = make(be, device="Dev3")
    drv.open()
    ai = [call for call in be.calls if call[0] == "create_ai"]
    assert ai == [("create_ai", "Dev3", [("ai0", "diff", -1.0, 1.0), ("ai1", "rse", -10.0, 10.0)])]
    assert ("create_ao", "Dev3", ["ao0"]) in be.calls
    assert ("create_do", "Dev3", [("port0/line0", "open_collector")]) in be.calls
    drv.close()


@pytest.mark.parametrize("r", [20.0, 10.0, 5.0, 4.0, 2.5, 2.0, 1.25, 1.0])
def test_every_differential_range_is_accepted(r: float) -> None:
    inp = AnalogInput("x", "ai3", "diff", -r, r, Lm35())
    assert (inp.v_min, inp.v_max) == (-r, r)


@pytest.mark.parametrize(
    ("terminal", "v_min", "v_max"),
    [
        ("rse", -5.0, 5.0),  # RSE has ±10 V only
        ("rse", 0.0, 10.0),
        ("rse", -20.0, 20.0),
        ("diff", -3.0, 3.0),  # not a differential range
        ("diff", 0.0, 5.0),  # ranges are symmetric
        ("diff", -10.0, 20.0),
        ("diff", -40.0, 40.0),
    ],
)
def test_ranges_the_terminal_mode_lacks_are_rejected(
    terminal: Any, v_min: float, v_max: float
) -> None:
    with pytest.raises(ValueError, match="range"):
        AnalogInput("x", "ai0", terminal, v_min, v_max, Lm35())


@pytest.mark.parametrize(
    ("terminal", "channel"),
    [("diff", "ai4"), ("rse", "ai8"), ("rse", "ao0"), ("rse", "Dev1/ai0"), ("DEFAULT", "ai0")],
)
def test_bad_input_channels_are_rejected(terminal: Any, channel: str) -> None:
    with pytest.raises(ValueError):
        AnalogInput("x", channel, terminal, -10.0, 10.0, Lm35())


def test_a_differential_pair_excludes_its_negative_terminal(be: FakeBackend) -> None:
    neg = AnalogInput("other", "ai4", "rse", -10.0, 10.0, Lm35())  # AI4 is ai0's (−) input
    with pytest.raises(ValueError, match="AI4"):
        make(be, inputs=(TEMP, neg))


@pytest.mark.parametrize(
    "build",
    [
        lambda: AnalogOutputDuty("h", "ao2"),
        lambda: AnalogOutputDuty("h", "ao0", v_full=6.0),
        lambda: AnalogOutputDuty("h", "ao0", v_full=0.0),
        lambda: DigitalTimeProportioned("d", "port1/line4", 1.0),
        lambda: DigitalTimeProportioned("d", "port2/line0", 1.0),
        lambda: DigitalTimeProportioned("d", "port0/line0", 0.0),
        lambda: DigitalTimeProportioned("d", "port0/line0", math.inf),
        lambda: ReconnectPolicy(max_attempts=-1),
        lambda: ReconnectPolicy(backoff_factor=0.5),
    ],
)
def test_bad_output_and_policy_settings_are_rejected(build: Callable[[], object]) -> None:
    with pytest.raises(ValueError):
        build()


@pytest.mark.parametrize(
    ("inputs", "outputs", "match"),
    [
        ((TEMP, TEMP), (), "unique"),
        ((TEMP,), (AnalogOutputDuty("temp_c", "ao0"),), "unique"),
        ((), (HEATER, AnalogOutputDuty("h2", "ao0")), "ao0"),
        ((), (HUMIDIFIER, DigitalTimeProportioned("d2", "port0/line0", 1.0)), "port0/line0"),
        ((RH,), (), "temp_from"),  # its temperature source is missing
        ((TEMP, AnalogInput("x", "ai1", "rse", -10, 10, Lm35(), temp_from="temp_c")), (), "hih"),
        (
            (),
            (
                DigitalTimeProportioned("a", "port0/line0", 1.0, drive="active"),
                DigitalTimeProportioned("b", "port0/line1", 1.0),
            ),
            "drive",
        ),
    ],
)
def test_inconsistent_sets_are_rejected(
    be: FakeBackend, inputs: Sequence[AnalogInput], outputs: Sequence[Output], match: str
) -> None:
    with pytest.raises(ValueError, match=match):
        make(be, inputs=inputs, outputs=outputs)


def test_constructing_touches_no_hardware(be: FakeBackend) -> None:
    make(be)
    assert be.calls == []


# ---------------------------------------------------------------------- reading


def test_read_calibrates_each_input(be: FakeBackend) -> None:
    drv = make(be)
    drv.open()
    r = drv.read(12.0)
    assert r.ok and r.t == 12.0
    # LM35: 0.25 V → 25 °C. HIH-4000 at 5 V: 2.35 V → 50 %RH at 25 °C, compensated at
    # the measured 25 °C: 50 / (1.0546 − 0.00216·25).
    assert r.y == pytest.approx([25.0, 50.0 / (1.0546 - 0.00216 * 25.0)])
    drv.close()


def test_read_averages_software_timed_samples(be: FakeBackend) -> None:
    be.ai_volts = {"ai0": [0.24, 0.25, 0.26, 0.25]}
    drv = make(be, inputs=(TEMP,), samples_per_read=4)
    drv.open()
    assert drv.read(0.0).y == pytest.approx([25.0])
    assert drv._ai is not None and drv._ai.reads == 4  # type: ignore[attr-defined]
    drv.close()


def test_a_non_finite_value_is_not_ok(be: FakeBackend) -> None:
    be.ai_volts = {"ai0": math.nan}
    drv = make(be, inputs=(TEMP,))
    drv.open()
    assert not drv.read(0.0).ok
    drv.close()


def test_tasks_are_created_once_across_many_ticks(be: FakeBackend) -> None:
    drv = make(be)
    drv.open()
    for k in range(500):
        assert drv.read(k * 0.2).ok
        drv.write(np.array([0.3, 0.6]), k * 0.2)
    assert be.created == Counter(ai=1, ao=1, do=1)
    assert sum(be.closed.values()) == 0
    drv.close()
    assert be.closed == Counter(ai=1, ao=1, do=1)


def test_open_twice_creates_nothing_new(be: FakeBackend) -> None:
    drv = make(be)
    drv.open()
    drv.open()
    assert be.created == Counter(ai=1, ao=1, do=1)
    drv.close()


# ---------------------------------------------------------------------- writing


@pytest.mark.parametrize(
    ("u", "applied", "ao_v"),
    [
        ([0.5, 0.3], [0.5, 0.3], 2.5),
        ([0.0, 0.0], [0.0, 0.0], 0.0),
        ([1.0, 1.0], [1.0, 1.0], 5.0),
        ([-0.2, 1.7], [0.0, 1.0], 0.0),  # the physical range is [0, 1]
        ([1.7, -0.2], [1.0, 0.0], 5.0),
        ([math.nan, math.nan], [0.0, 0.0], 0.0),  # NaN is off
        ([math.inf, -math.inf], [1.0, 0.0], 5.0),
    ],
)
def test_write_clamps_and_maps_duty_to_volts(
    be: FakeBackend, u: list[float], applied: list[float], ao_v: float
) -> None:
    drv = make(be)
    drv.open()
    got = drv.write(np.array(u), 0.0)
    assert list(got) == applied
    assert be.ao_v["ao0"] == pytest.approx(ao_v)
    assert drv.switching is not None and drv.switching.duties == (applied[1],)
    drv.close()


def test_v_full_scales_the_analog_output(be: FakeBackend) -> None:
    drv = make(be, inputs=(), outputs=(AnalogOutputDuty("fan", "ao1", v_full=2.5),))
    drv.open()
    drv.write(np.array([1.0]), 0.0)
    assert be.ao_v == {"ao1": 2.5}
    drv.write(np.array([0.4]), 0.2)
    assert be.ao_v == {"ao1": pytest.approx(1.0)}
    drv.close()


def test_write_needs_one_value_per_output(be: FakeBackend) -> None:
    drv = make(be)
    drv.open()
    with pytest.raises(ValueError, match="2 value"):
        drv.write(np.array([0.5]), 0.0)
    drv.close()


def test_open_drives_everything_off_before_reading(be: FakeBackend) -> None:
    be.ao_v, be.do_level = {"ao0": 3.0}, {"port0/line0": True}  # left on by a previous run
    drv = make(be)
    drv.open()
    assert_off(be)
    kinds = [call[0] for call in be.calls]
    assert kinds.index("create_ai") > max(kinds.index("create_ao"), kinds.index("create_do"))
    drv.close()


def test_active_low_lines_are_high_when_off(be: FakeBackend) -> None:
    line = DigitalTimeProportioned("valve", "port1/line2", 1.0, active_low=True)
    drv = make(be, inputs=(), outputs=(line,))
    drv.open()
    assert be.do_level == {"port1/line2": True}
    assert drv.switching is not None
    drv.switching.stop()
    drv.switching.start()
    drv.switching.set_duty([1.0])
    drv.switching.step(0.0)
    assert be.do_level == {"port1/line2": False}  # on = pulled low
    drv.close()
    assert be.do_level == {"port1/line2": True}


# ---------------------------------------------------------------------- time proportioning


@pytest.mark.parametrize("duty", [0.0, 0.1, 0.25, 0.5, 0.9, 1.0])
@pytest.mark.parametrize("period", [0.5, 2.0])
def test_tp_level_is_on_for_duty_times_period(duty: float, period: float) -> None:
    n = 4000  # samples per window, three windows
    phases = (np.arange(3 * n) + 0.5) * period / n
    high = np.array([tp_level(duty, period, float(p)) for p in phases])
    for w in range(3):
        window = high[w * n : (w + 1) * n]
        assert window.mean() == pytest.approx(duty, abs=1.0 / n)
        # on first, then off: one block
        assert not np.any(window[1:] & ~window[:-1])


def test_tp_next_edge() -> None:
    assert tp_next_edge(0.3, 1.0, 0.0) == pytest.approx(0.3)
    assert tp_next_edge(0.3, 1.0, 0.1) == pytest.approx(0.2)
    assert tp_next_edge(0.3, 1.0, 0.5) == pytest.approx(0.5)
    assert tp_next_edge(0.3, 1.0, 2.5) == pytest.approx(0.5)
    assert tp_next_edge(0.0, 1.0, 0.5) == math.inf
    assert tp_next_edge(1.0, 1.0, 0.5) == math.inf


def simulate_switching(
    duties: Sequence[float], periods: Sequence[float], t_end: float
) -> list[tuple[float, list[bool]]]:
    """Run TimeProportioner.step on virtual time, waking when it asks: (t, levels) writes."""
    writes: list[tuple[float, list[bool]]] = []
    now = [0.0]
    tp = TimeProportioner(periods, lambda lv: writes.append((now[0], list(lv))))
    tp.set_duty(duties)
    while now[0] < t_end:
        now[0] += tp.step(now[0])
    return writes


def on_time(writes: list[tuple[float, list[bool]]], line: int, t0: float, t1: float) -> float:
    """How long ``line`` was on within [t0, t1), from the writes that switched it."""
    ends = [t for t, _ in writes[1:]] + [math.inf]
    return sum(
        max(0.0, min(tb, t1) - max(ta, t0))
        for (ta, levels), tb in zip(writes, ends, strict=True)
        if levels[line]
    )


@pytest.mark.parametrize(("duty", "period"), [(0.3, 1.0), (0.75, 2.0), (0.05, 10.0)])
def test_switching_on_virtual_time(duty: float, period: float) -> None:
    writes = simulate_switching([duty], [period], 5 * period)
    for w in range(4):
        t0 = w * period
        assert on_time(writes, 0, t0, t0 + period) == pytest.approx(duty * period, abs=1e-9)
    # two writes per window: on at its start, off at duty·period
    rising = [t for (t, lv) in writes if lv == [True]]
    assert rising[:4] == pytest.approx([w * period for w in range(4)])


def test_switching_two_lines_independently() -> None:
    writes = simulate_switching([0.2, 0.5], [1.0, 3.0], 6.0)
    assert on_time(writes, 0, 0.0, 6.0) == pytest.approx(6 * 0.2, abs=1e-9)
    assert on_time(writes, 1, 0.0, 6.0) == pytest.approx(2 * 1.5, abs=1e-9)


def test_switching_writes_only_on_change() -> None:
    writes = simulate_switching([0.0], [1.0], 5.0)
    assert [lv for _, lv in writes] == [[False]]  # one write, then never again
    writes = simulate_switching([1.0], [1.0], 5.0)
    assert [lv for _, lv in writes] == [[True]]


def test_a_failing_switch_write_ends_the_thread_and_is_kept() -> None:
    err = DaqWriteError("write failed", TRANSFER_ABORTED, samps_per_chan_written=0)

    def write(levels: list[bool]) -> None:
        raise err

    tp = TimeProportioner([1.0], write)
    tp.start()
    assert tp._thread is not None
    tp._thread.join(2.0)  # ends at its first write
    assert not tp.running and tp.error is err


@pytest.mark.realtime
def test_switching_thread_in_real_time() -> None:
    """The one wall-clock test: 0.25 duty on a 0.2 s period for ~0.5 s."""
    period, duty = 0.2, 0.25
    writes: list[tuple[float, bool]] = []
    tp = TimeProportioner([period], lambda lv: writes.append((time.monotonic(), lv[0])))
    tp.set_duty([duty])
    tp.start()
    time.sleep(0.5)
    assert tp.stop(1.0)
    tp.drive_off()
    edges = [(t, lv) for (t, lv) in writes]
    assert edges[-1][1] is False
    highs = [t_off - t_on for (t_on, a), (t_off, b) in itertools.pairwise(edges) if a and not b][
        :-1
    ]  # the last pulse may be cut by the stop
    assert len(highs) >= 1
    for h in highs:
        assert h == pytest.approx(duty * period, abs=0.02)


# ---------------------------------------------------------------------- faults

ERRORS: list[Callable[[], BaseException]] = [
    device_gone,
    lambda: DaqReadError("Read failed", TRANSFER_ABORTED, samps_per_chan_read=0),
    lambda: DaqWriteError("Write failed", TRANSFER_ABORTED, samps_per_chan_written=0),
    # Not a DaqError: nidaqmx raises it when the NI-DAQmx runtime is missing.
    lambda: DaqNotFoundError("Could not find an installation of NI-DAQmx."),
]


def test_the_error_classes_are_what_the_driver_must_expect() -> None:
    assert issubclass(DaqReadError, DaqError) and issubclass(DaqWriteError, DaqError)
    assert not issubclass(DaqNotFoundError, DaqError)
    assert issubclass(DaqNotFoundError, nidaqmx.errors.Error)


@pytest.mark.parametrize("error", ERRORS)
def test_error_storm_ends_in_driver_fault_with_actuators_off(
    be: FakeBackend, error: Callable[[], BaseException]
) -> None:
    drv = make(be)
    drv.open()
    drv.write(np.array([0.8, 0.5]), 0.0)
    assert drv.switching is not None
    drv.switching.step(0.0)  # the line's switch-on is done before the device goes
    assert be.ao_v["ao0"] == pytest.approx(4.0) and be.do_level["port0/line0"]
    creates = be.creates
    be.unplug(error())
    started = time.monotonic()

    # The loss: a bad reading, actuators commanded off, tasks closed, a retry scheduled.
    r = drv.read(1.0)
    assert not r.ok and r.t == 1.0 and np.all(np.isnan(r.y))
    assert drv.state is LinkState.DOWN
    assert be.ao_writes[-1] == [0.0] and be.do_writes[-1] == [False]
    assert be.open_tasks() == 0
    assert drv.faults[0].op == "ai.read"
    assert list(drv.write(np.array([0.8, 0.5]), 1.0)) == [0.0, 0.0]  # nothing is applied

    # Retries only once the backoff has passed on the time given: 1 s, then 2 s, then 4 s.
    assert not drv.read(1.9).ok and be.creates == creates
    assert not drv.read(2.0).ok and be.creates == creates + 1
    assert drv.failed_attempts == 1
    assert not drv.read(3.9).ok and be.creates == creates + 1
    drv.write(np.array([0.8, 0.5]), 4.0)
    assert be.creates == creates + 2
    assert not drv.read(7.9).ok and be.creates == creates + 2
    with pytest.raises(DriverFault) as fault:
        drv.read(8.0)
    assert be.creates == creates + 3
    assert "3 reconnect attempt" in str(fault.value) and "'Dev1'" in str(fault.value)
    assert isinstance(fault.value.__cause__, nidaqmx.errors.Error)
    assert fault.value.device == "Dev1"
    assert drv.state is LinkState.FAILED

    # Faulted for good: every call raises, nothing touches the device.
    with pytest.raises(DriverFault):
        drv.write(np.array([0.8, 0.5]), 100.0)
    with pytest.raises(DriverFault):
        drv.read(100.0)
    assert be.creates == creates + 3

    # The loop's SAFE path works on a vanished device, and records why.
    drv.safe()
    drv.safe()
    drv.close()
    assert drv.state is LinkState.CLOSED
    assert any(f.op.startswith("safe") for f in drv.faults)
    assert be.open_tasks() == 0
    assert time.monotonic() - started < 1.0  # the driver never slept on the way

    be.replug()
    drv.open()  # a new run starts afresh
    assert_off(be)
    drv.close()


def test_recorded_faults_carry_the_daq_error_code(be: FakeBackend) -> None:
    drv = make(be)
    drv.open()
    be.fail_next("ai.read", device_gone())
    drv.read(3.0)
    f = drv.faults[0]
    assert (f.t, f.op, f.code) == (3.0, "ai.read", DEVICE_GONE)
    assert "DaqError" in f.error
    drv.close()


def test_write_error_is_handled_like_a_read_error(be: FakeBackend) -> None:
    drv = make(be)
    drv.open()
    be.fail_next("ao.write", DaqWriteError("nope", TRANSFER_ABORTED, samps_per_chan_written=0))
    assert list(drv.write(np.array([0.5, 0.5]), 0.0)) == [0.0, 0.0]
    assert drv.state is LinkState.DOWN
    assert_off(be)  # the off command after the failed write got through
    drv.close()


def test_a_failed_switch_write_is_a_lost_link(be: FakeBackend) -> None:
    drv = make(be)
    drv.open()
    assert drv.switching is not None
    drv.switching.stop()
    drv.switching.error = DaqWriteError("nope", TRANSFER_ABORTED, samps_per_chan_written=0)
    assert not drv.read(0.0).ok
    assert drv.state is LinkState.DOWN
    assert drv.faults[0].op == "do.write"
    drv.close()


def test_reconnect_that_succeeds_resumes(be: FakeBackend) -> None:
    drv = make(be)
    drv.open()
    drv.write(np.array([0.6, 0.0]), 0.0)
    be.unplug(DaqReadError("gone", TRANSFER_ABORTED, samps_per_chan_read=0))
    assert not drv.read(0.2).ok
    assert not drv.read(1.2).ok  # first attempt, still unplugged
    assert drv.failed_attempts == 1
    be.replug()
    assert be.do_level == {"port0/line0": True}  # the pulled-up power-on state
    assert not drv.read(3.1).ok  # 1.2 + 2 s not reached yet
    r = drv.read(3.2)  # second attempt succeeds, and the read with it
    assert r.ok and r.y[0] == pytest.approx(25.0)
    assert drv.state is LinkState.UP and drv.failed_attempts == 0
    assert_off(be)  # reconnecting drove the outputs off before anything else
    assert list(drv.write(np.array([0.6, 0.0]), 3.2)) == [0.6, 0.0]
    assert be.ao_v["ao0"] == pytest.approx(3.0)
    assert be.created == Counter(ai=2, ao=2, do=2)
    drv.close()
    assert be.open_tasks() == 0


def test_failures_on_a_fresh_link_still_count_towards_the_fault(be: FakeBackend) -> None:
    # Connects every time, but every read fails: still bounded.
    drv = make(be, reconnect=ReconnectPolicy(max_attempts=2, backoff_s=1.0, backoff_factor=1.0))
    drv.open()
    be.fail_next("ai.read", device_gone(), times=100)
    assert not drv.read(0.0).ok
    assert not drv.read(1.0).ok  # reconnect 1, read fails
    with pytest.raises(DriverFault):
        drv.read(2.0)  # reconnect 2, its read fails: no attempt is left
    assert be.created["ai"] == 3
    drv.close()
    assert be.open_tasks() == 0


def test_no_reconnect_allowed_faults_at_once(be: FakeBackend) -> None:
    drv = make(be, reconnect=ReconnectPolicy(max_attempts=0))
    drv.open()
    drv.write(np.array([1.0, 0.0]), 0.0)
    be.fail_next("ai.read", device_gone())
    with pytest.raises(DriverFault):
        drv.read(0.2)
    assert_off(be)
    drv.close()


def test_backoff_is_in_seconds_whatever_the_time_unit(be: FakeBackend) -> None:
    # now in minutes, backoff 30 s: the first retry is due half a minute later.
    drv = make(be, time_unit_s=60.0, reconnect=ReconnectPolicy(3, backoff_s=30.0))
    drv.open()
    be.unplug()
    drv.read(10.0)
    n = be.creates
    drv.read(10.49)
    assert be.creates == n
    drv.read(10.5)
    assert be.creates == n + 1
    drv.close()


def test_open_on_an_absent_device_is_a_handshake_fault(be: FakeBackend) -> None:
    be.fail_next("create_ai", DaqError("Device identifier is invalid.", -200220))
    drv = make(be)
    with pytest.raises(HandshakeError) as fault:
        drv.open()
    assert isinstance(fault.value, DriverFault)
    assert be.open_tasks() == 0  # the AO and DO tasks made before the failure are closed
    with pytest.raises(DriverFault):
        drv.read(0.0)
    drv.safe()
    drv.close()


def test_off_is_retried_with_fresh_tasks_when_it_did_not_get_through(be: FakeBackend) -> None:
    drv = make(be)
    drv.open()
    drv.write(np.array([0.8, 0.0]), 0.0)
    be.fail_next("ai.read", device_gone())
    be.fail_next("ao.write", device_gone())  # the off command after the loss fails too
    assert not drv.read(0.2).ok
    assert be.ao_v["ao0"] == pytest.approx(4.0)  # the AO holds its last value
    drv.safe()  # the device answers again: short-lived tasks put it off
    assert_off(be)
    assert be.open_tasks() == 0
    drv.close()


# ---------------------------------------------------------------------- safe and close


def test_safe_is_idempotent(be: FakeBackend) -> None:
    drv = make(be)
    drv.open()
    drv.write(np.array([0.7, 1.0]), 0.0)
    for _ in range(3):
        drv.safe()
        assert_off(be)
        assert list(drv.applied) == [0.0, 0.0]
    assert drv.safe_calls == 3
    assert drv.faults == ()
    assert drv.read(0.2).ok  # safe is not close: still connected
    drv.close()


def test_write_after_safe_resumes_switching(be: FakeBackend) -> None:
    drv = make(be)
    drv.open()
    drv.safe()
    assert drv.switching is not None and not drv.switching.running
    drv.write(np.array([0.0, 0.5]), 0.2)
    assert drv.switching.running and drv.switching.duties == (0.5,)
    drv.close()


def test_safe_before_open_touches_nothing(be: FakeBackend) -> None:
    drv = make(be)
    drv.safe()
    drv.close()
    assert be.calls == [] and drv.safe_calls == 2


def test_safe_after_device_loss_does_not_raise(be: FakeBackend) -> None:
    drv = make(be)
    drv.open()
    drv.write(np.array([0.7, 1.0]), 0.0)
    be.unplug(DaqNotFoundError("gone"))
    drv.safe()  # the tasks are still open; every write fails
    drv.safe()
    assert sum(1 for f in drv.faults if f.op.startswith("safe")) >= 4
    drv.close()
    assert drv.state is LinkState.CLOSED


def test_close_leaves_actuators_off(be: FakeBackend) -> None:
    drv = make(be)
    drv.open()
    drv.write(np.array([0.9, 1.0]), 0.0)
    assert drv.switching is not None
    drv.switching.step(0.0)  # the line is on
    assert be.do_level == {"port0/line0": True}
    drv.close()
    assert_off(be)
    assert be.closed == Counter(ai=1, ao=1, do=1)
    assert drv.switching is None
    drv.close()  # and again
    with pytest.raises(DriverClosedError):
        drv.read(1.0)
    with pytest.raises(DriverClosedError):
        drv.write(np.array([0.0, 0.0]), 1.0)


def test_close_stops_the_switching_thread(be: FakeBackend) -> None:
    drv = make(be)
    drv.open()
    tp = drv.switching
    assert tp is not None and tp.running
    drv.close()
    assert not tp.running


# ---------------------------------------------------------------------- the real backend


class FakeChan:
    def __init__(self) -> None:
        self.do_output_drive_type: Any = None


class FakeChannels:
    def __init__(self, log: list[tuple[str, tuple[Any, ...], dict[str, Any]]], kind: str) -> None:
        self.log, self.kind = log, kind

    def _add(self, *args: Any, **kwargs: Any) -> FakeChan:
        chan = FakeChan()
        self.log.append((self.kind, args, kwargs))
        self.log.append((self.kind + ".chan", (chan,), {}))
        return chan

    add_ai_voltage_chan = add_ao_voltage_chan = add_do_chan = _add


class FakeNiTask:
    """Stands in for nidaqmx.Task: records what the backend asks of nidaqmx."""

    instances: ClassVar[list[FakeNiTask]] = []

    def __init__(self) -> None:
        self.log: list[tuple[str, tuple[Any, ...], dict[str, Any]]] = []
        self.ai_channels = FakeChannels(self.log, "ai")
        self.ao_channels = FakeChannels(self.log, "ao")
        self.do_channels = FakeChannels(self.log, "do")
        self.read_value: Any = 0.0
        self.closed = False
        FakeNiTask.instances.append(self)

    def read(self, **kwargs: Any) -> Any:
        self.log.append(("read", (), kwargs))
        return self.read_value

    def write(self, data: Any, **kwargs: Any) -> int:
        self.log.append(("write", (data,), kwargs))
        return 1

    def close(self) -> None:
        self.closed = True


@pytest.fixture
def ni_tasks(monkeypatch: pytest.MonkeyPatch) -> list[FakeNiTask]:
    FakeNiTask.instances = []
    monkeypatch.setattr(nidaqmx, "Task", FakeNiTask)
    return FakeNiTask.instances


def _ai_chan(name: str, terminal: Any, v_min: float, v_max: float) -> tuple[Any, ...]:
    """The call the backend must make of ``add_ai_voltage_chan`` for one input."""
    kw = dict(terminal_config=terminal, min_val=v_min, max_val=v_max, units=c.VoltageUnits.VOLTS)
    return ((name,), kw)


def test_nidaqmx_backend_sets_every_ai_setting(ni_tasks: list[FakeNiTask]) -> None:
    task = NidaqmxBackend(timeout_s=0.5).create_ai_task("Dev1", [TEMP, RH])
    (ni,) = ni_tasks
    adds = [(args, kw) for kind, args, kw in ni.log if kind == "ai"]
    assert adds == [
        _ai_chan("Dev1/ai0", c.TerminalConfiguration.DIFF, -1.0, 1.0),
        _ai_chan("Dev1/ai1", c.TerminalConfiguration.RSE, -10.0, 10.0),
    ]
    ni.read_value = [0.25, 2.35]  # nidaqmx: a list for several channels
    assert task.read() == [0.25, 2.35]
    assert ni.log[-1] == ("read", (), {"timeout": 0.5})
    task.close()
    assert ni.closed


def test_nidaqmx_backend_single_channel_read_is_a_scalar(ni_tasks: list[FakeNiTask]) -> None:
    task = NidaqmxBackend().create_ai_task("Dev1", [TEMP])
    ni_tasks[0].read_value = 0.25  # nidaqmx: a float for one channel
    assert task.read() == [0.25]


def test_nidaqmx_backend_ao_is_0_to_5_v(ni_tasks: list[FakeNiTask]) -> None:
    outs = [HEATER, AnalogOutputDuty("fan", "ao1", v_full=2.5)]
    task = NidaqmxBackend(timeout_s=0.5).create_ao_task("Dev2", outs)
    (ni,) = ni_tasks
    adds = [(args, kw) for kind, args, kw in ni.log if kind == "ao"]
    assert adds == [
        (("Dev2/ao0",), dict(min_val=0.0, max_val=5.0, units=c.VoltageUnits.VOLTS)),
        (("Dev2/ao1",), dict(min_val=0.0, max_val=5.0, units=c.VoltageUnits.VOLTS)),
    ]
    task.write([2.5, 1.0])
    assert ni.log[-1] == ("write", ([2.5, 1.0],), {"auto_start": True, "timeout": 0.5})


def test_nidaqmx_backend_do_lines_are_bool_channels(ni_tasks: list[FakeNiTask]) -> None:
    lines = [HUMIDIFIER, DigitalTimeProportioned("fan", "port1/line3", 1.0, drive="active")]
    task = NidaqmxBackend().create_do_task("Dev1", lines)
    (ni,) = ni_tasks
    adds = [(args, kw) for kind, args, kw in ni.log if kind == "do"]
    assert adds == [
        (("Dev1/port0/line0",), dict(line_grouping=c.LineGrouping.CHAN_PER_LINE)),
        (("Dev1/port1/line3",), dict(line_grouping=c.LineGrouping.CHAN_PER_LINE)),
    ]
    chans = [args[0] for kind, args, _ in ni.log if kind == "do.chan"]
    assert [ch.do_output_drive_type for ch in chans] == [
        c.DigitalDriveType.OPEN_COLLECTOR,
        c.DigitalDriveType.ACTIVE_DRIVE,
    ]
    task.write([True, False])
    (data,) = ni.log[-1][1]
    assert data == [True, False] and all(type(x) is bool for x in data)


def test_nidaqmx_backend_one_value_is_written_as_a_scalar(ni_tasks: list[FakeNiTask]) -> None:
    # nidaqmx reads a list on a one-channel task as that many samples.
    NidaqmxBackend().create_do_task("Dev1", [HUMIDIFIER]).write([np.bool_(True)])  # type: ignore[list-item]
    NidaqmxBackend().create_ao_task("Dev1", [HEATER]).write([np.float64(2.0)])
    assert ni_tasks[0].log[-1][1] == (True,) and type(ni_tasks[0].log[-1][1][0]) is bool
    assert ni_tasks[1].log[-1][1] == (2.0,) and type(ni_tasks[1].log[-1][1][0]) is float


def test_nidaqmx_backend_closes_a_half_built_task(
    ni_tasks: list[FakeNiTask], monkeypatch: pytest.MonkeyPatch
) -> None:
    def refuse(*args: Any, **kwargs: Any) -> None:
        raise DaqError("Physical channel does not exist.", -200170)

    monkeypatch.setattr(FakeChannels, "add_ai_voltage_chan", refuse)
    with pytest.raises(DaqError):
        NidaqmxBackend().create_ai_task("Dev1", [TEMP])
    assert ni_tasks[0].closed


def test_driver_on_nidaqmx_without_a_device_faults_cleanly() -> None:
    # On this machine (no NI-DAQmx runtime) nidaqmx raises DaqNotFoundError; with a
    # runtime but no such device it raises a DaqError. Both must end as a DriverFault.
    drv = Usb6009Driver([TEMP], [HEATER], device="NoSuchDevice", backend=NidaqmxBackend())
    with pytest.raises(DriverFault) as fault:
        drv.open()
    assert isinstance(fault.value.__cause__, nidaqmx.errors.Error)
    drv.safe()
    drv.close()


def test_importing_the_driver_does_not_import_nidaqmx() -> None:
    code = "import sys, drivers.usb6009; print('nidaqmx' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_no_switch_write_after_stop() -> None:
    writes: list[list[bool]] = []
    tp = TimeProportioner([1.0], writes.append, FrozenClock(), initial=[False])
    tp.set_duty([1.0])
    tp.start()
    assert tp.stop(2.0)
    n = len(writes)
    tp.step(0.0)  # a step that was already under way when stop() came
    assert len(writes) == n
    tp.drive_off()
    assert writes[-1] == [False] and tp.levels == (False,)


def test_known_initial_levels_are_not_rewritten() -> None:
    writes: list[list[bool]] = []
    tp = TimeProportioner([1.0], writes.append, initial=[False])
    tp.step(0.3)  # duty 0: the lines already hold what they should
    assert writes == []
    tp = TimeProportioner([1.0], writes.append)
    tp.step(0.3)  # unknown: written once
    assert writes == [[False]]
