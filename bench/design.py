"""`python -m bench design`: how long an SDTC design takes as the dead time grows.

The controller is the chamber's SDTC of (3.43)-(3.44) (bench/common.py) on the model
0.12 z^-1 / (1 - z^-1) z^-d for d = 100, 1000 and 10000 samples. The design's long step
is S = F1 + Gn (F2 - V z^-d) with the model's integrator divided out of F2 Vden - z^-d Vnum
(controllers/sdtc.py): its cost is what grows with d. Each figure is the median wall time
of ``sdtc.design`` over repeated calls (at least three, and as many as fit in about two
seconds).
"""

from __future__ import annotations

import statistics
import time

from controllers import sdtc

__all__ = ["bench_design"]

DELAYS = (100, 1000, 10000)
MIN_CALLS = 3
MAX_CALLS = 200
BUDGET_S = 2.0


def _design(d: int) -> sdtc.SdtcDesign:
    return sdtc.design(
        [0.0, 0.12],
        [1.0, -1.0],
        d,
        closed_loop_poles=[0.9],
        filter_den=sdtc.filter_denominator([0.9, 0.95]),
    )


def median_design_s(d: int) -> tuple[float, int]:
    """(median seconds per design, calls made) for a dead time of d samples."""
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < MAX_CALLS and (
        len(times) < MIN_CALLS or time.perf_counter() - start < BUDGET_S
    ):
        t0 = time.perf_counter()
        _design(d)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), len(times)


def bench_design() -> None:
    print("SDTC design time (the chamber's tuning, model 0.12 z^-1/(1 - z^-1) z^-d; median)")
    for d in DELAYS:
        med, calls = median_design_s(d)
        print(f"  d = {d:5d} samples   median {med * 1e3:10.3f} ms   ({calls} calls)")
