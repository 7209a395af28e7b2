"""The state-space DTC of thesis chapter 4 (FSA-DTC) and the Artstein predictor (§2.1.2):
design numbers, the filter conditions, and the Fig. 30 implementation in closed loop.

Reference values are the thesis's (the equation beside each). The OCR of the thesis
garbles many formulas; where a printed number needed reading, the comment says how
(docs/thesis-notes.md §5). The loops are closed on a small exact discrete simulation of
(4.32), x(k+1) = Ad x + Bd (u(k-d) + w_m) + Bw w_u, written here.
"""

from __future__ import annotations

import json
import math
import tracemalloc
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import scipy.linalg as sla
from numpy.polynomial import polynomial as P
from scipy.signal import cont2discrete
from support.printed import assert_printed, assert_printed_all

from controllers import fsa_dtc
from controllers.base import Controller, scalar_step
from controllers.fsa_dtc import FsaDesign, FsaDtc

Array = np.ndarray

# Benchmark case 1, (4.34): A = [[0, 1], [-9, 3]] (poles 1.5 ± 2.6j), B = [0, 1]', the
# unmatched input Bw = [1, 1]' (read from the OCR's columns), y = x1, h = 0.5 s; K = [45, 18]
# puts the poles at -6 and -9.
A1 = np.array([[0.0, 1.0], [-9.0, 3.0]])
B1 = np.array([[0.0], [1.0]])
BW1 = np.array([1.0, 1.0])
C1 = np.array([[1.0, 0.0]])
K1 = np.array([[45.0, 18.0]])
H1 = 0.5

# The NICU, (4.43) in minutes, and its sampled model as (4.44) prints it (Ts = 0.2, d = 31).
A_NICU = np.array([[-0.11206, 1.0], [-0.00120, 0.0]])
B_NICU = np.array([[0.0], [0.00027]])
AD_NICU = np.array([[0.97781, 0.19777], [-0.00023, 0.99997]])
BD_NICU = np.array([[5.5e-6], [5.54e-5]])
K_NICU = [-2.87, 231.04]  # the OCR drops the minus sign (thesis-notes §5)


def zoh(a: Array, b: Array, ts: float) -> tuple[Array, Array]:
    ad, bd, *_ = cont2discrete((a, b, np.eye(1, a.shape[0]), np.zeros((1, 1))), ts, method="zoh")
    return np.asarray(ad), np.asarray(bd)


def case1(ts: float, **kw: Any) -> FsaDesign:
    """Case 1 sampled at ts (h = d ts), K placing exp(-6 ts), exp(-9 ts)."""
    ad, bd = zoh(A1, B1, ts)
    d = round(H1 / ts)
    poles = [math.exp(-6 * ts), math.exp(-9 * ts)]
    if kw.pop("artstein", False):
        return fsa_dtc.design_artstein(ad, bd, C1, d, ts, closed_loop_poles=poles, **kw)
    return fsa_dtc.design(ad, bd, C1, d, ts, closed_loop_poles=poles, **kw)


def nicu(**kw: Any) -> FsaDesign:
    return fsa_dtc.design(AD_NICU, BD_NICU, C1, 31, 0.2, k=K_NICU, **kw)


# ------------------------------------------------------------- evaluating a design


def psi(des: FsaDesign, z: complex) -> Array:
    """Psi(z) = (zI - Ad + Bd K)^-1 Bd z^-d, as a vector."""
    n = des.n
    m = z * np.eye(n) - des.ad + des.bd @ des.k
    return np.linalg.solve(m, des.bd.astype(complex)).ravel() * z ** (-des.d)


def vnum_terms(des: FsaDesign, z: complex) -> tuple[Array, Array]:
    """(Vnum(z) as a row, the same with |coefficient| |z^-j|): V's numerator and the size
    of its terms."""
    pw = z ** -np.arange(max(len(v) for v in des.v_num), dtype=float)
    vals = np.array([np.dot(v, pw[: len(v)]) for v in des.v_num])
    size = np.array([np.dot(np.abs(v), np.abs(pw[: len(v)])) for v in des.v_num])
    if des.filter_on == "output":
        return vals[0] * des.c.ravel(), size[0] * np.abs(des.c.ravel())
    return vals, size


def v_at(des: FsaDesign, z: complex) -> Array:
    return vnum_terms(des, z)[0] / P.polyval(1 / z, des.v_den)


def condition_errors(des: FsaDesign) -> tuple[float, float]:
    """(4.19) and the worst (4.33), each relative to the size of its terms: V(1) - Kr C,
    and Vden(l) [1 - V(l) Psi(l)] = Vden(l) - Vnum(l) Psi(l) at each eigenvalue l of Ad
    (times Vden: a filter pole near an eigenvalue makes 1 - V Psi itself ill-conditioned;
    the NICU's 0.98 lies 1e-4 from one)."""
    num1, size1 = vnum_terms(des, 1.0)
    den1 = float(np.sum(des.v_den))
    e419 = float(np.max(np.abs(num1 - den1 * des.kr * des.c.ravel())))
    e419 /= float(np.max(size1 + abs(den1 * des.kr) * np.abs(des.c.ravel())))
    e433 = 0.0
    for lam in np.linalg.eigvals(des.ad):
        if abs(lam) < 1e-9:
            continue  # (4.33) has z^-d: at z = 0 only E = 0 stands (fsa_dtc's docstring)
        num, size = vnum_terms(des, lam)
        p = psi(des, lam)
        den = P.polyval(1 / lam, des.v_den)
        e433 = max(e433, abs(den - num @ p) / (abs(den) + size @ np.abs(p)))
    return e419, e433


def s_at_one(des: FsaDesign) -> tuple[float, float]:
    """(S(1), the size of its terms): S(1) = (K - V(1)) (I - Ad)^-1 Bd (when 1 is not an
    eigenvalue of Ad)."""
    g = np.linalg.solve(np.eye(des.n) - des.ad, des.bd).ravel()
    v1 = v_at(des, 1.0).real
    size = float(np.abs(des.k.ravel()) @ np.abs(g) + np.abs(v1) @ np.abs(g))
    return float((des.k.ravel() - v1) @ g), size


def s2_at_one(des: FsaDesign) -> float:
    """S2(1) = (V(1) - K Ad^d)(I - Ad)^-1 Bd, (4.28) at z = 1."""
    g = np.linalg.solve(np.eye(des.n) - des.ad, des.bd).ravel()
    kad = (des.k @ np.linalg.matrix_power(des.ad, des.d)).ravel()
    return float(((v_at(des, 1.0) - kad) @ g).real)


# ------------------------------------------------------------------- the simulation

Signal = Callable[[int], float]


def zero(k: int) -> float:
    return 0.0


def step_at(k0: int, value: float = 1.0) -> Signal:
    return lambda k: value if k >= k0 else 0.0


def simulate(
    des: FsaDesign,
    ctrl: Controller,
    ticks: int,
    r: Signal,
    *,
    wm: Signal = zero,
    wu: Signal = zero,
    bw: Array | list[float] | None = None,
    y_offset: float = 0.0,
    naive: bool = False,
    ad: Array | None = None,
    bd: Array | None = None,
) -> tuple[Array, Array, Array]:
    """(y, u, y_pred) per tick of the loop closed on (4.32) from rest: at tick k the law
    is told y(k) (or x(k)) and the input applied at k-1; ``naive`` tells it its own
    request instead. The plant's matrices default to the design's."""
    ad = des.ad if ad is None else ad
    bd = des.bd if bd is None else bd
    n = des.n
    bw_col = np.zeros((n, 1)) if bw is None else np.asarray(bw, dtype=float).reshape(n, 1)
    x = np.zeros((n, 1))
    line: deque[float] = deque([0.0] * des.d, maxlen=des.d) if des.d else deque()
    meas0 = np.full(1, y_offset) if des.filter_on == "output" else np.zeros(n)
    ctrl.reset(meas0, np.zeros(1))
    told = 0.0
    ys, us, preds = [], [], []
    for k in range(ticks):
        y = float((des.c @ x)[0, 0]) + y_offset
        meas = np.array([y]) if des.filter_on == "output" else x.ravel().copy()
        u = float(ctrl.step(np.array([r(k)]), meas, np.array([told]))[0])
        pred = ctrl.prediction()
        ys.append(y)
        us.append(u)
        preds.append(float(pred[0]) if pred is not None else math.nan)
        if des.d:
            delayed = line[0]
            line.append(u)
        else:
            delayed = u
        x = ad @ x + bd * (delayed + wm(k)) + bw_col * wu(k)
        told = float(ctrl.requested()[0]) if naive else u
    return np.array(ys), np.array(us), np.array(preds)


# ------------------------------------------------------------------ case 1, continuous


def continuous_filter(tau: float, q: int, omega: float | None = None) -> tuple[Array, float]:
    """The continuous-time design of §4.4 on case 1, the counterpart of fsa_dtc.design's
    state filter: V_i(s) = sum_j c_ij s^j / (tau s + 1)^q with V(0) = Kr C (4.19),
    V(l) Psi(l) = 1 at the eigenvalues of A (4.21), and for a sinusoid V(+-jw) =
    C / (C Psi(jw)), which with (4.20) is the form of (4.23). Returns (c, Kr)."""
    n = 2
    kr = 1.0 / float((C1 @ np.linalg.solve(B1 @ K1 - A1, B1))[0, 0])  # (4.16)
    length = 2 if omega is None else 4

    def psi_c(s: complex) -> Array:
        return np.linalg.solve(s * np.eye(n) - A1 + B1 @ K1, B1.astype(complex)).ravel() * np.exp(
            -H1 * s
        )

    def v_rows(s: complex) -> Array:  # V(s) = v_rows(s) @ c.ravel()
        m = np.zeros((n, n * length), dtype=complex)
        for i in range(n):
            m[i, i * length : (i + 1) * length] = s ** np.arange(length) / (tau * s + 1) ** q
        return m

    rows: list[Array] = [v_rows(0.0)]
    rhs: list[Array] = [kr * C1.ravel().astype(complex)]
    for lam in np.linalg.eigvals(A1):
        rows.append((psi_c(lam) @ v_rows(lam))[None, :])
        rhs.append(np.ones(1, dtype=complex))
    if omega is not None:
        s = 1j * omega
        rows.append(v_rows(s))
        rhs.append(C1.ravel() / (C1 @ psi_c(s))[0])
    m, b = np.vstack(rows), np.concatenate(rhs)
    a = np.vstack([m.real, m.imag])
    sol = np.linalg.lstsq(a, np.concatenate([b.real, b.imag]), rcond=None)[0]
    np.testing.assert_allclose(a @ sol, np.concatenate([b.real, b.imag]), atol=1e-10)
    return sol.reshape(n, length), kr


def continuous_s2(c: Array, tau: float, q: int) -> Array:
    """The numerator of S2(s) = (V(s) - K e^(Ah)) (sI - A)^-1 B (4.28) over (tau s + 1)^q,
    ascending in s, with det(sI - A) = s^2 - 3 s + 9 divided out exactly (Proposition 1)."""
    den = P.polypow([1.0, tau], q)
    row = [P.polysub(c[i], den * (K1 @ sla.expm(A1 * H1))[0, i]) for i in range(2)]
    num = P.polyadd(row[0], P.polymul(row[1], [0.0, 1.0]))  # (sI - A)^-1 B = [1, s]' / det
    quo, rem = P.polydiv(num, [9.0, -3.0, 1.0])
    assert np.max(np.abs(rem)) < 1e-9 * np.max(np.abs(num))
    return np.asarray(quo)


def test_case1_continuous_filters_435_436_437() -> None:
    # (4.35), tau = 0.5: V = [(-80.06 s + 54) / (0.5 s + 1), 56.55 s / (0.5 s + 1)];
    # (4.36), tau = 0.1: [(-18.24 s + 54) / (0.1 s + 1), 29.85 s / (0.1 s + 1)];
    # (4.37): S2(0) = 23.174 for both (it depends on V(0) = Kr C alone).
    for tau, printed in ((0.5, ("54", "-80.06", "56.55")), (0.1, ("54", "-18.24", "29.85"))):
        c, kr = continuous_filter(tau, 1)
        assert_printed(kr, "54")  # (4.16), as §4.6 says
        assert_printed_all([c[0, 0], c[0, 1], c[1, 1]], printed)
        assert abs(c[1, 0]) < 1e-12  # V2(0) = 0: the second entry is b13 s, (4.22)
        assert_printed(continuous_s2(c, tau, 1)[0], "23.174")


def test_case1_continuous_sinusoidal_filter_439_440() -> None:
    # (4.39), tau = 0.3, w = 1 rad/s (w_u = 0.5 + sin t):
    # V = [(3.735 s^3 + 58.97 s^2 + 66.22 s + 54) / (0.3 s + 1)^3, 12.88 (s^2 + 1) s / (.)^3]
    # and (4.40) S2 = (11.08 s^2 + 23.12 s + 23.17) / (0.3 s + 1)^3.
    c, _ = continuous_filter(0.3, 3, omega=1.0)
    assert_printed_all(c[0, :3], ["54", "66.22", "58.97"])
    # The leading coefficient comes out 3.7334 against the OCR's "3.735", 0.04 % off while
    # the six others round to the print: read as an OCR slip for 3.733.
    assert abs(c[0, 3] / 3.735 - 1) < 1e-3 and abs(c[0, 3] - 3.733) < 5e-4
    # The second entry is b15 s (s^2 + w^2): zero at 0 and at +-jw, the form of (4.23).
    assert_printed(c[1, 1], "12.88")
    assert_printed(c[1, 3], "12.88")
    assert abs(c[1, 0]) < 1e-9 and abs(c[1, 2]) < 1e-9
    assert_printed_all(continuous_s2(c, 0.3, 3), ["23.17", "23.12", "11.08"])


# --------------------------------------------------------------------- case 1, discrete


@pytest.mark.parametrize("filter_on", ["output", "state"])
def test_case1_discrete_design(filter_on: str) -> None:
    # §4.5.2 on (4.34) sampled at Ts = 0.05 s (h = 10 Ts): K places exp(-6 Ts), exp(-9 Ts);
    # V's poles exp(-Ts / tau), tau = 0.5 as (4.35) (one for the state filter as (4.22),
    # two for the output filter).
    ts = 0.05
    poles = [math.exp(-ts / 0.5)] * (2 if filter_on == "output" else 1)
    des = case1(ts, filter_poles=poles, filter_on=filter_on)
    assert des.d == 10 and des.kind == "fsa-dtc" and des.filter_on == filter_on
    ad, _ = zoh(A1, B1, ts)
    np.testing.assert_allclose(des.ad, ad, rtol=0, atol=0)
    m = des.ad - des.bd @ des.k
    np.testing.assert_allclose(
        np.sort(np.linalg.eigvals(m).real), sorted(math.exp(-p * ts) for p in (6, 9)), atol=1e-12
    )
    # Kr = [C (I + Bd K - Ad)^-1 Bd]^-1 (§4.5.2 step 2): 34.886 at this Ts, tending to the
    # continuous 54 as Ts -> 0 (test_case1_discrete_tends_to_the_continuous_design).
    kr = 1.0 / float((C1 @ np.linalg.solve(np.eye(2) + des.bd @ des.k - des.ad, des.bd))[0, 0])
    assert des.kr == pytest.approx(kr, rel=1e-12)
    e419, e433 = condition_errors(des)
    assert e419 < 1e-9 and e433 < 1e-9  # (4.19), (4.33)
    assert s_at_one(des)[0] == pytest.approx(-1.0, abs=1e-9)  # (4.18)
    # Every eigenvalue of Ad cancelled: S2's minimal realisation has V's poles only.
    np.testing.assert_allclose(np.sort(des.s2_poles.real), poles, atol=1e-6)
    np.testing.assert_allclose(des.s2_poles.imag, 0.0, atol=1e-6)
    # S2(1) depends on V(1) = Kr C alone: the same for both filters, the discrete (4.37).
    assert s2_at_one(des) == pytest.approx(16.219819414, rel=1e-8)


def test_case1_discrete_tends_to_the_continuous_design() -> None:
    # The discrete design approaches (4.35)-(4.37) at first order in Ts: at Ts = 5e-4 s
    # (d = 1000) Kr, S2(1) and V(e^(j w Ts)) are within 1 % of 54, 23.174 and V(jw) of (4.35).
    ts = 5e-4
    des = case1(ts, filter_poles=[math.exp(-ts / 0.5)], filter_on="state")
    assert des.d == 1000
    assert des.kr == pytest.approx(54.0, rel=1e-2)
    assert s2_at_one(des) == pytest.approx(23.174, rel=1e-2)
    c, _ = continuous_filter(0.5, 1)
    for w in (0.5, 2.0, 5.0):
        s = 1j * w
        v_c = np.array([P.polyval(s, c[i]) for i in range(2)]) / (0.5 * s + 1)
        v_d = v_at(des, complex(np.exp(s * ts)))
        np.testing.assert_allclose(v_d, v_c, rtol=1e-2)
    e419, e433 = condition_errors(des)
    assert e419 < 1e-9 and e433 < 1e-9


# --------------------------------------------------------------------------- the NICU


def test_nicu_443_444() -> None:
    # (4.44) as printed, K = [-2.87, 231.04], V = [V1, 0], V1 = (v0 z^2 + v1 z + v2) / (z -
    # 0.98)^2 on the output. The thesis prints Kr = 27.37 and (90.857, -179.4, 88.51).
    des = nicu(filter_poles=[0.98, 0.98], filter_on="output")
    # Kr is sensitive to the fourth digits of I - Ad + Bd K: from the printed matrices it is
    # 27.24; exact sampling of (4.43) gives 27.46 (below), and either printed matrix with
    # the other exact gives 27.35: the print's rounding of Ad and Bd explains the gap.
    assert_printed(des.kr, "27.24")
    assert len(des.v_num) == 1
    np.testing.assert_allclose(des.v_den, [1.0, -1.96, 0.9604], atol=1e-15)
    assert_printed_all(des.v_num[0], ["90.93", "-179.50", "88.58"])  # thesis-notes §5
    np.testing.assert_allclose(des.v_num[0], [90.857, -179.4, 88.51], rtol=1e-3)
    e419, e433 = condition_errors(des)
    assert e419 < 1e-9 and e433 < 1e-9
    np.testing.assert_allclose(des.s2_poles, [0.98, 0.98], atol=1e-6)


def test_nicu_sampled_exactly() -> None:
    # (4.43) sampled exactly at 0.2 min: Ad rounds (truncates) to the printed (4.44), Bd is
    # 2.6 % below the printed [5.5e-6, 5.54e-5] (it is not a rounding of it); Kr = 27.46.
    ad, bd = zoh(A_NICU, B_NICU, 0.2)
    np.testing.assert_allclose(ad, AD_NICU, atol=1e-5)
    np.testing.assert_allclose(bd.ravel(), [5.36e-6, 5.40e-5], rtol=1e-3)
    des = fsa_dtc.design(ad, bd, C1, 31, 0.2, k=K_NICU, filter_poles=[0.98, 0.98])
    assert_printed(des.kr, "27.46")
    e419, e433 = condition_errors(des)
    assert e419 < 1e-9 and e433 < 1e-9


def test_nicu_set_point_step_and_windup() -> None:
    # Fig. 36's step from 22.1 °C to 28 °C, the heater 0..100 %; with it limited to 40 %
    # the loop saturates for about 70 min. Driven by the applied input nothing winds up:
    # no overshoot. Told its own request instead (a naive implementation), it overshoots
    # by 1.8 °C.
    des = nicu(filter_poles=[0.98, 0.98])
    for u_max, naive_peak in ((100.0, 28.01), (40.0, 29.5)):
        y, u, _ = simulate(des, FsaDtc(des, 0.0, u_max), 3000, lambda k: 28.0, y_offset=22.1)
        assert np.max(y) < 28.0 + 1e-6
        assert abs(y[-1] - 28.0) < 1e-6
        assert np.all((u >= 0.0) & (u <= u_max))
        yn, un, _ = simulate(
            des, FsaDtc(des, 0.0, u_max), 3000, lambda k: 28.0, y_offset=22.1, naive=True
        )
        assert np.max(yn) > naive_peak
        if u_max < 100.0:
            assert np.sum(u >= u_max) > 300  # saturated for a long time
            assert np.sum(un >= u_max) > np.sum(u >= u_max)  # and the naive one longer


# ------------------------------------------------------- the conditions on other plants


def random_plant(rng: np.random.Generator, n: int, unstable: bool) -> tuple[Array, Array, Array]:
    """A continuous (A, B, C) with well-separated modes: real ones in [-2, -0.3] (one in
    [0.2, 0.8] if unstable) and complex pairs, in a random well-conditioned basis."""
    blocks: list[Array] = []
    left = n
    while left:
        if left >= 2 and rng.random() < 0.4:
            re, im = rng.uniform(-1.5, 0.5 if unstable else -0.3), rng.uniform(0.5, 2.0)
            blocks.append(np.array([[re, im], [-im, re]]))
            left -= 2
        else:
            blocks.append(np.array([[rng.uniform(-2.0, -0.3)]]))
            left -= 1
    if unstable and not any(np.max(np.linalg.eigvals(b).real) > 0 for b in blocks):
        blocks[0] = np.array([[rng.uniform(0.2, 0.8)]]) if blocks[0].shape == (1, 1) else blocks[0]
        blocks[0][0, 0] = abs(blocks[0][0, 0]) + 0.2
    t = np.linalg.qr(rng.standard_normal((n, n)))[0] @ np.diag(rng.uniform(0.5, 2.0, n))
    a = t @ sla.block_diag(*blocks) @ np.linalg.inv(t)
    return a, rng.standard_normal((n, 1)), rng.standard_normal((1, n))


@pytest.mark.parametrize("seed", range(4))
def test_conditions_hold_on_random_plants(seed: int) -> None:
    # (4.19) and (4.33) to 1e-9 relative to the size of their terms (the output filter's
    # coefficients cancel: the NICU's 90.93 - 179.50 + 88.58 = 0.01; floating point can do
    # no better than its terms), S(1) = -1 (4.18), S2 stable (Proposition 1), on stable and
    # unstable plants, both filters, with and without a sinusoid.
    rng = np.random.default_rng(seed)
    accepted = 0
    for trial in range(24):
        n = int(rng.integers(1, 4))
        unstable = bool(trial % 2)
        a, b, c = random_plant(rng, n, unstable)
        ts = 0.2
        ad, bd = zoh(a, b, ts)
        d = int(rng.integers(0, 25))
        filter_on = "output" if trial % 4 < 2 else "state"
        w = float(rng.uniform(0.3, 2.0)) if trial % 3 == 0 else None
        des = fsa_dtc.design(
            ad,
            bd,
            c,
            d,
            ts,
            closed_loop_poles=list(rng.uniform(0.3, 0.8, n)),
            filter_poles=list(rng.uniform(0.6, 0.9, int(rng.integers(1, 4)))),
            filter_on=filter_on,
            reject_frequency=w,
        )
        accepted += 1
        e419, e433 = condition_errors(des)
        assert e419 < 1e-9 and e433 < 1e-9, (trial, e419, e433)
        s1, size = s_at_one(des)
        assert abs(s1 + 1.0) < 1e-9 * size
        assert np.all(np.abs(des.s2_poles) < 1.0)
        if unstable:
            assert np.max(np.abs(np.linalg.eigvals(ad))) > 1.0
        if w is not None:  # (4.20): 1 - V Psi = 0 at e^(j w Ts), i.e. S(z_w) = -1
            z = complex(np.exp(1j * w * ts))
            num_w, size_w = vnum_terms(des, z)
            p = psi(des, z)
            den = P.polyval(1 / z, des.v_den)
            assert abs(den - num_w @ p) < 1e-9 * (abs(den) + size_w @ np.abs(p))
    assert accepted == 24


def _jordan(lam: float) -> Array:
    return np.array([[lam, 1.0], [0.0, lam]])


# Plants whose eigenvalues need more than (4.33) at simple points: a repeated unstable
# eigenvalue (a Jordan block), an integrator, a double integrator, an integrator beside an
# unstable pole, a complex unstable pair (case 1), an unstable first-order plant ((5.32),
# e^-s / (s - 1)), and a discrete model with an eigenvalue at 0 (a held input as a state).
SPECIAL = {
    "jordan-unstable": (_jordan(0.4), np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]])),
    "integrator-lag": (np.array([[0.0, 1.0], [0.0, -1.0]]), B1, C1),
    "double-integrator": (np.array([[0.0, 1.0], [0.0, 0.0]]), B1, C1),
    "integrator-unstable": (np.array([[0.0, 1.0], [0.0, 0.5]]), B1, C1),
    "case-1": (A1, B1, C1),
    "first-order-5.32": (np.array([[1.0]]), np.array([[1.0]]), np.array([[1.0]])),
}


def special_design(name: str, filter_on: str, **kw: Any) -> FsaDesign:
    if name == "held-input":
        # x1(k+1) = 0.95 x1 + 0.03 x2 + 0.02 u(k-d), x2(k+1) = u(k-d): eigenvalue 0.
        ad = np.array([[0.95, 0.03], [0.0, 0.0]])
        bd = np.array([[0.02], [1.0]])
        return fsa_dtc.design(
            ad, bd, C1, 8, 0.1, closed_loop_poles=[0.6, 0.7], filter_on=filter_on, **kw
        )
    a, b, c = SPECIAL[name]
    ts = 0.1
    ad, bd = zoh(a, b, ts)
    n = a.shape[0]
    poles = [0.7, 0.75][:n]
    return fsa_dtc.design(ad, bd, c, 5, ts, closed_loop_poles=poles, filter_on=filter_on, **kw)


@pytest.mark.parametrize("filter_on", ["output", "state"])
@pytest.mark.parametrize("name", [*SPECIAL, "held-input"])
def test_special_eigenvalues_reject_step_disturbances(name: str, filter_on: str) -> None:
    # Zero steady-state error after a matched (input) and an unmatched step disturbance;
    # (4.19) exactly; S2 stable; the conditions at the eigenvalues where (4.33) is defined.
    # Two poles for the output filter, one for the state filter (as (4.22)).
    des = special_design(name, filter_on, filter_poles=[0.8] * (2 if filter_on == "output" else 1))
    assert np.all(np.abs(des.s2_poles) < 1.0)
    e419, _ = condition_errors(des)
    assert e419 < 1e-9
    n = des.n
    bw = np.ones(n)
    ticks = 1500
    y, u, _ = simulate(
        des, FsaDtc(des), ticks, lambda k: 1.0, wm=step_at(300, 0.5), wu=step_at(800, 0.2), bw=bw
    )
    assert abs(y[299] - 1.0) < 1e-6  # the set-point
    assert abs(y[799] - 1.0) < 1e-6  # the matched disturbance rejected
    assert abs(y[-1] - 1.0) < 1e-6  # the unmatched one
    assert np.all(np.isfinite(u))


@pytest.mark.parametrize("filter_on", ["output", "state"])
def test_feedback_that_keeps_an_open_loop_pole(filter_on: str) -> None:
    # K = [0, 0.35] leaves Ad's 0.9 in place (K v = 0: Psi has a pole there, and (4.33)
    # reads V(0.9) v = 0) and moves the unstable 1.05 to 0.7: S2 still cancels both.
    ad, bd, c = np.diag([0.9, 1.05]), np.ones((2, 1)), np.ones((1, 2))
    poles = [0.8] * (2 if filter_on == "output" else 1)
    des = fsa_dtc.design(ad, bd, c, 5, 0.1, k=[0.0, 0.35], filter_poles=poles, filter_on=filter_on)
    np.testing.assert_allclose(des.s2_poles, poles, atol=1e-6)
    y, _, _ = simulate(
        des,
        FsaDtc(des),
        1500,
        lambda k: 1.0,
        wm=step_at(300, 0.5),
        wu=step_at(800, 0.2),
        bw=[1.0, 1.0],
    )
    for k in (299, 799, 1499):
        assert abs(y[k] - 1.0) < 1e-6


def test_held_input_with_more_filter_poles() -> None:
    # An eigenvalue at 0 with more filter poles than numerator coefficients: (4.33) holds
    # there for any V, so the output numerator is one coefficient shorter; the state filter
    # is refused (test_refused_designs_say_why_in_one_line).
    des = special_design("held-input", "output", filter_poles=[0.8, 0.8, 0.8])
    assert len(des.v_num[0]) == 2  # n + 1 = 3, less one
    e419, e433 = condition_errors(des)
    assert e419 < 1e-9 and e433 < 1e-9
    y, _, _ = simulate(des, FsaDtc(des), 1500, lambda k: 1.0, wm=step_at(300, 0.5))
    assert abs(y[299] - 1.0) < 1e-6 and abs(y[-1] - 1.0) < 1e-6


def test_unstable_plant_stays_exact_over_a_long_run() -> None:
    # The FSA sum over the window is computed as a sum, not recursively through Ad: on the
    # unstable case 1 the loop holds the set-point to rounding for 20 000 ticks.
    des = case1(0.05, filter_poles=[math.exp(-0.1)] * 2)
    y, _, pred = simulate(des, FsaDtc(des), 20_000, lambda k: 1.0)
    assert np.max(np.abs(y[400:] - 1.0)) < 1e-9
    assert np.max(np.abs(pred[-1000:] - 1.0)) < 1e-9


# --------------------------------------------------------------- disturbance rejection


@pytest.mark.parametrize("filter_on", ["output", "state"])
def test_case1_rejects_matched_and_unmatched_steps(filter_on: str) -> None:
    # §4.6 (Fig. 31's scenario, sampled at Ts = 0.05 s): a unit set-point, a unit matched
    # disturbance at 5 s, a unit unmatched one (Bw = [1, 1]') at 15 s: zero steady state.
    # The Artstein predictor, with the same K and set-point response, leaves an offset.
    ts = 0.05
    poles = [math.exp(-ts / 0.5)] * (2 if filter_on == "output" else 1)
    des = case1(ts, filter_poles=poles, filter_on=filter_on)
    art = case1(ts, artstein=True, filter_on=filter_on)
    args: dict[str, Any] = dict(wm=step_at(100), wu=step_at(300), bw=BW1)
    y, _, _ = simulate(des, FsaDtc(des), 600, lambda k: 1.0, **args)
    ya, _, _ = simulate(art, FsaDtc(art), 600, lambda k: 1.0, **args)
    for k in (99, 299, 599):
        assert abs(y[k] - 1.0) < 1e-6, k
    np.testing.assert_allclose(ya[:100], y[:100], atol=1e-9)  # the same Hyr (4.15)
    assert abs(ya[299] - 1.0) > 0.1 and abs(ya[599] - 1.0) > 0.1


@pytest.mark.parametrize("filter_on", ["output", "state"])
def test_artstein_leaves_an_offset_under_a_step_input_disturbance(filter_on: str) -> None:
    # (2.20): the prediction misses the disturbance, so no integral action: an offset.
    for des in (case1(0.05, artstein=True, filter_on=filter_on), special_design_artstein()):
        y, _, _ = simulate(des, FsaDtc(des), 1500, lambda k: 1.0, wm=step_at(200, 0.3))
        assert abs(y[199] - 1.0) < 1e-6
        assert abs(y[-1] - y[-2]) < 1e-9  # settled
        assert abs(y[-1] - 1.0) > 1e-3


def special_design_artstein() -> FsaDesign:
    """The Artstein predictor on the chamber's integrating model (3.43), pole 0.9."""
    return fsa_dtc.design_artstein([[1.0]], [[0.12]], [[1.0]], 10, 0.2, closed_loop_poles=[0.9])


@pytest.mark.parametrize("filter_on", ["output", "state"])
def test_sinusoid_rejected_with_reject_frequency(filter_on: str) -> None:
    # (4.39)'s scenario sampled at Ts = 0.05 s: w_u = (0.5 + sin t) from 10 s (Bw = [1, 1]'),
    # V's poles exp(-Ts / 0.3) (three, as (0.3 s + 1)^3), w = 1 rad/s: the output returns to
    # the set-point; the step filter leaves a sinusoid.
    ts = 0.05
    poles = [math.exp(-ts / 0.3)] * 3
    des = case1(ts, filter_poles=poles, filter_on=filter_on, reject_frequency=1.0)
    step_only = case1(ts, filter_poles=poles, filter_on=filter_on)

    def wu(k: int) -> float:
        return 0.5 + math.sin(k * ts) if k >= 200 else 0.0

    ticks = 2400  # 120 s
    y, _, _ = simulate(des, FsaDtc(des), ticks, lambda k: 1.0, wu=wu, bw=BW1)
    ys, _, _ = simulate(step_only, FsaDtc(step_only), ticks, lambda k: 1.0, wu=wu, bw=BW1)
    tail = slice(ticks - 400, ticks)  # the last 20 s, three periods
    assert np.max(np.abs(y[tail] - 1.0)) < 1e-6
    assert np.max(np.abs(ys[tail] - 1.0)) > 1e-2


# ------------------------------------------------------------------- the implementation


@pytest.mark.parametrize(
    "make",
    [
        lambda: case1(0.05, filter_poles=[math.exp(-0.1)] * 2),
        lambda: case1(0.05, filter_poles=[math.exp(-0.1)], filter_on="state"),
        lambda: case1(0.05, artstein=True),
        lambda: case1(0.05, artstein=True, filter_on="state"),
        lambda: nicu(filter_poles=[0.98, 0.98]),
    ],
    ids=["output", "state", "artstein-output", "artstein-state", "nicu"],
)
def test_prediction_is_the_output_d_samples_ahead(make: Callable[[], FsaDesign]) -> None:
    # Nominally (no disturbance) C x̂(k+d) is y(k+d): exactly the FSA sum (2.19) with the
    # states measured; through l(z) with the output only.
    des = make()
    y, _, pred = simulate(des, FsaDtc(des, -1e6, 1e6), 400, lambda k: 1.0 + 0.5 * (k > 200))
    scale = float(np.max(np.abs(y)))
    np.testing.assert_allclose(pred[: -des.d], y[des.d :], rtol=0, atol=1e-9 * scale)


@pytest.mark.parametrize("artstein", [False, True])
def test_output_prediction_equals_y_at_rest_under_a_disturbance(artstein: bool) -> None:
    # l(1) = 1 and its S(1) = 0: at rest the prediction is the measured output, however
    # far a disturbance has moved the plant from the model.
    des = case1(0.05, artstein=True) if artstein else case1(0.05, filter_poles=[0.9, 0.9])
    y, _, pred = simulate(
        des, FsaDtc(des), 1500, lambda k: 1.0, wm=step_at(100, 0.5), wu=step_at(300), bw=BW1
    )
    assert abs(pred[-1] - y[-1]) < 1e-9 and abs(y[-1] - y[-2]) < 1e-9


def test_controller_protocol_and_scalar_path() -> None:
    out = FsaDtc(nicu(filter_poles=[0.98, 0.98]), 0.0, 100.0)
    state = FsaDtc(case1(0.05, filter_poles=[0.9], filter_on="state"))
    assert isinstance(out, Controller) and isinstance(state, Controller)
    assert scalar_step(out) is not None
    assert scalar_step(state) is None  # two measured states: no scalar fast path
    with pytest.raises(ValueError, match="y needs 2 values"):
        state.step(np.ones(1), np.ones(1), np.zeros(1))
    with pytest.raises(ValueError, match="y needs 1 values"):
        out.step(np.ones(1), np.ones(2), np.zeros(1))
    # Bumpless in the state form too: at reset (x0, u0), r = C x0 asks for u0.
    x0 = np.array([0.3, -0.2])
    state.reset(x0, np.array([0.7]))
    for _ in range(20):
        assert state.step(np.array([0.3]), x0, np.array([0.7]))[0] == pytest.approx(0.7, abs=1e-12)
    snap = state.snapshot()
    assert set(snap) == {"u_c", "u_fb", "y_pred"} and all(
        isinstance(v, float) for v in snap.values()
    )
    art = FsaDtc(case1(0.05, artstein=True))
    art.reset(np.array([0.4]), np.array([2.0]))  # a disturbance of 2 held at the start
    assert art.step(np.array([0.4]), np.array([0.4]), np.array([2.0]))[0] == pytest.approx(2.0)
    assert "bias" in art.snapshot()


def test_as_dict_is_the_contract_json() -> None:
    # docs/contract.md §6.1: {"type", "delay_steps", "ad", "bd", "c", "k", "kr",
    # "filter_on", "v": {"num", "den"}, "s2_poles"}; every value JSON, poles as [re, im].
    for des in (
        nicu(filter_poles=[0.98, 0.98]),
        case1(0.05, filter_poles=[0.9], filter_on="state"),
        case1(0.05, artstein=True),
        case1(0.05, artstein=True, filter_on="state"),
    ):
        out = json.loads(json.dumps(des.as_dict()))
        assert set(out) == {
            "type", "delay_steps", "ad", "bd", "c", "k", "kr", "filter_on", "v", "s2_poles",
        }  # fmt: skip
        assert out["type"] == des.kind and out["delay_steps"] == des.d
        assert np.shape(out["ad"]) == (2, 2) and np.shape(out["bd"]) == (2, 1)
        assert np.shape(out["c"]) == (1, 2) and np.shape(out["k"]) == (1, 2)
        assert len(out["v"]["num"]) == (1 if des.filter_on == "output" else 2)
        assert out["v"]["den"][0] == 1.0
        assert all(len(p) == 2 for p in out["s2_poles"])
    assert case1(0.05, artstein=True, filter_on="state").as_dict()["s2_poles"] == []


# ----------------------------------------------------------------------------- refused

AD1, BD1 = zoh(A1, B1, 0.05)
GOOD = dict(closed_loop_poles=[0.74, 0.64], filter_poles=[0.9])


@pytest.mark.parametrize(
    ("args", "kw", "message"),
    [
        ((AD1, BD1, C1, 10, 0.05), dict(k=[1.0, 2.0], **GOOD), "exactly one of k and"),
        ((AD1, BD1, C1, 10, 0.05), dict(filter_poles=[0.9]), "exactly one of k and"),
        ((AD1, BD1, C1, 10, 0.05), dict(closed_loop_poles=[0.7, 0.6]), "needs filter_poles"),
        ((AD1, BD1, C1, 10, 0.05), dict(GOOD, filter_poles=[1.2]), "inside the unit circle"),
        ((AD1, BD1, C1, 10, 0.05), dict(GOOD, filter_poles=[0.5 + 0.2j]), "conjugate pairs"),
        ((AD1, BD1, C1, 10, 0.05), dict(GOOD, closed_loop_poles=[0.7]), "2 states, got 1"),
        ((AD1, BD1, C1, 10, 0.05), dict(GOOD, closed_loop_poles=[0.7, 1.1]), "unit circle"),
        ((AD1, BD1, C1, 10, 0.05), dict(k=[1.0, 2.0], filter_poles=[0.9]), "stabilizing"),
        ((AD1, BD1, C1, 10, 0.05), dict(k=[1.0, 2.0, 3.0], filter_poles=[0.9]), "k must have"),
        ((AD1[:1], BD1, C1, 10, 0.05), GOOD, "ad must be a square"),
        ((AD1, BD1[:1], C1, 10, 0.05), GOOD, "bd must be n x 1"),
        ((AD1, np.ones((2, 2)), C1, 10, 0.05), GOOD, "bd must be n x 1"),
        ((AD1, BD1, np.ones((2, 2)), 10, 0.05), GOOD, "c must be 1 x n"),
        ((AD1, BD1, np.zeros((1, 2)), 10, 0.05), GOOD, "c must not be zero"),
        ((AD1, BD1, C1, -1, 0.05), GOOD, "whole number of samples"),
        ((AD1, BD1, C1, 2.5, 0.05), GOOD, "whole number of samples"),
        ((AD1, BD1, C1, 10, 0.0), GOOD, "ts must be a positive"),
        ((AD1 * np.nan, BD1, C1, 10, 0.05), GOOD, "must be finite"),
        ((AD1, BD1, C1, 10, 0.05), dict(GOOD, filter_on="states"), "filter_on must be"),
        ((AD1, BD1, C1, 10, 0.05), dict(GOOD, reject_frequency=0.0), "reject_frequency must"),
        ((AD1, BD1, C1, 10, 0.05), dict(GOOD, reject_frequency=70.0), r"\(0, 62.83"),
        # (ad, bd) not controllable: the second state is not driven.
        ((np.diag([0.9, 0.5]), [[1.0], [0.0]], C1, 3, 0.1), GOOD, "not controllable"),
        # An unstable mode the output does not see: S2 would keep its pole (Proposition 1).
        (
            (np.diag([1.2, 0.5]), [[1.0], [1.0]], [[0.0, 1.0]], 3, 0.1),
            GOOD,
            r"not observable from c, so S2 \(4.28\) would keep that unstable pole",
        ),
        # A stable one: (4.33) cannot hold there.
        (
            (np.diag([0.8, 0.5]), [[1.0], [1.0]], [[0.0, 1.0]], 3, 0.1),
            GOOD,
            r"\(4.33\) cannot hold there",
        ),
        # A closed-loop zero at z = 1: no set-point gain.
        ((np.diag([0.8, 0.5]), [[1.0], [1.0]], [[1.0, -2.5]], 3, 0.1), GOOD, "zero at z = 1"),
        # A held input (an eigenvalue at 0) with two poles for the state filter.
        (
            (np.array([[0.95, 0.03], [0.0, 0.0]]), [[0.02], [1.0]], C1, 8, 0.1),
            dict(GOOD, filter_poles=[0.8, 0.8], filter_on="state"),
            "eigenvalue at z = 0",
        ),
    ],
    ids=lambda x: None,
)
def test_refused_designs_say_why_in_one_line(
    args: tuple[Any, ...], kw: dict[str, Any], message: str
) -> None:
    with pytest.raises(ValueError, match=message) as info:
        fsa_dtc.design(*args, **kw)
    assert "\n" not in str(info.value)


def test_refused_artstein_and_controller() -> None:
    with pytest.raises(ValueError, match="exactly one of k and") as info:
        fsa_dtc.design_artstein(AD1, BD1, C1, 10, 0.05)
    assert "\n" not in str(info.value)
    with pytest.raises(ValueError, match="not observable from c"):
        fsa_dtc.design_artstein(
            np.diag([1.2, 0.5]), [[1.0], [1.0]], [[0.0, 1.0]], 3, 0.1, closed_loop_poles=[0.5, 0.6]
        )
    # Measuring every state, the unobservable mode is no obstacle.
    des = fsa_dtc.design_artstein(
        np.diag([1.2, 0.5]),
        [[1.0], [1.0]],
        [[0.0, 1.0]],
        3,
        0.1,
        closed_loop_poles=[0.5, 0.6],
        filter_on="state",
    )
    assert des.filter_on == "state"
    with pytest.raises(ValueError, match="u_min must be below u_max"):
        FsaDtc(des, 1.0, 1.0)


# ------------------------------------------------------------------------- memory


def _peak(fn: Callable[[], object]) -> int:
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    try:
        fn()
        return tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize(
    ("n", "d", "q", "form"),
    [
        (2, 31, 2, "output"),
        (2, 5000, 2, "output"),
        (3, 20_000, 1, "state"),
        (2, 20_000, 0, ""),
        (8, 20_000, 1, "state"),
    ],
)
def test_design_bytes_bounds_the_peak(n: int, d: int, q: int, form: str) -> None:
    # design, FsaDtc and as_dict, as chamber/compose/control.py runs them: an upper estimate
    # and, once the delay dominates, within about twice the measured peak (tracemalloc).
    rng = np.random.default_rng(d)
    a, b, c = random_plant(rng, n, unstable=False)
    ad, bd = zoh(a, b, 0.5 if n > 4 else 0.01)
    poles = list(np.linspace(0.5, 0.8, n))

    def build() -> object:
        if form:
            des = fsa_dtc.design(
                ad, bd, c, d, 0.01, closed_loop_poles=poles, filter_poles=[0.9] * q, filter_on=form
            )
        else:
            des = fsa_dtc.design_artstein(ad, bd, c, d, 0.01, closed_loop_poles=poles)
        return FsaDtc(des), json.dumps(des.as_dict())

    peak = _peak(build)
    estimate = fsa_dtc.design_bytes(n, d, q)
    assert peak <= estimate, (peak, estimate)
    if d >= 5000:
        assert estimate <= 2.1 * peak, (peak, estimate, estimate / peak)


def test_design_bytes_grows_linearly_with_the_delay() -> None:
    a, b, c = (fsa_dtc.design_bytes(2, d, 2) for d in (0, 50_000, 100_000))
    assert abs((c - b) - (b - a)) <= 16
    assert c < 64 << 20
