"""GPC-DTC (thesis chapter 5): the model, the predictions, the law, its equivalent DTC and
the thesis's examples.

Equation numbers are the thesis's. The OCR garbles the examples' formulas; every reading
is stated beside the model it concerns:

- Example 1, (5.32)-(5.33): P(s) = e^(-s)/(s - 1), Ts = 0.01 s: its exact sampling is
  0.01005/(z - 1.01005) z^-100, printed as 0.01/(z - 1.01) z^-100. Tuning p = 250, λ = 0,
  β = 0.985 (with p = 25 the loop is faster nominally but unstable under the stated
  mismatch, so 250 is not a misreading of 25).
- Example 2, (5.34)-(5.35): the Shell column with tripled delays, minutes, Ts = 1 min:
  [4.05 e^-81s/(50s+1), 1.77 e^-84s/(60s+1), 5.88 e^-81s/(50s+1);
   5.39 e^-54s/(50s+1), 5.72 e^-42s/(60s+1), 6.90 e^-45s/(40s+1)].
  Gains and time constants are legible in both equations; the delays are read from
  (5.35)'s exponents (z^-81, z^-8?, z^-81 / z^-5?, z^-4?, z^-?5) completed as three times
  the original column's (27, 28, 27 / 18, 14, 15). Tuning p = (16, 7), λ = 100, β = 0.
- Example 3, (5.36)-(5.37): the integrating evaporator, minutes, Ts = 0.2 min. (5.37)'s
  legible coefficients give the gains and time constants: 0.7/(z - 1) = ZOH of 3.5/s,
  -0.09516/(z - 0.9048) of -1/(2s + 1), 0.2497/(z - 0.8752) of 2/(1.5s + 1),
  -0.06059/(z - 0.9394) of -1/(3.2s + 1). Legible delays: z^-3 on P21 (0.6 min) and
  z^-25 on P22 (5 min); P11's and P12's are not. The tuning p_1 = 0 only leaves output 1
  a window (N_1 = d_1 = max_j d_1j) in which an input moves it if d_11 < d_12, so they are
  read as 1 min and 5 min. Tuning p = (0, 15), λ = 40, β = 0. The disturbance model P_q
  is illegible; input steps are used instead.
- The chamber, (5.38)-(5.39): as printed (docs/thesis-notes.md); tuning p = (6, 10), λ = 0,
  β = (0.90, 0.90). The kept poles are not printed; the contract's default
  (keep_pole_radius = 1.0: every stable model pole) is used.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import numpy as np
import pytest
import scipy.signal as sig
from support.examples import sampled_538
from support.printed import assert_printed

from controllers import analysis, carima, gpc, gpc_dtc, poly
from controllers.base import Controller
from controllers.predictive import ConstrainedPredictive
from controllers.qp import Limits, QpStatus
from sim_plant import lti
from sim_plant.plant import DelayedLinearPlant

Array = np.ndarray


def sample(
    rows: Sequence[Sequence[tuple[float, list[float], float]]], ts: float
) -> lti.DiscreteModel:
    return lti.DiscreteModel(
        tuple(tuple(lti.sample_tf([k], den, ts, h) for k, den, h in row) for row in rows), ts
    )


def design(model: lti.DiscreteModel, **kw: object) -> gpc_dtc.GpcDtcDesign:
    num = [[e.num for e in row] for row in model.elements]
    den = [[e.den for e in row] for row in model.elements]
    return gpc_dtc.design(num, den, model.delays(), **kw)  # type: ignore[arg-type]


TS = 0.2
# (5.38), minutes: outputs humidity (%RH) and temperature (°C), inputs humidifier, heater.
CHAMBER = sampled_538(TS)
CHAMBER_TUNING = dict(horizon=[6, 10], lam=0.0, beta=[0.90, 0.90])
EX1 = sample((((1.0, [1.0, -1.0], 1.0),),), 0.01)  # (5.32): e^(-s)/(s - 1)
EX1_TUNING = dict(horizon=[250], lam=0.0, beta=[0.985])
SHELL = sample(
    (
        ((4.05, [50.0, 1.0], 81.0), (1.77, [60.0, 1.0], 84.0), (5.88, [50.0, 1.0], 81.0)),
        ((5.39, [50.0, 1.0], 54.0), (5.72, [60.0, 1.0], 42.0), (6.90, [40.0, 1.0], 45.0)),
    ),
    1.0,
)
SHELL_TUNING = dict(horizon=[16, 7], lam=100.0, beta=[0.0, 0.0])
EVAPORATOR = sample(
    (
        ((3.5, [1.0, 0.0], 1.0), (-1.0, [2.0, 1.0], 5.0)),
        ((2.0, [1.5, 1.0], 0.6), (-1.0, [3.2, 1.0], 5.0)),
    ),
    TS,
)
EVAPORATOR_TUNING = dict(horizon=[0, 15], lam=40.0, beta=[0.0, 0.0])
P22 = lti.DiscreteModel(((CHAMBER.element(1, 1),),), TS)


# ------------------------------------------------------------------- sampled models


def test_the_sampled_models_are_the_printed_ones() -> None:
    # (5.39): P11 = 0.67445 (z + 0.1071) z^-2/(z - 0.9296), P12 = -0.076251 (z + 1.829)
    # z^-1/(z - 0.9696), P21 = -0.076651/(z - 0.9317), P22 = 0.09006 (z + 0.4274) z^-10/
    # (z - 0.9946). In z^-1: k (z^-1 + c z^-2) z^-d/(1 - p z^-1), d = printed exponent - 1.
    printed: list[list[tuple[str, str | None, str, int]]] = [
        [("0.67445", "0.1071", "0.9296", 1), ("-0.076251", "1.829", "0.9696", 0)],
        [("-0.076651", None, "0.9317", 0), ("0.09006", "0.4274", "0.9946", 9)],
    ]
    for i, row in enumerate(printed):
        for j, (k, c, p, d) in enumerate(row):
            e = CHAMBER.element(i, j)
            assert e.delay == d
            assert_printed(e.num[1], k)
            if c is None:
                assert e.num.size == 2  # a whole-sample delay: no extra coefficient
            else:
                assert_printed(e.num[2] / e.num[1], c)
            assert_printed(-e.den[1], p)
    # (5.35): 0.0802, 0.02926, 0.1164 / 0.1067, 0.09454, 0.1704 over (z - 0.9802),
    # (z - 0.9835), (z - 0.9802) / (z - 0.9802), (z - 0.9835), (z - 0.9753).
    shell_printed = [
        [("0.0802", "0.9802"), ("0.02926", "0.9835"), ("0.1164", "0.9802")],
        [("0.1067", "0.9802"), ("0.09454", "0.9835"), ("0.1704", "0.9753")],
    ]
    for i, shell_row in enumerate(shell_printed):
        for j, (gain, pole) in enumerate(shell_row):
            assert_printed(SHELL.element(i, j).num[1], gain)
            assert_printed(-SHELL.element(i, j).den[1], pole)
    assert SHELL.delays().tolist() == [[81, 84, 81], [54, 42, 45]]
    # (5.37): 0.7/(z - 1), -0.09516/(z - 0.9048), 0.2497 z^-3/(z - 0.8752),
    # -0.06059 z^-25/(z - 0.9394).
    for (i, j), k, p in [
        ((0, 0), "0.7", "1"),
        ((0, 1), "-0.09516", "0.9048"),
        ((1, 0), "0.2497", "0.8752"),
        ((1, 1), "-0.06059", "0.9394"),
    ]:
        assert_printed(EVAPORATOR.element(i, j).num[1], k)
        assert_printed(-EVAPORATOR.element(i, j).den[1], p)
    assert EVAPORATOR.delays()[1].tolist() == [3, 25]
    # (5.33): 0.01/(z - 1.01) z^-100.
    assert_printed(EX1.element().num[1], "0.01")
    assert_printed(-EX1.element().den[1], "1.01")
    assert EX1.element().delay == 100


# ---------------------------------------------------------------- the model (5.1)-(5.3)


def step_responses(model: lti.DiscreteModel, k_end: int) -> Array:
    """(input j, k, output i): the plant's response to a unit step on input j."""
    out = np.zeros((model.n_inputs, k_end, model.n_outputs))
    for j in range(model.n_inputs):
        plant = DelayedLinearPlant(model)
        u = np.eye(model.n_inputs)[j]
        for k in range(k_end):
            out[j, k] = plant.advance(u)
    return out


@pytest.mark.parametrize("model", [CHAMBER, SHELL, EVAPORATOR], ids=["chamber", "shell", "evap"])
def test_the_state_space_model_is_the_plant(model: lti.DiscreteModel) -> None:
    # (5.2)-(5.3) driven by Δu: a unit step on u is one unit increment at k = 0.
    d = design(model, horizon=[5] * model.n_outputs, beta=[0.5] * model.n_outputs)
    mdl = d.model
    k_end = 120
    expected = step_responses(model, k_end)
    for j in range(model.n_inputs):
        x = mdl.b[:, j].copy()  # x_1 = A·0 + B Δu_0
        for k in range(k_end):
            np.testing.assert_allclose(mdl.h @ x, expected[j, k], rtol=1e-10, atol=1e-12)
            x = mdl.a @ x
    for i in range(model.n_outputs):
        # Ã_i = Δ A_i, A_i the least common multiple of row i's denominators.
        np.testing.assert_allclose(mdl.a_tilde[i], poly.mul(np.array([1.0, -1.0]), mdl.a_den[i]))
    if model is SHELL:  # P11 and P13 share (50 s + 1): A_1 has two poles, not three
        assert mdl.a_den[0].size == 3 and mdl.a_den[1].size == 4


def test_observer_poles_are_the_roots_of_c() -> None:
    # (5.31): C_i = (1 - β_i z^-1) Π (1 - p_j z^-1) over the kept model poles; A - D H is
    # block-diagonal with the companion of C_i (padded with zeros) in block i, so its
    # characteristic polynomial is Π z^v_i C_i(z): checked by determinants, which are well
    # conditioned, rather than by eigenvalues of the nilpotent delay states.
    d = design(CHAMBER, **CHAMBER_TUNING)
    for i, poles in enumerate([(0.9296, 0.9696), (0.9317, 0.9946)]):
        expect = poly.from_roots([0.9, *poles])
        np.testing.assert_allclose(d.c[i], expect, atol=5e-4)
        np.testing.assert_allclose(
            sorted(abs(p) for p in d.kept_poles[i]), sorted(poles), atol=5e-5
        )
    mdl = d.model
    phi = mdl.a - d.d_obs @ mdl.h
    for i, blk in enumerate(mdl.blocks):
        v = blk.stop - blk.start
        for z in (0.3 + 0.4j, -0.8, 1.7j, 0.95):
            got = np.linalg.det(z * np.eye(v) - phi[blk, blk])
            assert got == pytest.approx(z**v * poly.at(d.c[i], z), rel=1e-10)
    # D_i = c_i - ã_i (5.2).
    blk = mdl.blocks[0]
    c = np.zeros(blk.stop - blk.start + 1)
    c[: d.c[0].size] = d.c[0]
    at = np.zeros_like(c)
    at[: mdl.a_tilde[0].size] = mdl.a_tilde[0]
    np.testing.assert_allclose(d.d_obs[blk, 0], c[1:] - at[1:], atol=1e-15)


def test_which_poles_c_keeps() -> None:
    # Only stable poles, and only those inside keep_pole_radius, or those listed.
    near = design(CHAMBER, keep_pole_radius=0.99, **CHAMBER_TUNING)
    assert len(near.kept_poles[0]) == 2 and len(near.kept_poles[1]) == 1  # 0.9946 dropped
    none = design(CHAMBER, keep_poles=[], **CHAMBER_TUNING)
    for c in none.c:
        np.testing.assert_array_equal(c, [1.0, -0.9])
    listed = design(CHAMBER, keep_poles=[float(-CHAMBER.element(1, 1).den[1])], **CHAMBER_TUNING)
    assert [len(k) for k in listed.kept_poles] == [0, 1]
    # Example 1: the unstable pole 1.01 is never kept, C = 1 - 0.985 z^-1.
    np.testing.assert_array_equal(design(EX1, **EX1_TUNING).c[0], [1.0, -0.985])
    # The evaporator: the integrator of P11 is not kept, 1/(2 s + 1)'s pole is.
    ev = design(EVAPORATOR, **EVAPORATOR_TUNING)
    np.testing.assert_allclose(ev.c[0], [1.0, -np.exp(-0.1)], rtol=1e-12)
    with pytest.raises(ValueError, match="not a pole"):
        design(CHAMBER, keep_poles=[0.5], **CHAMBER_TUNING)
    with pytest.raises(ValueError, match="not a stable pole"):
        design(EX1, keep_poles=[1.01005], **EX1_TUNING)


def test_psi_follows_algorithm_1() -> None:
    # d_i = max_j d_ij = (1, 9) for (5.39), N_i = p_i + d_i = (7, 19), N = 19; output i is
    # weighted at prediction steps k <= N_i; entry (k - 1) n + i.
    d = design(CHAMBER, **CHAMBER_TUNING)
    assert d.n_i == (7, 19) and d.horizon == 19
    psi = d.psi.reshape(19, 2)
    assert psi[:7, 0].tolist() == [1.0] * 7 and not np.any(psi[7:, 0])
    assert psi[:, 1].tolist() == [1.0] * 19


def test_predictions_are_the_model_future() -> None:
    # (5.4)-(5.5): Y = G ΔU + F x_k + E e_k. Nominal and noise-free, the observer state is
    # the model's from the start (both at rest), so Y is what the plant will output under
    # the moves ΔU (held after the control horizon).
    d = design(CHAMBER, horizon=[6, 10], beta=[0.9, 0.9])
    mdl = d.model
    big_n, nu = 19, 4
    pred = carima.prediction_matrices(mdl.a, mdl.b, mdl.h, big_n, nu)
    e_mat = pred.f_bar @ d.d_obs
    rng = np.random.default_rng(5)
    plant = DelayedLinearPlant(CHAMBER)
    x = np.zeros(mdl.nx)
    u = np.zeros(2)
    for _ in range(40):  # a random past
        y = plant.output()
        e = y - mdl.h @ x
        u_new = u + rng.uniform(-0.2, 0.2, 2)
        x = mdl.a @ x + mdl.b @ (u_new - u) + d.d_obs @ e
        plant.advance(u_new)
        u = u_new
    y = plant.output()
    e = y - mdl.h @ x
    assert np.max(np.abs(e)) < 1e-12
    moves = rng.uniform(-0.2, 0.2, (nu, 2))
    predicted = pred.g @ moves.ravel() + pred.f @ x + e_mat @ e
    future = []
    for k in range(big_n):
        u = u + (moves[k] if k < nu else 0.0)
        future.append(plant.advance(u))
    np.testing.assert_allclose(predicted, np.concatenate(future), rtol=0, atol=1e-10)


# ------------------------------------------------------------------------ the law


def run(
    ctrl: Controller,
    model: lti.DiscreteModel,
    r: Array,
    q: Array,
    lo: float = -np.inf,
    hi: float = np.inf,
    noise: Array | None = None,
) -> tuple[Array, Array]:
    """The closed loop of docs/contract.md §3 from rest: r (K, n), q (K, m)."""
    plant = DelayedLinearPlant(model)
    ctrl.reset(np.zeros(model.n_outputs), np.zeros(model.n_inputs))
    u = np.zeros(model.n_inputs)
    ys, us = [], []
    for k in range(r.shape[0]):
        y = plant.output()
        ym = y if noise is None else y + noise[k]
        u = np.clip(ctrl.step(r[k], ym, u), lo, hi)
        plant.advance(u + q[k])
        ys.append(y)
        us.append(u)
    return np.array(ys), np.array(us)


def steps(k_end: int, events: Sequence[tuple[int, int, float]], width: int) -> Array:
    """(K, width) signal of steps: (k, channel, new value) events."""
    out = np.zeros((k_end, width))
    for k, ch, value in events:
        out[k:, ch] = value
    return out


EX3_SS = lti.sample_tf([1.0], [1.0, 1.0, 0.0], TS, 4.0)  # (3.35): e^(-4s)/(s(s + 1))


@pytest.mark.parametrize(
    "element", [CHAMBER.element(1, 1), EX3_SS], ids=["P22", "integrating-3.35"]
)
def test_siso_with_c_equal_1_is_the_classic_gpc(element: lti.DiscreteTF) -> None:
    # (5.31) with β = 0 and no kept pole gives C = 1: the CARIMA model of §2.2.2 (2.45).
    # Then the observer is deadbeat (A - D H nilpotent) and the state-space predictions
    # (5.5) are the Diophantine ones (2.50): with N = p, Nu and λ the same, the two laws
    # produce the same trajectory, saturation, load and measurement noise included.
    model = lti.DiscreteModel(((element,),), TS)
    d = gpc_dtc.design(
        [[element.num]],
        [[element.den]],
        [[element.delay]],
        horizon=[10],
        control_horizon=3,
        lam=0.5,
        beta=[0.0],
        keep_poles=[],
    )
    np.testing.assert_array_equal(d.c[0], [1.0])
    g = gpc.design(element.num, element.den, element.delay, horizon=10, control_horizon=3, lam=0.5)
    assert d.kr[0, 0] == pytest.approx(g.kr, rel=1e-10)
    k_end = 800
    r = steps(k_end, [(5, 0, 0.8), (300, 0, 0.3)], 1)
    q = steps(k_end, [(150, 0, -0.2), (450, 0, 0.1)], 1)
    noise = np.random.default_rng(1).normal(0.0, 0.01, (k_end, 1))
    y1, u1 = run(gpc.Gpc(g, TS, -1.0, 1.0), model, r, q, -1.0, 1.0, noise)
    y2, u2 = run(gpc_dtc.GpcDtc(d, TS, -1.0, 1.0), model, r, q, -1.0, 1.0, noise)
    assert np.any(np.abs(u1) == 1.0)  # it did saturate
    np.testing.assert_allclose(u2, u1, rtol=0, atol=1e-9)
    np.testing.assert_allclose(y2, y1, rtol=0, atol=1e-9)


def test_setpoint_response_does_not_depend_on_beta() -> None:
    # (5.24)-(5.25): H_r and K_r do not involve D, so nominally the set-point response is
    # the same for every C_i; only the disturbance response (through V) changes.
    k_end = 600
    r = steps(k_end, [(5, 0, 4.0), (200, 1, 2.5), (400, 0, 1.0)], 2)
    q = np.zeros((k_end, 2))
    ref, _ = run(gpc_dtc.GpcDtc(design(CHAMBER, **CHAMBER_TUNING), TS), CHAMBER, r, q)
    for kw in (
        dict(beta=[0.0, 0.0]),
        dict(beta=[0.5, 0.97]),
        dict(beta=[0.9, 0.9], keep_poles=[]),
        dict(beta=[0.2, 0.6], keep_pole_radius=0.95),
    ):
        d = design(CHAMBER, horizon=[6, 10], lam=0.0, **kw)
        y, _ = run(gpc_dtc.GpcDtc(d, TS), CHAMBER, r, q)
        np.testing.assert_allclose(y, ref, rtol=0, atol=1e-9)


def with_extra_delay(model: lti.DiscreteModel, extra: int) -> lti.DiscreteModel:
    return lti.DiscreteModel(
        tuple(
            tuple(lti.DiscreteTF(e.num, e.den, e.delay + extra) for e in row)
            for row in model.elements
        ),
        model.ts,
    )


@pytest.mark.parametrize("base", [P22, CHAMBER], ids=["siso", "chamber"])
def test_setpoint_response_is_the_delay_free_one_delayed(base: lti.DiscreteModel) -> None:
    # (5.25): with a delay d common to every element, H_r = H (zI - A + B K_v)^-1 B z^-d:
    # the dead time is out of the characteristic equation, and the response is that of
    # the model without it, d samples later. For P22 the "delay-free" model is Gn
    # (its 9 samples removed); for the chamber every element gets 10 more samples.
    extra = 10 if base is CHAMBER else -base.element().delay
    slow, fast = (
        (with_extra_delay(base, extra), base)
        if extra > 0
        else (base, with_extra_delay(base, extra))
    )
    shift = abs(extra)
    n = base.n_outputs
    tune = dict(horizon=[6, 10][:n], lam=0.3, beta=[0.9] * n, control_horizon=2)
    d_slow, d_fast = design(slow, **tune), design(fast, **tune)
    k_end = 400
    r = steps(k_end, [(0, 0, 1.0), (150, n - 1, 2.0)], n)
    y_slow, _ = run(gpc_dtc.GpcDtc(d_slow, TS), slow, r, np.zeros((k_end, base.n_inputs)))
    y_fast, _ = run(gpc_dtc.GpcDtc(d_fast, TS), fast, r, np.zeros((k_end, base.n_inputs)))
    np.testing.assert_allclose(y_slow[shift:], y_fast[:-shift], rtol=0, atol=1e-9)
    # The same in the transfer functions: same denominator, numerator shifted by d.
    h_slow, h_fast = analysis.h_r(d_slow), analysis.h_r(d_fast)
    np.testing.assert_allclose(h_slow.den[0][0], h_fast.den[0][0], atol=1e-9)
    for i in range(n):
        for j in range(base.n_inputs):
            a, b = h_slow.num[i][j], poly.shift(h_fast.num[i][j], shift)
            size = max(a.size, b.size)
            np.testing.assert_allclose(
                np.pad(a, (0, size - a.size)), np.pad(b, (0, size - b.size)), atol=1e-9
            )


def test_the_equivalent_dtc_is_the_loop() -> None:
    # (5.24): Y = H_r K_r R + [I - H_r V] P Q, with H_r (5.25) and V (5.26) as transfer
    # functions: the filtered signals equal the simulated loop.
    d = design(CHAMBER, **CHAMBER_TUNING)
    h_r, v = analysis.h_r(d), analysis.v(d)
    k_end = 500
    r = steps(k_end, [(3, 0, 1.0), (150, 1, -0.5)], 2)
    q = steps(k_end, [(250, 0, 0.1), (330, 1, -0.05)], 2)
    y, _ = run(gpc_dtc.GpcDtc(d, TS), CHAMBER, r, q)

    def apply(tf: analysis.TfMatrix, x: Array) -> Array:
        rows, cols = tf.shape
        return np.array(
            [
                sum(sig.lfilter(tf.num[i][j], tf.den[i][j], x[:, j]) for j in range(cols))
                for i in range(rows)
            ]
        ).T

    pq = np.array(
        [
            sum(sig.lfilter(poly.shift(e.num, e.delay), e.den, q[:, j]) for j, e in enumerate(row))
            for row in CHAMBER.elements
        ]
    ).T
    y_eq = apply(h_r, r @ d.kr.T) + pq - apply(h_r, apply(v, pq))
    np.testing.assert_allclose(y_eq, y, rtol=0, atol=1e-7)


@pytest.mark.parametrize(
    ("model", "tune", "rtol"),
    [
        (CHAMBER, CHAMBER_TUNING, (1e-9, 1e-9)),
        (SHELL, SHELL_TUNING, (5e-3, 1e-6)),
        (EVAPORATOR, EVAPORATOR_TUNING, (1e-9, 1e-9)),
        (EX1, EX1_TUNING, (1e-9, 1e-9)),
    ],
    ids=["chamber", "shell", "evap", "ex1"],
)
def test_h_r_and_v_are_the_matrix_formulas(
    model: lti.DiscreteModel, tune: dict[str, object], rtol: tuple[float, float]
) -> None:
    # The rational forms equal (5.25)-(5.26) evaluated as matrices. The Shell column's
    # H_r has a common denominator of degree 18 whose roots cluster near 0.98 and nearly
    # cancel against its numerators (each row's model repeats poles the other row has):
    # near z = 1 numerator and denominator are both about 1e-10 (λ = 100 makes the loop
    # slow: five closed-loop poles lie near 0.98), so the coefficients' double-precision
    # rounding shows there as 3e-3 relative at z = 1 and 6e-5 at ω = 0.05 (V, over C_i
    # with three poles near 0.98: 1e-8). Time-domain work on it is better done in the
    # state space; the rest are exact to 1e-9.
    d = design(model, **tune)
    n, m = model.n_outputs, model.n_inputs
    h_r, v = analysis.h_r(d), analysis.v(d)
    mdl = d.model
    eye = np.eye(mdl.nx)
    # On and outside the unit circle (|z^-1| <= 1, where a polynomial in z^-1 is evaluated
    # without amplifying the rounding of its high coefficients): the frequency response of
    # the robustness condition (5.30), and the steady state.
    points = (np.exp(0.05j), np.exp(0.7j), -1.0, 1.3j, 1.05, 1.0)
    hr = np.array([mdl.h @ np.linalg.solve(z * eye - mdl.a + mdl.b @ d.kf, mdl.b) for z in points])
    vv = np.array(
        [
            (d.kf - d.ke @ mdl.h) @ np.linalg.solve(z * eye - mdl.a + d.d_obs @ mdl.h, d.d_obs)
            + d.ke
            for z in points
        ]
    )
    got_h = np.array([h_r(z) for z in points])
    got_v = np.array([v(z) for z in points])
    np.testing.assert_allclose(got_h, hr, rtol=0, atol=rtol[0] * np.max(np.abs(hr)))
    np.testing.assert_allclose(got_v, vv, rtol=0, atol=rtol[1] * np.max(np.abs(vv)))
    # Steady state: H_r(1) K_r = I (tracking) and H_r(1) V(1) = I (load rejection);
    # square, V(1) = K_r, the counterpart of the SDTC's V(1) = Kr (3.12).
    np.testing.assert_allclose(h_r(1.0).real @ d.kr, np.eye(n), atol=10 * rtol[0])
    np.testing.assert_allclose(h_r(1.0).real @ v(1.0).real, np.eye(n), atol=10 * rtol[0])
    if n == m:
        np.testing.assert_allclose(v(1.0).real, d.kr, rtol=1e-8, atol=1e-10)
    # V's poles are the roots of C_i (5.31): its denominators are the C_i.
    for i in range(n):
        for j in range(m):
            np.testing.assert_array_equal(v.den[j][i], d.c[i])


# ---------------------------------------------------------------- the thesis's examples


def closed_loop_poles(d: gpc_dtc.GpcDtcDesign) -> Array:
    """Eigenvalues of A - B K_F: the nominal closed loop's poles.

    Taken from the matrix, not from the roots of H_r's denominator: that polynomial has
    clustered roots near 1, whose positions its coefficients fix poorly. The delay
    states' poles are at z = 0 and come out scattered on a small circle (radius about
    eps^(1/d)); the dominant poles, and so the spectral radius, are accurate.
    """
    return np.asarray(np.linalg.eigvals(d.model.a - d.model.b @ d.kf))


def test_example_1_unstable_plant() -> None:
    # (5.32)-(5.33) with p = 250, λ = 0, β = 0.985: nominally stable; a unit set-point at
    # 0 and an input step of -0.1 at 50 s are followed without steady-state error, and so
    # with the plant's gain 10 % lower and its delay 5 % longer (5.4, Fig. 42).
    d = design(EX1, **EX1_TUNING)
    assert np.max(np.abs(closed_loop_poles(d))) < 1.0
    # "The overall controller order of the GPC-DTC is equal to d + 2": the observer's
    # d + 1 states and the last applied input.
    assert d.model.nx + 1 == EX1.element().delay + 2
    k_end = 10_000
    r = np.ones((k_end, 1))
    q = steps(k_end, [(5000, 0, -0.1)], 1)
    perturbed = sample((((0.9, [1.0, -1.0], 1.05),),), 0.01)
    for plant in (EX1, perturbed):
        y, _ = run(gpc_dtc.GpcDtc(d, 0.01), plant, r, q)
        assert abs(y[4999, 0] - 1.0) < 1e-3, plant
        assert np.max(np.abs(y[9000:, 0] - 1.0)) < 1e-3
        assert abs(y[-1, 0] - 1.0) < 5e-4
    # p = 25 would be faster nominally, but the same mismatch destabilizes it.
    d25 = design(EX1, horizon=[25], lam=0.0, beta=[0.985])
    y25, _ = run(gpc_dtc.GpcDtc(d25, 0.01), perturbed, r[:4000], q[:4000])
    assert np.max(np.abs(y25[3000:, 0])) > 100.0


def assert_settles(y: Array, r: Array, checkpoints: Sequence[int], tol: float) -> None:
    for k in checkpoints:
        np.testing.assert_allclose(y[k], r[k], rtol=0, atol=tol, err_msg=f"at k = {k}")


def test_example_2_shell_column() -> None:
    # (5.34)-(5.35), p = (16, 7), λ = 100, β = 0 (C_i = the stable model poles): unit
    # set-point steps on each output (the thesis's both at 0 here staggered) and steps on
    # each input, the first the thesis's +0.1 on u1.
    d = design(SHELL, **SHELL_TUNING)
    assert np.max(np.abs(closed_loop_poles(d))) < 1.0
    k_end = 3000
    r = steps(k_end, [(0, 0, 1.0), (500, 1, 1.0)], 2)
    q = steps(k_end, [(1000, 0, 0.1), (1600, 1, -0.1), (2200, 2, 0.1)], 3)
    y, u = run(gpc_dtc.GpcDtc(d, 1.0), SHELL, r, q)
    assert_settles(y, r, [499, 999, 1599, 2199], 2e-3)
    assert_settles(y, r, [k_end - 1], 1e-5)
    # Non-square: the third input is free in steady state, but it settles too.
    assert np.max(np.abs(np.diff(u[-50:], axis=0))) < 1e-8


def test_example_3_integrating_evaporator() -> None:
    # (5.36)-(5.37) as read in the module docstring, p = (0, 15), λ = 40, β = 0.
    d = design(EVAPORATOR, **EVAPORATOR_TUNING)
    assert d.n_i == (25, 40)
    assert np.max(np.abs(closed_loop_poles(d))) < 1.0
    k_end = 2000
    r = steps(k_end, [(0, 0, 1.0), (300, 1, 1.0)], 2)
    q = steps(k_end, [(600, 0, 0.05), (1100, 1, 0.05)], 2)
    y, _ = run(gpc_dtc.GpcDtc(d, TS), EVAPORATOR, r, q)
    # An input step on an integrating element is a ramp at its output: rejected too.
    assert_settles(y, r, [299, 599, 1099], 2e-3)
    assert_settles(y, r, [k_end - 1], 1e-6)


def test_the_thermal_chamber() -> None:
    # (5.39) with the experiment's tuning p = (6, 10), λ = 0, β = (0.90, 0.90): steps on
    # humidity and temperature, then steps on the humidifier and on the heater. The kept
    # pole 0.9946 (36.7 min) sets the temperature's load-rejection time: hence 300 min
    # between events.
    d = design(CHAMBER, **CHAMBER_TUNING)
    assert np.max(np.abs(closed_loop_poles(d))) < 1.0
    k_end = 7500
    r = steps(k_end, [(10, 0, 5.0), (1500, 1, 3.0)], 2)
    q = steps(k_end, [(3000, 0, -0.05), (4500, 1, -0.05)], 2)
    y, _ = run(gpc_dtc.GpcDtc(d, TS), CHAMBER, r, q)
    assert_settles(y, r, [1499, 2999, 4499], 1e-3)
    assert_settles(y, r, [k_end - 1], 1e-5)
    # λ = 0, yet the tracking is without overshoot on the stepped output (Fig. 49).
    assert np.max(y[:1500, 0]) < 5.0 * 1.01
    assert np.max(y[1500:3000, 1]) < 3.0 * 1.01


class ToldItsOwnRequest:
    """Wired wrongly: the observer and the increments see the request, not the input."""

    def __init__(self, inner: gpc_dtc.GpcDtc) -> None:
        self.inner = inner
        self.ts = inner.ts
        self._req = np.zeros(inner.m)

    def reset(self, y0: Array, u0: Array) -> None:
        self.inner.reset(y0, u0)
        self._req = np.array(u0, dtype=float)

    def step(self, r: Array, y: Array, u_applied: Array) -> Array:
        u = self.inner.step(r, y, self._req)
        s = self.inner.snapshot()
        self._req = np.array([s[f"u_c_{j + 1}"] for j in range(self.inner.m)])
        return u

    def snapshot(self) -> dict[str, float]:
        return dict(self.inner.snapshot())

    def requested(self) -> Array:
        return self.inner.requested()

    def prediction(self) -> Array | None:
        return self.inner.prediction()


def test_saturation_aware_law_overshoots_less_than_a_naive_one() -> None:
    # Fig. 48 (bottom): observer and increments driven by the applied input. The heater
    # saturates for 30 min on an unreachable temperature; then 15 °C is asked for.
    d = design(CHAMBER, **CHAMBER_TUNING)
    k_end, hold = 1500, 150
    r = np.tile([5.0, 15.0], (k_end, 1))
    r[:hold, 1] = 40.0
    q = np.zeros((k_end, 2))
    y_ok, u_ok = run(gpc_dtc.GpcDtc(d, TS, 0.0, 1.0), CHAMBER, r, q, 0.0, 1.0)
    y_bad, _ = run(ToldItsOwnRequest(gpc_dtc.GpcDtc(d, TS, 0.0, 1.0)), CHAMBER, r, q, 0.0, 1.0)
    assert np.all(u_ok[:hold, 1] == 1.0)
    over_ok = np.max(y_ok[hold:, 1]) - 15.0
    over_bad = np.max(y_bad[hold:, 1]) - 15.0
    assert over_ok < 0.5 and over_bad > 5.0
    assert_settles(y_ok, r, [k_end - 1], 1e-4)
    assert np.max(np.abs(y_bad[-1] - r[-1])) > 0.1


# ------------------------------------------------------------------- the controller


def test_step1_is_for_one_input_and_one_output() -> None:
    # step1 equals step (the contract suite); a MIMO design refuses it.
    with pytest.raises(ValueError, match="one-input"):
        gpc_dtc.GpcDtc(design(CHAMBER, **CHAMBER_TUNING), TS).step1(0.0, 0.0, 0.0)


def test_prediction_in_the_snapshot() -> None:
    # y_pred = ŷ(k + d | k), the free response d samples ahead: nominally it is the output
    # d samples later, since the moves from k on reach the output after k + d only.
    d = design(P22, horizon=[10], lam=0.2, beta=[0.9], control_horizon=2)
    c = gpc_dtc.GpcDtc(d, TS)
    r = steps(300, [(5, 0, 3.0)], 1)
    plant = DelayedLinearPlant(P22)
    c.reset(np.zeros(1), np.zeros(1))
    u = np.zeros(1)
    preds, ys = [], []
    for k in range(300):
        y = plant.output()
        u = c.step(r[k], y, u)
        plant.advance(u)
        preds.append(c.snapshot()["y_pred"])
        ys.append(float(y[0]))
    dd = P22.element().delay
    np.testing.assert_allclose(preds[:-dd], ys[dd:], atol=1e-9)
    keys = set(gpc_dtc.GpcDtc(design(CHAMBER, **CHAMBER_TUNING), TS).snapshot())
    assert keys == {"u_c_1", "u_c_2", "y_pred_1", "y_pred_2"}


def test_design_as_dict() -> None:
    # `chamber design --json`: the gains of (5.11) and H_r, V as polynomials (ascending
    # z^-1), shapes n x m and m x n.
    out = json.loads(json.dumps(analysis.design_dict(design(CHAMBER, **CHAMBER_TUNING))))
    assert out["type"] == "gpc-dtc"
    assert np.array(out["kr"]).shape == (2, 2)
    assert np.array(out["ke"]).shape == (2, 2)
    assert len(out["kf"]) == 2 and len(out["kf"][0]) == 16
    assert out["prediction_horizons"] == [7, 19] and out["output_delays"] == [1, 9]
    for key, shape in (("h_r", (2, 2)), ("v", (2, 2))):
        assert len(out[key]["num"]) == shape[0] and len(out[key]["num"][0]) == shape[1]
        assert all(row[0] == 1.0 for rows in out[key]["den"] for row in rows)
    shell = design(SHELL, **SHELL_TUNING)
    kr, kf, ke = shell.kr, shell.kf, shell.ke
    assert kr.shape == (3, 2) and ke.shape == (3, 2) and kf.shape[0] == 3


def test_rejects_what_it_cannot_control() -> None:
    tall = lti.DiscreteModel(tuple((row[0],) for row in CHAMBER.elements), TS)  # 2 x 1
    with pytest.raises(ValueError, match="at least as many inputs"):
        design(tall, horizon=[5, 5], beta=[0.5, 0.5])
    with pytest.raises(ValueError, match="beta"):
        design(CHAMBER, horizon=[6, 10], beta=[0.5])
    with pytest.raises(ValueError, match="beta"):
        design(CHAMBER, horizon=[6, 10], beta=[1.0, 0.5])
    with pytest.raises(ValueError, match="lambda"):
        design(CHAMBER, horizon=[6, 10], beta=[0.5, 0.5], lam=[1.0, -1.0])
    with pytest.raises(ValueError, match="horizon"):
        design(CHAMBER, horizon=[6], beta=[0.5, 0.5])


# ------------------------------------------------- constrained form (§6.4.5 on (5.7))


def _qp(d: gpc_dtc.GpcDtcDesign, **limits: Any) -> ConstrainedPredictive:
    return ConstrainedPredictive(gpc_dtc.qp_form(d), TS, Limits.of(d.m, n=d.n, **limits))


def _chamber_steps(k_end: int) -> Array:
    # Humidity +5 %RH at 2 min, temperature +3 °C at 100 min (deviations from rest).
    return steps(k_end, [(10, 0, 5.0), (500, 1, 3.0)], 2)


@pytest.mark.parametrize(
    ("model", "tuning"),
    [
        (CHAMBER, dict(CHAMBER_TUNING)),
        (CHAMBER, dict(CHAMBER_TUNING, control_horizon=3, lam=[0.5, 2.0])),
        (SHELL, dict(SHELL_TUNING, control_horizon=2)),
    ],
    ids=["chamber", "chamber-nu3", "shell-2x3"],
)
def test_without_limits_the_qp_is_the_law_5_11(
    model: lti.DiscreteModel, tuning: dict[str, Any]
) -> None:
    # The minimiser of (5.7) over the positional moves is the unconstrained law's move
    # a_(k-1) + Δu_k: the two forms agree for any inputs, the observer included.
    d = design(model, **tuning)
    a, b = gpc_dtc.GpcDtc(d, TS), _qp(d)
    rng = np.random.default_rng(11)
    for c in (a, b):
        c.reset(np.ones(d.n), np.full(d.m, 0.2))
    for _ in range(200):
        r, y, ua = rng.normal(size=d.n), rng.normal(size=d.n), rng.uniform(0, 1, d.m)
        np.testing.assert_allclose(b.step(r, y, ua), a.step(r, y, ua), rtol=0, atol=1e-9)
        sa, sb = a.snapshot(), b.snapshot()
        for i in range(1, d.n + 1):
            assert sb[f"y_pred_{i}"] == pytest.approx(sa[f"y_pred_{i}"], abs=1e-9)
        assert sb["qp_status"] == float(QpStatus.OPTIMAL)


def test_limits_that_never_bind_change_nothing() -> None:
    d = design(CHAMBER, **CHAMBER_TUNING)
    r, q = _chamber_steps(1200), np.zeros((1200, 2))
    y_law, u_law = run(gpc_dtc.GpcDtc(d, TS), CHAMBER, r, q)
    wide = _qp(d, u_min=-5.0, u_max=5.0, du_max=3.0, y_min=[-50.0, -50.0], y_max=[50.0, 50.0])
    y_qp, u_qp = run(wide, CHAMBER, r, q)
    np.testing.assert_allclose(u_qp, u_law, rtol=0, atol=1e-8)
    np.testing.assert_allclose(y_qp, y_law, rtol=0, atol=1e-8)


@pytest.mark.parametrize("seed", range(5))
def test_the_constrained_chamber_never_leaves_its_input_limits(seed: int) -> None:
    """(5.39) under random set-points, load steps, noise and limits: amplitude and rate
    exactly kept every tick, whichever path (solved, softened, fallback) the tick took."""
    rng = np.random.default_rng(seed)
    d = design(CHAMBER, **CHAMBER_TUNING)
    u_min, u_max = np.zeros(2), rng.uniform(0.5, 1.0, 2)
    du = rng.uniform(0.01, 0.2, 2)
    y_max = rng.uniform([3.0, 2.0], [8.0, 6.0])
    ctrl = _qp(d, u_min=u_min, u_max=u_max, du_max=du, y_min=[-1.0, -1.0], y_max=y_max)
    plant = DelayedLinearPlant(CHAMBER)
    ctrl.reset(np.zeros(2), np.zeros(2))
    u_prev, paths = np.zeros(2), set()
    for k in range(2000):
        if k % 200 == 0:
            r = rng.uniform([0.0, 0.0], y_max + 0.5)
            q = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.05)])
        y = plant.output() + rng.normal(0.0, 0.02, 2)
        u = ctrl.step(r, y, u_prev)
        assert np.all(np.isfinite(u))
        assert np.all((u >= u_min) & (u <= u_max)), (k, u)
        assert np.all(np.abs(u - u_prev) <= du * (1 + 1e-12)), (k, u, u_prev)
        snap = ctrl.snapshot()
        assert [snap["u_c_1"], snap["u_c_2"]] == u.tolist()
        paths.add(snap["qp_status"])
        plant.advance(u + q)
        u_prev = u
    assert float(QpStatus.OPTIMAL) in paths


def _closed(ctrl: Controller, r: Array, y0: Sequence[float] = (0.0, 0.0)) -> tuple[Array, list]:
    """The nominal chamber (5.39) from rest at y0 with u = 0: outputs, and each tick's QP
    path (None for a controller without one)."""
    plant = DelayedLinearPlant(CHAMBER, y0)
    ctrl.reset(np.asarray(y0, dtype=float), np.zeros(2))
    u, ys, paths = np.zeros(2), [], []
    for k in range(r.shape[0]):
        y = plant.output()
        u = np.clip(ctrl.step(r[k], y, u), 0.0, 1.0)
        paths.append(ctrl.snapshot().get("qp_status"))
        plant.advance(u)
        ys.append(y)
    return np.array(ys), paths


def test_output_limits_hold_on_the_nominal_chamber() -> None:
    # Nominal (the plant is the model, no noise): when every tick's QP keeps its limits
    # hard, the chamber stays within them, since the next output is the first predicted
    # one. With the duties in 0..1 the saturation-aware law overshoots a humidity step
    # of 5 %RH to 5.0086 %RH, and a temperature step of 3 °C at 5 %RH pulls humidity down
    # to 4.48 %RH (the heater dries the air); the QP keeps humidity <= 5.0, then >= 4.5.
    d = design(CHAMBER, **CHAMBER_TUNING)
    law = gpc_dtc.GpcDtc(d, TS, 0.0, 1.0)
    r_h = steps(600, [(10, 0, 5.0)], 2)
    y_law, _ = _closed(law, r_h)
    assert np.max(y_law[:, 0]) > 5.008
    y, paths = _closed(_qp(d, u_min=0.0, u_max=1.0, y_max=[5.0, 1.0]), r_h)
    assert set(paths) == {float(QpStatus.OPTIMAL)}
    assert np.max(y[:, 0]) <= 5.0 + 1e-6
    assert_settles(y, r_h, [599], 1e-4)

    r_t = steps(1000, [(0, 0, 5.0), (10, 1, 3.0)], 2)
    y_law, _ = _closed(law, r_t, (5.0, 0.0))
    assert np.min(y_law[:, 0]) < 4.49
    held = _qp(d, u_min=0.0, u_max=1.0, y_min=[4.5, -1.0], y_max=[6.0, 3.05])
    y, paths = _closed(held, r_t, (5.0, 0.0))
    assert set(paths) == {float(QpStatus.OPTIMAL)}
    assert np.min(y[:, 0]) >= 4.5 - 1e-6 and np.max(y[:, 1]) <= 3.05
    assert_settles(y, r_t, [999], 1e-4)


def test_limits_the_chamber_cannot_keep_are_softened_and_it_recovers() -> None:
    # Temperature capped at its set-point: approaching 3 °C, the heat already given (the
    # heater acts 9 samples late, the pole is 36.7 min) carries it past whatever the
    # held move (Nu = 1), so the hard QP is infeasible for a while. Softened, every
    # output row weighed alike in °C and %RH, it overshoots by 0.013 °C and settles on
    # the set-points. (With DAQP's default weighting, in its row-normalised form, the
    # softened moves ran the chamber up to +8.3 %RH and +6.4 °C and kept it there.)
    d = design(CHAMBER, **CHAMBER_TUNING)
    r = _chamber_steps(1500)
    y, paths = _closed(_qp(d, u_min=0.0, u_max=1.0, du_max=0.05, y_max=[5.0, 3.0]), r)
    assert float(QpStatus.SOFTENED) in paths
    assert float(QpStatus.FALLBACK) not in paths
    assert np.max(y[:, 1]) < 3.02
    assert np.max(y[:, 0]) < 5.0 + 1e-6
    assert_settles(y, r, [1499], 1e-4)


def test_a_contradiction_falls_back_and_a_nan_gives_no_nan() -> None:
    d = design(CHAMBER, **CHAMBER_TUNING)
    ctrl = _qp(d, u_min=0.0, u_max=1.0, du_max=0.1, y_max=[60.0, 60.0])
    ctrl.reset(np.array([1.0, 1.0]), np.array([0.3, 0.3]))
    # The humidifier reports 1.5 (outside 0..1) with du_max = 0.1: nothing is feasible.
    u = ctrl.step(np.array([1.0, 1.0]), np.array([1.0, 1.0]), np.array([1.5, 0.3]))
    assert ctrl.snapshot()["qp_status"] == float(QpStatus.FALLBACK)
    assert u[0] == 1.0 and abs(u[1] - 0.3) <= 0.1 * (1 + 1e-12)
    ctrl.step(np.array([1.0, 1.0]), np.array([1.0, 1.0]), u)
    assert ctrl.snapshot()["qp_status"] == float(QpStatus.OPTIMAL)
    u = ctrl.step(np.array([1.0, 1.0]), np.array([np.nan, 1.0]), u)
    assert np.all(np.isfinite(u)) and np.all((u >= 0.0) & (u <= 1.0))
    assert ctrl.snapshot()["qp_status"] == float(QpStatus.FALLBACK)


def test_the_constrained_form_checks_its_limits() -> None:
    d = design(CHAMBER, **CHAMBER_TUNING)
    with pytest.raises(ValueError, match="2 inputs and 1 outputs"):
        ConstrainedPredictive(gpc_dtc.qp_form(d), TS, Limits.of(2, u_max=1.0))
    with pytest.raises(ValueError, match="one per output"):
        Limits.of(2, n=2, y_max=[1.0, 2.0, 3.0])
    keys = set(_qp(d, u_max=1.0).snapshot())
    assert keys == {
        "u_c_1",
        "u_c_2",
        "u_unc_1",
        "u_unc_2",
        "y_pred_1",
        "y_pred_2",
        "qp_status",
        "qp_iter",
        "qp_exitflag",
    }
