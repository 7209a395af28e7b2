"""The real-time loop on virtual time: hours of plant time in milliseconds, no sleeping.

The central check is that `chamber run`'s loop and `chamber simulate` agree bit for bit:
the same config, noise off and no overruns, gives the same y and u sequences.
"""

from __future__ import annotations

import argparse
import io
import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from support.examples import example3

from chamber.cli.main import load_default
from chamber.compose import app, scenarios
from chamber.compose import drivers as hardware
from chamber.compose import simulation as simulate
from chamber.config import ConfigError, LoopConfig, parse
from chamber.runtime.clock import ScaledClock, StopSignal, VirtualClock
from chamber.runtime.loop import Controllers, Hooks, Loop, Plant, SetpointSources, State, Tick
from chamber.runtime.ticklog import TickLog, columns
from chamber.service import run as service
from chamber.service.console import TickPrinter, describe_model, poly_s
from drivers.base import Driver, DriverClosedError, Reading
from drivers.emulated import EmulatedDriver
from sim_plant import lti
from sim_plant.plant import Actuators, DelayedLinearPlant, MeasurementNoise

Vec = np.ndarray

# Thesis example 3, (3.35): an integrating second-order plant with 20 % more dead time than
# modelled, time in seconds, a disturbance at 65 s, limits that the set-point step hits.
EXAMPLE3 = example3(plant_delay=4.8, u_limits=(-0.6, 0.6), noise=False)


def _no_noise(cfg: LoopConfig) -> LoopConfig:
    assert cfg.scenario is not None
    return cfg.model_copy(update={"scenario": cfg.scenario.model_copy(update={"noise": None})})


def _demo(noise: bool = False) -> LoopConfig:
    cfg, _ = load_default()
    return cfg if noise else _no_noise(cfg)


def _loop(
    cfg: LoopConfig,
    clock: VirtualClock | None = None,
    *,
    controller: Any = None,
    driver: Driver | None = None,
    truth: bool = True,
    on_tick: Callable[[Tick], None] | None = None,
    stop: StopSignal | None = None,
) -> tuple[Loop, EmulatedDriver, list[Tick]]:
    built = app.build(cfg, "<test>")
    sc = scenarios.build_scenario(cfg, built, "<test>")
    emulated = hardware.make_driver(
        cfg, built, app.build_service(cfg, built, "<test>"), sc, "<test>"
    )
    assert isinstance(emulated, EmulatedDriver)
    ticks: list[Tick] = []
    loop = Loop(
        plant=Plant(
            driver=emulated if driver is None else driver,
            ts=cfg.sample_time,
            u_min=built.u_min,
            u_max=built.u_max,
            u_safe=emulated.u_safe,
            seconds_per_unit=cfg.seconds_per_unit,
            truth=emulated.true_output if truth else None,
        ),
        controllers=Controllers(built.controller if controller is None else controller),
        clock=clock or VirtualClock(),
        setpoints=SetpointSources(sc.setpoint.at),
        hooks=Hooks(on_tick=ticks.append if on_tick is None else on_tick, stop=stop),
    )
    return loop, emulated, ticks


def _simulate(cfg: LoopConfig) -> simulate.SimResult:
    built = app.build(cfg, "<test>")
    return simulate.run(built, scenarios.build_scenario(cfg, built, "<test>"))


def _stack(ticks: list[Tick], field: str) -> Vec:
    return np.array([getattr(t, field) for t in ticks])


# --------------------------------------------------------------------------- run == simulate


@pytest.mark.parametrize(
    "cfg", [_demo(), parse(EXAMPLE3, "<example3>")], ids=["demo-chamber", "example3"]
)
def test_loop_reproduces_simulate_exactly(cfg: LoopConfig) -> None:
    assert cfg.scenario is not None
    res = _simulate(cfg)
    loop, _, ticks = _loop(cfg)
    summary = loop.run(cfg.scenario.duration)
    assert summary.reason == "duration" and summary.overruns == 0
    assert len(ticks) == res.t.size
    assert [t.k for t in ticks] == list(range(res.t.size))
    np.testing.assert_array_equal(_stack(ticks, "t"), res.t)
    np.testing.assert_array_equal(_stack(ticks, "r"), res.r)
    np.testing.assert_array_equal(_stack(ticks, "y_true"), res.y)
    np.testing.assert_array_equal(_stack(ticks, "y"), res.ym)
    np.testing.assert_array_equal(_stack(ticks, "u_applied"), res.u)
    # The scenario does saturate, so the comparison covers the anti-windup path too.
    assert _stack(ticks, "saturated").any()


def test_loop_draws_the_same_noise_as_simulate() -> None:
    # With noise on, only the controller's reset point differs (the loop resets on its
    # first, noisy reading); the noise sequence itself is the same draw for draw.
    cfg = _demo(noise=True)
    res = _simulate(cfg)
    loop, _, ticks = _loop(cfg)
    loop.run(10.0)
    n = len(ticks)
    noise_loop = _stack(ticks, "y") - _stack(ticks, "y_true")
    np.testing.assert_array_equal(noise_loop, (res.ym - res.y)[:n])


# --------------------------------------------------------------------------- deadlines


class _SlowAt:
    """Wraps a controller; at chosen ticks the computation "takes" some clock time."""

    def __init__(self, inner: object, clock: VirtualClock, slow: Mapping[int, float]) -> None:
        self.inner = inner
        self.ts = inner.ts  # type: ignore[attr-defined]
        self.clock = clock
        self.slow = dict(slow)
        self.calls = 0
        self.started: list[float] = []

    def reset(self, y0: Vec, u0: Vec) -> None:
        self.inner.reset(y0, u0)  # type: ignore[attr-defined]

    def step(self, r: Vec, y: Vec, u_applied: Vec) -> Vec:
        self.started.append(self.clock.now())
        k = self.calls
        self.calls += 1
        out: Vec = self.inner.step(r, y, u_applied)  # type: ignore[attr-defined]
        self.clock.advance(self.slow.get(k, 0.0))
        return out

    def snapshot(self) -> Mapping[str, float]:
        snap: Mapping[str, float] = self.inner.snapshot()  # type: ignore[attr-defined]
        return snap

    def requested(self) -> Vec:
        req: Vec = self.inner.requested()  # type: ignore[attr-defined]
        return req

    def prediction(self) -> Vec | None:
        pred: Vec | None = self.inner.prediction()  # type: ignore[attr-defined]
        return pred


def test_deadlines_are_absolute_and_late_ticks_are_skipped() -> None:
    cfg = _demo()
    period = cfg.sample_time * cfg.seconds_per_unit  # 12 s
    clock = VirtualClock(1000.0)
    built = app.build(cfg, "<test>")
    slow = _SlowAt(built.controller, clock, {5: 2.5 * period})
    loop, _, ticks = _loop(cfg, clock, controller=slow)
    summary = loop.run(4.0)  # ticks 0 .. 20
    ks = [t.k for t in ticks]
    # Tick 5 ran until 2.5 periods past its deadline: tick 6 (due 1.5 periods ago) is
    # skipped, tick 7 runs half a period late, and from tick 8 on the schedule is intact.
    assert ks == [0, 1, 2, 3, 4, 5, 7, *range(8, 21)]
    assert summary.overruns == 1 and summary.ticks == 20
    assert ticks[6].lateness == pytest.approx(0.5 * period)
    assert ticks[6].overruns == 1 and ticks[5].overruns == 0
    for tick, started in zip(ticks, slow.started, strict=True):
        if tick.k != 7:
            assert started == pytest.approx(1000.0 + tick.k * period, abs=1e-9)
            assert tick.lateness == pytest.approx(0.0, abs=1e-9)
    # Plant time is the schedule's, not the clock's: tick 7 is at 7·Ts.
    assert ticks[6].t == 7 * cfg.sample_time


def test_a_tick_late_by_less_than_a_period_runs_late_and_is_not_skipped() -> None:
    cfg = _demo()
    period = cfg.sample_time * cfg.seconds_per_unit
    clock = VirtualClock()
    slow = _SlowAt(app.build(cfg, "<test>").controller, clock, {3: 1.6 * period})
    loop, _, ticks = _loop(cfg, clock, controller=slow)
    summary = loop.run(2.0)
    assert [t.k for t in ticks] == list(range(11))
    assert summary.overruns == 0
    assert ticks[4].lateness == pytest.approx(0.6 * period)
    assert slow.started[5] == pytest.approx(5 * period)


def test_skipped_ticks_hold_the_input_and_the_plant_keeps_time() -> None:
    # The plant advances by whole samples whatever the loop does: across a skipped tick
    # it moves two samples under the input last applied, as a real heater would.
    cfg = _demo()
    period = cfg.sample_time * cfg.seconds_per_unit
    clock = VirtualClock()
    built = app.build(cfg, "<test>")
    # The 6th and 13th calls (ticks 5 and 13) overrun by 2.5 and 3.2 periods.
    slow = _SlowAt(built.controller, clock, {5: 2.5 * period, 12: 3.2 * period})
    loop, driver, ticks = _loop(cfg, clock, controller=slow)
    loop.run(4.0)
    ks = [t.k for t in ticks]
    assert ks == [0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12, 13, 16, 17, 18, 19, 20]
    assert loop.overruns == 3 and driver.plant.k == 20
    held = np.zeros(21)
    for tick, nxt in zip(ticks, [*ks[1:], 21], strict=True):
        held[tick.k : nxt] = tick.u_applied[0]
    ref = scenarios.make_plant(built)
    y_ref = []
    for j in range(21):
        y_ref.append(ref.output()[0])
        ref.advance([held[j]])
    assert [float(t.y_true[0]) for t in ticks] == [y_ref[k] for k in ks]  # type: ignore[index]


def test_scaled_clock_converts_deadlines_and_does_not_drift() -> None:
    now = [100.0]
    sleeps: list[float] = []

    def sleep(dt: float) -> None:
        sleeps.append(dt)
        now[0] += dt + 0.003  # every sleep overshoots by 3 ms of wall time

    clock = ScaledClock(10.0, slice_s=0.05, monotonic=lambda: now[0], sleep=sleep)
    for k in range(1, 201):
        assert clock.sleep_until(k * 1.0)  # plant seconds: wall deadline 100 + k / 10
        assert now[0] >= 100.0 + k / 10
        # Lateness stays within one overshoot: it never accumulates.
        assert now[0] - (100.0 + k / 10) <= 0.003 + 1e-9
    assert max(sleeps) <= 0.05
    assert clock.now() == pytest.approx((now[0] - 100.0) * 10.0)


def test_scaled_clock_stops_while_sleeping() -> None:
    now = [0.0]

    class Stop:
        calls = 0

        def is_set(self) -> bool:
            self.calls += 1
            return self.calls > 3

    def sleep(dt: float) -> None:
        now[0] += dt

    clock = ScaledClock(1.0, slice_s=0.02, monotonic=lambda: now[0], sleep=sleep)
    assert clock.sleep_until(1000.0, Stop()) is False
    assert now[0] == pytest.approx(0.06)  # three slices, then the stop was seen


def test_scaled_clock_rejects_bad_speeds() -> None:
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError):
            ScaledClock(bad)


def test_loop_on_a_scaled_clock_keeps_the_schedule() -> None:
    now = [0.0]

    def sleep(dt: float) -> None:
        now[0] += dt + 0.001

    cfg = _demo()
    clock = ScaledClock(60.0, monotonic=lambda: now[0], sleep=sleep)
    loop, _, ticks = _loop(cfg, clock)  # type: ignore[arg-type]
    loop.run(60.0)  # an hour of chamber time, a minute of (fake) wall time
    assert len(ticks) == 301 and loop.overruns == 0
    assert now[0] == pytest.approx(60.0, abs=0.03)


# --------------------------------------------------------------------------- duration


@pytest.mark.parametrize(("duration", "last_k"), [(3.0, 15), (3.05, 15), (0.05, 0), (0.2, 1)])
def test_duration_stops_at_the_right_tick(duration: float, last_k: int) -> None:
    loop, driver, ticks = _loop(_demo())
    summary = loop.run(duration)
    assert [t.k for t in ticks] == list(range(last_k + 1))
    assert summary.reason == "duration"
    assert summary.last is not None and summary.last.t == last_k * 0.2
    assert loop.state is State.IDLE  # safe, then closed
    np.testing.assert_array_equal(driver.outputs, [0.0])


def test_stop_signal_ends_the_run_cleanly() -> None:
    class StopAfter:
        def __init__(self, ticks: list[Tick], n: int) -> None:
            self.ticks, self.n = ticks, n

        def is_set(self) -> bool:
            return len(self.ticks) >= self.n

    ticks: list[Tick] = []
    loop, driver, _ = _loop(_demo(), on_tick=ticks.append, stop=StopAfter(ticks, 7))
    summary = loop.run(None)
    assert summary.reason == "stopped" and len(ticks) == 7
    assert loop.state is State.IDLE  # safe, then closed
    np.testing.assert_array_equal(driver.outputs, [0.0])


# --------------------------------------------------------------------------- safety paths


class _SpyDriver:
    """A driver recording every call, around an EmulatedDriver."""

    def __init__(self, inner: EmulatedDriver, bad_read_at: int | None = None) -> None:
        self.inner = inner
        self.calls: list[str] = []
        self.written: list[Vec] = []
        self.reads = 0
        self.bad_read_at = bad_read_at

    def open(self) -> None:
        self.calls.append("open")
        self.inner.open()

    def read(self, now: float) -> Reading:
        self.calls.append("read")
        reading = self.inner.read(now)
        self.reads += 1
        if self.bad_read_at is not None and self.reads > self.bad_read_at:
            return Reading(reading.t, reading.y, False)
        return reading

    def write(self, u: Vec, now: float) -> Vec:
        self.calls.append("write")
        self.written.append(np.array(u))
        return self.inner.write(u, now)

    def safe(self) -> None:
        self.calls.append("safe")
        self.inner.safe()

    def close(self) -> None:
        self.calls.append("close")
        self.inner.close()


class _Fake:
    """A controller returning a fixed request, or raising at a given step."""

    ts = 0.2

    def __init__(self, u: float | Callable[[int], float], raise_at: int | None = None) -> None:
        self.u = u
        self.raise_at = raise_at
        self.k = 0
        self.resets: list[tuple[Vec, Vec]] = []
        self.told: list[Vec] = []
        self.last = np.zeros(1)

    def reset(self, y0: Vec, u0: Vec) -> None:
        self.resets.append((np.array(y0), np.array(u0)))

    def step(self, r: Vec, y: Vec, u_applied: Vec) -> Vec:
        if self.k == self.raise_at:
            raise RuntimeError("boom")
        self.told.append(np.array(u_applied))
        u = self.u(self.k) if callable(self.u) else self.u
        self.k += 1
        self.last = np.array([u])
        return np.array([u])

    def snapshot(self) -> Mapping[str, float]:
        return {}

    def requested(self) -> Vec:
        return self.last.copy()

    def prediction(self) -> Vec | None:
        return None


def _spy_loop(
    controller: object, bad_read_at: int | None = None, physical: tuple[float, float] = (0, 1)
) -> tuple[Loop, _SpyDriver, list[Tick]]:
    cfg = _demo()
    built = app.build(cfg, "<test>")
    inner = EmulatedDriver(scenarios.make_plant(built), Actuators([physical[0]], [physical[1]]))
    spy = _SpyDriver(inner, bad_read_at)
    loop, _, ticks = _loop(cfg, driver=spy, controller=controller, truth=False)
    return loop, spy, ticks


def test_safe_and_close_on_normal_exit() -> None:
    loop, spy, _ = _spy_loop(_Fake(0.5))
    loop.run(1.0)
    assert spy.calls[0] == "open" and spy.calls[-2:] == ["safe", "close"]
    assert spy.calls.count("safe") == 1
    np.testing.assert_array_equal(spy.inner.outputs, [0.0])


def _modes(ticks: list[Tick]) -> list[str]:
    return [t.mode for t in ticks]


def test_a_raising_controller_is_an_alarm_and_the_loop_sits_safe() -> None:
    loop, spy, ticks = _spy_loop(_Fake(0.7, raise_at=4))
    summary = loop.run(10.0)
    # Tick 4 asked the controller, which raised: SAFE from that very tick, and the loop
    # keeps ticking (reading, rewriting the safe value) until the run ends.
    assert _modes(ticks)[:4] == ["run"] * 4 and set(_modes(ticks)[4:]) == {"safe"}
    assert len(ticks) == 51
    assert all(float(t.u_applied[0]) == 0.0 for t in ticks[4:])
    assert [a.code for a in summary.alarms] == ["controller_fault"]
    assert "boom" in summary.alarms[0].message and summary.reason == "duration"
    assert spy.calls[-2:] == ["safe", "close"]
    assert loop.state is State.IDLE  # safe, then closed
    np.testing.assert_array_equal(spy.inner.outputs, [0.0])


def test_an_escaping_exception_still_leaves_the_outputs_safe() -> None:
    loop, spy, _ = _spy_loop(_Fake(0.7))

    def boom(tick: Tick) -> None:
        if tick.k == 3:
            raise RuntimeError("sink exploded")

    loop.on_tick = boom
    with pytest.raises(RuntimeError, match="sink exploded"):
        loop.run(10.0)
    assert spy.calls[-2:] == ["safe", "close"]
    assert "sink exploded" in loop.reason
    np.testing.assert_array_equal(spy.inner.outputs, [0.0])


def test_a_bad_reading_puts_the_outputs_safe_in_the_same_tick() -> None:
    loop, spy, ticks = _spy_loop(_Fake(0.7), bad_read_at=3)
    summary = loop.run(10.0)
    assert _modes(ticks)[:3] == ["run"] * 3
    assert ticks[3].mode == "safe" and float(ticks[3].u_applied[0]) == 0.0
    assert [a.code for a in summary.alarms] == ["sensor_failed"]
    # The controller's 0.7 was written for ticks 0-2 only; from tick 3 on, the safe value.
    assert [float(w[0]) for w in spy.written[:3]] == [0.7] * 3
    assert all(float(w[0]) == 0.0 for w in spy.written[3:])
    assert spy.calls[-2:] == ["safe", "close"]


def test_a_non_finite_request_is_never_written() -> None:
    loop, spy, _ = _spy_loop(_Fake(lambda k: math.nan if k == 2 else 0.3))
    summary = loop.run(10.0)
    assert all(np.all(np.isfinite(w)) for w in spy.written)
    assert [float(w[0]) for w in spy.written[:2]] == [0.3, 0.3]
    assert all(float(w[0]) == 0.0 for w in spy.written[2:])
    assert [a.code for a in summary.alarms] == ["controller_fault"]
    assert spy.calls[-2:] == ["safe", "close"]


def test_limits_enforced_between_update_and_write_and_applied_fed_back() -> None:
    # The configured range is [0, 1]; the (narrower) physical range [0, 0.5] clamps
    # further, and the controller is told what was applied.
    fake = _Fake(lambda k: [5.0, -2.0, 0.8, 0.3][k % 4])
    loop, spy, ticks = _spy_loop(fake, physical=(0.0, 0.5))
    loop.run(1.4)
    assert [float(w[0]) for w in spy.written[:4]] == [1.0, 0.0, 0.8, 0.3]
    assert [float(t.u_applied[0]) for t in ticks[:4]] == [0.5, 0.0, 0.5, 0.3]
    assert [bool(t.saturated[0]) for t in ticks[:4]] == [True, True, True, False]
    assert [float(u[0]) for u in fake.told[1:5]] == [0.5, 0.0, 0.5, 0.3]


def test_bumpless_reset_on_the_first_reading() -> None:
    fake = _Fake(0.0)
    loop, spy, ticks = _spy_loop(fake)
    loop.run(0.4)
    assert len(fake.resets) == 1
    y0, u0 = fake.resets[0]
    np.testing.assert_array_equal(y0, [20.7])
    np.testing.assert_array_equal(u0, [0.0])
    np.testing.assert_array_equal(fake.told[0], [0.0])
    # One read per tick: the first reading is tick 0's.
    assert spy.calls.count("read") == len(ticks) == 3


# --------------------------------------------------------------------------- the driver


def _driver(**kw: object) -> EmulatedDriver:
    model = lti.DiscreteModel(
        ((lti.DiscreteTF(np.array([0.0, 0.5]), np.array([1.0, -0.5]), 1),),), 1.0
    )
    return EmulatedDriver(DelayedLinearPlant(model, [2.0]), Actuators([0.0], [1.0]), **kw)  # type: ignore[arg-type]


def test_emulated_driver_satisfies_the_protocol() -> None:
    assert isinstance(_driver(), Driver)


def test_emulated_driver_clamps_and_returns_what_it_applied() -> None:
    drv = _driver()
    drv.open()
    np.testing.assert_array_equal(drv.write(np.array([1.7]), 0.0), [1.0])
    np.testing.assert_array_equal(drv.outputs, [1.0])
    np.testing.assert_array_equal(drv.write(np.array([-3.0]), 0.0), [0.0])
    np.testing.assert_array_equal(drv.write(np.array([math.nan]), 0.0), [0.0])
    np.testing.assert_array_equal(drv.write(np.array([0.25]), 0.0), [0.25])


def test_emulated_driver_safe_is_idempotent_and_close_leaves_outputs_off() -> None:
    drv = _driver()
    drv.safe()  # before open: any state
    drv.open()
    drv.write(np.array([0.9]), 0.0)
    drv.safe()
    drv.safe()
    np.testing.assert_array_equal(drv.outputs, [0.0])
    drv.write(np.array([0.9]), 0.0)
    drv.close()
    np.testing.assert_array_equal(drv.outputs, [0.0])
    drv.close()
    drv.safe()
    np.testing.assert_array_equal(drv.outputs, [0.0])
    with pytest.raises(DriverClosedError):
        drv.read(1.0)
    with pytest.raises(DriverClosedError):
        drv.write(np.array([0.5]), 1.0)


def test_emulated_driver_advances_by_whole_samples_told_the_time() -> None:
    # y_(k+1) = 0.5 y_k + 0.5 u_(k-1) around 2.0 (one sample of dead time).
    drv = _driver()
    drv.open()
    assert drv.read(0.0).y[0] == 2.0
    drv.write(np.array([1.0]), 0.0)
    assert drv.read(0.0).y[0] == 2.0  # the same instant: nothing moves
    assert drv.read(0.999).y[0] == 2.0  # not yet a whole sample
    assert drv.read(1.0).y[0] == 2.0  # the dead time
    r = drv.read(3.0)  # two more samples under the held input
    assert r.t == 3.0 and r.y[0] == 2.0 + 0.5 * (0.5 + 0.5 * 0.0) + 0.5
    assert drv.plant.k == 3


def test_emulated_driver_adds_the_disturbance_after_the_clamp_and_noise_on_reads() -> None:
    drv = _driver(disturbance=lambda t: np.array([-0.4 if t >= 1.0 else 0.0]))
    drv.open()
    drv.write(np.array([5.0]), 0.0)  # clamped to 1.0; the plant sees 1.0, then 0.6
    drv.read(4.0)
    ref = _driver()
    ref.open()
    ref.plant.advance([1.0])
    for _ in range(3):
        ref.plant.advance([0.6])
    np.testing.assert_array_equal(drv.true_output(), ref.plant.output())
    noisy = _driver(noise=MeasurementNoise(1, 0.01, 0.0, np.random.default_rng(3)))
    noisy.open()
    reading = noisy.read(0.0)
    expected = 2.0 + np.random.default_rng(3).normal(0.0, 0.1, 1)
    np.testing.assert_array_equal(reading.y, expected)
    np.testing.assert_array_equal(noisy.true_output(), [2.0])


# --------------------------------------------------------------------------- console, log


def _tick(p: int, m: int, k: int = 3) -> Tick:
    return Tick(
        k=k,
        t=k * 0.2,
        r=np.full(p, 26.0),
        y=np.full(p, 20.6875),
        u_req=np.full(m, 1.3),
        u_applied=np.full(m, 1.0),
        saturated=np.ones(m, dtype=bool),
        lateness=0.0,
        overruns=0,
        y_true=np.full(p, 20.7),
    )


@pytest.mark.parametrize(("p", "m"), [(1, 1), (2, 2), (1, 2)])
def test_printer_lines_are_fixed_width_with_every_channel(p: int, m: int) -> None:
    out = io.StringIO()
    pr = TickPrinter(
        out, n_outputs=p, n_inputs=m, ts=0.2, time_unit="min", u_min=[0.0] * m, u_max=[1.0] * m
    )
    pr.write_header()
    pr(_tick(p, m))
    pr(_tick(p, m, k=12345))
    header, line, line2 = out.getvalue().splitlines()
    assert len(header) == len(line) == len(line2)
    assert header.split()[:3] == ["t", "[min]", "r" if p == 1 else "r1"]
    assert line.split().count("100.0%") == m
    assert line.split().count("yes") == m
    assert line.split()[0] == "0.6" and line2.split()[0] == "2469.0"
    assert len(header.split()) == 2 + 2 * p + 3 * m + 2  # ... skipped, mode


def test_printer_shows_no_percentage_for_an_unbounded_input() -> None:
    out = io.StringIO()
    pr = TickPrinter(
        out, n_outputs=1, n_inputs=1, ts=0.05, time_unit="s", u_min=[-math.inf], u_max=[math.inf]
    )
    pr(_tick(1, 1))
    assert " - " in out.getvalue() and "%" not in out.getvalue()


def test_model_descriptions() -> None:
    cfg, _ = load_default()
    assert describe_model(cfg.model, "min") == "0.6 e^(-2s) / s"
    assert describe_model(cfg.true_plant, "min") == "23.66 e^(-1.86s) / (36.71 s + 1)"
    assert poly_s([1.0, -2.0, 0.0]) == "s^2 - 2 s"
    assert poly_s([-1.5]) == "-1.5"


def test_tick_log_rows(tmp_path: Path) -> None:
    log = TickLog.create(tmp_path, "demo", 1, 1)
    log(_tick(1, 1))
    log.close()
    second = TickLog.create(tmp_path, "demo", 2, 2)  # the same second: a new name
    second.close()
    assert log.path != second.path and log.path.name.startswith("demo-")
    lines = log.path.read_text().splitlines()
    assert lines[0] == "t,r,y,ym,u_req,u,saturated"
    assert lines[1].split(",") == [
        "0.6000000000000001",
        "26.0",
        "20.7",
        "20.6875",
        "1.3",
        "1.0",
        "1",
    ]
    assert columns(2, 1) == [
        "t", "r_1", "r_2", "y_1", "y_2", "ym_1", "ym_2", "u_req_1", "u_1", "saturated_1"
    ]  # fmt: skip


# --------------------------------------------------------------------------- the service


def _args(**kw: object) -> argparse.Namespace:
    base: dict[str, object] = {"speed": None, "duration": None, "id": None, "log_dir": None}
    base.update(kw)
    return argparse.Namespace(**base)


@pytest.mark.parametrize("flag", ["speed", "duration"])
@pytest.mark.parametrize("value", [0.0, -1.0, math.inf, math.nan])
def test_bad_flags_are_one_line_config_errors(flag: str, value: float) -> None:
    cfg, _ = load_default()
    with pytest.raises(ConfigError) as exc:
        service.options(cfg, _args(**{flag: value}))
    assert str(exc.value).startswith(f"--{flag}: ") and "\n" not in str(exc.value)


def test_options_defaults() -> None:
    cfg, _ = load_default()
    demo = service.options(cfg, _args(), demo=True)
    assert demo.speed == service.DEMO_SPEED == 60.0
    assert (demo.duration, demo.duration_from) == (60.0, "scenario")
    assert demo.chamber_id == "demo" and demo.log_dir == Path(service.DEMO_LOG_DIR)
    run = service.options(cfg, _args(duration=3.0, id="bench-2", speed=5.0))
    assert (run.speed, run.duration, run.chamber_id) == (5.0, 3.0, "bench-2")
    assert service.options(cfg, _args()).speed is None  # `run` is real time
    with pytest.raises(ConfigError, match="--id"):
        service.options(cfg, _args(id="no spaces"))
    bare = cfg.model_copy(update={"scenario": None})
    assert service.options(bare, _args()).duration is None


def test_service_run_on_virtual_time(tmp_path: Path) -> None:
    cfg, source = load_default()
    out, err = io.StringIO(), io.StringIO()
    rc = service.run(
        cfg,
        source,
        _args(duration=3.0, log_dir=str(tmp_path / "logs")),
        demo=True,
        clock=VirtualClock(),
        out=out,
        err=err,
    )
    assert rc == 0
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("chamber demo:") and any("60x" in x for x in lines)
    header = next(i for i, x in enumerate(lines) if x.lstrip().startswith("t [min]"))
    ticks = lines[header + 1 :]
    assert len(ticks) == 16
    assert [float(x.split()[0]) for x in ticks] == [round(0.2 * k, 1) for k in range(16)]
    assert ticks[5].split()[1] == "26.000"  # the set-point step at 1 min
    assert "100.0%" in ticks[6] and "yes" in ticks[6]
    logs = list((tmp_path / "logs").glob("demo-*.csv"))
    assert len(logs) == 1
    rows = logs[0].read_text().splitlines()
    assert rows[0] == "t,r,y,ym,u_req,u,saturated" and len(rows) == 17
    assert "done at t = 3 min (16 ticks, 0 skipped); outputs safe" in err.getvalue()


def test_service_run_without_scenario_holds_the_rest_output() -> None:
    cfg, source = load_default()
    bare = cfg.model_copy(update={"scenario": None})
    out = io.StringIO()
    rc = service.run(
        bare, source, _args(duration=1.0), clock=VirtualClock(), out=out, err=io.StringIO()
    )
    assert rc == 0
    rows = out.getvalue().splitlines()[1:]
    assert len(rows) == 6 and all(r.split()[1] == "20.700" for r in rows)


def test_service_run_reports_a_fault_and_exits_1(monkeypatch: pytest.MonkeyPatch) -> None:
    cfg, source = load_default()

    def bad_reading(self: EmulatedDriver, now: float) -> Reading:
        return Reading(now, np.array([math.nan]), False)

    monkeypatch.setattr(EmulatedDriver, "read", bad_reading)
    err = io.StringIO()
    rc = service.run(cfg, source, _args(), clock=VirtualClock(), out=io.StringIO(), err=err)
    assert rc == 1
    text = err.getvalue()
    assert "sensor_failed" in text and "outputs safe" in text
    assert len(text.splitlines()) == 1


def test_a_short_gap_in_readings_holds_safe_then_resumes_bumplessly() -> None:
    # Reads 4 and 5 fail (a reconnect in progress): those ticks write the safe value,
    # nothing latches, and the controller restarts from the reading after the gap.
    fake = _Fake(0.6)
    loop, spy, ticks = _spy_loop(fake)

    class Gap:
        def __init__(self) -> None:
            self.n = 0

        def __call__(self, now: float) -> Reading:
            self.n += 1
            r = spy.inner.read(now)
            return Reading(r.t, r.y, self.n not in (4, 5))

    spy.read = Gap()  # type: ignore[method-assign]
    loop.max_bad_readings = 2
    summary = loop.run(2.0)
    assert summary.alarms == ()
    assert [t.mode for t in ticks] == ["run"] * len(ticks)
    assert [float(t.u_applied[0]) for t in ticks[:6]] == [0.6, 0.6, 0.6, 0.0, 0.0, 0.6]
    assert len(fake.resets) == 2  # the start, and the return from the gap


def test_a_longer_gap_latches_safe() -> None:
    loop, _, ticks = _spy_loop(_Fake(0.6), bad_read_at=3)
    loop.max_bad_readings = 2
    summary = loop.run(2.0)
    assert [a.code for a in summary.alarms] == ["sensor_failed"]
    assert [t.mode for t in ticks[:6]] == ["run"] * 5 + ["safe"]


def test_lateness_statistics_mean_max_and_windowed_p99() -> None:
    from chamber.runtime.loop import LATENESS_WINDOW, _LatenessStats

    rng = np.random.default_rng(3)
    xs = rng.exponential(1e-3, 3 * LATENESS_WINDOW)
    st = _LatenessStats()
    for i, x in enumerate(xs):
        got = st.add(float(x))
        if i % 397 == 0 or i == xs.size - 1:
            window = xs[max(0, i + 1 - LATENESS_WINDOW) : i + 1]
            assert got.p99 == np.percentile(window, 99, method="inverted_cdf")
            assert got.max == xs[: i + 1].max()
            assert got.mean == pytest.approx(xs[: i + 1].mean())
