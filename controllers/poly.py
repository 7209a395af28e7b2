"""Polynomial algebra in the backward shift z^-1 for controller design.

Every polynomial is a 1-D array of coefficients in ascending powers of z^-1 starting at
z^0. Design only (numpy): nothing here runs inside the loop.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.polynomial import polynomial as P

Array = np.ndarray


def trim(p: Array) -> Array:
    """Drop trailing exact zeros, keeping at least one coefficient."""
    p = np.asarray(p, dtype=float)
    nz = np.flatnonzero(p)
    return np.zeros(1) if nz.size == 0 else np.array(p[: nz[-1] + 1])


def mul(*ps: Array) -> Array:
    out = np.ones(1)
    for p in ps:
        out = np.convolve(out, np.asarray(p, dtype=float))
    return out


def add(a: Array, b: Array) -> Array:
    n = max(len(a), len(b))
    out = np.zeros(n)
    out[: len(a)] += a
    out[: len(b)] += b
    return out


def shift(p: Array, k: int) -> Array:
    """p · z^-k."""
    return np.concatenate([np.zeros(k), np.asarray(p, dtype=float)])


def from_roots(roots: Sequence[complex] | Array) -> Array:
    """prod (1 - r z^-1); the roots must be closed under conjugation."""
    c = np.poly(np.asarray(roots, dtype=complex)) if len(roots) else np.ones(1)
    if np.iscomplexobj(c):
        if np.max(np.abs(c.imag), initial=0.0) > 1e-9 * max(1.0, float(np.max(np.abs(c)))):
            raise ValueError("complex roots must come in conjugate pairs")
        c = c.real
    return np.asarray(c, dtype=float)


def roots(p: Array) -> Array:
    """Roots in z of p(z^-1): its ascending z^-1 coefficients are the descending z ones."""
    p = trim(p)
    return np.roots(p).astype(complex) if p.size > 1 else np.zeros(0, dtype=complex)


def at(p: Array, z: complex) -> complex:
    """p evaluated at z, i.e. with z^-1 = 1/z."""
    return complex(P.polyval(1.0 / z, np.asarray(p, dtype=float)))


def cluster_roots(rs: Array, tol: float = 1e-5) -> list[tuple[complex, int]]:
    """Group numerically repeated roots: [(root, multiplicity)], conjugates kept separate.

    np.roots returns an m-fold root as m points spread by about eps^(1/m); they are merged
    into their mean when within tol·max(1, |r|) of each other.
    """
    groups: list[list[complex]] = []
    for r in sorted((complex(x) for x in rs), key=lambda c: (c.real, c.imag)):
        for g in groups:
            centre = sum(g) / len(g)
            if abs(r - centre) <= tol * max(1.0, abs(centre)) * len(g):
                g.append(r)
                break
        else:
            groups.append([r])
    out = []
    for g in groups:
        c = sum(g) / len(g)
        if abs(c.imag) <= tol * max(1.0, abs(c)):
            c = complex(c.real, 0.0)
        out.append((c, len(g)))
    return out


def taylor_rows(
    columns: Sequence[Array], rhs_factors: Sequence[Array], z0: complex, mult: int
) -> tuple[Array, Array]:
    """Rows asking that prod(rhs_factors) - sum_j v_j columns[j] vanish mult times at z0.

    The polynomials are in x = z^-1; the root sits at x0 = 1/z0. For |z0| <= 1 the test is
    done on the reversed polynomial z^L p(1/z), which has the same roots in z, so that no
    power of an evaluation point exceeds one in magnitude (a long delay puts x^d in the
    columns; 0.1^-50 would swamp everything). The right-hand side is kept as factors and
    differentiated by the Leibniz rule: multiplied out first, a product of factors with
    roots near z0 (set-point and filter poles near 1) loses most of its digits there.
    Returns complex rows (one per derivative order) and the matching right-hand sides.
    """
    factors = [trim(f) for f in rhs_factors]
    rhs_len = sum(len(f) - 1 for f in factors) + 1
    length = max(max(len(c) for c in columns), rhs_len)

    def pad(p: Array) -> Array:
        out = np.zeros(length)
        out[: len(p)] = p
        return out

    if abs(z0) <= 1.0:
        point = z0
        prep = [pad(c)[::-1] for c in columns]  # ascending in z
        # z^L prod f_i(1/z) = z^(L - sum deg f_i) prod (z^deg f_i f_i(1/z))
        rhs_parts = [f[::-1] for f in factors] + [shift(np.ones(1), length - rhs_len)]
    else:
        point = 1.0 / z0
        prep = [pad(c) for c in columns]
        rhs_parts = list(factors)
    rows = np.zeros((mult, len(columns)), dtype=complex)
    for k in range(mult):
        for j, c in enumerate(prep):
            rows[k, j] = P.polyval(point, P.polyder(c, k)) if k else P.polyval(point, c)
    # Derivatives 0..mult-1 of the product, one factor at a time.
    b = np.zeros(mult, dtype=complex)
    b[0] = 1.0
    for f in rhs_parts:
        df = [P.polyval(point, P.polyder(f, k)) if k else P.polyval(point, f) for k in range(mult)]
        b = np.array(
            [sum(math.comb(k, i) * b[i] * df[k - i] for i in range(k + 1)) for k in range(mult)],
            dtype=complex,
        )
    return rows, b


def solve_conditions(rows: Array, b: Array) -> Array:
    """Solve a square complex-row system for real unknowns; rows of conjugate roots omitted.

    Each complex row stands for two real equations unless its point is real. Rows are
    scaled to unit size first: evaluation points near the unit circle and long delays give
    rows of very different magnitudes.
    """
    real_rows: list[Array] = []
    real_b: list[float] = []
    for r, bb in zip(rows, b, strict=True):
        parts = [(r.real, bb.real)]
        if np.max(np.abs(r.imag), initial=0.0) > 1e-12 * max(1.0, float(np.max(np.abs(r)))):
            parts.append((r.imag, bb.imag))
        for rr, bv in parts:
            scale = max(float(np.max(np.abs(rr))), abs(bv), 1e-300)
            real_rows.append(rr / scale)
            real_b.append(bv / scale)
    a = np.array(real_rows)
    if a.shape[0] != a.shape[1]:
        raise ValueError(f"{a.shape[0]} conditions for {a.shape[1]} unknowns")
    if np.linalg.cond(a) > 1e13:
        raise ValueError("the design conditions are singular (common pole and zero?)")
    return np.linalg.solve(a, np.array(real_b))


def divide_exact(q: Array, d: Array, rtol: float = 1e-7) -> Array:
    """r with d·r = q, when d divides q; raises if it does not (to rtol).

    Solved as a least-squares problem on the convolution matrix rather than by long
    division: the recursion of a long division by an unstable or integrating factor
    amplifies the rounding of q. The matrix is len(q) x len(q): for short polynomials
    only (the common denominators of a model); ``divide_by_roots`` divides a long one,
    one that spans a dead time, in O(len q) per root.
    """
    q = np.asarray(q, dtype=float)
    d = trim(d)
    n_r = len(q) - len(d) + 1
    if n_r <= 0:
        raise ValueError("divisor has a higher degree than the dividend")
    conv = np.zeros((len(q), n_r))
    for j in range(n_r):
        conv[j : j + len(d), j] = d
    r, *_ = np.linalg.lstsq(conv, q, rcond=None)
    resid = float(np.max(np.abs(conv @ r - q)))
    if resid > rtol * max(1.0, float(np.max(np.abs(q)))):
        raise ValueError(f"exact cancellation failed (residual {resid:.3g})")
    return r


def divide_by_roots(q: Array, roots: Sequence[complex], rtol: float = 1e-7) -> Array:
    """r with prod_i (1 - p_i z^-1) · r = q, when that factor divides q; raises if not.

    One synthetic division per root p, O(len q) each: O(d·n) in all for a polynomial
    spanning a dead time of d samples and n roots, where a solve on the convolution
    matrix (``divide_exact``) costs O(d^2) memory and O(d^3) time. With x = z^-1 and
    q = (1 - p x) r, dividing from the lowest power up is the recursion

        r_k = q_k + p r_(k-1)                       (|p| <= 1)

    whose rounding grows like |p|^k for an unstable pole; for |p| > 1 the division runs
    from the highest power down instead, on the reversed polynomials
    x^(L-1) q(1/x) = -p (1 - x/p) x^(L-2) r(1/x):

        r_(k-1) = (r_k - q_k) / p                   (|p| > 1)

    whose gain |1/p| is below one. So no step amplifies the rounding of q (on the unit
    circle, an integrator, neither direction does). Complex roots come in conjugate
    pairs, so the quotient is real up to rounding and is taken real. The division is
    exact only if the factor divides q: the product is multiplied back and must give q
    to rtol, relative to q's largest coefficient (or 1), as in ``divide_exact``.
    """
    # Imported here: scipy.signal takes seconds to import, and only a design divides.
    from scipy.signal import lfilter

    q = np.asarray(q, dtype=float)
    rs = [complex(p) for p in roots]
    if len(q) - len(rs) <= 0:
        raise ValueError("divisor has a higher degree than the dividend")
    w: Array = q
    for p in rs:
        c: complex | float = p.real if p.imag == 0.0 else p
        if abs(p) <= 1.0:
            w = lfilter([1.0], [1.0, -c], w[:-1])
        else:
            w = lfilter([1.0], [1.0, -1.0 / c], w[:0:-1] / -c)[::-1]
    r = np.array(np.real(w), dtype=float)
    resid = float(np.max(np.abs(add(mul(from_roots(rs), r), -q))))
    if resid > rtol * max(1.0, float(np.max(np.abs(q)))):
        raise ValueError(f"exact cancellation failed (residual {resid:.3g})")
    return r


def diophantine(den: Array, num: Array, target: Array) -> tuple[Array, Array]:
    """F1, F2 with D (1 + F1) + N F2 = T (pole placement of the SDTC primary loop, (3.7)).

    D = 1 + a1 z^-1 + ... + a_na z^-na, N = b1 z^-1 + ... + b_nb z^-nb. F1 has the terms
    z^-1 .. z^-(nb-1) (F1[0] = 0), F2 the terms z^0 .. z^-(na-1); T must have degree
    na + nb - 1 with T[0] = 1. With na = nb = n this is the (2n-1)-square system (3.7).
    """
    den = trim(den)
    num = trim(num)
    na = len(den) - 1
    nb = len(num) - 1
    n_eq = na + nb - 1
    t = np.zeros(n_eq + 1)
    tt = trim(target)
    if len(tt) > n_eq + 1:
        raise ValueError(f"{len(tt) - 1} closed-loop poles given, the model takes {n_eq}")
    t[: len(tt)] = tt
    cols = []
    for i in range(1, nb):
        cols.append(shift(den, i))
    for j in range(na):
        cols.append(shift(num, j))
    if not cols:
        return np.zeros(1), np.zeros(1)
    a = np.zeros((n_eq, len(cols)))
    for k, c in enumerate(cols):
        a[:, k] = np.pad(c, (0, n_eq + 1 - len(c)))[1:]
    rhs = t[1:] - np.pad(den, (0, n_eq + 1 - len(den)))[1:]
    if np.linalg.cond(a) > 1e13:
        raise ValueError("model numerator and denominator share a root: poles not assignable")
    x = np.linalg.solve(a, rhs)
    f1 = np.concatenate([[0.0], x[: nb - 1]])
    f2 = x[nb - 1 :] if na > 0 else np.zeros(1)
    return f1, f2


def delayed_model(num: Array, den: Array, delay_steps: int) -> tuple[Array, Array, int]:
    """Normalise N z^-d / D: D[0] = 1, N strictly causal (N[0] = 0), the leading zeros of N
    beyond the hold's one sample moved into d. Raises ValueError naming the problem."""
    n = trim(np.asarray(num, dtype=float))
    dd = trim(np.asarray(den, dtype=float))
    if dd[0] == 0.0:
        raise ValueError("model denominator must have a non-zero z^0 coefficient")
    n, dd = n / dd[0], dd / dd[0]
    if n[0] != 0.0:
        raise ValueError("model numerator has a z^0 term; the model must be strictly causal")
    if not np.any(n):
        raise ValueError("model numerator is zero")
    d = int(delay_steps)
    lead = int(np.flatnonzero(n)[0])
    if lead > 1:
        n = n[lead - 1 :]
        d += lead - 1
    if d < 0:
        raise ValueError("delay_steps must be >= 0")
    return n, dd, d
