"""`make bench`: the project's speed figures, printed (never asserted).

    python -m bench            every benchmark
    python -m bench step sim   a selection

Timings are medians (and p99) over many calls on this machine; run on an idle machine.
"""

from __future__ import annotations

import statistics
import sys
import time
from collections.abc import Callable

import numpy as np

from bench import common, design, gpc, loop, telemetry


def per_call_ns(fn: Callable[[], object], calls: int = 20000, warmup: int = 2000) -> list[float]:
    """Wall time of each call in ns, less the timer's own cost (measured the same way)."""
    clock = time.perf_counter_ns
    for _ in range(warmup):
        fn()
    empty: list[int] = []
    for _ in range(calls):
        t0 = clock()
        t1 = clock()
        empty.append(t1 - t0)
    overhead = statistics.median(empty)
    out: list[float] = []
    for _ in range(calls):
        t0 = clock()
        fn()
        t1 = clock()
        out.append(t1 - t0 - overhead)
    return out


def stats_us(samples_ns: list[float]) -> tuple[float, float]:
    a = np.asarray(samples_ns) / 1000.0
    return float(np.median(a)), float(np.percentile(a, 99))


def bench_step() -> None:
    from simple_pid import PID

    print("Controller step cost (us per call; median, p99)")
    pid = PID(2.0, 0.1, 0.5, setpoint=26.0, sample_time=None, output_limits=(0.0, 1.0))
    ym = [25.0]

    def pid_call() -> object:
        return pid(ym[0], dt=12.0)

    pid_med, pid_p99 = stats_us(per_call_ns(pid_call))
    print(f"  simple-pid PID.__call__            median {pid_med:6.3f}  p99 {pid_p99:6.3f}")
    for d in (10, 50):
        ctrl = common.chamber_sdtc(d)
        r = np.array([26.0])
        y = np.array([25.0])
        u = np.array([0.3])

        def sdtc_call(
            ctrl: common.Sdtc = ctrl, r: np.ndarray = r, y: np.ndarray = y, u: np.ndarray = u
        ) -> object:
            return ctrl.step(r, y, u)

        med, p99 = stats_us(per_call_ns(sdtc_call))
        print(
            f"  SDTC step, d = {d:2d} (S has {len(ctrl.design.s_num) - 1:2d} taps)  "
            f"median {med:6.3f}  p99 {p99:6.3f}   {med / pid_med:4.2f}x the PID call "
            f"(target <= 1.5x)"
        )


def bench_sim() -> None:
    from simple_pid import PID

    ticks = 200_000
    print(f"simulate throughput ({ticks} ticks, SISO thermal chamber; best of 3)")
    built, scenario = common.chamber_scenario(ticks)
    from chamber.compose import simulation as simulate

    best = 0.0
    for _ in range(3):
        t0 = time.perf_counter()
        res = simulate.run(built, scenario)
        dt = time.perf_counter() - t0
        best = max(best, res.t.size / dt)
    print(f"  chamber simulate, SDTC             {best:10.0f} ticks/s  (target >= 100000)")

    plant = common.plant_of(built)
    pid = PID(2.0, 0.1, 0.5, setpoint=26.0, sample_time=None, output_limits=(0.0, 1.0))
    best_pid = 0.0
    for _ in range(3):
        plant.reset()
        y = float(plant.output()[0])
        advance = plant.advance1
        t0 = time.perf_counter()
        for _k in range(ticks + 1):
            u = pid(y, dt=12.0)
            y = advance(u)
        dt = time.perf_counter() - t0
        best_pid = max(best_pid, (ticks + 1) / dt)
    print(f"  plain loop: simple-pid + plant     {best_pid:10.0f} ticks/s")


BENCHES: dict[str, Callable[[], None]] = {"step": bench_step, "sim": bench_sim}
BENCHES["loop"] = loop.bench_loop
BENCHES["telemetry"] = telemetry.bench_telemetry
BENCHES["gpc"] = gpc.bench_gpc
BENCHES["design"] = design.bench_design


def main(argv: list[str]) -> int:
    names = telemetry.take_options(loop.take_options(argv)) or list(BENCHES)
    for name in names:
        if name not in BENCHES:
            print(
                f"bench: unknown benchmark {name!r} (known: {', '.join(BENCHES)})", file=sys.stderr
            )
            return 2
    print(f"python {sys.version.split()[0]}, numpy {np.__version__}")
    for name in names:
        BENCHES[name]()
        print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
