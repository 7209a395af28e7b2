"""Publishing never delays a tick: the loop keeps its cadence with zenoh down, the disk
full, a sink that blocks, or nobody listening; and a simulated week runs in flat memory."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest
from support import DEPLOY
from support.disk import DiskFile
from support.net import taken_port
from support.service_loop import composed_loop as _loop
from support.service_loop import deploy_config as _cfg

from chamber.config import load
from chamber.runtime.clock import ScaledClock, VirtualClock
from chamber.runtime.loop import Tick
from chamber.telemetry import records
from chamber.telemetry.bus import Bus, Item
from chamber.telemetry.mcap.writer import McapSink
from chamber.telemetry.zenoh.sink import ZenohSink

META = records.Meta("robust", "min", 0.2, ("temperature",), ("heater",), ("°C",))


class Blocking:
    """A sink stuck for a long time on every item (a hung network, a dead NFS mount)."""

    name = "blocking"

    def __init__(self) -> None:
        self.release = threading.Event()
        self.items = 0

    def open(self) -> None:
        pass

    def write(self, item: Item) -> None:
        self.items += 1
        self.release.wait(5.0)

    def close(self) -> None:
        self.release.set()


def _run_with(bus: Bus, ticks: int, period_s: float) -> list[Tick]:
    cfg = _cfg()
    speed = cfg.sample_time * cfg.seconds_per_unit / period_s
    assert speed == pytest.approx(600.0)
    loop, seen, _ = _loop(cfg, clock=ScaledClock(speed, slice_s=0.002))
    inner = loop.on_tick
    assert inner is not None

    def on_tick(t: Tick) -> None:
        inner(t)
        bus.submit(Item("tick", t))

    loop.on_tick = on_tick
    bus.start()
    try:
        loop.run((ticks - 1) * cfg.sample_time)
    finally:
        bus.close(timeout_s=2.0)
    return seen


@pytest.mark.realtime
def test_cadence_is_kept_whatever_the_sinks_do(tmp_path: Path) -> None:
    # zenoh down: its port is taken, so the sink cannot open; a full disk under the MCAP
    # log; a sink that hangs; and no subscriber anywhere.
    blocking = Blocking()
    full = lambda path: DiskFile(None, lambda: True)  # noqa: E731
    with taken_port() as port:
        try:
            zen = ZenohSink(META, listen=[f"tcp/127.0.0.1:{port}"])
            mcap = McapSink(tmp_path, "robust", META, open_file=full)  # type: ignore[arg-type]
            bus = Bus([zen, mcap, blocking], maxsize=32)
            t0 = time.monotonic()
            ticks = _run_with(bus, 150, 0.02)
            elapsed = time.monotonic() - t0
        finally:
            blocking.release.set()
    # A sink holding the loop up would skip hundreds of these 20 ms ticks (it hangs 5 s per
    # item); a machine busy with other work may cost one or two.
    assert ticks[-1].overruns <= 3 and len(ticks) + ticks[-1].overruns == 150
    assert elapsed < 150 * 0.02 + 2.5  # no tick waited for a sink
    # Tick lateness is in the clock's (plant) seconds: 600 of them per wall second here.
    lateness_wall_s = np.array([t.lateness for t in ticks[1:]]) / 600.0
    # A sink that blocked the loop would make ticks seconds late (it hangs 5 s per item).
    assert float(np.percentile(lateness_wall_s, 99)) < 0.1
    stats = {s.name: s for s in bus.stats}
    assert bus.dropped > 0  # the hung sink filled the queue: items were dropped, counted
    assert stats["mcap"].errors > 0 and "No space left" in (mcap.last_error or "")
    assert stats["zenoh"].errors > 0 or zen.error is not None


@pytest.mark.parametrize(
    "weeks", [1, pytest.param(4, marks=pytest.mark.slow, id="month")], ids=lambda w: f"{w}w"
)
def test_a_simulated_week_runs_in_flat_memory(tmp_path: Path, weeks: int) -> None:
    # 50 400 ticks of 0.2 min a week, fast-forward, every sink on: memory after the first
    # day and at the end differ by little (nothing accumulates per tick). A month of it
    # is the soak (make test-soak).
    cfg = load(DEPLOY / "emulated.toml")
    zen = ZenohSink(META, listen=["tcp/127.0.0.1:0"])
    mcap = McapSink(tmp_path, "robust", META, rotate_mb=8.0)
    bus = Bus([zen, mcap], maxsize=256)
    loop, _, _ = _loop(_cfg(), clock=VirtualClock())
    samples: dict[int, int] = {}

    def rss_kib() -> int:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * 4

    def on_tick(t: Tick) -> None:
        bus.submit(Item("tick", t))
        if t.k % 7200 == 0:
            samples[t.k] = rss_kib()

    loop.on_tick = on_tick
    bus.start()
    try:
        summary = loop.run(weeks * 50400 * cfg.sample_time - cfg.sample_time)
    finally:
        bus.close()
    assert summary.ticks == weeks * 50400
    day1, end = samples[7200], samples[max(samples)]
    assert end - day1 < 16 * 1024, samples  # KiB
    assert len(list(tmp_path.glob("*.mcap"))) >= 1
