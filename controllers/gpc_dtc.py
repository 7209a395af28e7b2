"""GPC-based dead-time compensator (GPC-DTC), thesis chapter 5.

Model: n outputs, m >= n inputs, a delay d_ij per pair; per output the CARIMA model
    Ã_i y_i = Σ_j B_ij z^-d_ij Δu_j + C_i e_i,   Ã_i = Δ A_i                        (5.1)
in observable canonical form with the delays as extra states, stacked (5.2)-(5.3):
    x_(k+1) = A x_k + B Δu_k + D e_k,   y_k = H x_k + e_k,   D_i = c_i - ã_i
(controllers.carima builds it; A_i is the common denominator of row i).

Observer polynomial (5.31): C_i = (1 - β_i z^-1) Π_(kept) (1 - p z^-1), the kept poles
being the model's stable poles inside ``keep_pole_radius`` (or an explicit list). The
poles of A - D H, hence of V(z), are the roots of the C_i.

Predictions and cost (5.5)-(5.9), Ψ from Algorithm 1 (output i weighted at prediction
steps k <= N_i = p_i + d_i, d_i = max_j d_ij), Λ = diag(λ_j) over the Nu moves:
    Y = G ΔU + F x_k + E e_k
    J = (Y - W)ᵀ Ψ (Y - W) + ΔUᵀ Λ ΔU                                              (5.7)
    Δu_k = K (W - F x_k - E e_k),   K = first m rows of (Gᵀ Ψ G + Λ)^-1 Gᵀ Ψ       (5.8)-(5.10)
With the future references held at r_k (W = 1 ⊗ r_k) the law has constant gains (5.11):
    Δu_k = K_r r_k - K_F x_k - K_E e_k,   K_r = Σ_blocks K,  K_F = K F,  K_E = K E
and in observer form (5.12)-(5.13), e_k = y_k - H x_k:
    x_(k+1) = A x_k + B Δu_k + D (y_k - H x_k)
    Δu_k = K_r r_k - (K_F - K_E H) x_k - K_E y_k

Saturated implementation (Fig. 48, bottom): the observer and the increments use the
applied input a, and there is no integrator on the request:
    x_k     = x̄_(k-1) + B (a_(k-1) - a_(k-2))
    x̄_k    = (A - D H) x_k + D y_k              (= A x_k + D e_k)
    Δu_k    = K_r r_k - K̄ x̄_k,   K̄ = K F̄     (K̄ x̄ = K_F x + K_E e, F̄ of carima)
    u_c,k   = a_(k-1) + Δu_k,   a_k = sat(u_c,k)
so a saturated actuator leaves the observer consistent with the plant and nothing winds
up. The three lines are one precomputed matrix-vector product per tick.

Constrained form (§6.4.5 applied to (5.7), ``qp_form`` run by
``predictive.ConstrainedPredictive``): with amplitude, rate or output
limits, the cost (5.7) is minimised under them each tick instead of using (5.11). The
QP's variables are the positional moves U = [u_k; ..; u_(k+Nu-1)] (controllers/qp.py),
ΔU = M U - E0 a_(k-1) (M the block difference matrix, E0 = [I 0 ..]'), so
    Y = G M U + f,   f = F̄ x̄_k - G E0 a_(k-1)
    J/2 = 1/2 U' Hq U + h' U + const,   Hq = (G M)' Ψ (G M) + M' Λ M
    h = (G M)' Ψ (f - W) - M' Λ E0 a_(k-1)         (``carima.positional_cost``, as GPC-MR's)
with x̄_k the saturation-aware observer's (driven by the applied input a, as above); the
unconstrained minimiser's first move is a_(k-1) + Δu_k of (5.11), and the QP falls back
to it, clipped, when neither the hard nor the softened problem can be solved. Output
limits hold per output over every predicted step 1..N some move reaches.

The equivalent DTC of (5.24)-(5.26) (H_r, V) is design-time analysis: controllers.analysis.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from controllers import carima, poly
from controllers.arrays import floats, per_channel
from controllers.base import channel_keys
from controllers.predictive import QpForm
from controllers.qp import TickMaps

Array = np.ndarray

# A pole this close to the unit circle (or beyond) is never kept in C_i: an integrator
# computed as 0.9999999999 must not become an observer pole.
_UNIT_MARGIN = 1e-6
_POLE_MATCH_TOL = 1e-6


@dataclass(frozen=True)
class GpcDtcDesign:
    """The model, the tuning and the gains of the GPC-DTC (see the module docstring)."""

    model: carima.CarimaModel
    p: tuple[int, ...]  # effective windows
    n_i: tuple[int, ...]  # N_i = p_i + d_i
    horizon: int  # N = max N_i
    control_horizon: int
    lam: Array  # one per input
    beta: tuple[float, ...]
    kept_poles: tuple[tuple[complex, ...], ...]
    c: tuple[Array, ...]  # C_i (5.31)
    d_obs: Array  # D (nx, n)
    psi: Array  # diagonal of Ψ (N n)
    k: Array  # (m, N n): first m rows of (Gᵀ Ψ G + Λ)^-1 Gᵀ Ψ
    kr: Array  # (m, n)
    kf: Array  # (m, nx)
    ke: Array  # (m, n)
    k_bar: Array  # (m, nx): K F̄, acting on x̄ = A x + D e
    pred_rows: Array  # (n, nx): ŷ_i(k + d_i | k) = pred_rows[i] · x̄ (telemetry)
    pred_from_y: Array  # (n,): 1 where d_i = 0 (then the prediction is y_i itself)

    @property
    def n(self) -> int:
        return self.model.n

    @property
    def m(self) -> int:
        return self.model.m

    def as_dict(self) -> dict[str, object]:
        mdl = self.model
        return {
            "type": "gpc-dtc",
            "delays": mdl.delays.tolist(),
            "output_delays": mdl.output_delays().tolist(),
            "model": {
                # y_i = Σ_j num[i][j] / den[i] · u_j (den[i] = A_i, the row's denominator)
                "num": [[floats(b) for b in row] for row in mdl.beta_num],
                "den": [floats(a) for a in mdl.a_den],
            },
            "horizon": list(self.p),
            "prediction_horizons": list(self.n_i),
            "control_horizon": self.control_horizon,
            "lambda": floats(self.lam),
            "beta": list(self.beta),
            "kept_poles": [[[p.real, p.imag] for p in row] for row in self.kept_poles],
            "c": [floats(c) for c in self.c],
            "kr": self.kr.tolist(),
        }


def _per_output(value: float | Sequence[float], n: int, name: str) -> list[float]:
    if isinstance(value, int | float | np.floating | np.integer):
        return [float(value)] * n
    out = [float(x) for x in value]
    if len(out) != n:
        raise ValueError(f"{name} needs {n} values, got {len(out)}")
    return out


def _kept(poles: Sequence[complex], radius: float, keep: Sequence[complex] | None) -> list[complex]:
    if keep is None:
        return [p for p in poles if abs(p) < min(radius, 1.0 - _UNIT_MARGIN)]
    out: list[complex] = []
    pool = list(poles)
    for k in keep:
        hit = next(
            (i for i, p in enumerate(pool) if abs(p - k) <= _POLE_MATCH_TOL * max(1.0, abs(k))),
            None,
        )
        if hit is not None:
            out.append(pool.pop(hit))
    return out


def _check_keep_poles(
    keep_poles: Sequence[complex], mdl_poles: Sequence[Sequence[complex]]
) -> None:
    """Every listed pole must be a stable pole of some row of the model."""
    for kp in keep_poles:
        if abs(kp) >= 1.0 - _UNIT_MARGIN:
            raise ValueError(f"keep_poles: {kp:g} is not a stable pole")
        if not any(
            abs(q - kp) <= _POLE_MATCH_TOL * max(1.0, abs(kp)) for row in mdl_poles for q in row
        ):
            poles = (
                ", ".join(
                    sorted(
                        {
                            f"{q.real:.6g}" if q.imag == 0 else f"{q.real:.6g}{q.imag:+.6g}j"
                            for row in mdl_poles
                            for q in row
                        }
                    )
                )
                or "none"
            )
            raise ValueError(
                f"keep_poles: {kp:g} is not a pole of the model (its poles: {poles}; "
                f"matched within {_POLE_MATCH_TOL:g} relative)"
            )


def _prediction_rows(f_bar: Array, output_delays: Array) -> tuple[Array, Array]:
    """ŷ_i(k + d_i | k) = rows[i] · x̄ + from_y[i] y_i: F̄'s row of step d_i, or y_i itself
    (from_y 1) when d_i = 0 (telemetry)."""
    n = len(output_delays)
    pred_rows = np.zeros((n, f_bar.shape[1]))
    pred_from_y = np.zeros(n)
    for i, d in enumerate(output_delays):
        if d >= 1:
            pred_rows[i] = f_bar[(d - 1) * n + i]
        else:
            pred_from_y[i] = 1.0
    return pred_rows, pred_from_y


def design(
    num: Sequence[Sequence[Array | Sequence[float]]],
    den: Sequence[Sequence[Array | Sequence[float]]],
    delays: Array | Sequence[Sequence[int]],
    *,
    horizon: Sequence[int],
    beta: Sequence[float],
    control_horizon: int = 1,
    lam: float | Sequence[float] = 0.0,
    keep_pole_radius: float = 1.0,
    keep_poles: Sequence[complex] | None = None,
) -> GpcDtcDesign:
    """Design the GPC-DTC of an n x m model (nested element lists, ascending z^-1).

    horizon = [p_1..p_n] (N_i = p_i + d_i), beta = [β_1..β_n], lam a scalar or one per
    input; C_i keeps the stable poles of A_i inside keep_pole_radius, or those listed in
    keep_poles (each must be a stable pole of some row).
    """
    mdl = carima.carima_model(num, den, delays)
    n, m = mdl.n, mdl.m
    if m < n:
        raise ValueError(
            f"the model has {n} outputs and {m} inputs: GPC-DTC needs at least as many "
            "inputs as outputs"
        )
    p = [int(x) for x in horizon]
    if len(p) != n:
        raise ValueError(f"horizon needs one p_i per output ({n}), got {len(p)}")
    betas = _per_output(beta, n, "beta")
    if any(not -1.0 < b < 1.0 for b in betas):
        raise ValueError("beta must lie in (-1, 1)")
    lam_m = np.array(_per_output(lam, m, "lambda"))
    if np.any(~np.isfinite(lam_m)) or np.any(lam_m < 0.0):
        raise ValueError("lambda must be finite and >= 0")
    nu = int(control_horizon)
    if not keep_pole_radius >= 0.0:
        raise ValueError("keep_pole_radius must be >= 0")
    if keep_poles is not None:
        _check_keep_poles(keep_poles, mdl.poles)

    kept = [_kept(mdl.poles[i], keep_pole_radius, keep_poles) for i in range(n)]
    c = [
        poly.trim(poly.mul(np.array([1.0, -betas[i]]), poly.from_roots(kept[i]))) for i in range(n)
    ]
    d_obs = carima.observer_gain(mdl, c)

    psi, big_n = carima.psi_weights(p, mdl.output_delays())
    if not 1 <= nu <= big_n:
        raise ValueError(f"control_horizon must lie in 1..{big_n} (N = max_i p_i + d_i), got {nu}")
    pred = carima.prediction_matrices(mdl.a, mdl.b, mdl.h, big_n, nu)
    k_all = carima.unconstrained_gain(pred.g, psi, np.tile(lam_m, nu))
    k = k_all[:m]
    kr = k.reshape(m, big_n, n).sum(axis=1)
    kf = k @ pred.f
    ke = k @ (pred.f_bar @ d_obs)
    k_bar = k @ pred.f_bar

    dl = mdl.output_delays()
    pred_rows, pred_from_y = _prediction_rows(pred.f_bar, dl)
    return GpcDtcDesign(
        model=mdl,
        p=tuple(p),
        n_i=tuple(int(x + y) for x, y in zip(p, dl, strict=True)),
        horizon=big_n,
        control_horizon=nu,
        lam=lam_m,
        beta=tuple(betas),
        kept_poles=tuple(tuple(x) for x in kept),
        c=tuple(c),
        d_obs=d_obs,
        psi=psi,
        k=k,
        kr=kr,
        kf=kf,
        ke=ke,
        k_bar=k_bar,
        pred_rows=pred_rows,
        pred_from_y=pred_from_y,
    )


def design_bytes(
    states: Sequence[int],
    m: int,
    horizon: int,
    control_horizon: int = 1,
    *,
    qp: bool = False,
    output_rows: int = 0,
) -> int:
    """An upper estimate of the memory ``design``, the controller (``GpcDtc``, or
    its constrained form with ``qp``) and ``as_dict`` take at their peak, in bytes.

    states are the v_i of the model's blocks (``carima.block_sizes``): nx = Σ v_i states,
    n = len(states) outputs, m inputs, N = horizon = max_i (p_i + d_i), Nu the control
    horizon; NN = N n prediction rows, M = m Nu moves. What grows, in floats:

    - the model's A (nx², dense although block-companion) and the gain the design keeps
      ((GᵀΨG + Λ)^-1 GᵀΨ, M·NN), for the whole build;
    - while the gain is formed: F̄ and F (NN·nx each), G (NN·M) and two M·NN products;
    - the controller: its one-product tick matrix ((nx + m + n)(nx + m + 2n)) beside
      A - D H and D H (nx² each);
    - the analysis H_r, V (``as_dict``): the observable responses at K >= nx + 2 points
      of the unit circle, complex, K·v_i·(1 + 2m) per block;
    - with ``qp``, the QP form on z (nz = nx + 2m + 2n + 1 entries): the maps of z (nz²,
      nx·nz, and NN·nz for the free response, W and h), and the QP's tick matrix
      ((nz + M + 2 n_c)·nz, n_c constraints: moves, rates, and the ``output_rows``
      prediction rows under an output limit that some input reaches).

    The peak is the largest of these phases, with a quarter added for what the count
    leaves out (temporaries, headers, the printed design).
    """
    v = [max(int(x), 1) for x in states]
    n, mm, nu = max(len(v), 1), max(int(m), 1), max(int(control_horizon), 1)
    nx, big_n = sum(v), max(int(horizon), 1)
    rows, moves = big_n * n, mm * nu
    kept = nx * nx + moves * rows + rows + nx * (4 * mm + 3 * n)
    predictions = rows * (2 * nx + moves) + big_n * n * mm
    gain = predictions + 3 * moves * rows
    tick = (nx + mm + n) * (nx + mm + 2 * n)
    controller = 2 * nx * nx + tick
    k = 1 << int(np.ceil(np.log2(nx + 2)))
    analysis = 2 * k * (max(v) * (1 + 2 * mm) + 4 * mm * mm + 4 * n * mm)
    phases = [nx * nx + predictions, nx * nx + gain, kept + controller, kept + tick + analysis]
    if qp:
        nz = nx + 2 * mm + 2 * n + 1
        n_out = max(int(output_rows), 0)
        n_c = 2 * moves + n_out
        qp_tick = (nz + moves + 2 * n_c + mm + n) * nz
        form = rows * (moves + nz) + nz * nz + (nx + mm + moves) * nz + moves * moves
        phases += [
            kept + nz * nz + 2 * nx * nx + 5 * nx * nz,
            kept + nz * nz + 2 * nx * nz + predictions + rows * (moves + 3 * nz) + moves * rows,
            kept + form + nz * nz + 2 * n_c * nz + 3 * n_out * nz + qp_tick + 2 * rows * moves,
            kept + form + qp_tick + analysis,
        ]
    return int(1.25 * 8 * max(phases)) + (64 << 10)


# ------------------------------------------------------------------------- controller


class GpcDtc:
    """The saturation-aware GPC-DTC of Fig. 48 (bottom); 1-D arrays of n and m values."""

    def __init__(
        self,
        d: GpcDtcDesign,
        ts: float,
        u_min: float | Sequence[float] | Array = -np.inf,
        u_max: float | Sequence[float] | Array = np.inf,
    ) -> None:
        n, m, nx = d.n, d.m, d.model.nx
        lo = per_channel(u_min, m, "u_min")
        hi = per_channel(u_max, m, "u_max")
        if np.any(~(lo < hi)):
            raise ValueError("u_min must be below u_max for every input")
        self.ts = ts
        self.design = d
        self.n, self.m, self._nx = n, m, nx
        self._lo, self._hi = lo, hi
        mdl = d.model
        phi = mdl.a - d.d_obs @ mdl.h
        phi_b = phi @ mdl.b
        # One product per tick: w = [x̄_(k-1); Δa_(k-1); y_k; r_k] -> [x̄_k; Δu_k; ŷ(k+d|k)].
        big = np.zeros((nx + m + n, nx + m + 2 * n))
        cx, cd, cy, cr = (
            slice(0, nx),
            slice(nx, nx + m),
            slice(nx + m, nx + m + n),
            slice(nx + m + n, nx + m + 2 * n),
        )
        rows_x, rows_u, rows_p = slice(0, nx), slice(nx, nx + m), slice(nx + m, nx + m + n)
        big[rows_x, cx] = phi
        big[rows_x, cd] = phi_b
        big[rows_x, cy] = d.d_obs
        big[rows_u, cx] = -d.k_bar @ phi
        big[rows_u, cd] = -d.k_bar @ phi_b
        big[rows_u, cy] = -d.k_bar @ d.d_obs
        big[rows_u, cr] = d.kr
        big[rows_p, cx] = d.pred_rows @ phi
        big[rows_p, cd] = d.pred_rows @ phi_b
        big[rows_p, cy] = d.pred_rows @ d.d_obs + np.diag(d.pred_from_y)
        self._big = np.ascontiguousarray(big)
        self._w = np.zeros(nx + m + 2 * n)
        self._z = np.zeros(nx + m + n)
        self._cd, self._cy, self._cr = cd, cy, cr
        self._du = slice(nx, nx + m)
        self._a_prev = np.zeros(m)
        self._uc = np.zeros(m)
        self._pred = np.zeros(n)
        self._siso = n == 1 and m == 1
        self._uc_keys = channel_keys("u_c", m)
        self._pred_keys = channel_keys("y_pred", n)
        self.reset(np.zeros(n), np.clip(np.zeros(m), lo, hi))

    def reset(self, y0: Array, u0: Array) -> None:
        """At rest at (y0, u0): the observer at the model's steady state for y0."""
        y = np.asarray(y0, dtype=float).reshape(-1)
        u = np.asarray(u0, dtype=float).reshape(-1)
        if y.size != self.n or u.size != self.m:
            raise ValueError(f"reset needs {self.n} outputs and {self.m} inputs")
        self._w[:] = 0.0
        self._w[: self._nx] = self.design.model.steady_state(y)
        self._a_prev = u.copy()
        self._uc = u.copy()
        self._pred = y.copy()

    def step(self, r: Array, y: Array, u_applied: Array) -> Array:
        w, z = self._w, self._z
        ua = np.asarray(u_applied, dtype=float)
        np.subtract(ua, self._a_prev, out=w[self._cd])
        w[self._cy] = y
        w[self._cr] = r
        np.dot(self._big, w, out=z)
        w[: self._nx] = z[: self._nx]
        # The increment is added to what the actuators delivered: no integrator holds the
        # request, so a saturated input cannot wind anything up.
        uc = ua + z[self._du]
        self._a_prev = ua.copy()
        self._uc = uc
        self._pred = z[self._nx + self.m :].copy()
        return np.minimum(np.maximum(uc, self._lo), self._hi)

    def step1(self, r: float, y: float, u_applied: float) -> float:
        """``step`` for one input and one output on plain floats (``step`` itself)."""
        if not self._siso:
            raise ValueError("step1 is for a one-input, one-output design")
        return float(self.step(np.array((r,)), np.array((y,)), np.array((u_applied,)))[0])

    def requested(self) -> Array:
        return self._uc.copy()

    def prediction(self) -> Array | None:
        return self._pred.copy()

    def snapshot(self) -> Mapping[str, float]:
        out = {k: float(v) for k, v in zip(self._uc_keys, self._uc, strict=True)}
        out.update({k: float(v) for k, v in zip(self._pred_keys, self._pred, strict=True)})
        return out


# ------------------------------------------------------------- constrained form (QP)


def qp_form(d: GpcDtcDesign) -> QpForm:
    """The constrained form of a design (see the module docstring), for
    ``predictive.ConstrainedPredictive``; z = [x̄_(k-1) (nx); a_(k-2) (m); a_(k-1) (m);
    y_k (n); r_k (n); 1], the carried state [x̄_k; a_(k-1)], the extra rows ŷ_i(k + d_i | k)
    as ``GpcDtc`` reports them."""
    mdl = d.model
    n, m, nx, nu, big_n = d.n, d.m, mdl.nx, d.control_horizon, d.horizon
    nz = nx + 2 * m + 2 * n + 1
    i_a2, i_a1, i_y, i_r, i_1 = nx, nx + m, nx + 2 * m, nx + 2 * m + n, nz - 1
    pick = np.eye(nz)
    a2_z, a1_z = pick[i_a2:i_a1], pick[i_a1:i_y]
    y_z, r_z, one_z = pick[i_y:i_r], pick[i_r:i_1], pick[i_1]
    # x_k = x̄_(k-1) + B (a_(k-1) - a_(k-2));  x̄_k = (A - D H) x_k + D y_k.
    x_z = pick[:nx] + mdl.b @ (a1_z - a2_z)
    xbar_z = (mdl.a - d.d_obs @ mdl.h) @ x_z + d.d_obs @ y_z

    pred = carima.prediction_matrices(mdl.a, mdl.b, mdl.h, big_n, nu)
    # Positional moves: ΔU = M U - E0 a_(k-1), so G ΔU = (G M) U - G E0 a_(k-1).
    md, e0 = carima.move_difference(m, nu)
    g_pos = pred.g @ md
    cost = carima.positional_cost(g_pos, d.psi, d.lam)
    f_z = pred.f_bar @ xbar_z - pred.g @ e0 @ a1_z
    w_z = np.tile(r_z, (big_n, 1))  # W = 1 ⊗ r_k: output i's rows hold r_i
    hess = cost.hess
    h_z = cost.linear_term(f_z, w_z, a1_z)
    unc_z = -np.linalg.solve(hess, h_z)[:m]
    pred_z = d.pred_rows @ xbar_z + np.diag(d.pred_from_y) @ y_z

    def rest(y0: Array, u0: Array) -> tuple[Array, Array, Array]:
        y = np.asarray(y0, dtype=float).reshape(-1)
        u = np.asarray(u0, dtype=float).reshape(-1)
        if y.size != n or u.size != m:
            raise ValueError(f"reset needs {n} outputs and {m} inputs")
        return np.concatenate([mdl.steady_state(y), u]), u, y

    maps = TickMaps(
        state_z=np.vstack([xbar_z, a1_z]),
        h_z=h_z,
        free_z=f_z,
        u_prev_z=a1_z,
        one_z=one_z,
        unc_z=unc_z,
        extra_z=pred_z,
    )
    return QpForm(
        design=d,
        n=n,
        m=m,
        hess=hess,
        g=g_pos,
        maps=maps,
        u_slot=slice(i_a1, i_y),
        y_slot=slice(i_y, i_r),
        r_slot=slice(i_r, i_1),
        extra_keys=tuple(channel_keys("y_pred", n)),
        predicts=True,
        rest=rest,
    )


__all__ = [
    "GpcDtc",
    "GpcDtcDesign",
    "design",
    "design_bytes",
    "qp_form",
]
