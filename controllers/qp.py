"""The constrained predictive layer: one dense QP per tick, solved by DAQP.

Thesis §6.4.5 (after Camacho and Bordons 2007): when constraints must be kept, minimise
the quadratic cost (6.21) subject to L U <= d instead of using the unconstrained law. The
decision vector holds the positional inputs of the control horizon, move by move:

    U = [u_k; u_(k+1); ...; u_(k+Nu-1)],   u_(k+j) in R^m,   U[j m + i] = u_i,(k+j)

and the problem solved each tick is (the cost halved, which changes nothing)

    min_U  1/2 U' Hq U + h' U
    s.t.   u_min <= u_(k+j) <= u_max                         amplitude, j = 0 .. Nu-1
           -du_max <= u_(k+j) - u_(k+j-1) <= du_max            rate, u_(k-1) = u_applied
           y_min,o <= G_i U + f_i <= y_max,o                   output, each predicted step i

with Hq and G fixed at design time and h, f (the free response) and u_(k-1) new each
tick. With n outputs, G's and f's rows are the predicted steps stacked output by output
([ŷ_1; ..; ŷ_n] at k+1, then at k+2, ..), so row i belongs to output o = i mod n. The
amplitude limits are DAQP's simple bounds; rate and output limits are general rows.
Output rows whose G row is zero are left out: no future input moves them, so they could
only make the problem infeasible; so are the rows of an output without limits.

What happens when the QP cannot be solved, in order:

1. ``OPTIMAL`` (0): the QP with every limit hard.
2. ``SOFTENED`` (1): the hard QP was infeasible or DAQP failed on it: solved again with
   the output limits soft (a slack per row, penalised with the weight 1/rho_soft; DAQP's
   soft constraints). Input limits stay hard.
3. ``FALLBACK`` (2): that failed too (the input limits contradict each other, e.g. an
   applied input further outside [u_min, u_max] than one rate step), or a solution was not
   finite: the caller's unconstrained move, clipped to the rate window around u_(k-1) and
   then to [u_min, u_max]. Amplitude is clipped last, so a duty is never out of range.

Whatever the path, the returned move lies in the window [max(u_min, u_(k-1) - du_max),
min(u_max, u_(k-1) + du_max)], which also removes DAQP's feasibility tolerance
(primal_tol) from the applied move; a solved move within ``_SNAP`` (relative to the
channel's scale) of an edge of its window is put exactly on it, since DAQP leaves
rounding on an active limit. No path returns a NaN, even for a NaN measurement.

Warm start (``QpSettings``): each problem (hard, soft) keeps one DAQP workspace; updating
only h and the bounds keeps the working set of its previous solve, which starts the next
one. After a failed solve that problem starts cold again. ``reset`` rebuilds both
workspaces, so a reset instance replays a run exactly. Nothing here reads a clock.
"""

from __future__ import annotations

import enum
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import daqp
import numpy as np

from controllers.arrays import per_channel
from controllers.base import channel_keys

Array = np.ndarray

# DAQP's constraint-sense bit of a soft row, and its exit flags for a solved problem.
_SOFT = 8
_EXIT_OPTIMAL = 1
_EXIT_SOFT_OPTIMAL = 2

# A solved move this close to an edge of its window (relative to the channel's scale)
# is put on it: DAQP leaves rounding of this order on an active limit.
_SNAP = 1e-9
# A G row is "zero" (the output step is out of every input's reach) below this, relative.
_ZERO_ROW = 1e-12
# DAQP's infinity: bounds beyond it are never active.
_INF = 1e30


class QpStatus(enum.IntEnum):
    """Which path produced the move; reported in snapshots as a float."""

    OPTIMAL = 0
    SOFTENED = 1
    FALLBACK = 2


_OPTIMAL = QpStatus.OPTIMAL


@dataclass(frozen=True)
class Limits:
    """Input amplitude and rate limits (one per input) and output limits (one per output).

    Every limit is optional: an infinite value means none. ``du_max`` is the largest
    change of an input from one sample to the next.
    """

    u_min: Array
    u_max: Array
    du_max: Array
    y_min: Array
    y_max: Array

    @classmethod
    def of(
        cls,
        m: int,
        *,
        u_min: float | Sequence[float] | Array | None = None,
        u_max: float | Sequence[float] | Array | None = None,
        du_max: float | Sequence[float] | Array | None = None,
        y_min: float | Sequence[float] | Array | None = None,
        y_max: float | Sequence[float] | Array | None = None,
        n: int = 1,
    ) -> Limits:
        """Limits for m inputs and n outputs; a scalar applies to every channel."""
        lo = per_channel(u_min, m, "u_min", default=-math.inf)
        hi = per_channel(u_max, m, "u_max", default=math.inf)
        du = per_channel(du_max, m, "du_max", default=math.inf)
        if np.any(lo >= hi):
            raise ValueError("u_min must be below u_max for every input")
        if np.any(du <= 0):
            raise ValueError("du_max must be positive")
        ylo = per_channel(y_min, n, "y_min", "output", -math.inf)
        yhi = per_channel(y_max, n, "y_max", "output", math.inf)
        if np.any(ylo >= yhi):
            raise ValueError("y_min must be below y_max for every output")
        return cls(lo, hi, du, ylo, yhi)

    @property
    def m(self) -> int:
        return int(self.u_min.size)

    @property
    def n(self) -> int:
        return int(self.y_min.size)

    @property
    def has_amplitude(self) -> bool:
        return bool(np.any(np.isfinite(self.u_min)) or np.any(np.isfinite(self.u_max)))

    @property
    def has_output(self) -> bool:
        return bool(np.any(np.isfinite(self.y_min)) or np.any(np.isfinite(self.y_max)))


def _finish(
    u: list[float], u_prev: list[float], lo: list[float], hi: list[float], du: list[float]
) -> list[float]:
    """u clipped to the rate window around u_prev, then to [lo, hi], on plain floats (a
    move has one or two entries, for which numpy's per-call cost would dominate).

    Amplitude comes last, so it holds even when u_prev is outside the range by more than
    a rate step; a NaN entry holds u_prev (clipped), or the range's nearest point to 0
    when u_prev is not finite either.
    """
    out = []
    for v, p, a_lo, a_hi, d in zip(u, u_prev, lo, hi, du, strict=True):
        if v != v:  # NaN
            v = p if p == p else 0.0
        w_lo, w_hi = p - d, p + d
        if v < w_lo:
            v = w_lo
        elif v > w_hi:
            v = w_hi
        if v < a_lo:
            v = a_lo
        elif v > a_hi:
            v = a_hi
        if v != v:  # p - d was NaN with v at an infinite end
            v = min(max(0.0, a_lo), a_hi)
        out.append(v)
    return out


def _window(
    xs: list[float], u_prev: list[float], chan: list[tuple[float, float, float, float]]
) -> list[float] | None:
    """Move 0 of a solution (xs) within its window [max(u_min, u_(k-1) - du_max),
    min(u_max, u_(k-1) + du_max)], put on an edge it lies within ``_SNAP`` of; None if a
    value is not finite or a window is empty (u_(k-1) further out of range than a rate
    step). ``chan`` holds (u_min, u_max, du_max, snap distance) per input. Plain floats,
    one pass: this runs every tick."""
    out = []
    for v, p, (a_lo, a_hi, d, tol) in zip(xs, u_prev, chan, strict=True):
        lo = p - d
        hi = p + d
        if lo < a_lo:
            lo = a_lo
        if hi > a_hi:
            hi = a_hi
        if v - v or not lo <= hi:  # inf or NaN (v - v is NaN), or no window
            return None
        if v < lo + tol:
            v = lo
        elif v > hi - tol:
            v = hi
        out.append(v)
    return out


@dataclass(slots=True)
class QpResult:
    u: list[float]  # the first move u_k, within the amplitude limits
    plan: Array | None  # the whole U the QP returned (None on the fallback path)
    status: QpStatus
    iterations: int  # DAQP iterations this tick, over every attempt
    exitflag: int  # DAQP's flag of the last attempt (0 when none ran)


def _finite_bound(x: float | Array) -> Array:
    """Infinite bounds as DAQP's own infinity, so that they survive a matrix product."""
    return np.clip(np.asarray(x, dtype=float), -_INF, _INF)


@dataclass(frozen=True)
class QpSettings:
    """How DAQP is run: the softened output rows' weight (1/rho_soft, ``MpcQp._model``),
    its iteration limit per solve, and whether a solve starts from the last working set."""

    rho_soft: float = 1e-6
    iter_limit: int = 1000
    warm_start: bool = True


DEFAULT_SETTINGS = QpSettings()


def _checked_problem(hess: Array, g: Array, m: int, limits: Limits) -> tuple[Array, Array]:
    """(Hq, G) as float arrays, their sizes consistent with m inputs and the limits, Hq
    positive definite."""
    hess = np.ascontiguousarray(hess, dtype=float)
    g = np.asarray(g, dtype=float)
    nv = hess.shape[0]
    if hess.shape != (nv, nv) or g.ndim != 2 or g.shape[1] != nv or nv % m:
        raise ValueError(f"inconsistent QP sizes: hess {hess.shape}, g {g.shape}, m {m}")
    if limits.m != m:
        raise ValueError(f"the limits are for {limits.m} inputs, the QP for {m}")
    if g.shape[0] % limits.n:
        raise ValueError(
            f"g has {g.shape[0]} rows, not a whole number of steps of {limits.n} outputs"
        )
    try:
        np.linalg.cholesky(hess)
    except np.linalg.LinAlgError:
        raise ValueError("the QP's Hessian is not positive definite") from None
    return hess, g


class MpcQp:
    """The QP of §6.4.5 for a positional-input prediction Y = G U + f.

    ``hess`` is Hq (m·Nu square, positive definite), ``g`` the dynamic matrix (one row per
    predicted step, m·Nu columns), ``limits`` the constraints. ``solve`` takes the tick's
    linear term h, the free response f (one per row of g), the applied input u_(k-1) and
    the unconstrained move to fall back on. A caller that computes h and f as affine maps
    of one vector z can have the bounds as maps of z too (``affine_bounds``), compute all
    of them with one product and call ``solve_fast``.

    Constraint order (DAQP's): the amplitude bounds of every move (simple bounds), then
    the rate rows (move 0 first, against u_(k-1)), then the output rows.
    """

    def __init__(
        self,
        hess: Array,
        g: Array,
        m: int,
        limits: Limits,
        settings: QpSettings = DEFAULT_SETTINGS,
    ) -> None:
        hess, g = _checked_problem(hess, g, m, limits)
        nv = hess.shape[0]
        self.m = m
        self.nu = nv // m
        self.limits = limits
        self.settings = settings
        self._hess = hess
        self._hinv = np.linalg.inv(hess)
        self._lo = limits.u_min.tolist()
        self._hi = limits.u_max.tolist()
        self._du = limits.du_max.tolist()
        # Simple bounds: the amplitude limits of every move; then the general rows.
        self._ms = nv if limits.has_amplitude else 0
        rate_rows = self._rate_rows(nv)
        self._output_rows(g)
        a_rows = [*rate_rows, *self._g_out]
        self._a = np.ascontiguousarray(np.array(a_rows, dtype=float).reshape(len(a_rows), nv))
        self._r0 = self._ms
        self._o0 = self._ms + self._n_rate
        self._constant_bounds(self._o0 + self._n_out)
        self._chan = self._channels()
        self._sense_hard = np.zeros(self._bu.size, dtype=np.intc)
        self._sense_soft = np.zeros(self._bu.size, dtype=np.intc)
        self._sense_soft[self._o0 :] = _SOFT
        self._hard: daqp.Model | None
        self._soft: daqp.Model | None
        self.reset()

    def _rate_rows(self, nv: int) -> list[Array]:
        """Rows u_i,(k+j) - u_i,(k+j-1) of the rate-limited inputs i, move by move (move 0
        against u_(k-1), which enters through the bounds)."""
        m = self.m
        self._rate_ch = [int(i) for i in np.flatnonzero(np.isfinite(self.limits.du_max))]
        rows = []
        for j in range(self.nu):
            for i in self._rate_ch:
                row = np.zeros(nv)
                row[j * m + i] = 1.0
                if j:
                    row[(j - 1) * m + i] = -1.0
                rows.append(row)
        self._n_rate = len(rows)
        return rows

    def _output_rows(self, g: Array) -> None:
        """The predicted steps some input move reaches, of outputs with a limit: their G
        rows, their limits (DAQP's infinity for a missing side) and how to pick their free
        response."""
        limits = self.limits
        out_of_row = np.arange(g.shape[0]) % limits.n
        limited = np.isfinite(limits.y_min) | np.isfinite(limits.y_max)
        if limits.has_output:
            scale = float(np.max(np.abs(g), initial=0.0))
            reach = np.max(np.abs(g), axis=1) > _ZERO_ROW * max(scale, 1e-300)
            self._out_rows = np.flatnonzero(reach & limited[out_of_row])
        else:
            self._out_rows = np.zeros(0, dtype=int)
        rows = self._out_rows
        self._y_hi_rows = _finite_bound(limits.y_max[out_of_row[rows]])
        self._y_lo_rows = _finite_bound(limits.y_min[out_of_row[rows]])
        self._g_out = np.ascontiguousarray(g[rows])
        self._n_out = int(rows.size)
        # Which output rows have an upper (lower) limit; the others keep DAQP's infinity.
        self._y_hi_finite = self._y_hi_rows < _INF
        self._y_lo_finite = self._y_lo_rows > -_INF
        contiguous = bool(rows.size) and np.array_equal(
            rows, np.arange(rows[0], rows[0] + rows.size)
        )
        self._out_sel: slice | Array = (
            slice(int(rows[0]), int(rows[0]) + int(rows.size)) if contiguous else rows
        )

    def _constant_bounds(self, n_c: int) -> None:
        """The bounds' constant parts; each tick changes move 0's rate rows and the outputs."""
        limits = self.limits
        self._bu = np.zeros(n_c)
        self._bl = np.zeros(n_c)
        if self._ms:
            self._bu[: self._ms] = _finite_bound(np.tile(limits.u_max, self.nu))
            self._bl[: self._ms] = _finite_bound(np.tile(limits.u_min, self.nu))
        du_rows = np.tile(limits.du_max[self._rate_ch], self.nu)
        self._bu[self._r0 : self._o0] = du_rows
        self._bl[self._r0 : self._o0] = -du_rows
        self._bu[self._o0 :] = self._y_hi_rows
        self._bl[self._o0 :] = self._y_lo_rows
        self._const_bu = self._bu.copy()
        self._const_bl = self._bl.copy()

    def _channels(self) -> list[tuple[float, float, float, float]]:
        """Per input: its range, its rate and the distance below which a solved move is
        put on an edge of its window (``_window``)."""
        chan = []
        for i in range(self.m):
            finite = [abs(v) for v in (self._lo[i], self._hi[i], self._du[i]) if math.isfinite(v)]
            chan.append((self._lo[i], self._hi[i], self._du[i], _SNAP * max([1.0, *finite])))
        return chan

    @property
    def n_constraints(self) -> int:
        return int(self._bu.size)

    @property
    def n_output_rows(self) -> int:
        return self._n_out

    def _model(self, sense: Array) -> daqp.Model:
        model = daqp.Model()
        # The Hessian is positive definite (checked): no proximal iterations.
        model.settings = {
            "eps_prox": 0.0,
            "iter_limit": self.settings.iter_limit,
            "rho_soft": self.settings.rho_soft,
        }
        flag, _ = model.setup(
            self._hess,
            np.zeros(self._hess.shape[0]),
            self._a,
            self._const_bu.copy(),
            self._const_bl.copy(),
            sense.copy(),
        )
        if flag < 0:
            raise ValueError(f"DAQP could not set up the QP (exit flag {flag})")
        if np.any(sense & _SOFT):
            # The soft rows' weight in the problem's own units (an output's), the same
            # for every row. DAQP's rho_soft setting alone applies in its normalised
            # form, where each row is scaled by its norm after the Hessian factor: rows
            # that a nearly singular Hessian (lambda = 0) makes long would then be let
            # off far more lightly than others, and the softened move can heat a
            # chamber that is already above its limit.
            rho = np.where(sense & _SOFT, self.settings.rho_soft, 0.0)
            model.soft_weights(rho_l=rho, rho_u=rho.copy())
        return model

    def reset(self) -> None:
        """Fresh workspaces: the next solve starts cold, as in a new instance."""
        # With no limit at all there is nothing for DAQP to do (and it takes no empty
        # constraint set): the unconstrained minimiser -Hq^-1 h is the solution.
        self._hard = self._model(self._sense_hard) if self._bu.size else None
        self._soft = self._model(self._sense_soft) if self._n_out else None
        # Whether the next solve starts from no working set: after a failure, and
        # always without warm starts (a fresh workspace is cold already).
        self._always_cold = not self.settings.warm_start
        self._cold_hard = self._always_cold
        self._cold_soft = self._always_cold
        # The last solve's outcome (see ``solve_fast``).
        self.plan: Array | None = None
        self.status = QpStatus.OPTIMAL
        self.iterations = 0
        self.exitflag = 0

    def affine_bounds(self, free_z: Array, u_prev_z: Array, one_z: Array) -> tuple[Array, Array]:
        """(upper, lower) as matrices of z, given the free response (rows of g), u_(k-1)
        (m rows) and the constant 1 (a row) as maps of z."""
        nz = one_z.size
        bu = np.outer(self._const_bu, one_z)
        bl = np.outer(self._const_bl, one_z)
        for k, i in enumerate(self._rate_ch):
            bu[self._r0 + k] += u_prev_z[i]
            bl[self._r0 + k] += u_prev_z[i]
        f_out = np.asarray(free_z, dtype=float).reshape(-1, nz)[self._out_rows]
        bu[self._o0 :][self._y_hi_finite] -= f_out[self._y_hi_finite]
        bl[self._o0 :][self._y_lo_finite] -= f_out[self._y_lo_finite]
        return bu, bl

    def bounds(self, free: Array, u_prev: Sequence[float]) -> tuple[Array, Array]:
        """(upper, lower) of every constraint for this tick (writes the internal buffers)."""
        bu, bl = self._bu, self._bl
        r0 = self._r0
        for k, i in enumerate(self._rate_ch):
            d = self._du[i]
            bu[r0 + k] = u_prev[i] + d
            bl[r0 + k] = u_prev[i] - d
        if self._n_out:
            # An infinite side stays at DAQP's infinity (1e30 less f is 1e30 in doubles
            # for any f a model predicts).
            f = free[self._out_sel]
            o0 = self._o0
            np.subtract(self._y_hi_rows, f, out=bu[o0:])
            np.subtract(self._y_lo_rows, f, out=bl[o0:])
        return bu, bl

    def solve(self, h: Array, free: Array, u_prev: Array, fallback: Array) -> QpResult:
        """The move for this tick, by the first path of the module docstring that works."""
        up: list[float] = np.asarray(u_prev, dtype=float).tolist()
        bu, bl = self.bounds(free, up)
        u = self.solve_fast(np.ascontiguousarray(h, dtype=float), bu, bl, up, fallback)
        return QpResult(u, self.plan, self.status, self.iterations, self.exitflag)

    def solve_fast(
        self, h: Array, bu: Array, bl: Array, u_prev: list[float], fallback: Array
    ) -> list[float]:
        """``solve`` with the bounds already computed (contiguous float arrays, which DAQP
        reads in place), returning only the move; the plan, the path, the iterations and
        DAQP's flag are left in ``plan``, ``status``, ``iterations`` and ``exitflag``. (No
        result object is made: this runs every tick.)"""
        hard = self._hard
        if hard is None:
            x = -(self._hinv @ h)
            self.plan, self.status, self.iterations, self.exitflag = x, QpStatus.OPTIMAL, 0, 0
            return _finish(x[: self.m].tolist(), u_prev, self._lo, self._hi, self._du)
        if self._cold_hard:
            hard.update(f=h, bupper=bu, blower=bl, sense=self._sense_hard.copy())
        else:
            hard.update(f=h, bupper=bu, blower=bl)
        x, _, flag, info = hard.solve()
        iters: int = info["iterations"]
        if flag == _EXIT_OPTIMAL:
            u = _window(x[: self.m].tolist(), u_prev, self._chan)
            if u is not None:
                self._cold_hard = self._always_cold
                self.plan = x
                self.status = _OPTIMAL
                self.iterations = iters
                self.exitflag = flag
                return u
        return self._retry(h, bu, bl, u_prev, fallback, iters, flag)

    def _retry(
        self,
        h: Array,
        bu: Array,
        bl: Array,
        u_prev: list[float],
        fallback: Array,
        iters: int,
        flag: int,
    ) -> list[float]:
        """The hard QP failed: the softened one, then the clipped fallback."""
        self._cold_hard = True
        soft = self._soft
        if soft is not None:
            if self._cold_soft:
                soft.update(f=h, bupper=bu, blower=bl, sense=self._sense_soft.copy())
            else:
                soft.update(f=h, bupper=bu, blower=bl)
            x, _, flag, info = soft.solve()
            iters += int(info["iterations"])
            if flag in (_EXIT_OPTIMAL, _EXIT_SOFT_OPTIMAL):
                u = _window(x[: self.m].tolist(), u_prev, self._chan)
                if u is not None:
                    self._cold_soft = self._always_cold
                    self.plan, self.status = x, QpStatus.SOFTENED
                    self.iterations, self.exitflag = int(iters), int(flag)
                    return u
            self._cold_soft = True
        self.plan, self.status = None, QpStatus.FALLBACK
        self.iterations, self.exitflag = int(iters), int(flag)
        return _finish(
            np.asarray(fallback, dtype=float).tolist(), u_prev, self._lo, self._hi, self._du
        )

    def matrices(self) -> tuple[Array, Array, int]:
        """(Hq, A, ms) as DAQP holds them (copies): the Hessian, the general constraint
        rows and the number of simple bounds, for ``AffineQp.problem``."""
        return self._hess.copy(), self._a.copy(), self._ms


@dataclass(frozen=True)
class TickMaps:
    """The affine maps of z that one constrained tick evaluates (``AffineQp``).

    state_z: the new carried state; h_z: the QP's linear term; free_z: the free response
    (one row per row of g); u_prev_z: u_(k-1) (m rows); one_z: the constant 1 (a row that
    picks it); unc_z: the unconstrained move to fall back on; extra_z: rows reported
    beside the move (a prediction, an innovation).
    """

    state_z: Array
    h_z: Array
    free_z: Array
    u_prev_z: Array
    one_z: Array
    unc_z: Array
    extra_z: Array


class AffineQp:
    """A constrained predictive controller's tick: one matrix-vector product, one QP.

    Everything a tick needs is an affine map of one vector z that the controller fills:
    z = [carried state (ns); the tick's inputs (applied input, measurement, reference,
    ...); 1]. The maps are stacked at design time, z's own successor first,

        [z_next; h; upper bounds; lower bounds; unconstrained move; extra rows] = T z,

    where z_next is the new carried state followed by zeros for the inputs and the 1
    again (``state_z`` gives the state rows, ``one_z`` the constant's). The product is
    written into the other of two buffers, which then holds both this tick's results
    (DAQP reads h and the bounds where they lie) and the next tick's z: nothing is copied.
    """

    def __init__(self, qp: MpcQp, maps: TickMaps) -> None:
        one_z = maps.one_z
        nz = one_z.size
        ns = maps.state_z.shape[0]
        i1 = int(np.flatnonzero(one_z)[0])
        if one_z[i1] != 1.0 or np.count_nonzero(one_z) != 1:
            raise ValueError("one_z must pick the constant entry of z")
        next_z = np.zeros((nz, nz))
        next_z[:ns] = maps.state_z
        next_z[i1, i1] = 1.0
        bu_z, bl_z = qp.affine_bounds(maps.free_z, maps.u_prev_z, one_z)
        blocks = [next_z, maps.h_z, bu_z, bl_z, maps.unc_z, maps.extra_z]
        self.qp = qp
        self._t = np.ascontiguousarray(np.vstack(blocks))
        edges = np.cumsum([0] + [b.shape[0] for b in blocks])
        self._bufs = (np.zeros(self._t.shape[0]), np.zeros(self._t.shape[0]))
        # Per buffer: views of z, its state, h, the bounds, the unconstrained move, extras.
        self._views = tuple(
            (buf[:nz], buf[:ns], *(buf[int(a) : int(b)] for a, b in itertools.pairwise(edges[1:])))
            for buf in self._bufs
        )
        self._i1 = i1
        self._cur = 0
        m = maps.u_prev_z.shape[0]
        self._u_keys = channel_keys("u_c", m)
        self._unc_keys = channel_keys("u_unc", m)
        self.z: Array = self._views[0][0]
        self.u: list[float] = []

    # The views of the current buffer: what the last step computed (``z``, this tick's
    # z to fill, is an attribute: it is read every tick).
    @property
    def state(self) -> Array:
        return self._views[self._cur][1]

    @property
    def unc(self) -> Array:
        return self._views[self._cur][5]

    @property
    def extra(self) -> Array:
        return self._views[self._cur][6]

    def problem(self) -> tuple[Array, Array, Array, Array, Array, int]:
        """(Hq, A, h, upper, lower, ms) of the last step, as DAQP received them (copies;
        before any step, h = 0 and the bounds' constant parts): for benchmarks and
        diagnosis."""
        hess, a, ms = self.qp.matrices()
        _, _, h, bu, bl, _, _ = self._views[self._cur]
        return hess, a, h.copy(), bu.copy(), bl.copy(), ms

    def reset(self, state: Array, u0: Array) -> None:
        """Fresh workspaces, z at the given carried state, the unconstrained move at u0."""
        self.qp.reset()
        for buf in self._bufs:
            buf[:] = 0.0
            buf[self._i1] = 1.0
        self._cur = 0
        self.z = self._views[0][0]
        self._views[0][3][:] = self.qp._const_bu
        self._views[0][4][:] = self.qp._const_bl
        self.state[:] = state
        self.unc[:] = u0
        self.u = np.asarray(u0, dtype=float).tolist()

    def step(self, u_prev: list[float]) -> list[float]:
        """The move for the z the caller has filled (``self.z``); afterwards the views
        show this tick's results and the next tick's z."""
        nxt = 1 - self._cur
        np.dot(self._t, self.z, out=self._bufs[nxt])
        self._cur = nxt
        z, _, h, bu, bl, unc, _ = self._views[nxt]
        self.z = z
        u = self.qp.solve_fast(h, bu, bl, u_prev, unc)
        self.u = u
        return u

    def snapshot(self) -> dict[str, float]:
        """The move as ``u_c`` (``u_c_j``), the unconstrained move as ``u_unc`` (``u_unc_j``)
        and the path."""
        q = self.qp
        snap = {k: float(v) for k, v in zip(self._u_keys, self.u, strict=True)}
        snap.update(zip(self._unc_keys, self.unc.tolist(), strict=True))
        snap["qp_status"] = float(q.status)
        snap["qp_iter"] = float(q.iterations)
        snap["qp_exitflag"] = float(q.exitflag)
        return snap


__all__ = [
    "DEFAULT_SETTINGS",
    "AffineQp",
    "Limits",
    "MpcQp",
    "QpResult",
    "QpSettings",
    "QpStatus",
    "TickMaps",
]
