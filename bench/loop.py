"""`python -m bench loop`: the real loop's timing on the wall clock, next to a busy core.

    python -m bench loop                      10 000 ticks of 50 ms (500 s), then 1000 idle
    python -m bench loop --ticks 600          a quick run (or BENCH_LOOP_TICKS=600)
    python -m bench loop --unloaded-ticks 0   no idle-core comparison run
    python -m bench loop --spin-ms 1          a clock that spins the last 1 ms of each wait
    python -m bench loop --profile            also: cProfile of the tick on a VirtualClock

The thermal chamber demo config (chamber/defaults/demo.toml, scenario noise on) runs in
``chamber.runtime.loop.Loop`` against the emulated driver, composed as ``chamber run`` does, on
a ScaledClock fast enough that the 0.2 min sample time lasts 50 ms of wall time. While
it runs, a child process spins on a core. Per tick:

- lateness: wake-up − deadline, from the Tick records (clock seconds, shown as wall ms);
- drift: the lateness trend over the run, as the median of the last 1000 ticks less that
  of the first 1000 and as a fitted slope × run length; the same for the wake-up's offset
  from the ideal wall-clock grid, which does not rely on the loop's own deadlines;
- tick work: perf_counter_ns from the start of the driver read to the end of the
  telemetry hand-off (chamber.telemetry.bus.Bus.submit: put_nowait on a bounded
  queue.Queue, drops counted; the bus thread builds and encodes the JSON payload), i.e.
  read, checks, controller step, write, the Tick and its hand-off;
- skipped ticks (overruns) and telemetry drops.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import json
import os
import pstats
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from chamber.cli.main import load_default
from chamber.runtime.clock import Clock, ScaledClock, StopSignal, VirtualClock
from chamber.runtime.loop import Tick
from chamber.service import run as service
from chamber.telemetry import records
from chamber.telemetry.bus import Bus, Item
from drivers.base import Driver, Reading, Vec

__all__ = ["bench_loop", "take_options"]

TICK_WALL_S = 0.05
DEFAULT_TICKS = 10_000
DEFAULT_UNLOADED_TICKS = 1000
DRIFT_WINDOW = 1000
DRIFT_BLOCKS = 20  # the fitted trend is over block medians: a lone stall is no drift
PROFILE_TICKS = 20_000

# Targets (wall ms).
TARGET_LATENESS_P99 = 2.0
TARGET_DRIFT = 1.0
TARGET_WORK_P99 = 1.0

# The load: a tight loop that also ends by itself once its parent is gone.
BUSY = "import os\np = os.getppid()\nwhile os.getppid() == p:\n    for _ in range(100_000): pass\n"


@dataclass(frozen=True)
class Options:
    ticks: int
    unloaded_ticks: int | None  # None: min(1000, ticks)
    spin_ms: float  # 0: the plain ScaledClock
    profile: bool


def _env_ticks() -> int:
    raw = os.environ.get("BENCH_LOOP_TICKS", "").strip()
    try:
        return int(raw) if raw else DEFAULT_TICKS
    except ValueError:
        raise SystemExit(f"bench loop: BENCH_LOOP_TICKS={raw!r} is not a number") from None


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m bench loop", add_help=False)
    p.add_argument("--ticks", type=int, default=None, help="ticks of the loaded run")
    p.add_argument("--unloaded-ticks", type=int, default=None, help="ticks of the idle run")
    p.add_argument("--spin-ms", type=float, default=0.0, help="spin the last ms of a wait")
    p.add_argument("--profile", action="store_true", help="cProfile on a VirtualClock")
    return p


_options: Options | None = None


def take_options(argv: list[str]) -> list[str]:
    """Take this benchmark's options out of ``argv``; the benchmark names are left."""
    global _options
    ns, rest = _parser().parse_known_args(argv)
    ticks = ns.ticks if ns.ticks is not None else _env_ticks()
    if ticks < 2 or (ns.unloaded_ticks is not None and ns.unloaded_ticks < 0):
        raise SystemExit("bench loop: --ticks must be >= 2 and --unloaded-ticks >= 0")
    if ns.spin_ms < 0:
        raise SystemExit("bench loop: --spin-ms must be >= 0")
    _options = Options(ticks, ns.unloaded_ticks, ns.spin_ms, ns.profile)
    return rest


# --------------------------------------------------------------------------- instruments


class TimedDriver:
    """The driver, with the perf_counter_ns at the start of the latest read."""

    def __init__(self, inner: Driver) -> None:
        self.inner = inner
        self.read_ns = 0

    def open(self) -> None:
        self.inner.open()

    def read(self, now: float) -> Reading:
        self.read_ns = time.perf_counter_ns()
        return self.inner.read(now)

    def write(self, u: Vec, now: float) -> Vec:
        return self.inner.write(u, now)

    def safe(self) -> None:
        self.inner.safe()

    def close(self) -> None:
        self.inner.close()


class PayloadSink:
    """A telemetry sink as a publisher has it: the tick's JSON payload, built and encoded."""

    name = "payload"

    def __init__(self, meta: records.Meta) -> None:
        self.meta = meta
        self.bytes = 0

    def open(self) -> None:
        pass

    def write(self, item: Item) -> None:
        if item.tick is not None:
            self.bytes += len(json.dumps(records.telemetry(item.tick, self.meta)))

    def close(self) -> None:
        pass


class SpinFinishClock(ScaledClock):
    """ScaledClock that sleeps until ``spin_s`` before the deadline, then spins."""

    def __init__(self, speed: float, *, spin_s: float) -> None:
        super().__init__(speed)
        self.spin_s = float(spin_s)

    def sleep_until(self, deadline: float, stop: StopSignal | None = None) -> bool:
        target = self._m0 + deadline / self.speed
        while True:
            if stop is not None and stop.is_set():
                return False
            remaining = target - self._monotonic()
            if remaining <= 0.0:
                return True
            if remaining > self.spin_s:
                self._sleep(min(remaining - self.spin_s, self.slice_s))


@contextlib.contextmanager
def busy_core() -> Iterator[subprocess.Popen[bytes]]:
    """A child process spinning on a core for the duration; always killed afterwards."""
    proc = subprocess.Popen([sys.executable, "-c", BUSY])
    try:
        yield proc
    finally:
        proc.kill()
        proc.wait()


def steal_ms() -> float | None:
    """CPU time the hypervisor has taken from this machine's CPUs so far (Linux guests)."""
    try:
        with open("/proc/stat", encoding="ascii") as f:
            fields = f.readline().split()
        return int(fields[8]) * 1e3 / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


# --------------------------------------------------------------------------- one run


@dataclass(frozen=True)
class Run:
    label: str
    k: np.ndarray  # the ticks executed after tick 0
    lateness_ms: np.ndarray
    work_ms: np.ndarray
    wall_offset_ms: np.ndarray  # read start − k·Ts on the wall clock (constant removed)
    overruns: int
    safe_ticks: int  # ticks run in SAFE (an alarm latched: overruns, for one)
    drops: int
    end: str
    steal_ms: float | None  # over the run, all CPUs: a busy host shows here


def run_loop(ticks: int, clock: Clock, speed: float, label: str, *, drain: bool = True) -> Run:
    """The demo chamber's loop for ticks k = 0 .. ticks, composed as `chamber run` does."""
    cfg, source = load_default()
    probes: list[TimedDriver] = []

    def probe(d: Driver) -> Driver:
        probes.append(TimedDriver(d))
        return probes[0]

    holder: list[Callable[[Tick], None]] = []
    comp = service.compose(
        cfg, source, clock=clock, on_tick=lambda t: holder[0](t), wrap_driver=probe
    )
    parts, loop, driver = comp.parts, comp.loop, probes[0]
    meta = records.Meta(
        cfg.service.id,
        cfg.time_unit,
        cfg.sample_time,
        tuple(parts.channel_names),
        tuple(parts.actuator_names),
    )
    # The service's hand-off: put_nowait on a bounded queue, drops counted, a thread
    # delivering to the sinks. Without the thread (drain=False) the queue only fills: for
    # back-to-back ticks on a VirtualClock, where a delivering thread would compete for
    # the GIL as it never does between real ticks.
    bus = Bus([PayloadSink(meta)], **({} if drain else {"maxsize": ticks + 2}))
    if drain:
        bus.start()
    n = ticks + 1
    ks = np.zeros(n, dtype=np.int64)
    late = np.zeros(n)
    safe = np.zeros(n, dtype=bool)
    start = np.zeros(n, dtype=np.int64)
    end = np.zeros(n, dtype=np.int64)
    count = 0

    def on_tick(tick: Tick) -> None:
        nonlocal count
        bus.submit(Item("tick", tick))
        done = time.perf_counter_ns()
        if count < n:
            ks[count], late[count], safe[count] = tick.k, tick.lateness, tick.mode == "safe"
            start[count], end[count] = driver.read_ns, done
            count += 1

    holder.append(on_tick)
    steal0 = steal_ms()
    try:
        summary = loop.run(ticks * cfg.sample_time)
    finally:
        bus.close()
    steal1 = steal_ms()
    if count < 2 or summary.last is None:
        raise RuntimeError(f"bench loop: the loop ended after {count} tick(s): {summary.reason}")
    sl = slice(1, count)  # tick 0 runs at once after open and the controller's reset
    k = ks[sl]
    period_ns = TICK_WALL_S * 1e9
    offset = (start[sl] - start[1]) - (k - k[0]) * period_ns
    end_state = summary.last.mode
    if summary.alarms:
        end_state += ": " + ",".join(a.code for a in summary.alarms)
    if summary.reason != "duration":
        end_state = summary.reason
    return Run(
        label,
        k,
        late[sl] / speed * 1e3,
        (end[sl] - start[sl]) / 1e6,
        offset / 1e6,
        summary.overruns,
        int(safe[sl].sum()),
        bus.dropped,
        end_state,
        None if steal0 is None or steal1 is None else steal1 - steal0,
    )


# --------------------------------------------------------------------------- figures


def drift(k: np.ndarray, x: np.ndarray) -> tuple[float, float]:
    """(median of the last window − median of the first, fitted slope × run length).

    The line is fitted to the medians of DRIFT_BLOCKS consecutive blocks of ticks: error
    that accumulates moves every block, one stall of the host moves none.
    """
    w = max(1, min(DRIFT_WINDOW, k.size // 2))
    step = float(np.median(x[-w:]) - np.median(x[:w]))
    blocks = max(2, min(DRIFT_BLOCKS, k.size // 10))
    fit = 0.0
    if k.size >= blocks:
        parts = np.array_split(np.arange(k.size), blocks)
        kc = np.array([float(np.median(k[i])) for i in parts])
        xc = np.array([float(np.median(x[i])) for i in parts])
        fit = float(np.polyfit(kc, xc, 1)[0]) * float(k[-1] - k[0])
    return step, fit


def report(runs: list[Run]) -> None:
    head = runs[0]

    def verdict(value: float, target: float) -> str:
        return "ok" if value < target else "MISSED"

    cols = "".join(f"{r.label:>16}" for r in runs)
    sizes = "".join(f"{f'{r.k.size} ticks':>16}" for r in runs)
    print(f"  {'(wall ms)':<34}{cols}   target ({head.label})")
    print(f"  {'':<34}{sizes}")

    def row(name: str, fn: Callable[[Run], float], target: float | None = None) -> None:
        cells = "".join(f"{fn(r):16.3f}" for r in runs)
        tail = ""
        if target is not None:
            tail = f"   < {target:g}  {verdict(abs(fn(head)), target)}"
        print(f"  {name:<34}{cells}{tail}")

    def pct(x: np.ndarray, q: float) -> float:
        return float(np.percentile(x, q))

    row("lateness median", lambda r: float(np.median(r.lateness_ms)))
    row("lateness p99", lambda r: pct(r.lateness_ms, 99), TARGET_LATENESS_P99)
    row("lateness max", lambda r: float(r.lateness_ms.max()))
    row("drift: last-first median lateness", lambda r: drift(r.k, r.lateness_ms)[0], TARGET_DRIFT)
    row("drift: lateness trend x run", lambda r: drift(r.k, r.lateness_ms)[1], TARGET_DRIFT)
    row("drift: wall grid last-first", lambda r: drift(r.k, r.wall_offset_ms)[0], TARGET_DRIFT)
    row("drift: wall grid trend x run", lambda r: drift(r.k, r.wall_offset_ms)[1], TARGET_DRIFT)
    row("tick work median", lambda r: float(np.median(r.work_ms)))
    row("tick work p99", lambda r: pct(r.work_ms, 99), TARGET_WORK_P99)
    row("tick work max", lambda r: float(r.work_ms.max()))

    def count(name: str, fn: Callable[[Run], int]) -> None:
        print(f"  {name:<34}" + "".join(f"{fn(r):16d}" for r in runs))

    count("ticks late > 2 ms", lambda r: int((r.lateness_ms > TARGET_LATENESS_P99).sum()))
    count("ticks working > 1 ms", lambda r: int((r.work_ms > TARGET_WORK_P99).sum()))
    count("skipped ticks (overruns)", lambda r: r.overruns)
    count("ticks run in SAFE", lambda r: r.safe_ticks)
    count("telemetry drops", lambda r: r.drops)
    steal = "".join(
        "               -" if r.steal_ms is None else f"{r.steal_ms:16.0f}" for r in runs
    )
    print(f"  {'CPU steal by the host (ms)':<34}{steal}")
    print(f"  {'final mode: alarms':<34}" + "".join(f"{r.end:>16}" for r in runs))


def profile(ticks: int) -> None:
    """The tick's CPU cost alone: a VirtualClock run, then the same under cProfile."""
    run_loop(ticks // 10, VirtualClock(), 1.0, "warm-up", drain=False)
    plain = run_loop(ticks, VirtualClock(), 1.0, "virtual", drain=False)
    med, p99 = float(np.median(plain.work_ms)), float(np.percentile(plain.work_ms, 99))
    print(f"  VirtualClock, {ticks} ticks: tick work median {med:.4f} ms, p99 {p99:.4f} ms")
    prof = cProfile.Profile()
    prof.enable()
    run_loop(ticks, VirtualClock(), 1.0, "virtual", drain=False)
    prof.disable()
    print(f"  cProfile, {ticks} ticks, top 15 by own time:")
    stats = pstats.Stats(prof, stream=sys.stdout)
    stats.sort_stats("tottime").print_stats(15)


def bench_loop() -> None:
    opts = _options or Options(_env_ticks(), None, 0.0, False)
    cfg, _ = load_default()
    sample_s = cfg.sample_time * cfg.seconds_per_unit
    speed = sample_s / TICK_WALL_S
    unloaded = min(DEFAULT_UNLOADED_TICKS, opts.ticks)
    if opts.unloaded_ticks is not None:
        unloaded = opts.unloaded_ticks

    def clock() -> Clock:
        if opts.spin_ms > 0:
            return SpinFinishClock(speed, spin_s=opts.spin_ms / 1e3)
        return ScaledClock(speed)

    how = "ScaledClock" if opts.spin_ms <= 0 else f"ScaledClock + {opts.spin_ms:g} ms final spin"
    print(
        f"Loop timing: demo chamber, emulated driver, noise on; {opts.ticks} ticks of "
        f"{TICK_WALL_S * 1e3:g} ms ({cfg.sample_time:g} {cfg.time_unit} at {speed:g}x, "
        f"{opts.ticks * TICK_WALL_S:g} s), {how}, {os.cpu_count()} CPUs"
    )
    runs: list[Run] = []
    with busy_core() as proc:
        print(f"  busy core: pid {proc.pid} spinning for the loaded run", flush=True)
        runs.append(run_loop(opts.ticks, clock(), speed, "busy core"))
    if unloaded > 1:
        print(f"  idle core: {unloaded} ticks, no load", flush=True)
        runs.append(run_loop(unloaded, clock(), speed, "idle core"))
    report(runs)
    if opts.profile:
        profile(PROFILE_TICKS)
