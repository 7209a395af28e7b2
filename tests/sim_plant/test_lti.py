"""Exact zero-order-hold sampling with fractional delays (sim_plant.lti) and the plant.

Reference data: thesis (5.38)-(5.39) (the thermal chamber, minutes), (3.42)-(3.43) (the
chamber's integrating model) and (3.35)-(3.36) (example 3); everything else is checked
against scipy.signal (cont2discrete, lsim, lfilter, dlsim), an independent route.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal as sig
from support.examples import MINUTES, mimo_538_model
from support.printed import assert_printed

from chamber.compose import models
from chamber.config import parse
from sim_plant import lti
from sim_plant.plant import DelayedLinearPlant

TS_CHAMBER = 0.2  # min, thesis §5 experiment and (3.43)


def factor(g: lti.DiscreteTF) -> tuple[float, list[float], list[float], int]:
    """(K, zeros, poles, k) of the thesis's printed form K Π(z - z_i) / Π(z - p_j) · z^-k.

    With N = b_l z^-l + ... (l >= 1) and delay d, N z^-d / D = b_l Π(1 - z_i z^-1) z^-(l+d)
    / Π(1 - p_j z^-1) = b_l Π(z - z_i) / Π(z - p_j) · z^-(l + d - n_p + n_z).
    """
    lead = int(np.flatnonzero(g.num)[0])
    gain = float(g.num[lead])
    zeros = sorted(np.real(lti.poly_roots(g.num[lead:])).tolist())
    poles = sorted(np.real(g.poles()).tolist())
    return gain, zeros, poles, lead + g.delay - len(poles) + len(zeros)


# (5.38), minutes: the thesis OCR is garbled; this reading was reconstructed and checked
# (docs/thesis-notes.md). Output 1 humidity %RH, output 2 temperature °C; input 1
# humidifier, 2 heater.
CHAMBER_538 = {
    (0, 0): ([10.6], [2.738, 1.0], 0.22),
    (0, 1): ([-7.099], [6.482, 1.0], 0.13),
    (1, 0): ([-1.123], [2.829, 1.0], 0.0),
    (1, 1): ([23.66], [36.71, 1.0], 1.86),
}
# (5.39) as printed: gain, z0 of the factor (z + z0) (the zero is -z0), pole, exponent k of
# z^-k. P21 is printed without zero and without z^-k: -0.076651/(z - 0.9317), k = 0.
CHAMBER_539 = {
    (0, 0): ("0.67445", "0.1071", "0.9296", 2),
    (0, 1): ("-0.076251", "1.829", "0.9696", 1),
    (1, 0): ("-0.076651", None, "0.9317", 0),
    (1, 1): ("0.09006", "0.4274", "0.9946", 10),
}


def _check_539(g: lti.DiscreteTF, ij: tuple[int, int]) -> None:
    gain_p, zero_p, pole_p, k_p = CHAMBER_539[ij]
    gain, zeros, poles, k = factor(g)
    assert_printed(gain, gain_p)
    assert len(poles) == 1
    assert_printed(poles[0], pole_p)
    if zero_p is None:
        assert zeros == []
    else:
        assert len(zeros) == 1
        assert_printed(-zeros[0], zero_p)
    assert k == k_p


@pytest.mark.parametrize("ij", sorted(CHAMBER_538))
def test_chamber_539_from_538_sample_tf(ij: tuple[int, int]) -> None:
    # (5.38) -> (5.39), Ts = 0.2 min: every printed digit of gain, zero, pole and delay.
    num, den, delay = CHAMBER_538[ij]
    _check_539(lti.sample_tf(num, den, TS_CHAMBER, delay), ij)


def test_chamber_539_from_538_mimo_config() -> None:
    # The same (5.39) through a MIMO [model] table and chamber.compose.models.sample_model.
    cfg = parse(MINUTES + mimo_538_model() + _CTRL, "chamber538.toml")
    model = models.sample_model(cfg.model, cfg.sample_time, "chamber538.toml", "model")
    assert (model.n_outputs, model.n_inputs) == (2, 2)
    assert model.ts == TS_CHAMBER
    for ij in CHAMBER_538:
        _check_539(model.element(*ij), ij)
    # (5.39)'s exponents: the fractional delays 0.22, 0.13 and 1.86 min give whole parts 1, 0
    # and 9 samples plus the extra numerator coefficient.
    assert model.delays().tolist() == [[1, 0], [0, 9]]


def test_thesis_343_integrating_chamber() -> None:
    # (3.42) P(s) = 0.6 e^(-2s)/s, Ts = 0.2 min -> (3.43) 0.12 z^-1/(1 - z^-1) z^-10.
    g = lti.sample_tf([0.6], [1.0, 0.0], TS_CHAMBER, 2.0)
    assert g.delay == 10
    np.testing.assert_allclose(g.num, [0.0, 0.12], rtol=0, atol=1e-15)
    np.testing.assert_allclose(g.den, [1.0, -1.0], rtol=0, atol=1e-15)


def test_thesis_336_example3() -> None:
    # (3.35) e^(-4s)/(s(s+1)), Ts = 0.2 s -> (3.36) 0.018731 (z + 0.9355) z^-20/((z-1)(z-0.8187)).
    g = lti.sample_tf([1.0], [1.0, 1.0, 0.0], 0.2, 4.0)
    gain, zeros, poles, k = factor(g)
    assert_printed(gain, "0.018731")
    assert len(zeros) == 1
    assert_printed(-zeros[0], "0.9355")
    assert_printed(poles[0], "0.8187")
    assert_printed(poles[1], "1")
    assert abs(poles[1] - 1.0) < 1e-12  # the integrator stays exactly at z = 1
    assert k == 20
    assert g.delay == 20


# ------------------------------------------------------------------ integer delays vs scipy


def _random_plant(rng: np.random.Generator, kind: str, order: int) -> tuple[np.ndarray, np.ndarray]:
    """A continuous TF (descending s) of the given order: its poles chosen by kind."""
    poles: list[complex] = []
    if kind == "integrating":
        poles.append(0.0)
    elif kind == "unstable":
        poles.append(rng.uniform(0.05, 1.0))
    while len(poles) < order:
        if order - len(poles) >= 2 and rng.uniform() < 0.5:
            a, w = rng.uniform(0.1, 1.5), rng.uniform(0.2, 2.0)
            poles += [complex(-a, w), complex(-a, -w)]
        else:
            poles.append(-rng.uniform(0.1, 3.0))
    den = np.real(np.poly(poles)) * rng.uniform(0.5, 3.0)
    n_zeros = int(rng.integers(0, order))
    # Zeros away from the poles (a near cancellation would be reduced by minreal).
    zeros = rng.uniform(0.5, 3.0, n_zeros) * rng.choice([-1.0, 1.0], n_zeros)
    num = np.poly(zeros) * rng.uniform(0.2, 2.0) * rng.choice([-1.0, 1.0])
    return np.atleast_1d(num), den


CASES = [(kind, order) for kind in ("stable", "unstable", "integrating") for order in (1, 2, 3)]


# scipy warns about cont2discrete's numerator, whose z^n coefficient is zero up to rounding.
@pytest.mark.filterwarnings("ignore::scipy.signal.BadCoefficients")
@pytest.mark.parametrize(("kind", "order"), CASES)
def test_integer_delay_matches_cont2discrete(kind: str, order: int) -> None:
    rng = np.random.default_rng(1000 + 10 * order + len(kind))
    for _ in range(8):
        num, den = _random_plant(rng, kind, order)
        ts = float(rng.choice([0.05, 0.2, 0.5, 1.0]))
        d = int(rng.integers(0, 15))
        g = lti.sample_tf(num, den, ts, d * ts)
        nd, dd, _ = sig.cont2discrete((num, den), ts, method="zoh")
        nd = np.ravel(nd) / dd[0]
        dd = np.asarray(dd, dtype=float) / dd[0]
        # scipy's z-polynomials (descending, both of length n + 1) are our z^-1 ones.
        assert g.delay == d
        assert g.den.size == dd.size
        np.testing.assert_allclose(g.den, dd, rtol=0, atol=1e-12)
        num_ours = np.zeros(dd.size)
        num_ours[: g.num.size] = g.num
        scale = max(1.0, float(np.max(np.abs(nd))))
        np.testing.assert_allclose(num_ours, nd, rtol=0, atol=1e-12 * scale)
        # Impulse responses, scipy's times z^-d.
        k = 40
        imp = np.zeros(k)
        imp[0] = 1.0
        h_ours = sig.lfilter(np.concatenate([np.zeros(d), g.num]), g.den, imp)
        _, (h_ref,) = sig.dimpulse((nd, dd, ts), n=k - d)
        h_ref = np.concatenate([np.zeros(d), np.ravel(h_ref)])[:k]
        hscale = max(1.0, float(np.max(np.abs(h_ref))))
        np.testing.assert_allclose(h_ours, h_ref, rtol=0, atol=1e-12 * hscale)


# ---------------------------------------------------------------- fractional delays vs lsim


def _fine_response(
    num: list[float], den: list[float], ts: float, tau: float, u: np.ndarray, m: int
) -> np.ndarray:
    """y(k·ts) for the continuous plant fed u_k held over [k ts, (k+1) ts) and delayed tau.

    lsim on a grid of ts/m with the input zero-order held between grid points is exact
    for this piecewise-constant input as long as tau is a multiple of the grid step.
    """
    h = ts / m
    shift = round(tau / h)
    assert abs(shift * h - tau) < 1e-12
    k_total = u.size
    grid = np.arange(k_total * m + 1) * h
    j = np.arange(grid.size)
    k_of_j = (j - shift) // m
    held = np.where((k_of_j >= 0) & (k_of_j < k_total), u[np.clip(k_of_j, 0, k_total - 1)], 0.0)
    _, y, _ = sig.lsim((num, den), held, grid, interp=False)
    return np.asarray(y)[::m][:k_total]


FRACTIONAL = [
    # (num, den, ts, tau, steps, grid points per sample)
    ([23.66], [36.71, 1.0], 0.2, 1.86, 80, 20),  # (5.38) P22: d = 9, theta = 0.06 min
    ([10.6], [2.738, 1.0], 0.2, 0.22, 60, 20),  # (5.38) P11: d = 1, theta = 0.02 min
    ([1.0], [1.0, 1.0, 0.0], 0.2, 4.1, 60, 20),  # integrating second order
    ([3.433], [103.1, -1.0], 0.5, 20.25, 100, 20),  # unstable FOPDT, (3.39) with 0.25 s more
    ([2.0], [20.0, 8.0, -1.0], 0.1, 5.03, 120, 100),  # unstable SOPDT, (3.31) with 0.03 s more
    ([1.0, 2.0], [1.0, 2.0, 3.0, 1.0], 0.3, 0.45, 60, 30),  # third order with a zero
    ([1.0], [1.0, 0.0, 0.0], 0.25, 0.1, 50, 50),  # double integrator, delay under one sample
    # Whole delays, for comparison: (3.35) and (3.39) as the thesis has them.
    ([1.0], [1.0, 1.0, 0.0], 0.2, 4.0, 60, 20),
    ([3.433], [103.1, -1.0], 0.5, 20.0, 100, 20),
]


@pytest.mark.parametrize(("num", "den", "ts", "tau", "steps", "m"), FRACTIONAL)
def test_fractional_delay_matches_fine_simulation(
    num: list[float], den: list[float], ts: float, tau: float, steps: int, m: int
) -> None:
    rng = np.random.default_rng(7)
    g = lti.sample_tf(num, den, ts, tau)
    d, theta = lti.split_delay(tau, ts)
    assert g.delay == d
    # A fractional delay shows as one extra numerator coefficient.
    assert g.num.size == g.den.size + (1 if theta > 0 else 0)
    # A unit step, then a random held input.
    u = np.ones(steps)
    u[steps // 2 :] = rng.uniform(-1.0, 1.0, steps - steps // 2)
    y_ref = _fine_response(num, den, ts, tau, u, m)
    plant = DelayedLinearPlant(lti.DiscreteModel(((g,),), ts))
    y = np.empty(steps)
    for k in range(steps):
        y[k] = plant.output()[0]
        plant.advance([u[k]])
    scale = max(1.0, float(np.max(np.abs(y_ref))))
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-9 * scale)


def test_whole_delay_has_no_extra_coefficient() -> None:
    # 2.0 min / 0.2 min is 10.000000000000002 in floating point: still exactly 10 samples.
    assert lti.split_delay(2.0, 0.2) == (10, 0.0)
    assert lti.split_delay(0.6, 0.2) == (3, 0.0)
    g = lti.sample_tf([1.0], [1.0, 1.0], 0.2, 0.6)
    assert g.num.size == 2 and g.delay == 3


def test_fractional_delay_below_one_sample() -> None:
    # theta only: d = 0 and the extra coefficient carries the part of the sample held back.
    ts, tau, a = 0.5, 0.2, 0.8
    g = lti.sample_tf([a], [1.0, a], ts, tau)  # a/(s + a), unit gain
    assert g.delay == 0
    e = np.exp(-a * ts)
    # Modified z-transform of a first-order lag: b1 = 1 - e^(-a(ts - tau)), b2 = e^(-a(ts -
    # tau)) - e^(-a ts), pole e^(-a ts).
    b1 = 1.0 - np.exp(-a * (ts - tau))
    b2 = np.exp(-a * (ts - tau)) - e
    np.testing.assert_allclose(g.num, [0.0, b1, b2], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(g.den, [1.0, -e], rtol=1e-13)
    assert abs(g.dc_gain() - 1.0) < 1e-12


# ---------------------------------------------------------------------- state-space configs

SS_VS_TF = [
    # (state-space keys, equivalent TF keys, time_unit, ts)
    (
        "a = [[-0.027240533914464724]]\nb = [[0.6445110324162354]]\nc = [[1.0]]\ndelay = 1.86",
        "num = [23.66]\nden = [36.71, 1.0]\ndelay = 1.86",
        "min",
        0.2,
    ),
    (
        "a = [[0.0, 1.0], [0.0, -1.0]]\nb = [[0.0], [1.0]]\nc = [[1.0, 0.0]]\ndelay = 4.0",
        "num = [1.0]\nden = [1.0, 1.0, 0.0]\ndelay = 4.0",
        "s",
        0.2,
    ),
    (
        "a = [[0.0, 1.0], [-9.0, 3.0]]\nb = [[0.0], [1.0]]\nc = [[1.0, 0.0]]\ndelay = 0.5",
        "num = [1.0]\nden = [1.0, -3.0, 9.0]\ndelay = 0.5",  # (4.34), unstable complex pair
        "s",
        0.05,
    ),
    (
        # Two inputs, two outputs, one input delay: elements C (sI - A)^-1 B, each reduced.
        "a = [[-0.5, 0.0], [0.0, -0.2]]\nb = [[1.0, 0.5], [0.0, 2.0]]\n"
        "c = [[1.0, 0.0], [1.0, 1.0]]\ndelay = 0.3",
        "num = [[[1.0], [0.5]], [[1.0], [2.5, 1.1]]]\n"
        "den = [[[1.0, 0.5], [1.0, 0.5]], [[1.0, 0.5], [1.0, 0.7, 0.1]]]\n"
        "delay = 0.3",
        "s",
        0.2,
    ),
]

_CTRL = '\n[controller]\ntype = "sdtc"\nclosed_loop_poles = [0.9]\nfilter_poles = [0.9]\n'


@pytest.mark.parametrize(("ss", "tf", "unit", "ts"), SS_VS_TF)
def test_state_space_config_equals_tf_config(ss: str, tf: str, unit: str, ts: float) -> None:
    head = f'time_unit = "{unit}"\nsample_time = {ts}\n[model]\n'
    m_ss = models.sample_model(parse(head + ss + _CTRL, "ss.toml").model, ts, "ss.toml", "model")
    m_tf = models.sample_model(parse(head + tf + _CTRL, "tf.toml").model, ts, "tf.toml", "model")
    assert (m_ss.n_outputs, m_ss.n_inputs) == (m_tf.n_outputs, m_tf.n_inputs)
    for i in range(m_tf.n_outputs):
        for j in range(m_tf.n_inputs):
            e_ss, e_tf = m_ss.element(i, j), m_tf.element(i, j)
            assert e_ss.delay == e_tf.delay
            assert e_ss.den.size == e_tf.den.size and e_ss.num.size == e_tf.num.size
            np.testing.assert_allclose(e_ss.den, e_tf.den, rtol=0, atol=1e-10)
            scale = float(np.max(np.abs(e_tf.num)))
            np.testing.assert_allclose(e_ss.num, e_tf.num, rtol=0, atol=1e-10 * scale)


def test_discrete_config_z0_term_takes_one_sample_from_the_delay() -> None:
    # domain = "z": b0 + b1 z^-1 with delay_steps = d is (b0 z^-1 + b1 z^-2) z^-(d-1).
    text = (
        'time_unit = "s"\nsample_time = 0.2\n[model]\ndomain = "z"\nnum = [0.12]\n'
        "den = [1.0, -1.0]\ndelay_steps = 11\n" + _CTRL
    )
    g = models.sample_model(parse(text, "z.toml").model, 0.2, "z.toml", "model").element()
    ref = lti.sample_tf([0.6], [1.0, 0.0], 0.2, 2.0)  # (3.43) again
    assert g.delay == ref.delay == 10
    np.testing.assert_allclose(g.num, ref.num, atol=1e-15)
    np.testing.assert_allclose(g.den, ref.den, atol=1e-15)


# ------------------------------------------------------------------------ plant simulation


def _chamber_539() -> lti.DiscreteModel:
    rows = []
    for i in range(2):
        rows.append(
            tuple(
                lti.sample_tf(*CHAMBER_538[(i, j)][:2], TS_CHAMBER, CHAMBER_538[(i, j)][2])
                for j in range(2)
            )
        )
    return lti.DiscreteModel(tuple(rows), TS_CHAMBER)


@pytest.mark.filterwarnings("ignore::scipy.signal.BadCoefficients")  # the delay's leading zeros
def test_plant_matches_lfilter_and_dlsim_mimo() -> None:
    model = _chamber_539()
    y0 = np.array([40.0, 20.7])
    plant = DelayedLinearPlant(model, y0)
    rng = np.random.default_rng(3)
    k_total = 300
    u = rng.uniform(0.0, 1.0, (k_total, 2))
    y = np.empty((k_total, 2))
    for k in range(k_total):
        y[k] = plant.output()
        returned = plant.advance(u[k])
        np.testing.assert_array_equal(returned, plant.output())
    ref = np.tile(y0, (k_total, 1))
    for i in range(2):
        for j in range(2):
            e = model.element(i, j)
            b = np.concatenate([np.zeros(e.delay), e.num])
            ref[:, i] += sig.lfilter(b, e.den, u[:, j])
    np.testing.assert_allclose(y, ref, rtol=1e-12, atol=1e-12)
    # dlsim on one element (descending z: pad the shorter polynomial to a common length).
    e = model.element(1, 1)
    b = np.concatenate([np.zeros(e.delay), e.num])
    a = np.zeros(b.size)
    a[: e.den.size] = e.den
    _, y_dl = sig.dlsim((b, a, TS_CHAMBER), u[:, 1])
    single = DelayedLinearPlant(lti.DiscreteModel(((e,),), TS_CHAMBER))
    y_pl = []
    for k in range(k_total):
        y_pl.append(single.output()[0])
        single.advance([u[k, 1]])
    np.testing.assert_allclose(y_pl, np.ravel(y_dl), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("delay", [0.0, 0.05, 0.2, 1.86])
def test_output_depends_on_past_inputs_only(delay: float) -> None:
    # y_k depends on inputs up to u_(k-1): a change in u_k shows first in y_(k+1 + d).
    g = lti.sample_tf([23.66], [36.71, 1.0], TS_CHAMBER, delay)
    model = lti.DiscreteModel(((g,),), TS_CHAMBER)
    d = g.delay
    k_change = 5
    runs = []
    for bump in (0.0, 1.0):
        plant = DelayedLinearPlant(model)
        ys = []
        for k in range(30):
            ys.append(plant.output()[0])
            plant.advance([0.5 + (bump if k == k_change else 0.0)])
        runs.append(np.array(ys))
    same = runs[0] == runs[1]
    assert same[: k_change + 1 + d].all()
    assert runs[0][k_change + 1 + d] != runs[1][k_change + 1 + d]


def test_plant_starts_at_rest_and_reset() -> None:
    model = _chamber_539()
    plant = DelayedLinearPlant(model, [1.0, 2.0])
    np.testing.assert_array_equal(plant.output(), [1.0, 2.0])
    first = [plant.advance([1.0, 1.0]).copy() for _ in range(20)]
    plant.reset()
    assert plant.k == 0
    np.testing.assert_array_equal(plant.output(), [1.0, 2.0])
    again = [plant.advance([1.0, 1.0]).copy() for _ in range(20)]
    np.testing.assert_array_equal(np.array(first), np.array(again))


def test_advance1_equals_advance() -> None:
    # The SISO fast path of `chamber simulate` must be bit-identical to the array path.
    g = lti.sample_tf([1.0], [1.0, 1.0, 0.0], 0.2, 4.1)
    model = lti.DiscreteModel(((g,),), 0.2)
    a, b = DelayedLinearPlant(model, [3.0]), DelayedLinearPlant(model, [3.0])
    rng = np.random.default_rng(5)
    for u in rng.uniform(-1, 1, 200):
        ya = a.advance([u])[0]
        yb = b.advance1(float(u))
        assert ya == yb
        assert a.output()[0] == b.output()[0]
