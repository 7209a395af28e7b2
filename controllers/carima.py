"""CARIMA prediction models shared by the predictive controllers (thesis §2.2.2, ch. 5, 6).

Polynomials are 1-D arrays in ascending powers of z^-1 from z^0 (controllers.poly). Every
builder here takes and returns plain numpy arrays, so any predictive law (unconstrained,
QP, mid-ranging) can use it; nothing here runs inside the loop.

Two equivalent forms of the same prediction:

Diophantine form (classic GPC, §2.2.2), SISO with C = 1:
    Ã y_k = B z^-d Δu_(k-1) + e_k,  Ã = Δ A,  Δ = 1 - z^-1                       (2.42)
    1 = E_j Ã + z^-j F_j,  deg E_j = j - 1,  deg F_j = deg Ã - 1                 (2.46)
    ŷ(k+j|k) = E_j B Δu(k+j-d-1) + F_j y_k                                      (2.48)
             = G_j Δu(future) + [H_j Δu(past) + F_j y_k]                        (2.49)-(2.50)
E_(j+1) = E_j + f_(j,0) z^-j and f_(j+1,i) = f_(j,i+1) - f_(j,0) ã_(i+1): the recursion
(Camacho and Bordons, Model Predictive Control, §4.2) that ``diophantine`` runs.

State-space form (GPC-DTC, ch. 5), n outputs, m inputs, a delay d_ij per pair:
    Ã_i y_i = Σ_j B_ij z^-d_ij Δu_j + C_i e_i,  Ã_i = Δ A_i                        (5.1)
A_i is the common denominator (least common multiple) of row i, B_ij = N_ij A_i / D_ij.
Each output is written in observable canonical form with the delays as extra states (5.2):
    x_i(k+1) = A_i x_i(k) + Σ_j B_ij Δu_j(k) + D_i e_i(k),   y_i(k) = H_i x_i(k) + e_i(k)
    A_i = [-ã_i | I; 0],  B_ij = coefficients 1..v_i of z^-d_ij B_ij,
    D_i = c_i - ã_i (coefficients 1..v_i),  H_i = [1 0 ... 0]
and the outputs are stacked block-diagonally (5.3). A_i - D_i H_i is the companion matrix
of C_i: the observer's poles are the roots of C_i (5.31).

GPC-MR (ch. 6) writes one output's row the same way over Ã = Δ A but with positional
inputs, B̃_j = Δ B_j (6.13)-(6.15): ``output_row`` gives A and z^-d_j B_j for both.

Predictions (5.4)-(5.5), (6.16)-(6.18), one builder (``prediction_matrices``) for every
state-space law: with x̄_k = A x_k + D e_k (the state one step ahead before the move),
ŷ(k+j|k) = H A^(j-1) x̄_k + Σ_(l<j) H A^(j-1-l) B v_(k+l), i.e.

    Y = G V + F x_k + E e_k = G V + F̄ x̄_k,   F = F̄ A,  E = F̄ D              (5.5)

over the window j = N1..N2. The moves v are the increments Δu (GPC-DTC: zero after the
control horizon Nu) or the positional inputs u (GPC-MR: held after Nu, so G's last block
column sums the remaining Markov parameters H A^(l-1) B, (6.18)).

Cost of positional moves (6.19)-(6.21), also the constrained GPC-DTC's: with
U = [u_k; ..; u_(k+Nu-1)], ΔU = M U - E0 u_(k-1) (M the block difference matrix,
E0 = [I 0 ..]'), Y = G U + f and the weights Ψ (per predicted row), R_Δ, R_u (per move),

    J/2 = 1/2 U' Hq U + h' U + const,   Hq = G' Ψ G + M' R_Δ M + R_u
    h = G' Ψ (f - W) - M' R_Δ E0 u_(k-1) - R_u U_ref                          (6.21)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from controllers import poly

Array = np.ndarray

# Roots of two denominators closer than this (relative) are the same pole: sampled models
# share poles exactly when their continuous time constants are equal.
_SAME_ROOT = 1e-8


# ------------------------------------------------------------------ Diophantine (SISO)


def diophantine(a_tilde: Array, j_max: int) -> tuple[list[Array], list[Array]]:
    """E_j and F_j of 1 = E_j Ã + z^-j F_j (2.46) for j = 1..j_max (lists, index j - 1).

    Ã = ΔA with Ã[0] = 1. E_j has j coefficients, F_j has deg Ã.
    """
    at = np.asarray(a_tilde, dtype=float)
    if at.size < 2 or at[0] != 1.0:
        raise ValueError("Ã must be monic and of degree >= 1")
    n = at.size - 1
    e = np.array([1.0])
    f = -at[1:].copy()  # F_1 = z (1 - Ã)
    es, fs = [e.copy()], [f.copy()]
    for _ in range(1, j_max):
        f0 = f[0]
        e = np.concatenate([e, [f0]])
        f = np.concatenate([f[1:], [0.0]]) - f0 * at[1:]
        es.append(e.copy())
        fs.append(f.copy())
    assert all(x.size == n for x in fs)
    return es, fs


@dataclass(frozen=True)
class DiophantinePrediction:
    """ŷ(k+j|k) for j in ``steps``: g[row] · Δu(k..) + fy[row] · y(k..) + hdu[row] · Δu(k-1..).

    g:   (rows, j_max - d) future-move coefficients: g[row, c] multiplies Δu(k + c);
    fy:  (rows, deg Ã) the F_j coefficients on y_k, y_(k-1), ...;
    hdu: (rows, d + nb) the H_j coefficients on Δu(k-1), Δu(k-2), ..., Δu(k-d-nb).
    """

    steps: tuple[int, ...]
    g: Array
    fy: Array
    hdu: Array


def diophantine_prediction(
    b: Array, a_tilde: Array, d: int, steps: Sequence[int]
) -> DiophantinePrediction:
    """The GPC predictions (2.48)-(2.50) for the model Ã y = B z^-d Δu(k-1).

    b = b0 + b1 z^-1 + ... (the thesis's B: the DiscreteTF numerator without its leading
    zero), a_tilde = ΔA, d the whole delay in samples, steps the j of ŷ(k+j|k) (each >= 1).
    """
    b = np.asarray(b, dtype=float)
    js = tuple(int(j) for j in steps)
    if not js or min(js) < 1:
        raise ValueError("prediction steps must be >= 1")
    es, fs = diophantine(a_tilde, max(js))
    nb = b.size - 1
    n_future = max(max(js) - d, 0)
    n_past = d + nb
    g = np.zeros((len(js), n_future))
    hdu = np.zeros((len(js), n_past))
    fy = np.zeros((len(js), fs[0].size))
    for row, j in enumerate(js):
        eb = np.convolve(es[j - 1], b)  # coefficient l multiplies Δu(k + j - d - 1 - l)
        # Coefficient l moves at t = j - d - 1 - l relative to k: the first j - d of them
        # are future moves (t >= 0, in reverse order), the rest past ones, Δu(k - 1 - s)
        # with s = l - (j - d). Copied as slices: a loop per coefficient is O((d + N)^2)
        # interpreter steps over a horizon.
        split = j - d
        if split > 0:
            g[row, :split] = eb[split - 1 :: -1]
            hdu[row, : eb.size - split] = eb[split:]
        else:
            hdu[row, -split : eb.size - split] = eb
        fy[row] = fs[j - 1]
    return DiophantinePrediction(js, g, fy, hdu)


# ------------------------------------------------------------- state space (ch. 5)


@dataclass(frozen=True)
class CarimaModel:
    """The stacked observable-canonical CARIMA model (5.2)-(5.3) of an n x m plant.

    a (nx, nx), b (nx, m), h (n, nx); blocks[i] is the slice of output i's states.
    a_den[i] is A_i (the common denominator of row i), a_tilde[i] = Δ A_i, beta_num[i][j]
    the numerator of z^-d_ij B_ij (the element's Δu_j -> y_i numerator over Ã_i), poles[i]
    the roots of A_i (from the elements' denominators), delays the whole delays in samples
    (leading numerator zeros moved into them), zero[i][j] marks an element with N_ij = 0.
    """

    a: Array
    b: Array
    h: Array
    blocks: tuple[slice, ...]
    a_den: tuple[Array, ...]
    a_tilde: tuple[Array, ...]
    beta_num: tuple[tuple[Array, ...], ...]
    poles: tuple[tuple[complex, ...], ...]
    delays: Array
    zero: tuple[tuple[bool, ...], ...]

    @property
    def n(self) -> int:
        return self.h.shape[0]

    @property
    def m(self) -> int:
        return self.b.shape[1]

    @property
    def nx(self) -> int:
        return self.a.shape[0]

    def output_delays(self) -> Array:
        """d_i = max_j d_ij over the elements that are not zero (Algorithm 1)."""
        return np.array(
            [
                max(int(self.delays[i, j]) for j in range(self.m) if not self.zero[i][j])
                for i in range(self.n)
            ],
            dtype=int,
        )

    def steady_state(self, y0: Array) -> Array:
        """The state at rest with outputs y0 and no increments (Δu = 0, e = 0).

        In observable form x_i,l = Σ_(q>=l) (b_q Δu - ã_q x_i,1) z^-(q-l+1); at rest with
        Δu = 0 that is x_i,l = -Σ_(q>=l) ã_q y_i, and x_i,1 = y_i because Ã_i(1) = 0.
        """
        y = np.asarray(y0, dtype=float).reshape(-1)
        x = np.zeros(self.nx)
        for i, blk in enumerate(self.blocks):
            v = blk.stop - blk.start
            at = np.zeros(v + 1)
            at[: self.a_tilde[i].size] = self.a_tilde[i]
            tail = -np.cumsum(at[1:][::-1])[::-1]  # -Σ_(q>=l) ã_q, l = 1..v
            x[blk] = tail * y[i]
            x[blk.start] = y[i]  # exactly, not 1 - Ã(1) in rounding
        return x


def _element(num: Array, den: Array, delay: int) -> tuple[Array, Array, int, bool]:
    n = np.asarray(num, dtype=float).ravel()
    dd = poly.trim(np.asarray(den, dtype=float).ravel())
    if dd[0] == 0.0:
        raise ValueError("a denominator must start with a non-zero z^0 coefficient")
    n, dd = n / dd[0], dd / dd[0]
    if not np.any(n):
        return np.zeros(1), np.ones(1), 0, True
    if n[0] != 0.0:
        raise ValueError("a numerator has a z^0 term; the model must be strictly causal")
    d = int(delay)
    if d < 0:
        raise ValueError("delays must be >= 0 samples")
    lead = int(np.flatnonzero(n)[0])
    if lead > 1:  # leading zeros beyond the hold's one sample are dead time
        n = n[lead - 1 :]
        d += lead - 1
    return poly.trim(n), dd, d, False


def common_denominator(dens: Sequence[Array]) -> tuple[Array, list[complex]]:
    """Least common multiple of monic z^-1 polynomials, and its roots (every predictive
    model's common denominator: A_i of (5.1), A of (6.13)).

    Equal denominators (the usual case: elements sharing a time constant) are taken once
    exactly; a root shared by distinct ones is counted with its largest multiplicity.
    """
    distinct: list[Array] = []
    for d in dens:
        if not any(x.size == d.size and np.allclose(x, d, rtol=1e-13, atol=0) for x in distinct):
            distinct.append(d)
    if not distinct:
        return np.ones(1), []
    acc = distinct[0]
    acc_roots = [complex(r) for r in poly.roots(acc)]
    for d in distinct[1:]:
        rs = [complex(r) for r in poly.roots(d)]
        pool = list(acc_roots)
        new: list[complex] = []
        for r in rs:
            hit = next(
                (k for k, p in enumerate(pool) if abs(p - r) <= _SAME_ROOT * max(1.0, abs(r))),
                None,
            )
            if hit is None:
                new.append(r)
            else:
                pool.pop(hit)
        if len(new) == len(rs):
            acc = poly.mul(acc, d)  # coprime: exact product
        elif new:
            acc = poly.mul(acc, poly.from_roots(new))
        acc_roots += new
    return acc, acc_roots


def _padded(p: Array, size: int) -> Array:
    """Coefficients 1..size of p (zeros beyond its degree)."""
    out = np.zeros(size + 1)
    out[: p.size] = p
    return out[1:]


def observable_form(a_tilde: Array, b_polys: Sequence[Array], v: int) -> tuple[Array, Array]:
    """One output's observable canonical form with v states, (5.2) and (6.15).

    A_o (v x v): first column -ã_1..ã_v, ones above the diagonal; B_o (v x len(b_polys)):
    column j the coefficients 1..v of b_polys[j] (a delay is its leading zeros).
    """
    a = np.zeros((v, v))
    a[:, 0] = -_padded(a_tilde, v)
    a[: v - 1, 1:] += np.eye(v - 1)
    b = np.zeros((v, len(b_polys)))
    for j, bj in enumerate(b_polys):
        b[:, j] = _padded(bj, v)
    return a, b


def observer_column(c: Array, a_tilde: Array, v: int) -> Array:
    """D_i = c_i - ã_i, coefficients 1..v (5.2), (6.15): A_o - D_i H_i is C_i's companion."""
    return _padded(c, v) - _padded(a_tilde, v)


Element = tuple[Array | Sequence[float], Array | Sequence[float], int]  # (N_j, D_j, d_j)


@dataclass(frozen=True)
class OutputRow:
    """One output's elements N_j z^-d_j / D_j over their common denominator (5.1), (6.13).

    a_den is A (``common_denominator`` of the D_j with N_j != 0), a_tilde = Δ A, poles the
    roots of A; beta_num[j] = z^-d_j B_j = z^-d_j N_j A / D_j (zeros(1) for an element
    with N_j = 0, marked in zero[j]); delays the whole delays d_j (leading numerator zeros
    beyond the hold's one moved into them).
    """

    a_den: Array
    a_tilde: Array
    beta_num: tuple[Array, ...]
    poles: tuple[complex, ...]
    delays: tuple[int, ...]
    zero: tuple[bool, ...]


def output_row(elements: Sequence[Element]) -> OutputRow:
    """The row [N_j z^-d_j / D_j]_j over A: the numerators of (5.1) and, times Δ, of (6.13).

    Every N_j is in ascending powers of z^-1 with N_j[0] == 0 (the hold's delay), as in
    sim_plant.lti.DiscreteTF. A row whose every element is zero gives A = 1.
    """
    els = [_element(np.asarray(num), np.asarray(den), int(d)) for num, den, d in elements]
    a, roots = common_denominator([e[1] for e in els if not e[3]])
    betas: list[Array] = []
    for nj, dj, d, is_zero in els:
        if is_zero:
            betas.append(np.zeros(1))
            continue
        q = np.ones(1) if np.array_equal(dj, a) else poly.divide_exact(a, dj)
        betas.append(poly.trim(poly.shift(poly.mul(nj, q), d)))
    return OutputRow(
        a_den=a,
        a_tilde=poly.mul(np.array([1.0, -1.0]), a),
        beta_num=tuple(betas),
        poles=tuple(roots),
        delays=tuple(e[2] for e in els),
        zero=tuple(e[3] for e in els),
    )


def row_degrees(elements: Sequence[Element]) -> tuple[int, int, int] | None:
    """(deg A, max_j deg z^-d_j B_j, max_j d_j) of ``output_row(elements)`` over the
    elements with N_j != 0, without forming the numerators; None when every N_j is zero.

    deg z^-d_j B_j = d_j + deg N_j + deg A - deg D_j. Only A is computed (from the
    elements' roots), so sizing a model is cheap however long its delays.
    """
    els = [_element(np.asarray(num), np.asarray(den), int(d)) for num, den, d in elements]
    live = [e for e in els if not e[3]]
    if not live:
        return None
    deg_a = common_denominator([e[1] for e in live])[0].size - 1
    deg_b = max(d + (nj.size - 1) + deg_a - (dj.size - 1) for nj, dj, d, _ in live)
    return deg_a, deg_b, max(e[2] for e in live)


def _rows(
    num: Sequence[Sequence[Array | Sequence[float]]],
    den: Sequence[Sequence[Array | Sequence[float]]],
    delays: Array | Sequence[Sequence[int]],
) -> list[list[Element]]:
    """The nested n x m element lists as one list of (N_ij, D_ij, d_ij) per output."""
    n = len(num)
    if n == 0 or len(den) != n or any(len(r) == 0 for r in num):
        raise ValueError("the model needs at least one output and one input")
    m = len(num[0])
    dl = np.asarray(delays, dtype=int).reshape(n, m) if n * m else np.zeros((n, m), int)
    if any(len(r) != m for r in num) or any(len(r) != m for r in den):
        raise ValueError("every output row needs one element per input")
    return [
        [(np.asarray(num[i][j]), np.asarray(den[i][j]), int(dl[i, j])) for j in range(m)]
        for i in range(n)
    ]


def carima_model(
    num: Sequence[Sequence[Array | Sequence[float]]],
    den: Sequence[Sequence[Array | Sequence[float]]],
    delays: Array | Sequence[Sequence[int]],
) -> CarimaModel:
    """Build (5.2)-(5.3) from element transfer functions N_ij/D_ij z^-d_ij (n x m nested).

    Every N_ij is in ascending powers of z^-1 with N_ij[0] == 0 (the hold's delay), as in
    sim_plant.lti.DiscreteTF; fractional delays show as one extra numerator coefficient.
    """
    rows = [output_row(r) for r in _rows(num, den, delays)]
    for i, row in enumerate(rows):
        if all(row.zero):
            raise ValueError(f"output {i + 1} is moved by no input (every element is zero)")
    n, m = len(rows), len(rows[0].zero)
    v = [max(r.a_tilde.size - 1, max(b.size - 1 for b in r.beta_num), 1) for r in rows]
    nx = sum(v)
    a = np.zeros((nx, nx))
    b = np.zeros((nx, m))
    h = np.zeros((n, nx))
    blocks: list[slice] = []
    start = 0
    for i, row in enumerate(rows):
        blk = slice(start, start + v[i])
        blocks.append(blk)
        a[blk, blk], b[blk] = observable_form(row.a_tilde, row.beta_num, v[i])
        h[i, start] = 1.0
        start += v[i]
    return CarimaModel(
        a=a,
        b=b,
        h=h,
        blocks=tuple(blocks),
        a_den=tuple(r.a_den for r in rows),
        a_tilde=tuple(r.a_tilde for r in rows),
        beta_num=tuple(r.beta_num for r in rows),
        poles=tuple(r.poles for r in rows),
        delays=np.array([r.delays for r in rows], dtype=int).reshape(n, m),
        zero=tuple(r.zero for r in rows),
    )


def block_sizes(
    num: Sequence[Sequence[Array | Sequence[float]]],
    den: Sequence[Sequence[Array | Sequence[float]]],
    delays: Array | Sequence[Sequence[int]],
) -> tuple[list[int], list[int]]:
    """(v_i, d_i) of ``carima_model`` for the same arguments, without building it.

    v_i = max(deg Ã_i, max_j deg z^-d_ij B_ij, 1) states per output, deg Ã_i = deg A_i + 1
    (``row_degrees``), and d_i the output delays of Algorithm 1: sizing a model is cheap
    however long its delays, the model itself is O(nx²). Raises ValueError as
    ``carima_model`` would for a malformed model.
    """
    sizes: list[int] = []
    out_delays: list[int] = []
    for i, row in enumerate(_rows(num, den, delays)):
        deg = row_degrees(row)
        if deg is None:
            raise ValueError(f"output {i + 1} is moved by no input (every element is zero)")
        deg_a, deg_b, d_i = deg
        sizes.append(max(deg_a + 1, deg_b, 1))
        out_delays.append(d_i)
    return sizes, out_delays


def observer_gain(model: CarimaModel, c_polys: Sequence[Array]) -> Array:
    """D = diag(D_i), D_i = c_i - ã_i (5.2): A - D H is then the companion of C_i per block."""
    if len(c_polys) != model.n:
        raise ValueError(f"needs one C_i per output ({model.n}), got {len(c_polys)}")
    d = np.zeros((model.nx, model.n))
    for i, blk in enumerate(model.blocks):
        vi = blk.stop - blk.start
        c = poly.trim(np.asarray(c_polys[i], dtype=float))
        if c[0] != 1.0:
            raise ValueError("C_i must be monic (C_i[0] == 1)")
        if c.size - 1 > vi:
            raise ValueError(f"C_{i + 1} has degree {c.size - 1}, more than the {vi} states")
        d[blk, i] = observer_column(c, model.a_tilde[i], vi)
    return d


# ----------------------------------------------------------------- predictions (5.5)


@dataclass(frozen=True)
class Predictions:
    """Y = G V + F̄ x̄_k over j = first..horizon, stacked [ŷ(k+first); ...] (n each).

    f_bar (rows, nx): rows H A^(j-1);  ``f`` = f_bar A (rows H A^j);  g (rows, Nu m): the
    moves stacked [v_k; v_(k+1); ...] (m each), block (j, l) = H A^(j-1-l) B for l < j
    (the last block column summing the rest when the inputs are held, ``positional``).
    markov[j-1] = H A^(j-1) B for j = 1..horizon, the model's impulse coefficients.
    """

    f_bar: Array
    g: Array
    markov: Array
    a: Array

    @property
    def f(self) -> Array:
        """F = F̄ A of (5.5): the free response from x_k (before the innovation)."""
        out: Array = self.f_bar @ self.a
        return out


def prediction_matrices(
    a: Array,
    b: Array,
    h: Array,
    horizon: int,
    control_horizon: int,
    *,
    first: int = 1,
    positional: bool = False,
) -> Predictions:
    """F̄ and G of (5.5) or (6.16)-(6.18) for x(k+1) = A x + B v (+ D e), y = H x, any A,
    B, H, over the window j = first..horizon.

    v is Δu (zero after the control horizon) or, ``positional``, u itself (held after it).
    E of (5.5) is ``f_bar @ d`` for an observer gain D.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    h = np.asarray(h, dtype=float)
    big_n, nu, n1 = int(horizon), int(control_horizon), int(first)
    if big_n < 1:
        raise ValueError("the prediction horizon must be >= 1")
    if not 1 <= n1 <= big_n:
        raise ValueError("the prediction window must start in 1..prediction horizon")
    if not 1 <= nu <= big_n - n1 + 1:
        raise ValueError("the control horizon must lie in 1..prediction horizon")
    n, nx = h.shape
    m = b.shape[1]
    f_bar = np.zeros(((big_n - n1 + 1) * n, nx))
    markov = np.zeros((big_n, n, m))
    ha = h.copy()
    for j in range(big_n):
        if j >= n1 - 1:
            f_bar[(j - n1 + 1) * n : (j - n1 + 2) * n] = ha
        markov[j] = ha @ b
        ha = ha @ a
    g = np.zeros((f_bar.shape[0], nu * m))
    held = np.cumsum(markov, axis=0) if positional else markov
    for col in range(nu):
        # Block column col holds markov[j - 1 - col] in the block row of step j > col
        # (the running sum of them in the last column of held inputs).
        coef = held if col == nu - 1 else markov
        lo = max(n1 - 1 - col, 0)
        r0 = max(col + 1 - n1, 0)
        g[r0 * n :, col * m : (col + 1) * m] = coef[lo : big_n - col].reshape(-1, m)
    return Predictions(f_bar=f_bar, g=g, markov=markov, a=a)


def psi_weights(
    p: Sequence[int] | Array, output_delays: Sequence[int] | Array
) -> tuple[Array, int]:
    """Algorithm 1: the diagonal of Ψ and the horizon N = max N_i, N_i = p_i + d_i.

    Output i is weighted (1) at prediction steps k <= N_i and not (0) beyond; the entry of
    ŷ_i(k+j) is (j - 1) n + i, matching ``Predictions``.
    """
    pp = [int(x) for x in p]
    dd = [int(x) for x in output_delays]
    if len(pp) != len(dd):
        raise ValueError(f"needs one horizon per output ({len(dd)}), got {len(pp)}")
    if any(x < 0 for x in pp):
        raise ValueError("horizons must be >= 0")
    ni = [x + y for x, y in zip(pp, dd, strict=True)]
    big_n = max(ni)
    if big_n < 1:
        raise ValueError("every output has an empty window (p_i = d_i = 0)")
    steps = np.arange(1, big_n + 1)[:, None]
    psi = (steps <= np.asarray(ni)[None, :]).astype(float).reshape(-1)
    return psi, big_n


def unconstrained_gain(g: Array, psi: Array, lam: Array) -> Array:
    """(Gᵀ Ψ G + Λ)^-1 Gᵀ Ψ (5.8), Ψ = diag(psi), Λ = diag(lam) (one per column of G).

    The receding-horizon law takes its first m rows (5.9).
    """
    g = np.asarray(g, dtype=float)
    psi = np.asarray(psi, dtype=float).reshape(-1)
    lam = np.asarray(lam, dtype=float).reshape(-1)
    if lam.size != g.shape[1] or psi.size != g.shape[0]:
        raise ValueError("psi needs one weight per prediction row, lambda one per move")
    gp = g.T * psi
    hess = gp @ g + np.diag(lam)
    if np.linalg.cond(hess) > 1e12:
        raise ValueError(
            "Gᵀ Ψ G + Λ is singular: the weighted window does not see every move "
            "(lengthen the horizon or make lambda positive)"
        )
    out: Array = np.linalg.solve(hess, gp)
    return out


# ------------------------------------------------------ cost of positional moves (6.21)


@dataclass(frozen=True)
class PositionalCost:
    """The cost (6.19)-(6.21) of the positional moves U, ΔU = M U - E0 u_(k-1).

    md is M (m Nu square: I on the diagonal, -I below it), e0 = [I 0 ..]' (m Nu x m),
    r_d = diag(R_Δ) and r_l = diag(R_u) over the moves, gw = G' Ψ, hess = Hq (symmetric).
    """

    md: Array
    e0: Array
    r_d: Array
    r_l: Array
    gw: Array
    hess: Array

    def linear_term(self, free_z: Array, w_z: Array, u_prev_z: Array) -> Array:
        """h = G' Ψ (f - W) - M' R_Δ E0 u_(k-1) as a map of z, given f, W and u_(k-1) as
        maps of z (the R_u U_ref term is the caller's: it needs the constant 1)."""
        out: Array = self.gw @ (free_z - w_z) - self.md.T @ self.r_d @ self.e0 @ u_prev_z
        return out


def move_difference(m: int, control_horizon: int) -> tuple[Array, Array]:
    """(M, E0) of ΔU = M U - E0 u_(k-1) for Nu moves of m inputs (6.20)."""
    nv = int(m) * int(control_horizon)
    md = np.eye(nv) - np.eye(nv, k=-m)
    e0 = np.zeros((nv, m))
    e0[:m] = np.eye(m)
    return md, e0


def positional_cost(g: Array, psi: Array, r_du: Array, r_u: Array | None = None) -> PositionalCost:
    """Hq = G' Ψ G + M' R_Δ M (+ R_u) of (6.21) for the dynamic matrix G of positional
    moves (Nu blocks of m columns): psi one weight per row of G, r_du (and r_u) one per
    input, repeated over the moves."""
    g = np.asarray(g, dtype=float)
    rd = np.asarray(r_du, dtype=float).reshape(-1)
    m = rd.size
    nu = g.shape[1] // m
    md, e0 = move_difference(m, nu)
    r_d = np.diag(np.tile(rd, nu))
    r_l = np.zeros_like(md) if r_u is None else np.diag(np.tile(r_u, nu))
    gw = g.T * psi
    hess = gw @ g + md.T @ r_d @ md
    if r_u is not None:
        hess = hess + r_l
    hess = 0.5 * (hess + hess.T)
    return PositionalCost(md=md, e0=e0, r_d=r_d, r_l=r_l, gw=gw, hess=hess)


__all__ = [
    "CarimaModel",
    "DiophantinePrediction",
    "Element",
    "OutputRow",
    "PositionalCost",
    "Predictions",
    "block_sizes",
    "carima_model",
    "common_denominator",
    "diophantine",
    "diophantine_prediction",
    "move_difference",
    "observable_form",
    "observer_column",
    "observer_gain",
    "output_row",
    "positional_cost",
    "prediction_matrices",
    "psi_weights",
    "row_degrees",
    "unconstrained_gain",
]
