"""The rig of the fault suites (tests/system/test_faults_*.py): a real ``Loop`` on a
VirtualClock with deploy/emulated.toml's plant, limits and settings around a controller
that holds one input, its driver wrapped so that a test can rewrite readings, fail writes
or stall reads; and the check every fault path must pass (``assert_safe_from``).

deploy/emulated.toml: Ts = 0.2 min (12 s), valid [-10, 90] °C, high limit 45 °C with 2 °C
of hysteresis, stuck after 25 identical readings, heater check (duty >= 0.9 for 6 min must
raise the temperature 0.3 °C), two failed reads ride through, max_overruns = 3.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal

import numpy as np

from chamber import config
from chamber.compose import app, scenarios
from chamber.compose import drivers as hardware
from chamber.runtime.clock import VirtualClock
from chamber.runtime.loop import Guards, Hooks, Loop, Plant, RunSummary, Tick
from chamber.runtime.modes import Controllers
from chamber.runtime.safety import Safety
from chamber.runtime.setpoints import SetpointSources
from drivers.base import Reading
from drivers.emulated import EmulatedDriver
from support import DEPLOY

Vec = np.ndarray

EMULATED = DEPLOY / "emulated.toml"
SRC = str(EMULATED)
K_FAULT = 5  # the tick whose reading goes bad, or whose write fails (1 min into the run)


class Hold:
    """A controller that asks for the same input every step (so 'on' is unmistakable)."""

    def __init__(self, u: Sequence[float], ts: float) -> None:
        self.u = np.asarray(u, dtype=float)
        self.ts = ts
        self.resets = 0

    def reset(self, y0: Vec, u0: Vec) -> None:
        self.resets += 1

    def step(self, r: Vec, y: Vec, u_applied: Vec) -> Vec:
        return self.u.copy()

    def snapshot(self) -> Mapping[str, float]:
        return {}

    def requested(self) -> Vec:
        return self.u.copy()

    def prediction(self) -> Vec | None:
        return None


class Faulty:
    """Wraps an EmulatedDriver; ``on_read`` rewrites readings, ``on_write`` may raise.

    Read number k is tick k's (the loop reads once a tick) until a tick is skipped.
    ``read_times`` holds the clock time at which each read began; ``attempted`` every
    write asked for and ``written`` those that reached the plant, each with the number
    of the read before it (the tick's).
    """

    def __init__(self, inner: EmulatedDriver, clock: VirtualClock) -> None:
        self.inner = inner
        self.clock = clock
        self.reads = 0
        self.read_times: list[float] = []
        self.on_read: Callable[[int, Reading], Reading] | None = None
        self.on_write: Callable[[Vec], None] | None = None
        self.attempted: list[tuple[int, Vec]] = []
        self.written: list[tuple[int, Vec]] = []

    def open(self) -> None:
        self.inner.open()

    def read(self, now: float) -> Reading:
        self.read_times.append(self.clock.now())
        k = self.reads
        self.reads += 1
        r = self.inner.read(now)
        return r if self.on_read is None else self.on_read(k, r)

    def write(self, u: Vec, now: float) -> Vec:
        u = np.array(u, dtype=float)
        self.attempted.append((self.reads - 1, u))
        if self.on_write is not None:
            self.on_write(u)
        self.written.append((self.reads - 1, u))
        return self.inner.write(u, now)

    def safe(self) -> None:
        self.inner.safe()

    def close(self) -> None:
        self.inner.close()


@dataclasses.dataclass
class Rig:
    loop: Loop
    driver: Faulty
    plant: EmulatedDriver  # the emulated chamber: ``outputs`` is what its heater holds
    clock: VirtualClock
    ticks: list[Tick]
    held: list[Vec]  # the plant's held input as each tick completed
    callbacks: list[Callable[[Tick], None]]
    stop: threading.Event


def make_rig(
    *,
    u: float = 0.6,
    limits: Mapping[str, Any] | None = None,
    max_overruns: int | Literal["config"] | None = "config",
    driver: EmulatedDriver | None = None,
) -> Rig:
    """deploy/emulated.toml's plant, limits and settings around a Hold(u) controller."""
    cfg = config.load(EMULATED)
    built = app.build(cfg, SRC)
    parts = app.build_service(cfg, built, SRC)
    scenario = scenarios.build_scenario(cfg, built, SRC)
    inner = driver
    if inner is None:
        made = hardware.make_driver(cfg, built, parts, scenario, SRC)
        assert isinstance(made, EmulatedDriver)
        inner = made
    clock = VirtualClock()
    faulty = Faulty(inner, clock)
    ticks: list[Tick] = []
    held: list[Vec] = []
    callbacks: list[Callable[[Tick], None]] = []
    stop = threading.Event()

    def on_tick(tick: Tick) -> None:
        ticks.append(tick)
        held.append(inner.outputs)
        for cb in callbacks:
            cb(tick)

    loop = Loop(
        plant=Plant(
            driver=faulty,
            ts=cfg.sample_time,
            u_min=built.u_min,
            u_max=built.u_max,
            u_safe=parts.u_safe,
            seconds_per_unit=cfg.seconds_per_unit,
        ),
        controllers=Controllers(Hold([u], cfg.sample_time)),
        clock=clock,
        setpoints=SetpointSources(lambda t: np.array([26.0])),
        guards=Guards(
            Safety(dataclasses.replace(parts.safety, **(limits or {})), 1),
            cfg.service.max_overruns if max_overruns == "config" else max_overruns,
            cfg.safety.max_bad_readings,
        ),
        hooks=Hooks(on_tick=on_tick, stop=stop),
    )
    return Rig(loop, faulty, inner, clock, ticks, held, callbacks, stop)


def tick_index(rig: Rig, k: int) -> int:
    return next(i for i, t in enumerate(rig.ticks) if t.k == k)


def assert_safe_from(
    rig: Rig,
    summary: RunSummary,
    k_fault: int,
    codes: set[str],
    u: float,
    off_from: int | None = None,
) -> None:
    """Run until k_fault with the heater at u; SAFE, latched and off from k_fault on.

    ``off_from``: an earlier tick from which the heater is already off, unlatched (the
    failed reads the loop rides through).
    """
    i = tick_index(rig, k_fault)
    j = i if off_from is None else tick_index(rig, off_from)
    before, after = rig.ticks[:i], rig.ticks[i:]
    assert before, "the fault must come after some normal ticks"
    assert all(t.mode == "run" and t.alarms == () for t in before)
    assert all(float(t.u_applied[0]) == u for t in before[:j])
    assert all(float(h[0]) == u for h in rig.held[:j])  # the heater really was on
    assert all(float(t.u_applied[0]) == 0.0 for t in before[j:])
    assert all(float(h[0]) == 0.0 for h in rig.held[j:i])
    fault = rig.ticks[i]
    # The same tick: the reading that shows the fault never drives the heater.
    assert fault.mode == "safe"
    assert codes <= set(fault.alarms)
    assert float(fault.u_applied[0]) == 0.0
    assert float(rig.held[i][0]) == 0.0
    # And it stays so: every later tick SAFE, only the safe value written, heater off.
    assert all(t.mode == "safe" and float(t.u_applied[0]) == 0.0 for t in after)
    assert all(float(h[0]) == 0.0 for h in rig.held[i:])
    assert all(float(w[0]) == 0.0 for k, w in rig.driver.written if k >= k_fault)
    np.testing.assert_array_equal(rig.plant.outputs, [0.0])
    assert rig.plant.safe_calls >= 2  # at the alarm, and again at the end of the run
    # The recorded reason: latched alarms with a code, the tick's time and a message.
    got = {a.code: a for a in summary.alarms}
    assert codes <= set(got)
    for code in codes:
        assert got[code].t == fault.t and got[code].message
    assert [a.code for a in rig.loop.safety.active()] == [a.code for a in summary.alarms]
