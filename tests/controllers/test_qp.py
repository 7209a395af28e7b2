"""The QP layer of thesis §6.4.5 (controllers/qp.py): DAQP's answers checked against an
independent solver, the defined fallback order, warm starts and replay."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from controllers.qp import Limits, MpcQp, QpSettings, QpStatus

Array = np.ndarray


def random_problem(
    rng: np.random.Generator, m: int = 2, nu: int = 3, ny: int = 6
) -> tuple[Array, Array]:
    nv = m * nu
    g = rng.normal(size=(ny, nv))
    hess = g.T @ g + 0.5 * np.eye(nv)
    return hess, g


def inequalities(lim: Limits, g: Array, free: Array, u_prev: Array, nv: int) -> tuple[Array, Array]:
    """The module docstring's constraints written out as rows a x <= b, each limit as an
    (upper, lower) pair of rows 2 l, 2 l + 1 (every limit finite here)."""
    m = lim.m
    rows: list[Array] = []
    rhs: list[float] = []

    def pair(a: Array, upper: float, lower: float) -> None:
        assert math.isfinite(upper) and math.isfinite(lower)
        rows.extend([a, -a])
        rhs.extend([upper, -lower])

    for k in range(nv):
        e = np.zeros(nv)
        e[k] = 1.0
        pair(e, lim.u_max[k % m], lim.u_min[k % m])
        j, i = divmod(k, m)
        d = e.copy()
        before = u_prev[i] if j == 0 else 0.0
        if j:
            d[k - m] = -1.0
        pair(d, before + lim.du_max[i], before - lim.du_max[i])
    for gi, fi in zip(g, free, strict=True):
        pair(gi, float(lim.y_max[0]) - fi, float(lim.y_min[0]) - fi)
    return np.array(rows), np.array(rhs)


def reference(hess: Array, h: Array, a: Array, b: Array, paired: bool = True) -> Array | None:
    """min 1/2 x'Hx + h'x s.t. a x <= b by enumerating working sets (small problems only).

    A strictly convex QP's minimiser is the equality-constrained minimiser of its active
    set: the best feasible one over every set of at most n rows. ``paired``: rows 2l and
    2l + 1 are the two sides of one limit, never active together.
    """
    nv = hess.shape[0]
    best, best_val = None, math.inf
    for size in range(nv + 1):
        for active in itertools.combinations(range(len(b)), size):
            if paired and len({i // 2 for i in active}) < size:
                continue  # both sides of one limit: never active together
            aa = a[list(active)]
            kkt = np.block([[hess, aa.T], [aa, np.zeros((size, size))]])
            try:
                sol = np.linalg.solve(kkt, np.concatenate([-h, b[list(active)]]))
            except np.linalg.LinAlgError:
                continue  # dependent rows (any feasible point found is still an upper bound)
            x = sol[:nv]
            if np.all(a @ x <= b + 1e-9):
                val = 0.5 * x @ hess @ x + h @ x
                if val < best_val - 1e-12:
                    best, best_val = x, val
    return best


def test_limits_validate() -> None:
    with pytest.raises(ValueError, match="u_min must be below"):
        Limits.of(2, u_min=1.0, u_max=1.0)
    with pytest.raises(ValueError, match="du_max must be positive"):
        Limits.of(2, du_max=[0.1, 0.0])
    with pytest.raises(ValueError, match="y_min must be below"):
        Limits.of(1, y_min=2.0, y_max=1.0)
    with pytest.raises(ValueError, match="needs 1 or 2"):
        Limits.of(2, u_max=[1.0, 1.0, 1.0])
    lim = Limits.of(2, u_max=1.0)
    assert lim.has_amplitude and not lim.has_output
    np.testing.assert_array_equal(lim.u_min, [-np.inf, -np.inf])


def test_the_fallback_puts_amplitude_last_and_never_returns_nan() -> None:
    # A NaN linear term (a NaN measurement) gives no finite solution: the fallback move is
    # clipped to the rate window around u_(k-1), then to the range.
    lim = Limits.of(2, u_min=0.0, u_max=1.0, du_max=0.1)
    qp = MpcQp(np.eye(2), np.ones((1, 2)), 2, lim)

    def fallback(move: list[float], u_prev: list[float]) -> list[float]:
        res = qp.solve(np.full(2, np.nan), np.zeros(1), np.array(u_prev), np.array(move))
        assert res.status is QpStatus.FALLBACK
        return res.u

    assert fallback([0.9, -3.0], [0.5, 0.0]) == [0.6, 0.0]
    # u_prev outside the range by more than a rate step: the range wins.
    assert fallback([1.45, 0.3], [1.5, 0.3]) == [1.0, 0.3]
    # NaN: hold u_prev; u_prev NaN as well: the range's point nearest 0.
    assert fallback([math.nan, math.nan], [0.4, math.nan]) == [0.4, 0.0]


@pytest.mark.parametrize("seed", range(5))
def test_the_solution_is_the_reference_solvers(seed: int) -> None:
    rng = np.random.default_rng(seed)
    hess, g = random_problem(rng, m=2, nu=2, ny=2)
    lim = Limits.of(
        2, u_min=[-1.0, 0.0], u_max=[1.0, 0.5], du_max=[0.4, 0.2], y_min=-3.0, y_max=2.0
    )
    qp = MpcQp(hess, g, 2, lim)
    solved = 0
    for _ in range(4):
        h = 3.0 * rng.normal(size=4)
        free = rng.normal(size=2)
        u_prev = rng.uniform([-1.0, 0.0], [1.0, 0.5])
        res = qp.solve(h, free, u_prev, np.zeros(2))
        ref = reference(hess, h, *inequalities(lim, g, free, u_prev, 4))
        if ref is None:  # infeasible draw: the next tests' business
            assert res.status is not QpStatus.OPTIMAL
            continue
        assert res.status is QpStatus.OPTIMAL and res.plan is not None
        np.testing.assert_allclose(res.plan, ref, atol=1e-6)
        np.testing.assert_allclose(res.u, ref[:2], atol=1e-6)
        solved += 1
    assert solved


def test_no_limits_is_the_unconstrained_minimiser() -> None:
    rng = np.random.default_rng(1)
    hess, g = random_problem(rng)
    qp = MpcQp(hess, g, 2, Limits.of(2))
    h = rng.normal(size=6)
    res = qp.solve(h, np.zeros(6), np.zeros(2), np.zeros(2))
    assert res.status is QpStatus.OPTIMAL and res.plan is not None
    np.testing.assert_allclose(res.plan, -np.linalg.solve(hess, h), atol=1e-10)


def test_output_rows_no_move_reaches_are_left_out() -> None:
    rng = np.random.default_rng(2)
    hess, g = random_problem(rng)
    g[:2] = 0.0  # the first two predicted steps are dead time
    qp = MpcQp(hess, g, 2, Limits.of(2, y_max=1.0))
    assert qp.n_output_rows == 4  # steps 3..6
    # Their free response far above y_max does not make the problem infeasible.
    free = np.array([50.0, 50.0, 0.0, 0.0, 0.0, 0.0])
    res = qp.solve(np.zeros(6), free, np.zeros(2), np.zeros(2))
    assert res.status is QpStatus.OPTIMAL


def test_infeasible_output_limits_are_softened_to_the_least_violation() -> None:
    # One input, one move: y = x + f with f = 0, x <= 1, but y >= 5 asked.
    qp = MpcQp(np.eye(1), np.ones((1, 1)), 1, Limits.of(1, u_max=1.0, y_min=5.0))
    res = qp.solve(np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1))
    assert res.status is QpStatus.SOFTENED
    assert res.u == [1.0]  # as close to the limit as the input allows
    assert res.plan is not None
    assert 5.0 - float(res.plan[0]) == pytest.approx(4.0)  # the least violation of y >= 5


def test_contradictory_input_limits_fall_back() -> None:
    qp = MpcQp(
        np.eye(2), np.ones((3, 2)), 2, Limits.of(2, u_min=0.0, u_max=1.0, du_max=0.1, y_max=9.0)
    )
    res = qp.solve(np.zeros(2), np.zeros(3), np.array([2.0, 0.5]), np.array([7.0, 0.55]))
    assert res.status is QpStatus.FALLBACK and res.plan is None
    assert res.u == [1.0, 0.55]  # rate window [1.9, 2.1] then the range; 0.55 as asked


def test_a_failing_solver_falls_back_without_nan() -> None:
    # An iteration limit of 1 makes DAQP give up (exit flag -4) on a problem with many
    # active constraints; the path still ends in a finite move within the limits.
    rng = np.random.default_rng(4)
    hess, g = random_problem(rng, nu=5, ny=10)
    lim = Limits.of(2, u_min=0.0, u_max=0.1, du_max=0.01, y_min=-0.1, y_max=0.1)
    qp = MpcQp(hess, g, 2, lim, QpSettings(iter_limit=1))
    res = qp.solve(
        -50.0 * np.ones(10), np.zeros(10), np.array([0.05, 0.05]), np.array([np.nan, 9.0])
    )
    assert res.status is QpStatus.FALLBACK and res.exitflag < 0
    assert all(math.isfinite(v) for v in res.u)
    assert 0.0 <= res.u[0] <= 0.1 and 0.0 <= res.u[1] <= 0.1


def _sequence(rng: np.random.Generator, n: int) -> list[tuple[Array, Array]]:
    h0, f0 = 5.0 * rng.normal(size=6), rng.normal(size=6)
    return [(h0 + 0.05 * k * np.sin(k + np.arange(6)), f0 + 0.01 * k) for k in range(n)]


def test_warm_start_needs_fewer_iterations_and_finds_the_same_solutions() -> None:
    rng = np.random.default_rng(6)
    hess, g = random_problem(rng)
    lim = Limits.of(2, u_min=-0.3, u_max=0.3, du_max=0.2, y_min=-3.0, y_max=3.0)
    seq = _sequence(rng, 60)
    out = {}
    for warm in (True, False):
        qp = MpcQp(hess, g, 2, lim, QpSettings(warm_start=warm))
        plans, iters = [], 0
        for h, free in seq:
            res = qp.solve(h, free, np.zeros(2), np.zeros(2))
            assert res.status is QpStatus.OPTIMAL
            plans.append(res.plan)
            iters += res.iterations
        out[warm] = (np.array(plans), iters)
    np.testing.assert_allclose(out[True][0], out[False][0], atol=1e-6)
    assert out[True][1] < out[False][1] / 2, (out[True][1], out[False][1])


def test_reset_replays_exactly() -> None:
    rng = np.random.default_rng(7)
    hess, g = random_problem(rng)
    lim = Limits.of(2, u_min=-0.3, u_max=0.3, du_max=0.2, y_min=-1.0, y_max=0.2)
    seq = _sequence(rng, 40)
    qp = MpcQp(hess, g, 2, lim)

    def play() -> list[tuple[list[float], QpStatus, int]]:
        return [
            (r.u, r.status, r.iterations)
            for r in (qp.solve(h, f, np.zeros(2), np.zeros(2)) for h, f in seq)
        ]

    first = play()
    qp.reset()
    assert play() == first


def test_rejects_a_hessian_that_is_not_positive_definite() -> None:
    with pytest.raises(ValueError, match="positive definite"):
        MpcQp(np.zeros((2, 2)), np.ones((1, 2)), 2, Limits.of(2))
    with pytest.raises(ValueError, match="inconsistent"):
        MpcQp(np.eye(3), np.ones((1, 3)), 2, Limits.of(2))


def test_softened_rows_are_weighed_alike_in_the_problems_units() -> None:
    # Output limits that contradict each other (the rows of g span the plane positively,
    # so y <= -1 on all three is impossible), on a badly scaled Hessian. The softened QP
    # must be min 1/2 x'Hx + h'x + Σ s_i² / (2 rho) with y_i <= y_max + s_i, the same
    # weight for every row in the output's units; DAQP's rho_soft alone weighs each row
    # by its norm after the Hessian factor, which is another problem.
    import daqp

    rho = 1e-2
    g = np.array([[1.0, 0.3], [-1.0, 0.2], [0.2, -1.0]])
    hess = np.diag([1e-4, 1.0])
    h = np.array([0.3, -0.4])
    qp = MpcQp(hess, g, 1, Limits.of(1, y_max=-1.0), QpSettings(rho_soft=rho))
    res = qp.solve(h, np.zeros(3), np.zeros(1), np.zeros(1))
    assert res.status is QpStatus.SOFTENED and res.plan is not None

    # The reference over [x; s]: y_i - s_i <= -1, s >= 0.
    nv, ny = 2, 3
    big_h = np.block([[hess, np.zeros((nv, ny))], [np.zeros((ny, nv)), np.eye(ny) / rho]])
    big_f = np.concatenate([h, np.zeros(ny)])
    rows = [np.concatenate([g[i], -np.eye(ny)[i]]) for i in range(ny)]
    rows += [np.concatenate([np.zeros(nv), -np.eye(ny)[i]]) for i in range(ny)]
    rhs = [-1.0] * ny + [0.0] * ny
    ref = reference(big_h, big_f, np.array(rows), np.array(rhs), paired=False)
    assert ref is not None
    np.testing.assert_allclose(res.plan, ref[:nv], atol=1e-9)

    # The premise: DAQP's default (normalised) weighting gives another answer.
    x, _, flag, _ = daqp.solve(
        hess,
        h,
        g,
        np.full(3, -1.0),
        np.full(3, -1e30),
        np.full(3, 8, dtype=np.intc),
        eps_prox=0.0,
        rho_soft=rho,
    )
    assert flag == 2 and np.max(np.abs(x - ref[:nv])) > 1e-2, (x, ref[:nv])


def test_output_limits_apply_output_by_output() -> None:
    # Two outputs, their predicted steps interleaved ([y1; y2] at k+1, then at k+2):
    # row i belongs to output i mod 2, so y_max = [inf, 0.5] limits the odd rows only.
    rng = np.random.default_rng(13)
    hess, g = random_problem(rng, m=2, nu=2, ny=6)
    lim = Limits.of(2, n=2, y_max=[np.inf, 0.5])
    assert lim.n == 2 and lim.has_output
    qp = MpcQp(hess, g, 2, lim)
    assert qp.n_output_rows == 3  # the rows of output 2: 1, 3, 5
    h = -10.0 * (g.T @ np.ones(6))  # pulls every output up
    res = qp.solve(h, np.zeros(6), np.zeros(2), np.zeros(2))
    assert res.status is QpStatus.OPTIMAL and res.plan is not None
    y = g @ res.plan
    assert np.all(y[1::2] <= 0.5 + 1e-6)
    assert np.max(y[0::2]) > 0.5  # the other output is free to go past it
    with pytest.raises(ValueError, match="whole number of steps"):
        MpcQp(hess, g[:5], 2, lim)
    with pytest.raises(ValueError, match="below y_max for every output"):
        Limits.of(2, n=2, y_min=[0.0, 1.0], y_max=[1.0, 1.0])
