"""The SDTC of thesis chapter 3: design numbers, properties and the Fig. 23 implementation.

Reference values are the thesis's (equation or table number beside each). The OCR of the
thesis garbles many formulas; where a printed number needed reading, the comment says how.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal as sig
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.polynomial import polynomial as P
from support.examples import example3
from support.printed import assert_printed, assert_printed_all

from chamber.compose import app, scenarios
from chamber.compose import simulation as simulate
from chamber.config import parse
from controllers import poly, sdtc
from controllers.base import Controller
from sim_plant import lti
from sim_plant.plant import DelayedLinearPlant


def rel_close(values: np.ndarray, printed: list[float], rtol: float) -> None:
    np.testing.assert_allclose(np.asarray(values, dtype=float), printed, rtol=rtol, atol=0)


def design_s(
    num: list[float], den: list[float], ts: float, delay: float, **kw: object
) -> sdtc.SdtcDesign:
    g = lti.sample_tf(num, den, ts, delay)
    return sdtc.design(g.num, g.den, g.delay, **kw)  # type: ignore[arg-type]


# ------------------------------------------------------------- the thermal chamber (3.44)


def test_chamber_344() -> None:
    # (3.42)-(3.44), minutes: P = 0.6 e^(-2s)/s, Ts = 0.2 min; set-point pole 0.9 (a 2 min
    # time constant) gives F1 = 0, F2 = Kr = 0.8333; filter poles 0.9 and 0.95 give
    # V = (0.20417 - 0.2 z^-1)/((1 - 0.9 z^-1)(1 - 0.95 z^-1)).
    d = design_s(
        [0.6],
        [1.0, 0.0],
        0.2,
        2.0,
        closed_loop_poles=[0.9],
        filter_den=sdtc.filter_denominator([0.9, 0.95]),
    )
    assert d.delay_steps == 10
    assert d.f1.tolist() == [0.0]
    assert_printed_all(d.f2, ["0.8333"])
    assert_printed(d.kr, "0.8333")
    assert_printed_all(d.v_num, ["0.20417", "-0.2"])
    np.testing.assert_allclose(d.v_den, [1.0, -1.85, 0.855], atol=1e-15)
    # The printed -0.2 is exact: the integrator's derivative condition (3.14) at z = 1 reads
    # -0.0185 = 0.12 (11 (v0 + v1) + v1) with v0 + v1 = Kr Vden(1) = 0.0041667 (3.12).
    assert abs(d.v_num[1] + 0.2) < 1e-12


# ---------------------------------------------------------------- example 3 (3.35)-(3.38)

EX3 = dict(num=[1.0], den=[1.0, 1.0, 0.0], ts=0.2, delay=4.0)  # (3.35): e^(-4s)/(s(s+1))


@pytest.mark.parametrize(
    ("poles", "printed"),
    [
        # (3.37), SDTC_1: beta1 = 0.87, beta2 = 0.965.
        ([0.87, 0.965], ["1.5163", "-2.7331", "1.2212"]),
        # (3.38), SDTC_2: triple pole 0.91.
        ([0.91, 0.91, 0.91], ["0.22828", "-0.41134", "0.18376"]),
    ],
)
def test_example3_filters(poles: list[float], printed: list[str]) -> None:
    d = design_s(
        EX3["num"],
        EX3["den"],
        EX3["ts"],
        EX3["delay"],
        closed_loop_poles=[0.9, 0.5, 0.3],
        filter_den=sdtc.filter_denominator(poles),
    )
    assert d.delay_steps == 20
    # F1 = -0.02328 z^-1, F2 = 7.582 - 6.616 z^-1, Kr = 0.9654 (§3.4, example 3).
    assert d.f1[0] == 0.0
    assert_printed_all(d.f1[1:], ["-0.02328"])
    assert_printed_all(d.f2, ["7.582", "-6.616"])
    assert_printed(d.kr, "0.9654")
    assert_printed_all(d.v_num, printed)
    np.testing.assert_allclose(d.v_den, np.poly(poles), atol=1e-15)


@pytest.mark.parametrize(
    ("filter_poles", "plant_delay", "ise_table1"),
    [
        ([0.87, 0.965], 4.0, 7.2601),  # SDTC_1 nominal
        ([0.91, 0.91, 0.91], 4.0, 7.6869),  # SDTC_2 nominal
        ([0.87, 0.965], 4.8, 8.8380),  # SDTC_1, true delay 20 % longer
        ([0.91, 0.91, 0.91], 4.8, 9.7113),  # SDTC_2, true delay 20 % longer
    ],
)
def test_table1_example3_ise(
    filter_poles: list[float], plant_delay: float, ise_table1: float
) -> None:
    # Table 1, example 3 (support.examples.example3): unit set-point step at 0 s, input
    # disturbance -0.1 at 65 s, noise of variance 0.001 from 120 s, 150 s at Ts = 0.2 s.
    text = example3(plant_delay=plant_delay, filter_poles=filter_poles)
    cfg = parse(text, "ex3.toml")
    built = app.build(cfg, "ex3.toml")
    res = simulate.run(built, scenarios.build_scenario(cfg, built, "ex3.toml"))
    m = res.metrics()
    assert m["stable"] is True
    assert m["ticks"] == 751
    # Table 1 integrates a continuous-time simulation; Σ e² Ts at the samples (docs/contract.md
    # §4) gives 7.351, 7.779, 8.929 and 9.785, 0.8-1.3 % above the table.
    assert m["ise"] == pytest.approx(ise_table1, rel=0.05)


# ---------------------------------------------------------------- example 1 (3.26)-(3.30)

# (3.27) is the second-order integrating model 0.1 e^(-Ls)/(s(5s + 1)): its pole 0.9608 =
# e^(-0.2/5) in (3.28) fixes the time constant, and 0.00039 (z + 0.9868) the gain. The
# delay's exponent is illegible in the OCR; L = 5 s (d = 25) is the Normey-Rico & Camacho
# (2009) plant the text cites.
EX1 = dict(num=[0.1], den=[5.0, 1.0, 0.0], ts=0.2, delay=5.0)
# Example 1's primary controller: F1 = -0.4367 z^-1, F2 = 105.9 - 101.3 z^-1, Kr = 4.5906.
# For an integrating model D(1) = 0, so (3.10) gives Kr = F2(1) exactly; the printed F2(1)
# is 4.6, so F2 is printed rounded (4 significant digits). The F2 with the printed Kr that
# rounds to the printed F2 is 105.9 - 101.3094 z^-1.
EX1_F1 = [-0.4367]
EX1_F2 = [105.9, 4.5906 - 105.9]


def test_example1_model_328() -> None:
    # (3.28) 0.00039 (z + 0.9868) / ((z - 1)(z - 0.9608)) z^-25.
    g = lti.sample_tf(EX1["num"], EX1["den"], EX1["ts"], EX1["delay"])
    assert g.delay == 25
    assert_printed(g.num[1], "0.00039")
    assert_printed(g.num[2] / g.num[1], "0.9868")
    assert_printed_all(sorted(np.real(g.poles())), ["0.9608", "1"])


def test_example1_kr_is_f2_at_one() -> None:
    g = lti.sample_tf(EX1["num"], EX1["den"], EX1["ts"], EX1["delay"])
    fd = sdtc.filter_denominator([0.97, 0.91])
    printed = sdtc.design(g.num, g.den, g.delay, f1=EX1_F1, f2=[105.9, -101.3], filter_den=fd)
    assert printed.kr == pytest.approx(4.6, abs=1e-9)  # = F2(1) of the rounded F2
    d = sdtc.design(g.num, g.den, g.delay, f1=EX1_F1, f2=EX1_F2, filter_den=fd)
    assert_printed(d.kr, "4.5906")
    assert_printed_all(d.f2, ["105.9", "-101.3"])


def test_example1_filter_330() -> None:
    # (3.30): (3.24) with beta1 = 0.97, beta2 = 0.91:
    #   V = (22.76 - 44.31 z^-1 + 21.56 z^-2) / ((1 - 0.97 z^-1)(1 - 0.91 z^-1)).
    # Computed: 22.754 - 44.298 z^-1 + 21.556 z^-2, within 3e-4 of the print. The filter
    # numerator is fixed by F2 at the pole 0.9608, F2(p) = f20 + f21/p ~ 0.46, a difference of
    # two numbers near 106: F1, F2 and Kr anywhere within the rounding of their printed digits
    # put v0 in [22.7504, 22.7577], v1 in [-44.3049, -44.2906], v2 in [21.5526, 21.5596]. The
    # printed 22.76 and 21.56 are inside; -44.31 (<= -44.305) misses the range by 6e-5: the
    # print sits at the edge of what its own rounded F1, F2 allow, so the check is at 5e-4
    # rather than at the last digit.
    d = design_s(**EX1, f1=EX1_F1, f2=EX1_F2, filter_den=sdtc.filter_denominator([0.97, 0.91]))
    rel_close(d.v_num, [22.76, -44.31, 21.56], rtol=5e-4)
    assert_printed(d.v_num[0], "22.75")  # what the computed filter itself rounds to
    assert_printed(d.v_num[2], "21.56")


def test_example1_filter_329() -> None:
    # (3.29): (3.25) with Dr = Omega/sigma = tan(pi/3), sigma = 0.0842, beta1 = 0.87:
    #   V = (16.03 - 31.06 z^-1 + 15.05 z^-2) / ((1 - 0.87 z^-1)(1 - 1.82 z^-1 + 0.845 z^-2)).
    # The OCR prints the last coefficient as "0.845772"; read as 0.845 z^-2 ("z^-2" -> "72"),
    # which is what sigma = 0.0842 gives (e^(-2 sigma) = 0.84502), where 0.8457 would need
    # sigma = 0.0838.
    sigma = 0.0842
    exact = sdtc.filter_denominator(beta=0.87, sigma=sigma, omega=np.tan(np.pi / 3) * sigma)
    pair = P.polydiv(exact, [1.0, -0.87])[0]
    assert_printed_all(pair, ["1", "-1.82", "0.845"])
    # The printed numerator is 3.5 % below what the exact pair (-1.81898, 0.84502) gives, and
    # within 6e-4 of what the printed, rounded pair (-1.82, 0.845) gives: the thesis computed
    # V from the rounded coefficients. V's numerator moves 1.7 % per 0.0005 of either pair
    # coefficient, so rounding the pair to 3 decimals is what the difference is.
    v_exact = design_s(**EX1, f1=EX1_F1, f2=EX1_F2, filter_den=exact).v_num
    rel_close(v_exact, [16.596, -32.153, 15.573], rtol=1e-4)
    assert np.all(np.abs(v_exact / np.array([16.03, -31.06, 15.05]) - 1) > 0.03)
    rounded = P.polymul([1.0, -0.87], [1.0, -1.82, 0.845])
    v = design_s(**EX1, f1=EX1_F1, f2=EX1_F2, filter_den=rounded).v_num
    rel_close(v, [16.03, -31.06, 15.05], rtol=1e-3)


# ---------------------------------------------------------------- example 2 (3.31)-(3.34)

# (3.31) 2 e^(-5s)/((10s - 1)(2s + 1)) (poles e^(0.1/10) = 1.01 and e^(-0.1/2) = 0.9512 in
# (3.32)), Ts = 0.1 s, d = 50.
EX2 = dict(num=[2.0], den=[20.0, 8.0, -1.0], ts=0.1, delay=5.0)
EX2_F = dict(f1=[-0.8904], f2=[3.433, -3.268])  # F1 = -0.8904 z^-1, F2 = 3.433 - 3.268 z^-1


def test_example2_model_332_and_kr() -> None:
    # (3.32) 0.0004934 (z + 0.9868) / ((z - 1.01)(z - 0.9512)) z^-50.
    g = lti.sample_tf(EX2["num"], EX2["den"], EX2["ts"], EX2["delay"])
    assert g.delay == 50
    assert_printed(g.num[1], "0.0004934")
    assert_printed(g.num[2] / g.num[1], "0.9868")
    assert_printed_all(sorted(np.real(g.poles())), ["0.9512", "1.01"])
    d = sdtc.design(g.num, g.den, g.delay, **EX2_F, filter_den=sdtc.filter_denominator([0.9]))  # type: ignore[arg-type]
    assert_printed(d.kr, "0.1102")  # Kr = 0.1102 from the printed F1, F2 by (3.10)


@pytest.mark.parametrize(
    ("beta", "printed"),
    [
        # (3.33), SDTC_1 with beta1 = 0: V = (263 - 576.1 z^-1 + 279.9 z^-2)/(1 - 0.522 z^-1 +
        # 0.405 z^-2). "263" is garbled: V(1) = Kr with the printed v1, v2 and denominator
        # forces v0 = 296.3 (263 would give V(1) = -37.6), so it is read as 296.3.
        (0.0, ["296.3", "-576.1", "279.9"]),
        # (3.34), SDTC_2 with beta1 = 0.9.
        (0.9, ["34.06", "-66.26", "32.21"]),
    ],
)
def test_example2_filters(beta: float, printed: list[str]) -> None:
    # The text gives sigma = 0.45, Omega = 1.15; those give the pair 1 - 0.5209 z^-1 +
    # 0.4066 z^-2, which does not round to the printed 1 - 0.522 z^-1 + 0.405 z^-2: sigma and
    # Omega are printed to 2-3 digits. sigma = 0.4516, Omega = 1.1486 (which round to the
    # printed 0.45 and 1.15) give the printed pair and reproduce every printed digit of both
    # filters with the printed F1, F2.
    coarse = sdtc.filter_denominator(beta=0.0, sigma=0.45, omega=1.15)
    assert abs(coarse[1] - -0.522) > 0.001 and abs(coarse[2] - 0.405) > 0.001
    sigma, omega = 0.4516, 1.1486
    assert_printed(sigma, "0.45")
    assert_printed(omega, "1.15")
    fd = sdtc.filter_denominator(beta=beta, sigma=sigma, omega=omega)
    pair = P.polydiv(fd, [1.0, -beta])[0] if beta else fd
    assert_printed_all(np.trim_zeros(pair, "b"), ["1", "-0.522", "0.405"])
    d = design_s(**EX2, **EX2_F, filter_den=fd)
    assert_printed_all(d.v_num, printed)


# ---------------------------------------------------------------- example 4 (3.39)-(3.41)

# (3.39) 3.433 e^(-20s)/(103.1 s - 1), Ts = 0.5 s, d = 40.
EX4 = dict(num=[3.433], den=[103.1, -1.0], ts=0.5, delay=20.0)


def test_example4_model_340_and_kr() -> None:
    # (3.40) 0.016689 z^-40 / (z - 1.0049); F1 = 0, F2 = 1.742 give Kr = 1.451.
    g = lti.sample_tf(EX4["num"], EX4["den"], EX4["ts"], EX4["delay"])
    assert g.delay == 40 and g.num.size == 2
    assert_printed(g.num[1], "0.016689")
    assert_printed(float(np.real(g.poles()[0])), "1.0049")
    d = sdtc.design(
        g.num, g.den, g.delay, f2=[1.742], filter_den=sdtc.filter_denominator([0.0, 0.986])
    )
    assert d.f1.tolist() == [0.0]
    assert_printed(d.kr, "1.451")


def test_example4_filter_341() -> None:
    # (3.41): (3.23) with beta1 = 0, beta2 = 0.986: V = (4.016 - 3.996 z^-1)/(1 - 0.986 z^-1).
    # With beta2 = 0.986 exactly the design gives 4.0277 - 4.0074 z^-1 (0.3 % above). The two
    # coefficients nearly cancel (v0 + v1 = Kr (1 - beta2) = 0.0203), and each is about
    # (F2 p^d (1 - beta2/p) - Kr (1 - beta2)) / (1 - 1/p) with 1 - 1/p = 0.0048: each moves
    # -137 per unit of beta2, so the printed 3 decimals of beta2 leave +-0.07 on them. No
    # rounding of the printed F2, Kr or model explains the print; beta2 in [0.986082,
    # 0.986088), which rounds to 0.986, reproduces both printed coefficients.
    d = design_s(**EX4, f2=[1.742], filter_den=sdtc.filter_denominator([0.0, 0.986]))
    rel_close(d.v_num, [4.0277, -4.0074], rtol=2e-5)
    rel_close(d.v_num, [4.016, -3.996], rtol=5e-3)
    up = design_s(**EX4, f2=[1.742], filter_den=sdtc.filter_denominator([0.0, 0.9861])).v_num
    slope = (up - d.v_num) / 1e-4
    assert slope[0] < -130 and slope[1] > 130
    beta2 = 0.986085
    assert_printed(beta2, "0.986")
    v = design_s(**EX4, f2=[1.742], filter_den=sdtc.filter_denominator([0.0, beta2])).v_num
    assert_printed_all(v, ["4.016", "-3.996"])


# ------------------------------------------------------------------------ property tests


EPS = float(np.finfo(float).eps)


def _zform(p: np.ndarray) -> np.ndarray:
    """z^L p(1/z) ascending in z: the z^-1 coefficients reversed."""
    return np.asarray(p, dtype=float)[::-1]


def root_residual(w: np.ndarray, z0: complex, mult: int) -> float:
    """max_k |W^(k)(z0)| / Σ_i |w_i| |d^k z^i/dz^k (z0)|, k < mult: 0 for an exact root.

    The scale is the same sum with every term's magnitude: the size of the rounding that
    evaluating W in floating point can leave, however large the terms are.
    """
    c = _zform(w)
    worst = 0.0
    for k in range(mult):
        ck = P.polyder(c, k) if k else c
        val = abs(P.polyval(z0, ck))
        scale = float(P.polyval(abs(z0), np.abs(ck)))
        worst = max(worst, val / scale)
    return worst


def eval_scaled(p: np.ndarray, z: complex) -> tuple[complex, float]:
    """(p(z), Σ |p_i| |z|^-i) for a z^-1 polynomial."""
    x = 1.0 / z
    return complex(P.polyval(x, p)), float(P.polyval(abs(x), np.abs(p)))


@st.composite
def sdtc_cases(draw: st.DrawFn) -> dict[str, object]:
    ts = draw(st.sampled_from([0.1, 0.2, 0.5]))
    d = draw(st.integers(0, 60))
    frac = draw(st.one_of(st.just(0.0), st.floats(0.05, 0.95)))
    tau = (d + frac) * ts
    order = draw(st.integers(1, 3))
    kind = draw(st.sampled_from(["stable", "unstable", "integrating", "double integrator"]))
    s_poles: list[complex] = []
    if kind == "integrating" or (kind == "double integrator" and order == 1):
        s_poles.append(0.0)
    elif kind == "double integrator":
        s_poles += [0.0, 0.0]
    elif kind == "unstable":
        # e^(a tau) <= e^3: an unstable pole no faster than a third of the delay (beyond
        # that no controller does better than amplify the pole's growth over the dead time).
        a = draw(st.floats(0.05, 1.0)) * min(1.0, 3.0 / max(tau, 1e-9))
        s_poles.append(a)
    while len(s_poles) < order:
        room = order - len(s_poles)
        shape = draw(st.sampled_from(["real", "complex", "repeated"]))
        if shape == "complex" and room >= 2:
            sr, si = draw(st.floats(0.1, 1.5)), draw(st.floats(0.2, 2.0))
            s_poles += [complex(-sr, si), complex(-sr, -si)]
        elif shape == "repeated" and room >= 2:
            p = -draw(st.floats(0.2, 2.0))
            s_poles += [p, p]
        else:
            p = -draw(st.floats(0.1, 3.0))
            if any(abs(p - q) < 0.05 for q in s_poles):
                p -= 0.1
            s_poles.append(p)
    # Zeros (minimum or non-minimum phase) kept apart from the poles and from s = 0.
    zeros: list[float] = []
    for _ in range(draw(st.integers(0, order - 1))):
        z = draw(st.floats(0.3, 3.0)) * draw(st.sampled_from([-1.0, 1.0]))
        if all(abs(z - p) > 0.2 for p in s_poles):
            zeros.append(z)
    gain = draw(st.floats(0.2, 3.0)) * draw(st.sampled_from([-1.0, 1.0]))
    num = np.atleast_1d(gain * np.poly(zeros)) if zeros else np.array([gain])
    den = np.real(np.poly(s_poles))
    g = lti.sample_tf(num, den, ts, tau)
    need = int((g.den.size - 1) + np.flatnonzero(g.num)[-1] - 1)
    cl = draw(st.lists(st.floats(0.1, 0.95), min_size=need, max_size=need))
    filt = draw(st.sampled_from(["real", "repeated", "complex"]))
    if filt == "real":
        fpoles = draw(st.lists(st.floats(0.3, 0.97), min_size=1, max_size=4))
        fd = sdtc.filter_denominator(fpoles)
    elif filt == "repeated":
        fd = sdtc.filter_denominator([draw(st.floats(0.5, 0.97))] * draw(st.integers(1, 4)))
    else:
        sigma = draw(st.floats(0.05, 0.6))
        omega = sigma * draw(st.floats(0.3, 2.0))
        fd = sdtc.filter_denominator(beta=draw(st.floats(0.0, 0.95)), sigma=sigma, omega=omega)
    # keep_poles: any subset of the stable poles (conjugate pairs together, a repeated pole
    # once or twice).
    keep: list[complex] = []
    seen: set[complex] = set()
    for sp in s_poles:
        if sp.real >= 0 or sp in seen:
            continue
        if isinstance(sp, complex) and sp.imag < 0:
            continue
        seen.add(sp)
        count = s_poles.count(sp)
        n_keep = draw(st.integers(0, count))
        zp = complex(np.exp(sp * ts))
        keep += [zp] * n_keep
        if isinstance(sp, complex) and n_keep:
            keep += [zp.conjugate()] * n_keep
    return dict(g=g, cl=cl, fd=fd, keep=keep, kind=kind, s_poles=s_poles, ts=ts)


@settings(
    max_examples=300,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(sdtc_cases())
def test_design_properties(case: dict[str, object]) -> None:
    g = case["g"]
    assert isinstance(g, lti.DiscreteTF)
    cl = case["cl"]
    fd = case["fd"]
    keep = case["keep"]
    assert isinstance(cl, list) and isinstance(fd, np.ndarray) and isinstance(keep, list)
    d = sdtc.design(g.num, g.den, g.delay, closed_loop_poles=cl, filter_den=fd, keep_poles=keep)
    dd = d.delay_steps
    assert d.f1[0] == 0.0 and d.num[0] == 0.0 and d.s_num[0] == 0.0

    # Pole placement (3.7)-(3.9): D (1 + F1) + N F2 is exactly the requested polynomial.
    t = d.target()
    want = np.real(np.poly(cl))
    assert t.size >= want.size and not np.any(t[want.size :])
    np.testing.assert_allclose(
        t[: want.size], want, rtol=0, atol=1e-10 * max(1, np.abs(want).max())
    )
    # (3.10): Kr = T(1)/N(1).
    assert d.kr == pytest.approx(float(np.sum(want)) / float(np.sum(d.num)), rel=1e-9)

    # (3.12): V(1) = Kr, to 1e-9 relative, or to 1000 roundings of its right-hand side
    # T(1)·Vden(1) where that is coarser: the design evaluates the product T·Vden, whose
    # terms can be 1e7 times its value when T and Vden both have roots near 1 (see
    # test_design_accuracy_with_nearly_repeated_poles_near_one).
    vn1, _ = eval_scaled(d.v_num, 1.0)
    vd1 = float(np.sum(d.v_den))
    rhs_rounding = EPS * np.sum(np.abs(t)) * np.sum(np.abs(d.v_den)) / abs(np.sum(d.num) * vd1)
    assert abs(vn1 / vd1 - d.kr) <= 1e-9 * abs(d.kr) + 1e3 * rhs_rounding

    # (3.12)-(3.14) at once: W = T Vden - N z^-d Vnum has a root of the pole's multiplicity at
    # every cancelled pole of Gn, one more at z = 1 (the integrator's derivative condition),
    # and a simple root at z = 1 otherwise.
    w = P.polysub(P.polymul(t, d.v_den), np.concatenate([np.zeros(dd), P.polymul(d.num, d.v_num)]))
    assert len(d.kept_poles) == len(keep)
    assert len(d.cancelled_poles) == d.den.size - 1 - len(keep)
    groups: dict[complex, int] = {}
    for p in d.cancelled_poles:
        key = next((q for q in groups if abs(q - p) < 1e-5), p)
        groups[key] = groups.get(key, 0) + 1
    one = next((q for q in groups if abs(q - 1) < 1e-6), None)
    if one is None:
        groups[1.0 + 0j] = 1
    else:
        groups[one] += 1
    for p, m in groups.items():
        assert root_residual(w, p, m) <= 1e-9, (p, m)
    assert d.v_num.size == sum(groups.values())

    # (3.13) as the thesis writes it, at each simple cancelled pole p != 1: V(p) = F2(p) p^d.
    for p, m in groups.items():
        if m != 1 or abs(p - 1) < 1e-6:
            continue
        vn, vn_s = eval_scaled(d.v_num, p)
        vd = complex(P.polyval(1 / p, d.v_den))
        f2p, f2_s = eval_scaled(d.f2, p)
        lhs, rhs = vn / vd, f2p * p**dd
        assert abs(lhs - rhs) <= 1e-9 * (vn_s / abs(vd) + f2_s * abs(p) ** dd)

    # Fig. 23: S = F1 + Gn (F2 - V z^-d) exactly (cross-multiplied), stable, S(1) = -1.
    lhs = P.polymul(d.s_num, P.polymul(d.den, d.v_den))
    inner = P.polysub(P.polymul(d.f2, d.v_den), np.concatenate([np.zeros(dd), d.v_num]))
    rhs = P.polymul(
        d.s_den, P.polyadd(P.polymul(d.f1, P.polymul(d.den, d.v_den)), P.polymul(d.num, inner))
    )
    size = max(lhs.size, rhs.size)
    lhs, rhs = np.pad(lhs, (0, size - lhs.size)), np.pad(rhs, (0, size - rhs.size))
    assert np.max(np.abs(lhs - rhs)) <= 1e-9 * np.max(np.abs(rhs))
    assert np.all(np.abs(np.roots(np.trim_zeros(d.s_den, "b"))) < 1.0)
    # S(1) = -1 to what coefficients right to 1e-9 (relative) can give: Sden(1) = Dk(1)
    # Vden(1) is small for slow filters and amplifies every coefficient's error.
    sn1, sn1_scale = eval_scaled(d.s_num, 1.0)
    sd1 = float(np.sum(d.s_den))
    assert abs(sn1 / sd1 + 1.0) <= 1e-9 * max(1.0, sn1_scale / abs(sd1))
    # S's denominator holds the kept poles and the filter's, nothing of the cancelled ones.
    np.testing.assert_allclose(
        d.s_den, np.real(np.convolve(np.poly(keep) if keep else [1.0], fd)), atol=1e-12
    )


def test_keep_poles_rejects_unstable_and_non_poles() -> None:
    g = lti.sample_tf([1.0], [1.0, 1.0, 0.0], 0.2, 4.0)
    fd = sdtc.filter_denominator([0.9])
    for keep, why in (([1.0], "not stable"), ([0.5], "not a pole")):
        with pytest.raises(ValueError, match=why):
            sdtc.design(
                g.num,
                g.den,
                g.delay,
                closed_loop_poles=[0.9, 0.5, 0.3],
                filter_den=fd,
                keep_poles=keep,
            )
    with pytest.raises(ValueError, match="inside the unit circle"):
        sdtc.filter_denominator([0.5, 1.0])


# ------------------------------------------------------------- the Fig. 23 implementation

PLANTS = {
    # name: (num, den, ts, delay, design keywords)
    "chamber (3.43)": (
        [0.6],
        [1.0, 0.0],
        0.2,
        2.0,
        dict(closed_loop_poles=[0.9], filt=[0.9, 0.95]),
    ),
    "example 3 (3.36)": (
        [1.0],
        [1.0, 1.0, 0.0],
        0.2,
        4.0,
        dict(closed_loop_poles=[0.9, 0.5, 0.3], filt=[0.87, 0.965]),
    ),
    "chamber P22 (5.38), fractional": (
        [23.66],
        [36.71, 1.0],
        0.2,
        1.86,
        dict(closed_loop_poles=[0.9, 0.6], filt=[0.9, 0.95]),
    ),
    "example 4 (3.40), unstable": (
        [3.433],
        [103.1, -1.0],
        0.5,
        20.0,
        dict(f2=[1.742], filt=[0.0, 0.986]),
    ),
    "example 2 (3.32), unstable": (
        [2.0],
        [20.0, 8.0, -1.0],
        0.1,
        5.0,
        # (3.34)'s filter, with the sigma and Omega found above.
        dict(f1=[-0.8904], f2=[3.433, -3.268], filt=dict(beta=0.9, sigma=0.4516, omega=1.1486)),
    ),
    "double integrator, fractional": (
        [1.0],
        [1.0, 0.0, 0.0],
        0.2,
        1.3,
        dict(closed_loop_poles=[0.8, 0.8, 0.7, 0.7], filt=[0.85] * 4),
    ),
}


def _build(name: str) -> tuple[lti.DiscreteTF, sdtc.SdtcDesign, float]:
    num, den, ts, delay, kw = PLANTS[name]
    kw = dict(kw)
    filt = kw.pop("filt")
    fd = (
        sdtc.filter_denominator(**filt) if isinstance(filt, dict) else sdtc.filter_denominator(filt)
    )
    g = lti.sample_tf(num, den, ts, delay)
    return g, sdtc.design(g.num, g.den, g.delay, filter_den=fd, **kw), ts


def _closed_loop(
    ctrl: Controller,
    g: lti.DiscreteTF,
    ts: float,
    r: np.ndarray,
    q: np.ndarray | None = None,
    u_lim: tuple[float, float] = (-np.inf, np.inf),
) -> tuple[np.ndarray, np.ndarray]:
    """The loop of docs/contract.md §3 on a nominal plant: y_k, u_k for k = 0..len(r)-1."""
    plant = DelayedLinearPlant(lti.DiscreteModel(((g,),), ts))
    q = np.zeros_like(r) if q is None else q
    ys, us = np.empty(r.size), np.empty(r.size)
    u_prev = 0.0
    for k in range(r.size):
        y = plant.output()[0]
        u = float(ctrl.step(np.array([r[k]]), np.array([y]), np.array([u_prev]))[0])
        u = min(max(u, u_lim[0]), u_lim[1])
        plant.advance([u + q[k]])
        ys[k], us[k] = y, u
        u_prev = u
    return ys, us


@pytest.mark.parametrize("name", sorted(PLANTS))
def test_nominal_setpoint_response_is_delayed_primary_loop(name: str) -> None:
    # (3.1): nominally y = Kr N z^-d / T r, the delay-free closed loop delayed by d samples.
    g, d, ts = _build(name)
    rng = np.random.default_rng(11)
    r = np.repeat(rng.uniform(-1.0, 2.0, 6), 50)
    r[:50] = 1.0
    y, _ = _closed_loop(sdtc.Sdtc(d, ts), g, ts, r)
    t = d.target()
    y_ref = sig.lfilter(d.kr * np.concatenate([np.zeros(d.delay_steps), d.num]), t, r)
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-9 * np.max(np.abs(y_ref)))


def test_design_accuracy_with_nearly_repeated_poles_near_one() -> None:
    # Example 2's plant with the printed F1, F2 (set-point poles 0.9399 +- 0.0017j and 0.9701,
    # nearly repeated) and a triple filter pole 0.9: T(1) = 1.1e-4 and Vden(1) = 1e-3. The
    # right-hand side of (3.12) is T·Vden evaluated at z = 1 after multiplying the two,
    # whose coefficients reach 20 while the value is 1.1e-7: the product loses about 7 of
    # the 16 digits, and V(1) = Kr holds to 2e-8 (relative) instead of 1e-12 for the
    # thesis's own filters (3.33)-(3.34). The nominal set-point response then carries a
    # static error of the same size. Evaluating T(1) and Vden(1) separately (the product
    # rule for the derivative rows) would recover the lost digits; at 2e-8 it is far below
    # any measurement, so this pins the size of the effect rather than a requirement.
    g = lti.sample_tf([2.0], [20.0, 8.0, -1.0], 0.1, 5.0)
    fd = sdtc.filter_denominator([0.9, 0.9, 0.9])
    d = sdtc.design(g.num, g.den, g.delay, f1=[-0.8904], f2=[3.433, -3.268], filter_den=fd)
    v1 = float(np.sum(d.v_num)) / float(np.sum(d.v_den))
    assert abs(v1 / d.kr - 1.0) < 1e-7
    r = np.ones(600)
    y, _ = _closed_loop(sdtc.Sdtc(d, 0.1), g, 0.1, r)
    y_ref = sig.lfilter(d.kr * np.concatenate([np.zeros(d.delay_steps), d.num]), d.target(), r)
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-7)


@pytest.mark.parametrize("name", sorted(PLANTS))
def test_nominal_disturbance_response_is_32(name: str) -> None:
    # (3.2): Hyq = Pn [1 - Pn V / (1 + F1 + Gn F2)] = N z^-d (T Vden - N z^-d Vnum) / (D T
    # Vden): the Fig. 23 implementation gives the conceptual structure's disturbance response.
    g, d, ts = _build(name)
    k_total = 300
    q = np.zeros(k_total)
    q[10:] = -0.1
    y, _ = _closed_loop(sdtc.Sdtc(d, ts), g, ts, np.zeros(k_total), q)
    dd = d.delay_steps
    t = d.target()
    w = P.polysub(P.polymul(t, d.v_den), np.concatenate([np.zeros(dd), P.polymul(d.num, d.v_num)]))
    # D divides W (the cancellation conditions): divide it out so that the reference filter
    # has only the stable poles of T and Vden.
    quot, rem = P.polydiv(w, d.den)
    assert np.max(np.abs(rem)) <= 1e-9 * np.max(np.abs(w))
    b = P.polymul(np.concatenate([np.zeros(dd), d.num]), quot)
    y_ref = sig.lfilter(b, P.polymul(t, d.v_den), q)
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-9 * max(1.0, np.max(np.abs(y_ref))))


def _settle_time(y: np.ndarray, target: float, band: float, ts: float) -> float:
    bad = np.flatnonzero(np.abs(y - target) > band)
    return (
        float("inf")
        if bad.size and bad[-1] == y.size - 1
        else (bad[-1] + 1) * ts
        if bad.size
        else 0.0
    )


def test_long_saturation_recovers_without_windup_stable() -> None:
    # The chamber's temperature channel (5.38) P22, minutes, heater duty 0..1: a set-point of
    # 40 °C above rest is out of reach (the gain is 23.66 °C) for 100 min, then 10 °C is asked.
    ts = 0.2
    g = lti.sample_tf([23.66], [36.71, 1.0], ts, 1.86)
    d = sdtc.design(
        g.num,
        g.den,
        g.delay,
        closed_loop_poles=[0.9, 0.5],
        filter_den=sdtc.filter_denominator([0.9, 0.95]),
    )
    release = 500
    r = np.where(np.arange(1500) < release, 40.0, 10.0)
    out = {}
    for cls in (sdtc.Sdtc, sdtc.NaiveSdtc):
        y, u = _closed_loop(cls(d, ts, 0.0, 1.0), g, ts, r, u_lim=(0.0, 1.0))
        assert np.all((u >= 0.0) & (u <= 1.0))
        assert np.all(u[:release] == 1.0)  # both saturate for the whole first phase
        leave = int(np.flatnonzero(u[release:] < 1.0)[0])
        out[cls.__name__] = (y[release:], leave * ts)
    y23, leave23 = out["Sdtc"]
    yn, leave_n = out["NaiveSdtc"]
    # Fig. 23 lets go of the heater at once; the naive structure keeps it full on for over
    # 100 min while its implicit integrator unwinds.
    assert leave23 <= ts
    assert leave_n > 100.0
    # Fig. 23 is within 0.2 °C of the new set-point in about 31 min (the chamber cooling with
    # the heater off) and never undershoots; the naive one is still 2.5 °C away 200 min later.
    assert _settle_time(y23, 10.0, 0.2, ts) < 40.0
    assert y23.min() > 10.0 - 0.05
    assert _settle_time(yn, 10.0, 0.2, ts) == float("inf")
    assert yn.min() > 12.0
    assert np.sum((yn - 10.0) ** 2) > 5 * np.sum((y23 - 10.0) ** 2)


def test_long_saturation_recovers_without_windup_integrating() -> None:
    # The chamber's integrating model (3.43) with the tuning of (3.44), input limited to
    # +-0.1: 30 °C is asked for 60 min (the output can only ramp at 0.06 °C/min), then 2 °C.
    g, d, ts = _build("chamber (3.43)")
    release = 300
    r = np.where(np.arange(1500) < release, 30.0, 2.0)
    peaks, settles = {}, {}
    for cls in (sdtc.Sdtc, sdtc.NaiveSdtc):
        y, u = _closed_loop(cls(d, ts, -0.1, 0.1), g, ts, r, u_lim=(-0.1, 0.1))
        assert np.all(np.abs(u) <= 0.1)
        # Overshoot beyond what the 2 min of dead time forces after the release.
        peaks[cls.__name__] = float(y[release:].max() - y[release - 1])
        settles[cls.__name__] = _settle_time(y[release:], 2.0, 0.05, ts)
    assert peaks["Sdtc"] < 0.2  # 0.132: the ramp over the dead time, nothing more
    assert peaks["NaiveSdtc"] > 20 * peaks["Sdtc"]  # 12.4
    assert settles["Sdtc"] < 40.0
    assert settles["NaiveSdtc"] == float("inf")


@pytest.mark.parametrize(
    ("name", "u0"),
    [
        ("chamber P22 (5.38), fractional", 0.4),  # stable
        ("example 3 (3.36)", 0.0),  # integrating: the only equilibrium input is 0
        ("chamber (3.43)", 0.0),
        ("example 4 (3.40), unstable", 0.3),
        ("example 2 (3.32), unstable", -0.2),
        ("double integrator, fractional", 0.0),
    ],
)
def test_bumpless_reset(name: str, u0: float) -> None:
    g, d, ts = _build(name)
    y0 = g.dc_gain() * u0 if u0 else 3.7  # any output is an equilibrium of an integrator
    ctrl = sdtc.Sdtc(d, ts, -1.0, 1.0)
    ctrl.reset(np.array([y0]), np.array([u0]))
    u = u0
    for _ in range(50):
        u = float(ctrl.step(np.array([y0]), np.array([y0]), np.array([u]))[0])
        assert u == pytest.approx(u0, abs=1e-9 * max(1.0, abs(y0)))


def test_deterministic_and_reset_replays() -> None:
    _, d, ts = _build("example 2 (3.32), unstable")
    rng = np.random.default_rng(2)
    inputs = rng.uniform(-1.0, 1.0, (400, 3))
    a, b = sdtc.Sdtc(d, ts, -0.5, 0.5), sdtc.Sdtc(d, ts, -0.5, 0.5)

    def play(c: sdtc.Sdtc) -> list[tuple[float, dict[str, float]]]:
        out = []
        for r, y, u in inputs:
            v = float(c.step(np.array([r]), np.array([y]), np.array([u]))[0])
            assert -0.5 <= v <= 0.5
            out.append((v, dict(c.snapshot())))
        return out

    first = play(a)
    assert first == play(b)
    a.reset(np.zeros(1), np.zeros(1))
    assert play(a) == first


@pytest.mark.parametrize(
    ("num_s", "den_s", "delay", "poles", "fpoles"),
    [
        ([0.6], [1.0, 0.0], 2.0, [0.9], [0.9, 0.95]),  # the chamber (3.42)-(3.44), minutes
        ([23.66], [36.71, 1.0], 1.86, [0.9, 0.5], [0.95, 0.97]),  # P22 of (5.38)
    ],
)
def test_the_reported_prediction_is_the_output_d_samples_ahead(
    num_s: list[float], den_s: list[float], delay: float, poles: list[float], fpoles: list[float]
) -> None:
    # Nominally y_pred(k) = y_k + Gn (1 - z^-d) u = y(k + d): what the predictor acts on.
    from sim_plant.lti import DiscreteModel, sample_tf
    from sim_plant.plant import DelayedLinearPlant

    e = sample_tf(num_s, den_s, 0.2, delay)
    d = sdtc.design(
        e.num, e.den, e.delay, closed_loop_poles=poles, filter_den=sdtc.filter_denominator(fpoles)
    )
    ctl = sdtc.Sdtc(d, 0.2, 0.0, 1.0)
    plant = DelayedLinearPlant(DiscreteModel(((e,),), 0.2))
    ctl.reset(np.zeros(1), np.zeros(1))
    u = np.zeros(1)
    ys, preds = [], []
    for _ in range(300):
        y = plant.output()
        u = ctl.step(np.array([1.0]), y, u)
        preds.append(ctl.snapshot()["y_pred"])
        ys.append(float(y[0]))
        plant.advance(u)
    k = d.delay_steps
    np.testing.assert_allclose(preds[:-k], ys[k:], atol=1e-12)


# ------------------------------------------- S by root-by-root division, linear in d


def _s_by_least_squares(d: sdtc.SdtcDesign) -> np.ndarray:
    """S as the design made it before: R from a least-squares solve on the convolution
    matrix of Dc (O(d^2) memory, O(d^3) time), the rest of Fig. 23 the same."""
    q = poly.add(poly.mul(d.f2, d.v_den), -poly.shift(d.v_num, d.delay_steps))
    r = poly.divide_exact(q, poly.from_roots(list(d.cancelled_poles)))
    s_den = poly.mul(poly.from_roots(list(d.kept_poles)), d.v_den)
    s_num = poly.add(poly.mul(d.f1, s_den), poly.mul(d.num, r))
    s_num[0] = 0.0
    return poly.trim(s_num)


S_CASES = {
    # (3.44): the chamber, d = 10, and the same tuning at d = 50 and 500.
    "chamber (3.44)": ([0.6], [1.0, 0.0], 2.0, [0.9], [0.9, 0.95], ()),
    "chamber d = 50": ([0.6], [1.0, 0.0], 10.0, [0.9], [0.9, 0.95], ()),
    "chamber d = 500": ([0.6], [1.0, 0.0], 100.0, [0.9], [0.9, 0.95], ()),
    # (3.37), (3.38): example 3, d = 20, and at d = 50 and 500.
    "example 3 (3.37)": ([1.0], [1.0, 1.0, 0.0], 4.0, [0.9, 0.5, 0.3], [0.87, 0.965], ()),
    "example 3 (3.38)": ([1.0], [1.0, 1.0, 0.0], 4.0, [0.9, 0.5, 0.3], [0.91] * 3, ()),
    "example 3 d = 50": ([1.0], [1.0, 1.0, 0.0], 10.0, [0.9, 0.5, 0.3], [0.87, 0.965], ()),
    "example 3 d = 500": ([1.0], [1.0, 1.0, 0.0], 100.0, [0.9, 0.5, 0.3], [0.91] * 3, ()),
    # An unstable pole (e^0.1, divided from the top down) and a kept stable one.
    "unstable d = 100": ([1.0], [1.0, -0.5], 20.0, [0.8], [0.8, 0.8], ()),
    "double integrator d = 500": ([1.0], [1.0, 0.0, 0.0], 100.0, [0.9, 0.5, 0.3], [0.9] * 3, ()),
    "complex pair d = 500": ([1.0], [1.0, 0.4, 1.0], 100.0, [0.8, 0.7, 0.6], [0.8] * 3, ()),
    "kept pole d = 50": (
        [1.0],
        [1.0, 1.0, 0.0],
        10.0,
        [0.9, 0.5, 0.3],
        [0.87, 0.965],
        (float(np.exp(-0.2)),),
    ),
}


@pytest.mark.parametrize("case", list(S_CASES))
def test_s_by_division_equals_the_least_squares_s(case: str) -> None:
    num, den, delay, poles, fpoles, keep = S_CASES[case]
    g = lti.sample_tf(num, den, 0.2, delay)
    d = sdtc.design(
        g.num,
        g.den,
        g.delay,
        closed_loop_poles=poles,
        filter_den=sdtc.filter_denominator(fpoles),
        keep_poles=[complex(k) for k in keep],
    )
    old = _s_by_least_squares(d)
    assert d.s_num.size == old.size
    scale = float(np.max(np.abs(old)))
    np.testing.assert_allclose(d.s_num, old, rtol=0.0, atol=1e-9 * scale)


def test_divide_by_roots_is_exact_and_stable_either_way() -> None:
    rng = np.random.default_rng(2)
    r = rng.normal(size=5000)
    # Stable, integrating, unstable (1.2^5000 overflows a division from the bottom up)
    # and a complex pair inside the circle.
    roots = [0.5, 1.0, 1.2, complex(0.3, 0.4), complex(0.3, -0.4)]
    q = poly.mul(poly.from_roots(roots), r)
    np.testing.assert_allclose(poly.divide_by_roots(q, roots), r, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(poly.divide_by_roots(q, []), q)
    with pytest.raises(ValueError, match="exact cancellation failed"):
        poly.divide_by_roots(poly.add(q, np.eye(1, q.size, 7)[0]), roots)
    with pytest.raises(ValueError, match="higher degree"):
        poly.divide_by_roots(np.ones(2), [0.5, 0.5])


def test_design_bytes_grows_linearly_with_the_delay() -> None:
    # What app.build checks against limits.memory_mb: linear in d, a few MiB at 10^5.
    a, b, c = (sdtc.design_bytes(2, d) for d in (0, 50_000, 100_000))
    assert abs((c - b) - (b - a)) <= 16
    assert c < 32 << 20
