"""GPC-based mid-ranging control (GPC-MR), thesis chapter 6, and its constrained form.

One output y, m inputs (two for GPC-MR: u1 the cheap input, u2 the expensive one whose
steady state is pushed to a reference u2_ref), each with its own dead time.

Prediction model (6.13)-(6.15). The row of sampled elements P_j = N_j z^-d_j / D_j (N_j in
z^-1 with N_j[0] = 0) is put over a common denominator A (the least common multiple of the
D_j), B_j = N_j z^-d_j A / D_j (``carima.output_row``, shared with GPC-DTC), and written as
the CARIMA model with positional inputs

    Ã y_k = Σ_j B̃_j u_j,k + C e_k,   Ã = Δ A,  B̃_j = Δ B_j,  Δ = 1 - z^-1      (6.13)

whose observable canonical form, the dead times being leading zeros of B̃_j, is

    x_(k+1) = Ã x_k + Σ_j B̃_j u_j,k + D e_k,   y_k = H x_k + e_k               (6.14)
    Ã = [-ã | I; 0],  B̃_j = [b̃_j,1 .. b̃_j,n]',  D = [c_i - ã_i]',  H = [1 0 .. 0]  (6.15)

n = max(deg Ã, deg B̃_j, deg C). With C = 1 (the default) the observer is deadbeat and the
predictions are those of the textbook GPC. The state is estimated by the model itself,
driven by the applied inputs: x_k = s_(k-1) + B̃ u_(k-1), e_k = y_k - H x_k, and

    s_k = Ã x_k + D e_k                     (the state at k+1 less the effect of u_k)

Output predictions (6.16)-(6.18), over the window i = N1 .. N2 (N1 = 1, N2 = N for
GPC-MR, as in (6.16)):

    ŷ_(k+i) = H Ã^(i-1) s_k + Σ_(j=0..i-1) H Ã^(i-1-j) B̃ u_(k+j),   i.e.   Y = G U + f,

f = F s_k, F = [H Ã^(i-1)]_i; the inputs are held after the control horizon Nu
(u_(k+j) = u_(k+Nu-1) for j >= Nu), so G's last block column sums the remaining Markov
parameters H Ã^(l-1) B̃. U = [u_k; ...; u_(k+Nu-1)], move by move (u_(k+j) in R^m). F and G
come from ``carima.prediction_matrices`` (positional moves), the builder GPC-DTC uses.

Cost (6.19)-(6.22), W = r_k·1 (the future reference held at r_k, docs/contract.md §2):

    J = (Y - W)' Q (Y - W) + Σ_j (ΔU_j)' R_Δj ΔU_j + Σ_j (U_j - U_ref,j)' R_uj (U_j - U_ref,j)

with ΔU = Md U - E0 u_(k-1) (Md the block difference matrix M of (6.20), E0 = [I 0 ..]'),
Q = q I. GPC-MR is R_Δ = (r1, 0), R_u = (0, r2), U_ref = (., u2_ref): Δu1 weighted by r1,
u2 - u2_ref by r2 (6.19). The plain two-input GPC of (6.8) is R_Δ = (λ1, λ2), R_u = 0
(the thesis's comparison uses R = diag(0, 0.1)), the SISO GPC R_Δ = λ, window d+1 .. d+N.
Substituting Y:

    J = U' Hq U + 2 h' U + const,   Hq = G'QG + Md'R_Δ Md + R_u                 (6.21)
    h = G'Q (f - W) - Md'R_Δ E0 u_(k-1) - R_u U_ref     (the thesis's V is the last two)

(``carima.positional_cost``, which the constrained GPC-DTC shares).

Unconstrained law (6.23)-(6.25): U* = -Hq^-1 h, of which the first move is applied:

    u_k = K_r r_k - K_F x_k - K_E e_k + K_p u_(k-1) + K_ur u_ref                 (6.25)
    K = [Hq^-1]_(first m rows),  K_r = K G'Q 1,  K_F = K G'Q F Ã,  K_E = K G'Q F D,
    K_p = K Md'R_Δ E0,  K_ur = K R_u [I; I; ..]

(signs as they follow from (6.23); for GPC-MR only the u1 column of K_p and the u2
column of K_ur are non-zero). Saturation-aware (``GpcMr``): the observer and Δu are
driven by u_applied, the input the actuators delivered, and the request is clipped to
[u_min, u_max]; a saturated input therefore never winds up a model state.

Constrained case (§6.4.5, ``qp_form`` run by ``predictive.ConstrainedPredictive``):
minimise (6.21) subject to the amplitude, rate and output limits each tick, by the QP
layer of controllers/qp.py (DAQP, warm-started, output limits softened when infeasible,
the clipped unconstrained move as the last resort); see that module for the defined fallback order.

Every step is one affine map of z = [s_(k-1); u_(k-1); y_k; r_k; 1]: the new s_k, the
innovation e_k and either the request (6.25) or the QP's linear term h and free response
f, composed at design time into one matrix.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers import carima, poly
from controllers.arrays import floats, per_channel
from controllers.base import channel_keys
from controllers.predictive import QpForm
from controllers.qp import TickMaps

Array = np.ndarray
Element = carima.Element

# ----------------------------------------------------------------------- prediction model


@dataclass(frozen=True)
class PredictionModel:
    """(6.14)-(6.15) for one output and m inputs; vectors indexed 1..n as a[0..n-1]."""

    a_tilde: Array  # Ã(z^-1) = Δ A, ascending z^-1 from 1
    b_tilde: tuple[Array, ...]  # B̃_j(z^-1) = Δ B_j, dead time included, [0] = 0
    c: Array  # C(z^-1), [0] = 1
    delays: tuple[int, ...]  # d_j, samples (beyond the hold's one)
    am: Array  # Ã, n x n
    bm: Array  # B̃, n x m
    dv: Array  # D, n

    @property
    def n(self) -> int:
        return int(self.am.shape[0])

    @property
    def m(self) -> int:
        return int(self.bm.shape[1])

    def steady_state(self, y0: float, u0: Array) -> Array:
        """x with x = Ã x + B̃ u0 and H x = y0: x_i = Σ_(l>=i) (-ã_l y0 + Σ_j b̃_j,l u0_j)."""
        col = self.am[:, 0] * y0 + self.bm @ u0  # am[:, 0] = -ã
        return np.cumsum(col[::-1])[::-1]


def _checked(elements: Sequence[Element]) -> list[Element]:
    """The elements with D_j[0] = 1, each refused with its input's number when it cannot
    be a GPC-MR input (not finite, not strictly causal, no effect, a bad delay)."""
    if not elements:
        raise ValueError("the model needs at least one input")
    out: list[Element] = []
    for j, (num, den, d) in enumerate(elements):
        nj = poly.trim(np.asarray(num, dtype=float))
        dj = poly.trim(np.asarray(den, dtype=float))
        if not (np.all(np.isfinite(nj)) and np.all(np.isfinite(dj))):
            raise ValueError(f"input {j + 1}: coefficients must be finite")
        if dj[0] == 0.0:
            raise ValueError(f"input {j + 1}: the denominator needs a non-zero z^0 term")
        nj, dj = nj / dj[0], dj / dj[0]
        if nj[0] != 0.0:
            raise ValueError(f"input {j + 1}: the numerator has a z^0 term (not strictly causal)")
        if not np.any(nj):
            raise ValueError(f"input {j + 1}: the numerator is zero (the input has no effect)")
        if int(d) != d or d < 0:
            raise ValueError(f"input {j + 1}: the delay must be a whole number of samples >= 0")
        out.append((nj, dj, int(d)))
    return out


def prediction_model(
    elements: Sequence[Element], c: Sequence[float] | None = None
) -> PredictionModel:
    """The observer form (6.14) of the row [N_j z^-d_j / D_j]_j (ascending z^-1 arrays):
    ``carima.output_row``'s A and z^-d_j B_j, times Δ, in ``carima.observable_form``."""
    checked = _checked(elements)
    row = carima.output_row(checked)
    delta = np.array([1.0, -1.0])
    a_t = row.a_tilde
    b_t = [poly.mul(delta, b) for b in row.beta_num]
    cc = np.array([1.0]) if c is None else poly.trim(np.asarray(c, dtype=float))
    if cc[0] != 1.0:
        raise ValueError("the observer polynomial C must start with 1")
    if cc.size > 1 and np.any(np.abs(poly.roots(cc)) >= 1.0):
        raise ValueError("the roots of C (the observer poles) must lie inside the unit circle")
    n = max(a_t.size - 1, max(b.size for b in b_t) - 1, cc.size - 1)
    am, bm = carima.observable_form(a_t, b_t, n)
    dv = carima.observer_column(cc, a_t, n)
    delays = tuple(d for _, _, d in checked)
    return PredictionModel(a_t, tuple(b_t), cc, delays, am, bm, dv)


def state_size(elements: Sequence[Element]) -> int:
    """n of ``prediction_model(elements)`` (C = 1), without building the model.

    n = max(deg Ã, max_j deg B̃_j) with deg Ã = deg A + 1 and deg B̃_j = 1 + deg z^-d_j B_j
    (``carima.row_degrees``: only A is computed, so sizing is cheap however long the dead
    times; the model itself is O(n²)).
    """
    if not elements:
        raise ValueError("the model needs at least one input")
    deg = carima.row_degrees(elements)
    if deg is None:  # no input has an effect: ``prediction_model`` says which
        return 1
    deg_a, deg_b, _ = deg
    return max(deg_a + 1, deg_b + 1, 1)


def design_bytes(
    states: int,
    m: int,
    rows: int,
    last: int,
    control_horizon: int,
    *,
    qp: bool = False,
    output_rows: int = 0,
) -> int:
    """An upper estimate of the memory ``predictive_design``, the controller (``GpcMr``,
    or its constrained form with ``qp``) and ``as_dict`` take at their peak, in bytes.

    n = states (``state_size``), m inputs, rows = N2 - N1 + 1 predicted steps, last = N2,
    Nu the control horizon; M = m Nu moves, nz = n + m + 3 entries of z. What grows, in
    floats: the observer's Ã (n², dense although companion) and the step's maps of z
    (s_z and its products, 3 n·nz); F (rows·n), G (rows·M) and the Markov parameters
    (2 last·m); the free response f_z with W and their difference (3 rows·nz); the cost's
    M x M matrices (7 M²); with ``qp``, the QP's tick matrix ((nz + M + 2 n_c)·nz, n_c
    constraints: moves, rates and the ``output_rows`` predicted steps under an output
    limit that some input reaches) beside the constraint rows. The peak is the largest
    phase, with a quarter added for what the count leaves out (temporaries, headers, the
    printed design).
    """
    n, mm = max(int(states), 1), max(int(m), 1)
    ny, n2, nu = max(int(rows), 1), max(int(last), 1), max(int(control_horizon), 1)
    moves, nz = mm * nu, n + mm + 3
    kept = n * n + ny * (n + moves + nz) + moves * moves + (moves + n + mm) * nz
    build = (
        n * n + 2 * (n2 + 1) * mm + ny * (n + 2 * moves) + 7 * moves * moves + 4 * n * nz
        + 3 * ny * nz
    )  # fmt: skip
    phases = [build, kept + (n + mm + 1) * nz]
    if qp:
        n_out = max(int(output_rows), 0)
        n_c = 2 * moves + n_out
        qp_tick = (nz + moves + 2 * n_c + mm + 1) * nz
        phases.append(
            kept + 2 * moves * moves + 2 * ny * moves + 2 * n_out * moves + nz * nz
            + 2 * n_c * nz + 3 * n_out * nz + qp_tick
        )  # fmt: skip
    return int(1.25 * 8 * max(phases)) + (64 << 10)


# ------------------------------------------------------------------------------ design


@dataclass(frozen=True)
class PredictiveDesign:
    """A designed controller: the model, the prediction matrices, the cost and the gains."""

    kind: str  # "gpc-mr", "gpc2" or "gpc"
    model: PredictionModel
    first: int  # N1: the first predicted step
    last: int  # N2: the last
    control_horizon: int  # Nu
    q: float
    r_du: Array  # weight on Δu_j, one per input
    r_u: Array  # weight on u_j - u_ref_j, one per input
    u_ref: Array
    f: Array  # F, (N2 - N1 + 1) x n: the free response from s_k
    g: Array  # G, (N2 - N1 + 1) x m·Nu   (6.18)
    hess: Array  # Hq = G'QG + Md'R_Δ Md + R_u   (6.21)
    h_z: Array  # h as a map of z = [s_(k-1); u_(k-1); y_k; r_k; 1]
    s_z: Array  # s_k as a map of z
    e_z: Array  # e_k as a map of z
    f_z: Array  # f as a map of z
    u_z: Array  # the unconstrained first move (6.25) as a map of z
    k_r: Array  # (6.25), m
    k_f: Array  # m x n
    k_e: Array  # m
    k_p: Array  # m x m, on u_(k-1)
    k_ur: Array  # m x m, on u_ref

    @property
    def m(self) -> int:
        return self.model.m

    @property
    def n(self) -> int:
        return self.model.n

    @property
    def horizon(self) -> int:
        return self.last - self.first + 1

    def as_dict(self) -> dict[str, Any]:
        mdl = self.model
        out: dict[str, Any] = {
            "type": self.kind,
            "window": [self.first, self.last],
            "control_horizon": self.control_horizon,
            "delay_steps": list(mdl.delays),
            "q": self.q,
            "r_du": floats(self.r_du),
            "r_u": floats(self.r_u),
            "u_ref": floats(self.u_ref),
            "model": {
                "a": floats(mdl.a_tilde),
                "b": [floats(b) for b in mdl.b_tilde],
                "c": floats(mdl.c),
            },
            "gains": {
                "k_r": floats(self.k_r),
                "k_f": [floats(row) for row in self.k_f],
                "k_e": floats(self.k_e),
                "k_p": [floats(row) for row in self.k_p],
                "k_ur": [floats(row) for row in self.k_ur],
            },
        }
        if self.kind == "gpc-mr":
            out.update(
                horizon=self.last,
                r1=float(self.r_du[0]),
                r2=float(self.r_u[1]),
                u2_ref=float(self.u_ref[1]),
            )
        return out


def _weights(value: float | Sequence[float], m: int, name: str) -> Array:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size == 1:
        arr = np.full(m, float(arr[0]))
    if arr.size != m:
        raise ValueError(f"{name} needs 1 or {m} values, got {arr.size}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"{name} must be finite and >= 0")
    return arr


def _window(first: int, last: int, control_horizon: int) -> tuple[int, int]:
    """(Nu, N2 - N1 + 1) of a valid prediction window and control horizon."""
    nu = int(control_horizon)
    if not (isinstance(first, int | np.integer) and isinstance(last, int | np.integer)):
        raise ValueError("the prediction window must be whole numbers of samples")
    if not 1 <= first <= last:
        raise ValueError(f"the prediction window {first}..{last} must satisfy 1 <= N1 <= N2")
    ny = last - first + 1
    if nu != control_horizon or not 1 <= nu <= ny:
        raise ValueError(f"control_horizon must be a whole number in 1..{ny} (the horizon)")
    return nu, ny


def _check_positive_definite(hess: Array) -> None:
    try:
        np.linalg.cholesky(hess)
    except np.linalg.LinAlgError:
        raise ValueError(
            "the cost is not positive definite: some input move changes neither the "
            "predicted output nor a weighted term (lengthen the horizon, shorten "
            "control_horizon or add a weight on that input)"
        ) from None


def _tuning(
    q: float,
    r_du: float | Sequence[float],
    r_u: float | Sequence[float],
    u_ref: float | Sequence[float],
    m: int,
) -> tuple[Array, Array, Array]:
    """(R_Δ, R_u, u_ref), one value per input, of a valid tuning."""
    if not (math.isfinite(q) and q > 0):
        raise ValueError("q must be positive")
    rd = _weights(r_du, m, "r_du")
    ru = _weights(r_u, m, "r_u")
    uref = np.asarray(u_ref, dtype=float).reshape(-1)
    uref = np.full(m, float(uref[0])) if uref.size == 1 else uref
    if uref.size != m or not np.all(np.isfinite(uref)):
        raise ValueError(f"u_ref needs 1 or {m} finite values")
    return rd, ru, uref


def _tick_maps(
    mdl: PredictionModel, f: Array, cost: carima.PositionalCost, u_ref_z: Array
) -> tuple[Array, Array, Array, Array]:
    """(s_z, e_z, f_z, h_z): s_k, e_k, the free response f = F s_k and h of (6.21) as
    affine maps of z = [s_(k-1) (n); u_(k-1) (m); y_k; r_k; 1]; u_ref_z = R_u U_ref."""
    n, m = mdl.n, mdl.m
    nz = n + m + 3
    iu, iy, ir, i1 = n, n + m, n + m + 1, n + m + 2
    x_z = np.zeros((n, nz))  # x_k = s_(k-1) + B̃ u_(k-1)
    x_z[:, :n] = np.eye(n)
    x_z[:, iu:iy] = mdl.bm
    e_z = -x_z[0].copy()  # e_k = y_k - H x_k
    e_z[iy] += 1.0
    s_z = mdl.am @ x_z + np.outer(mdl.dv, e_z)  # s_k = Ã x_k + D e_k
    f_z = f @ s_z
    w_z = np.zeros((f.shape[0], nz))  # W = r_k 1
    w_z[:, ir] = 1.0
    up_z = np.zeros((m, nz))
    up_z[:, iu:iy] = np.eye(m)
    one_z = np.zeros(nz)
    one_z[i1] = 1.0
    h_z = cost.linear_term(f_z, w_z, up_z) - np.outer(u_ref_z, one_z)
    return s_z, e_z, f_z, h_z


def predictive_design(
    elements: Sequence[Element],
    *,
    first: int,
    last: int,
    control_horizon: int,
    q: float = 1.0,
    r_du: float | Sequence[float] = 0.0,
    r_u: float | Sequence[float] = 0.0,
    u_ref: float | Sequence[float] = 0.0,
    c: Sequence[float] | None = None,
    kind: str = "gpc-mr",
) -> PredictiveDesign:
    """The general design behind ``design``, ``design_gpc2`` and ``design_gpc``, in the
    order of the module docstring: the model (6.14), the predictions (6.16)-(6.18), the
    cost (6.21), the tick's maps of z and the gains of (6.25)."""
    mdl = prediction_model(elements, c)
    n, m = mdl.n, mdl.m
    nu, ny = _window(first, last, control_horizon)
    rd, ru, uref = _tuning(q, r_du, r_u, u_ref, m)
    h = np.zeros((1, n))
    h[0, 0] = 1.0
    pred = carima.prediction_matrices(mdl.am, mdl.bm, h, last, nu, first=first, positional=True)
    f, g = pred.f_bar, pred.g
    cost = carima.positional_cost(g, np.full(ny, float(q)), rd, ru)
    _check_positive_definite(cost.hess)
    k = np.linalg.solve(cost.hess, np.eye(m * nu))[:m]
    tile = np.tile(np.eye(m), (nu, 1))  # U_ref = tile @ u_ref
    s_z, e_z, f_z, h_z = _tick_maps(mdl, f, cost, cost.r_l @ tile @ uref)
    gq = cost.gw  # q G'
    return PredictiveDesign(
        kind=kind,
        model=mdl,
        first=int(first),
        last=int(last),
        control_horizon=nu,
        q=float(q),
        r_du=rd,
        r_u=ru,
        u_ref=uref,
        f=f,
        g=g,
        hess=cost.hess,
        h_z=h_z,
        s_z=s_z,
        e_z=e_z,
        f_z=f_z,
        u_z=-k @ h_z,
        k_r=k @ gq @ np.ones(ny),
        k_f=k @ gq @ f @ mdl.am,
        k_e=k @ gq @ f @ mdl.dv,
        k_p=k @ cost.md.T @ cost.r_d @ cost.e0,
        k_ur=k @ cost.r_l @ tile,
    )


def design(
    elements: Sequence[Element],
    horizon: int,
    control_horizon: int,
    *,
    q: float = 1.0,
    r1: float = 0.0,
    r2: float = 0.1,
    u2_ref: float = 0.0,
    c: Sequence[float] | None = None,
) -> PredictiveDesign:
    """GPC-MR (6.19): elements = ((num, den, delay) of u1, of u2), predictions 1..N.

    u1 is the cheap input (Δu1 weighted by r1), u2 the expensive one (u2 - u2_ref weighted
    by r2). Thesis tunings: (6.26) N = 12, Nu = 5, r1 = 0, r2 = 0.1; the chamber (6.27)
    N = 20, Nu = 10, r1 = 0.5, r2 = 0.1, u2_ref = 0.
    """
    if len(elements) != 2:
        raise ValueError(f"gpc-mr needs a model with two inputs, got {len(elements)}")
    if not r2 > 0:
        raise ValueError("r2 must be positive: it is what drives u2 to u2_ref")
    return predictive_design(
        elements,
        first=1,
        last=int(horizon),
        control_horizon=control_horizon,
        q=q,
        r_du=(r1, 0.0),
        r_u=(0.0, r2),
        u_ref=(0.0, u2_ref),
        c=c,
        kind="gpc-mr",
    )


def design_gpc2(
    elements: Sequence[Element],
    horizon: int,
    control_horizon: int,
    *,
    q: float = 1.0,
    lambdas: Sequence[float] = (0.0, 0.1),
    c: Sequence[float] | None = None,
) -> PredictiveDesign:
    """The plain two-input GPC (6.8): Δu_j weighted by lambdas[j], predictions 1..N.

    The thesis's comparison for (6.26): N = 12, Nu = 1, R = diag(0, 0.1).
    """
    if len(elements) != 2:
        raise ValueError(f"the two-input GPC needs two inputs, got {len(elements)}")
    return predictive_design(
        elements,
        first=1,
        last=int(horizon),
        control_horizon=control_horizon,
        q=q,
        r_du=tuple(lambdas),
        c=c,
        kind="gpc2",
    )


def design_gpc(
    element: Element,
    horizon: int,
    control_horizon: int,
    *,
    lam: float,
    q: float = 1.0,
) -> PredictiveDesign:
    """The SISO GPC on the same observer (C = 1: the textbook predictor), for its QP form.

    As docs/contract.md §2's ``gpc``: predictions d+1 .. d+N, Δu weighted by lam.
    """
    d = int(element[2])
    return predictive_design(
        [element],
        first=d + 1,
        last=d + int(horizon),
        control_horizon=control_horizon,
        q=q,
        r_du=lam,
        kind="gpc",
    )


# -------------------------------------------------------------------------- controllers


def _rest(d: PredictiveDesign, y0: Array, u0: Array) -> tuple[Array, Array]:
    """(s_(k-1), u0) at rest at (y0, u0): x_k = s_(k-1) + B̃ u0 is the steady state."""
    y = float(np.asarray(y0, dtype=float).reshape(-1)[0])
    u = np.asarray(u0, dtype=float).reshape(-1)
    if u.size != d.m:
        raise ValueError(f"u0 needs {d.m} values, got {u.size}")
    return d.model.steady_state(y, u) - d.model.bm @ u, u


class GpcMr:
    """The unconstrained law (6.25), saturation-aware; 1-D arrays, y and r of size 1.

    The request is clipped to [u_min, u_max] (scalars or one per input); the observer
    and Δu are driven by ``u_applied``. Runs any design of this module.
    """

    def __init__(
        self,
        d: PredictiveDesign,
        ts: float,
        u_min: float | Sequence[float] | Array = -np.inf,
        u_max: float | Sequence[float] | Array = np.inf,
    ) -> None:
        if not ts > 0:
            raise ValueError("the sample time must be positive")
        self.ts = float(ts)
        self.design = d
        n, m = d.n, d.m
        self._n, self._m = n, m
        self._iu, self._iy, self._ir = n, n + m, n + m + 1
        # z = [s_(k-1) (n); u_(k-1) (m); y_k; r_k; 1]
        self._z = np.zeros(n + m + 3)
        self._z[n + m + 2] = 1.0
        self._e = 0.0
        self.u_min = per_channel(u_min, d.m, "u_min")
        self.u_max = per_channel(u_max, d.m, "u_max")
        if np.any(self.u_min >= self.u_max):
            raise ValueError("u_min must be below u_max for every input")
        # One matrix: rows s_k (n), the request (m), e_k (1).
        self._t = np.ascontiguousarray(np.vstack([d.s_z, d.u_z, d.e_z[None, :]]))
        self._req = np.zeros(d.m)
        self._keys = channel_keys("u_c", d.m)
        self.reset(np.zeros(1), np.zeros(d.m))

    def reset(self, y0: Array, u0: Array) -> None:
        """Steady state at (y0, u0); the next request is u0 when (y0, u0) is an equilibrium
        of the cost (for GPC-MR: u2_0 = u2_ref)."""
        s, u = _rest(self.design, y0, u0)
        self._z[: self._n] = s
        self._e = 0.0
        self._req = u.copy()

    def step(self, r: Array, y: Array, u_applied: Array) -> Array:
        z = self._z
        z[self._iu : self._iy] = u_applied
        z[self._iy] = y[0]
        z[self._ir] = r[0]
        out = self._t @ z
        n = self._n
        z[:n] = out[:n]
        req = out[n:-1]
        self._req = req
        self._e = float(out[-1])
        return np.minimum(np.maximum(req, self.u_min), self.u_max)

    def requested(self) -> Array:
        return np.array(self._req, dtype=float)

    def prediction(self) -> Array | None:
        return None

    def snapshot(self) -> Mapping[str, float]:
        snap = {k: float(v) for k, v in zip(self._keys, self._req, strict=True)}
        snap["e"] = self._e
        return snap


def qp_form(d: PredictiveDesign) -> QpForm:
    """The constrained form (§6.4.5) of a design, for ``predictive.ConstrainedPredictive``:
    minimise (6.21) under the amplitude, rate and output limits each tick. One product of
    a fixed matrix with z = [s_(k-1); u_(k-1); y_k; r_k; 1] gives s_k, h, every bound of
    the QP, the unconstrained move and e_k (reported as ``e``)."""
    n, m = d.n, d.m
    nz = n + m + 3
    up_z = np.zeros((m, nz))
    up_z[:, n : n + m] = np.eye(m)
    one_z = np.zeros(nz)
    one_z[-1] = 1.0
    iu, iy, ir = n, n + m, n + m + 1

    def rest(y0: Array, u0: Array) -> tuple[Array, Array, Array]:
        return (*_rest(d, y0, u0), np.zeros(1))

    maps = TickMaps(
        state_z=d.s_z,
        h_z=d.h_z,
        free_z=d.f_z,
        u_prev_z=up_z,
        one_z=one_z,
        unc_z=d.u_z,
        extra_z=d.e_z[None, :],
    )
    return QpForm(
        design=d,
        n=1,
        m=m,
        hess=d.hess,
        g=d.g,
        maps=maps,
        u_slot=slice(iu, iy),
        y_slot=slice(iy, ir),
        r_slot=slice(ir, ir + 1),
        extra_keys=("e",),
        predicts=False,
        rest=rest,
    )


__all__ = [
    "GpcMr",
    "PredictionModel",
    "PredictiveDesign",
    "design",
    "design_bytes",
    "design_gpc",
    "design_gpc2",
    "prediction_model",
    "predictive_design",
    "qp_form",
    "state_size",
]
