"""`python -m bench gpc`: what a tick of the constrained GPC-MR costs, beside its bare QP.

The controller is thesis §6.5.2's GPC-MR (N = 20, Nu = 10, R1 = 0.5, R2 = 0.1, u2_ref = 0)
on the temperature-only chamber (6.27), sampled exactly from (5.38) at Ts = 0.2 min, in its
constrained form (§6.4.5): both duties in 0..1, at most 0.05 of change a sample, the
temperature at most 5.1 °C above the rest value. The loop runs docs/contract.md §3's step
against the nominal plant on a set-point programme (0 → 5 → 1 → 4 → 2 °C) with a heat
loss (-0.2 of heater duty) switched on and off, so that amplitude, rate and output limits
all bind at times. Per tick, with perf_counter_ns (less the timer's own cost):

1. ``ConstrainedPredictive.step`` (GPC-MR): observer, prediction, bounds, the DAQP
   solve, the checks;
2. the bare solve of the very same QP (h and bounds recorded from the run), by
   a. DAQP's workspace (``daqp.Model``: update h and bounds, solve; warm-started from the
      previous tick's working set, as the controller does);
   b. ``daqp.solve`` (one call: set-up and a cold solve);
   c. OSQP (``osqp.OSQP``, set up once; each tick q, l and u updated and solved with warm
      starting off), and OSQP set up and solved from scratch each tick;
3. the same loop with measurement noise (σ = 0.01 °C), once with C = 1 (the deadbeat
   observer, thesis default) and once with the observer polynomial C = (1 - 0.9 z^-1)^2.

Before it, the GPC-DTC of chapter 5 on the 2 x 2 chamber (5.39) with the experiment's
tuning p = (6, 10), λ = 0, β = (0.9, 0.9), on a set-point programme for both outputs with
a heat loss switched on and off: the unconstrained (saturation-aware) step, then the
constrained one (duties in 0..1, rates 0.1 and 0.05 a sample, humidity capped at the
set-point it is stepped to, plus 0.1 %RH) beside its bare warm DAQP solve.

Medians and p99 in µs. The garbage collector is off while a loop is timed (a collection in
a 20 µs tick is a p99 outlier of the interpreter, not of the controller).
"""

from __future__ import annotations

import gc
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers import gpc_dtc, gpc_mr
from controllers.predictive import ConstrainedPredictive
from controllers.qp import Limits, QpStatus
from sim_plant import lti
from sim_plant.plant import DelayedLinearPlant

__all__ = ["bench_gpc"]

TS = 0.2
TICKS = 20_000
SETPOINTS = (5.0, 1.0, 4.0, 2.0)  # °C above the rest value, 400 ticks each (80 min)
HOLD = 400
LOSS_PERIOD = 1300  # the heat loss is on every other period
LOSS = -0.2

# Targets for the constrained step (µs) and its ratio to the bare DAQP solve.
TARGET_MEDIAN_US = 50.0
TARGET_P99_US = 200.0
TARGET_RATIO = 2.0


def _chamber() -> tuple[lti.DiscreteModel, list[gpc_mr.Element]]:
    heater = lti.sample_tf([23.66], [36.71, 1.0], TS, 1.86)
    humidifier = lti.sample_tf([-1.123], [2.829, 1.0], TS, 0.0)
    row: list[gpc_mr.Element] = [(e.num, e.den, e.delay) for e in (heater, humidifier)]
    return lti.DiscreteModel(((heater, humidifier),), TS), row


def _timer_overhead() -> int:
    clock = time.perf_counter_ns
    samples = []
    for _ in range(20_000):
        t0 = clock()
        t1 = clock()
        samples.append(t1 - t0)
    return int(statistics.median(samples))


def _stats(ns: list[int] | np.ndarray, overhead: int) -> tuple[float, float]:
    a = (np.asarray(ns, dtype=float) - overhead) / 1000.0
    return float(np.median(a)), float(np.percentile(a, 99))


@dataclass
class _Run:
    step_ns: list[int]
    warm_ns: list[int]  # the bare DAQP workspace on the same QP, timed right after the step
    cold_ns: list[int]  # daqp.solve on the same QP, likewise
    problems: list[tuple[np.ndarray, np.ndarray, np.ndarray]]  # h, upper, lower
    moves: list[np.ndarray]
    bare_moves: list[np.ndarray]
    status: np.ndarray
    iterations: np.ndarray
    hess: np.ndarray
    a: np.ndarray
    ms: int


def _mr_setpoint(k: int) -> np.ndarray:
    return np.array([SETPOINTS[(k // HOLD) % len(SETPOINTS)]])


def _mr_load(k: int) -> np.ndarray:
    return np.array([LOSS if (k // LOSS_PERIOD) % 2 else 0.0, 0.0])


def _closed_loop(
    ctrl: ConstrainedPredictive,
    model: lti.DiscreteModel,
    noise: float,
    bare: bool,
    setpoint: Callable[[int], np.ndarray] = _mr_setpoint,
    load: Callable[[int], np.ndarray] = _mr_load,
) -> _Run:
    """The loop; with ``bare``, each tick's QP is also solved by a DAQP workspace of its
    own (warm-started by the same sequence of problems) and by ``daqp.solve``, each
    timed just after the step, so that the three see the same machine."""
    import daqp

    rng = np.random.default_rng(1)
    n, m = model.n_outputs, model.n_inputs
    plant = DelayedLinearPlant(model)
    ctrl.reset(np.zeros(n), np.zeros(m))
    hess, a, _, bu0, bl0, ms = ctrl.problem()
    replica = daqp.Model()
    replica.settings = {"eps_prox": 0.0}
    replica.setup(hess, np.zeros(hess.shape[0]), a, bu0, bl0, np.zeros(bu0.size, dtype=np.intc))
    u_prev = np.zeros(m)
    clock = time.perf_counter_ns
    step_ns, warm_ns, cold_ns, problems, moves, bare_moves, status, iters = (
        [],
        [],
        [],
        [],
        [],
        [],
        [],
        [],
    )
    gc.disable()
    try:
        for k in range(TICKS):
            r = setpoint(k)
            y = plant.output()
            if noise:
                y = y + rng.normal(0.0, noise, n)
            t0 = clock()
            u = ctrl.step(r, y, u_prev)
            t1 = clock()
            step_ns.append(t1 - t0)
            snap = ctrl.snapshot()
            status.append(snap["qp_status"])
            iters.append(snap["qp_iter"])
            if bare:
                _, _, h, bu, bl, _ = ctrl.problem()
                t0 = clock()
                replica.update(f=h, bupper=bu, blower=bl)
                x = replica.solve()[0]
                t1 = clock()
                daqp.solve(hess, h, a, bu, bl, eps_prox=0.0)
                t2 = clock()
                warm_ns.append(t1 - t0)
                cold_ns.append(t2 - t1)
                problems.append((h, bu, bl))
                moves.append(u)
                bare_moves.append(x[:m])
            plant.advance(u + load(k))
            u_prev = u
    finally:
        gc.enable()
    return _Run(
        step_ns,
        warm_ns,
        cold_ns,
        problems,
        moves,
        bare_moves,
        np.array(status),
        np.array(iters),
        hess,
        a,
        ms,
    )


def _time_each(calls: list[Callable[[], object]]) -> list[int]:
    clock = time.perf_counter_ns
    out = []
    gc.disable()
    try:
        for call in calls:
            t0 = clock()
            call()
            t1 = clock()
            out.append(t1 - t0)
    finally:
        gc.enable()
    return out


def _max_move_gap(run: _Run, others: list[np.ndarray]) -> float:
    """Largest gap between the step's moves and another solver's (clipped to the duty
    range), over the ticks the step solved with every limit hard."""
    ok = run.status == float(QpStatus.OPTIMAL)
    gaps = [
        float(np.max(np.abs(np.clip(o, 0.0, 1.0) - u)))
        for o, u, good in zip(others, run.moves, ok, strict=True)
        if good and np.all(np.isfinite(o))
    ]
    return max(gaps, default=float("nan"))


def _osqp(run: _Run) -> tuple[list[int], list[int], float] | None:
    try:
        import osqp
        import scipy.sparse as sp
    except ImportError:
        return None
    nv = run.hess.shape[0]
    # DAQP's simple bounds become identity rows for OSQP.
    a_full = np.vstack([np.eye(nv)[: run.ms], run.a])
    p_mat = sp.csc_matrix(np.triu(run.hess))
    a_mat = sp.csc_matrix(a_full)
    settings = {
        "verbose": False,
        "warm_starting": False,
        "polishing": False,
        "eps_abs": 1e-6,
        "eps_rel": 1e-6,
    }
    prob = osqp.OSQP()
    h0, bu0, bl0 = run.problems[0]
    prob.setup(P=p_mat, q=h0, A=a_mat, l=bl0, u=bu0, **settings)

    def cold(h: np.ndarray, bu: np.ndarray, bl: np.ndarray) -> Callable[[], Any]:
        def call() -> Any:
            prob.update(q=h, l=bl, u=bu)
            return prob.solve()

        return call

    calls = [cold(*p) for p in run.problems]
    cold_ns = _time_each(calls)
    firsts = [np.asarray(call().x)[:2] for call in calls]

    def scratch(h: np.ndarray, bu: np.ndarray, bl: np.ndarray) -> Callable[[], object]:
        def call() -> object:
            solver = osqp.OSQP()
            solver.setup(P=p_mat, q=h, A=a_mat, l=bl, u=bu, **settings)
            return solver.solve()

        return call

    # Set-up is costly: a tenth of the ticks is enough for its median and p99.
    scratch_ns = _time_each([scratch(*p) for p in run.problems[::10]])
    return cold_ns, scratch_ns, _max_move_gap(run, firsts)


# GPC-DTC on (5.39): set-points (deviations from rest: %RH, °C), 500 ticks each (100 min).
DTC_SETPOINTS = ((7.0, 0.0), (7.0, 4.3), (3.0, 4.3), (5.0, 1.0))
DTC_HOLD = 500
DTC_LOSS = -0.05  # of heater duty, every other LOSS_PERIOD
DTC_TARGET_MEDIAN_US = 20.0


def _chamber_2x2() -> tuple[lti.DiscreteModel, gpc_dtc.GpcDtcDesign]:
    rows = (
        ((10.6, [2.738, 1.0], 0.22), (-7.099, [6.482, 1.0], 0.13)),
        ((-1.123, [2.829, 1.0], 0.0), (23.66, [36.71, 1.0], 1.86)),
    )
    els = tuple(tuple(lti.sample_tf([k], den, TS, h) for k, den, h in row) for row in rows)
    model = lti.DiscreteModel(els, TS)
    d = gpc_dtc.design(
        [[e.num for e in row] for row in els],
        [[e.den for e in row] for row in els],
        model.delays(),
        horizon=[6, 10],
        lam=0.0,
        beta=[0.9, 0.9],
    )
    return model, d


def _dtc_setpoint(k: int) -> np.ndarray:
    return np.array(DTC_SETPOINTS[(k // DTC_HOLD) % len(DTC_SETPOINTS)])


def _dtc_load(k: int) -> np.ndarray:
    return np.array([0.0, DTC_LOSS if (k // LOSS_PERIOD) % 2 else 0.0])


def bench_gpc_dtc(overhead: int) -> None:
    model, d = _chamber_2x2()
    print(
        f"GPC-DTC on the chamber (5.39), p = (6, 10), lambda = 0, beta = 0.9: "
        f"{d.model.nx} observer states, N = {d.horizon}; {TICKS} ticks (us per tick; median, p99)"
    )
    law = gpc_dtc.GpcDtc(d, TS, 0.0, 1.0)
    for _ in range(2):  # the first pass warms up imports and caches
        plant = DelayedLinearPlant(model)
        law.reset(np.zeros(2), np.zeros(2))
        u, step_ns = np.zeros(2), []
        clock = time.perf_counter_ns
        gc.disable()
        try:
            for k in range(TICKS):
                r, y = _dtc_setpoint(k), plant.output()
                t0 = clock()
                u = law.step(r, y, u)
                t1 = clock()
                step_ns.append(t1 - t0)
                plant.advance(u + _dtc_load(k))
        finally:
            gc.enable()
    med, p99 = _stats(step_ns, overhead)
    print(
        f"  GpcDtc.step (unconstrained)           median {med:7.2f}  p99 {p99:7.2f}   "
        f"target median <= {DTC_TARGET_MEDIAN_US:g}: "
        f"{'met' if med <= DTC_TARGET_MEDIAN_US else 'NOT met'}"
    )
    limits = Limits.of(2, n=2, u_min=0.0, u_max=1.0, du_max=[0.1, 0.05], y_max=[7.1, 4.6])
    ctrl = ConstrainedPredictive(gpc_dtc.qp_form(d), TS, limits)
    kw = dict(setpoint=_dtc_setpoint, load=_dtc_load)
    _closed_loop(ctrl, model, 0.0, bare=False, **kw)
    run = _closed_loop(ctrl, model, 0.0, bare=True, **kw)
    paths = np.bincount(run.status.astype(int), minlength=3)
    med, p99 = _stats(run.step_ns, overhead)
    w_med, w_p99 = _stats(run.warm_ns, overhead)
    print(
        f"  GPC-DTC QP step ({ctrl.qp.n_constraints} constraints)       median {med:7.2f}  "
        f"p99 {p99:7.2f}   paths {paths[0]}/{paths[1]}/{paths[2]}, "
        f"DAQP iterations mean {run.iterations.mean():.2f}"
    )
    print(
        f"  bare DAQP, Model.update + solve (warm) median {w_med:7.2f}  p99 {w_p99:7.2f}   "
        f"step / bare solve {med / w_med:.2f}x"
    )
    print()


def bench_gpc() -> None:
    bench_gpc_dtc(_timer_overhead())
    model, row = _chamber()
    limits = Limits.of(2, u_min=0.0, u_max=1.0, du_max=0.05, y_max=5.1)
    design = gpc_mr.design(row, 20, 10, r1=0.5, r2=0.1, u2_ref=0.0)
    overhead = _timer_overhead()
    ctrl = ConstrainedPredictive(gpc_mr.qp_form(design), TS, limits)
    print(
        "Constrained GPC-MR on the chamber (6.27), N = 20, Nu = 10: "
        f"{design.m * design.control_horizon} variables, {ctrl.qp.n_constraints} constraints "
        f"({ctrl.qp.n_output_rows} output rows); {TICKS} ticks (us per tick; median, p99)"
    )
    _closed_loop(ctrl, model, 0.0, bare=False)  # warm-up: imports, caches, allocator
    run = _closed_loop(ctrl, model, 0.0, bare=True)
    paths = np.bincount(run.status.astype(int), minlength=3)
    med, p99 = _stats(run.step_ns, overhead)
    print(
        f"  GPC-MR QP step                         median {med:7.2f}  p99 {p99:7.2f}   "
        f"paths optimal/softened/fallback {paths[0]}/{paths[1]}/{paths[2]}, "
        f"DAQP iterations mean {run.iterations.mean():.2f}, max {int(run.iterations.max())}"
    )
    w_med, w_p99 = _stats(run.warm_ns, overhead)
    c_med, c_p99 = _stats(run.cold_ns, overhead)
    print(
        f"  bare DAQP, Model.update + solve (warm) median {w_med:7.2f}  p99 {w_p99:7.2f}   "
        f"first move within {_max_move_gap(run, run.bare_moves):.1e} of the step's"
    )
    print(f"  bare DAQP, daqp.solve (set-up + cold) median {c_med:7.2f}  p99 {c_p99:7.2f}")
    osqp_out = _osqp(run)
    if osqp_out is None:
        print("  OSQP: not installed (pip install osqp), skipped")
    else:
        o_cold, o_scratch, o_diff = osqp_out
        o_med, o_p99 = _stats(o_cold, overhead)
        s_med, s_p99 = _stats(o_scratch, overhead)
        print(
            f"  OSQP, update + solve, no warm start   median {o_med:7.2f}  p99 {o_p99:7.2f}   "
            f"first move within {o_diff:.1e} of DAQP's (eps 1e-6)"
        )
        print(f"  OSQP, set-up + solve                  median {s_med:7.2f}  p99 {s_p99:7.2f}")
    ok = med <= TARGET_MEDIAN_US and p99 <= TARGET_P99_US
    print(
        f"  targets: step median <= {TARGET_MEDIAN_US:g}, p99 <= {TARGET_P99_US:g}: "
        f"{'met' if ok else 'NOT met'}; step / bare solve: {med / w_med:.2f}x the warm "
        f"workspace, {med / c_med:.2f}x daqp.solve (target <= {TARGET_RATIO:g}x)"
    )
    for label, c in (("C = 1", None), ("C = (1 - 0.9 z^-1)^2", [1.0, -1.8, 0.81])):
        d = gpc_mr.design(row, 20, 10, r1=0.5, r2=0.1, u2_ref=0.0, c=c)
        noisy = _closed_loop(
            ConstrainedPredictive(gpc_mr.qp_form(d), TS, limits), model, 0.01, bare=False
        )
        n_med, n_p99 = _stats(noisy.step_ns, overhead)
        paths = np.bincount(noisy.status.astype(int), minlength=3)
        print(
            f"  noise 0.01 °C, {label:21s} median {n_med:7.2f}  p99 {n_p99:7.2f}   "
            f"paths {paths[0]}/{paths[1]}/{paths[2]}, "
            f"iterations mean {noisy.iterations.mean():.2f}"
        )


if __name__ == "__main__":
    bench_gpc()
