"""Design-time analysis of the GPC-DTC (thesis (5.24)-(5.26)); nothing here runs in the loop.

Equivalent DTC, nominal case:
    Y(z) = H_r(z) K_r R(z) + [I - H_r(z) V(z)] P(z) Q(z)                             (5.24)
    H_r(z) = H (zI - A + B K_F)^-1 B                                                  (5.25)
    V(z)   = (K_F - K_E H)(zI - A + D H)^-1 D + K_E                                   (5.26)
computed on the model with the delays embedded, which holds for any delays; with a
common delay d, H_r is the delay-free closed loop times z^-d, as (5.25) writes it.
``design_dict`` is what ``chamber design --json`` prints for a GPC-DTC: the law's
``GpcDtcDesign.as_dict`` and, after it, K_F, K_E, H_r and V.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers import poly
from controllers.arrays import floats
from controllers.gpc_dtc import GpcDtcDesign

Array = np.ndarray


@dataclass(frozen=True)
class TfMatrix:
    """A matrix of z^-1 rational functions, element (i, j) = num[i][j] / den[i][j]."""

    num: tuple[tuple[Array, ...], ...]
    den: tuple[tuple[Array, ...], ...]

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.num), len(self.num[0])

    def __call__(self, z: complex) -> Array:
        """The matrix evaluated at z."""
        p, q = self.shape
        out = np.zeros((p, q), dtype=complex)
        for i in range(p):
            for j in range(q):
                out[i, j] = poly.at(self.num[i][j], z) / poly.at(self.den[i][j], z)
        return out

    def as_dict(self) -> dict[str, list[list[list[float]]]]:
        return {
            "num": [[floats(x) for x in row] for row in self.num],
            "den": [[floats(x) for x in row] for row in self.den],
        }


def _points(degree: int) -> tuple[Array, int]:
    """Sample points x_k = e^(2πi (k + 1/2) / K), K a power of two > degree.

    Half a step off x = 1, where every Ã_i vanishes (the Δ in the model).
    """
    n_pts = 1 << int(np.ceil(np.log2(degree + 2)))
    return np.exp(2j * np.pi * (np.arange(n_pts) + 0.5) / n_pts), n_pts


def _coefficients(values: Array, degree: int) -> Array:
    """Coefficients 0..degree of real polynomials from their values at ``_points``.

    values has the points on axis 0. The inverse FFT is perfectly conditioned on the unit
    circle; what it returns beyond the degree bound, and as imaginary parts, is rounding,
    and sets the floor below which a coefficient is taken as zero (so a delay shows as
    exact leading zeros and the degree as the true one).
    """
    n_pts = values.shape[0]
    shift = np.exp(-1j * np.pi * np.arange(n_pts) / n_pts).reshape(-1, *([1] * (values.ndim - 1)))
    c = np.fft.fft(values, axis=0) * shift / n_pts
    noise = max(
        float(np.max(np.abs(c.imag), initial=0.0)),
        float(np.max(np.abs(c[degree + 1 :]), initial=0.0)),
    )
    out = np.array(c[: degree + 1].real)
    scale = float(np.max(np.abs(out), initial=0.0))
    out[np.abs(out) <= max(100.0 * noise, 1e-15 * scale)] = 0.0
    return out


def _observable_response(den: Array, b_cols: Array, xs: Array) -> Array:
    """x (I - x A_o)^-1 b at the points xs for an observable companion A_o of ``den``.

    A_o has first column -den[1..v] and ones above the diagonal, so with x = z^-1 the
    states obey x_1 = β/den (β = Σ_l b_l x^l) and x_l = x (b_l - den_l x_1 + x_(l+1)):
    a backward recursion, O(v) per point. Returns (points, v, columns).
    """
    v, q = b_cols.shape
    dp = np.zeros(v + 1)
    dp[: den.size] = den
    powers = xs[:, None] ** np.arange(1, v + 1)[None, :]  # (K, v)
    x1 = (powers @ b_cols) / np.polynomial.polynomial.polyval(xs, dp)[:, None]  # (K, q)
    out = np.zeros((xs.size, v, q), dtype=complex)
    out[:, 0] = x1
    nxt = np.zeros((xs.size, q), dtype=complex)
    for ll in range(v - 1, 0, -1):
        nxt = xs[:, None] * (b_cols[ll][None, :] - dp[ll + 1] * x1 + nxt)
        out[:, ll] = nxt
    return out


def h_r(d: GpcDtcDesign) -> TfMatrix:
    """H_r(z) of (5.25) (n x m), delays embedded: Y = H_r K_r R nominally.

    H_r = H (zI - A + B K_F)^-1 B = P_Δ (I + L)^-1, L = K_F (zI - A)^-1 B.

    Its denominator is det(I - z^-1 (A - B K_F)) = Π Ã_i · det(I + L): the Π Ã_i are
    known exactly and L is an m x m matrix, evaluated on the unit circle through the
    observable structure. Forming the polynomial from the eigenvalues of A - B K_F would
    not do: the delay states are a nilpotent block whose computed eigenvalues scatter on
    a circle of radius eps^(1/d), and multiplying those out loses every digit.
    """
    mdl = d.model
    n, m, nx = mdl.n, mdl.m, mdl.nx
    xs, _ = _points(nx)
    lmat = np.zeros((xs.size, m, m), dtype=complex)
    p_delta = np.zeros((xs.size, n, m), dtype=complex)
    a_all = np.ones(xs.size, dtype=complex)
    for i, blk in enumerate(mdl.blocks):
        resp = _observable_response(mdl.a_tilde[i], mdl.b[blk], xs)  # (K, v_i, m)
        lmat += np.einsum("jl,klq->kjq", d.kf[:, blk], resp)
        p_delta[:, i] = resp[:, 0]
        a_all *= np.polynomial.polynomial.polyval(xs, mdl.a_tilde[i])
    ipl = np.eye(m)[None] + lmat
    den_vals = a_all * np.linalg.det(ipl)
    num_vals = den_vals[:, None, None] * (p_delta @ np.linalg.inv(ipl))
    den_c = poly.trim(_coefficients(den_vals, nx))
    num_c = _coefficients(num_vals, nx)
    return TfMatrix(
        num=tuple(tuple(poly.trim(num_c[:, i, j]) / den_c[0] for j in range(m)) for i in range(n)),
        den=tuple(tuple(den_c / den_c[0] for _ in range(m)) for _ in range(n)),
    )


def v(d: GpcDtcDesign) -> TfMatrix:
    """V(z) of (5.26) (m x n): the filter on the measurement; its poles are the C_i's.

    V = (K_F - K_E H)(zI - A + D H)^-1 D + K_E; column i lives on block i, over C_i.

    A - D H is block-diagonal, block i the observable companion of C_i, and D's column i
    is non-zero on block i only. (Sampling and interpolating C_i V is slightly more
    accurate near z = 1 than multiplying the observable form's polynomials out.)
    """
    mdl = d.model
    gain = d.kf - d.ke @ mdl.h
    cols: list[list[Array]] = []
    for i, blk in enumerate(mdl.blocks):
        vi = blk.stop - blk.start
        xs, _ = _points(vi)
        resp = _observable_response(d.c[i], d.d_obs[blk, i : i + 1], xs)[:, :, 0]  # (K, v)
        c_vals = np.polynomial.polynomial.polyval(xs, d.c[i])
        vals = c_vals[:, None] * (resp @ gain[:, blk].T + d.ke[:, i][None, :])  # (K, m)
        coef = _coefficients(vals, vi)
        cols.append([poly.trim(coef[:, j]) for j in range(mdl.m)])
    return TfMatrix(
        num=tuple(tuple(cols[i][j] for i in range(mdl.n)) for j in range(mdl.m)),
        den=tuple(tuple(d.c[i] for i in range(mdl.n)) for _ in range(mdl.m)),
    )


def design_dict(d: GpcDtcDesign) -> dict[str, object]:
    """``d.as_dict()`` with the analysis: K_F, K_E, H_r (5.25) and V (5.26)."""
    out = d.as_dict()
    out.update(kf=d.kf.tolist(), ke=d.ke.tolist(), h_r=h_r(d).as_dict(), v=v(d).as_dict())
    return out


__all__ = ["TfMatrix", "design_dict", "h_r", "v"]
