"""GPC-MR, thesis chapter 6: the prediction model, the cost, the thesis's two case studies,
the constrained form and saturation.

Reference values are the thesis's (equation, section or figure beside each). The OCR of
chapter 6 garbles most formulas; where a printed number or sign needed reading, the comment
says how. The figures (51, 53) are not in the text: their statements come from the prose.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from support.printed import assert_printed

from controllers import gpc_mr
from controllers.base import Controller
from controllers.predictive import ConstrainedPredictive
from controllers.qp import Limits, QpSettings, QpStatus
from sim_plant import lti
from sim_plant.plant import DelayedLinearPlant

Array = np.ndarray


# (6.26), read with d1 = 4 (docs/thesis-notes.md: the exponent is illegible, 4 reproduces the
# prose): [0.1 z^-4/(z - 0.99), 0.5 z^-1/(z - 0.47)] = 0.1 z^-5/(1 - 0.99 z^-1) and
# 0.5 z^-2/(1 - 0.47 z^-1). The model is discrete and §6.5.1 gives times in minutes (a
# step at t = 1 min, a disturbance at t = 20 min): read as one sample a minute.
TS_626 = 1.0
E626 = (
    lti.DiscreteTF(np.array([0.0, 0.1]), np.array([1.0, -0.99]), 4),
    lti.DiscreteTF(np.array([0.0, 0.5]), np.array([1.0, -0.47]), 1),
)
ROW_626 = [(e.num, e.den, e.delay) for e in E626]
PLANT_626 = lti.DiscreteModel((E626,), TS_626)

# (6.27): the second row of (5.39) with the inputs swapped, sampled exactly (Ts = 0.2 min)
# from (5.38): u1 the heater, P22 = 23.66 e^(-1.86 s)/(36.71 s + 1); u2 the humidifier,
# P21 = -1.123/(2.829 s + 1). Inputs are duties 0..1, the output °C above the rest value.
TS = 0.2
HEATER = lti.sample_tf([23.66], [36.71, 1.0], TS, 1.86)
HUMIDIFIER = lti.sample_tf([-1.123], [2.829, 1.0], TS, 0.0)
ROW_627 = [(e.num, e.den, e.delay) for e in (HEATER, HUMIDIFIER)]
CHAMBER_627 = lti.DiscreteModel(((HEATER, HUMIDIFIER),), TS)

# §6.5.1: GPC-MR N = 12, Nu = 5, R1 = diag(0), R2 = diag(0.1); GPC N = 12, Nu = 1,
# R = diag(0, 0.1, ..., 0, 0.1) (no weight on Δu1, 0.1 on Δu2).
MR_626 = gpc_mr.design(ROW_626, 12, 5, r1=0.0, r2=0.1, u2_ref=0.0)
GPC_626 = gpc_mr.design_gpc2(ROW_626, 12, 1, lambdas=(0.0, 0.1))
# §6.5.2: N = 20, Nu = 10, R1 = diag(0.5), R2 = diag(0.1), u2 reference 0.
MR_627 = gpc_mr.design(ROW_627, 20, 10, r1=0.5, r2=0.1, u2_ref=0.0)


def run(
    ctrl: Controller,
    model: lti.DiscreteModel,
    r: Array,
    q: Array | None = None,
    u_min: float = -np.inf,
    u_max: float = np.inf,
    y0: float = 0.0,
) -> tuple[Array, Array]:
    """docs/contract.md §3's loop: y_k read, u_k = sat(controller), plant gets u_k + q_k."""
    k_end = len(r)
    m = model.n_inputs
    q = np.zeros((k_end, m)) if q is None else q
    plant = DelayedLinearPlant(model, [y0])
    ctrl.reset(np.array([y0]), np.zeros(m))
    u_prev = np.zeros(m)
    ys, us = np.empty(k_end), np.empty((k_end, m))
    for k in range(k_end):
        y = plant.output()
        u = np.clip(ctrl.step(np.array([r[k]]), y, u_prev), u_min, u_max)
        plant.advance(u + q[k])
        ys[k], us[k] = y[0], u
        u_prev = u
    return ys, us


def observe(d: gpc_mr.PredictiveDesign, s_prev: Array, y: float, u_prev: Array) -> Array:
    """The observer of (6.14) written out: x_k = s_(k-1) + B̃ u_(k-1), e_k = y_k - H x_k,
    s_k = Ã x_k + D e_k (the state at k+1 less the effect of u_k)."""
    x = s_prev + d.model.bm @ u_prev
    return np.asarray(d.model.am @ x + d.model.dv * (y - x[0]))


class NaiveGpcMr(gpc_mr.GpcMr):
    """(6.25) driven by its own unclipped request instead of the applied input: what the
    saturation-aware form prevents (the model and Δu see inputs never delivered)."""

    def step(self, r: Array, y: Array, u_applied: Array) -> Array:
        return super().step(r, y, self.requested())


# ------------------------------------------------------------------- prediction model


def test_the_chamber_samples_to_6_27() -> None:
    # (6.27): 0.09006 (z + 0.4274) z^-10/(z - 0.9946) and -0.076651/(z - 0.9317), i.e. in
    # z^-1: (0.09006 z^-10 + 0.09006·0.4274 z^-11)/(1 - 0.9946 z^-1), a 1.86 min delay
    # being 9 samples and a fraction (the extra numerator term).
    assert HEATER.delay == 9
    assert_printed(HEATER.num[1], "0.09006")
    assert_printed(HEATER.num[2] / HEATER.num[1], "0.4274")
    assert_printed(-HEATER.den[1], "0.9946")
    assert HUMIDIFIER.delay == 0
    assert_printed(HUMIDIFIER.num[1], "-0.076651")
    assert_printed(-HUMIDIFIER.den[1], "0.9317")


def test_observer_form_6_14_is_the_carima_model() -> None:
    mdl = MR_626.model
    # Ã = Δ A with A the common denominator (1 - 0.99 z^-1)(1 - 0.47 z^-1); B̃_j = Δ B_j with
    # the dead times as leading zeros: B1 = 0.1 z^-5 (1 - 0.47 z^-1), B2 = 0.5 z^-2 (1 - 0.99 z^-1).
    a = np.convolve([1.0, -1.0], np.convolve([1.0, -0.99], [1.0, -0.47]))
    np.testing.assert_allclose(mdl.a_tilde, a, atol=1e-15)
    b1 = np.convolve([1.0, -1.0], np.concatenate([np.zeros(5), [0.1, -0.047]]))
    b2 = np.convolve([1.0, -1.0], [0.0, 0.0, 0.5, -0.495])
    np.testing.assert_allclose(mdl.b_tilde[0], b1, atol=1e-15)
    np.testing.assert_allclose(mdl.b_tilde[1], b2, atol=1e-15)
    n = mdl.n
    assert n == max(a.size, b1.size, b2.size) - 1
    # (6.15): first column -ã, ones above the diagonal; D = c - ã with C = 1; H = [1 0 ..].
    np.testing.assert_array_equal(mdl.am[:, 0], -np.pad(a[1:], (0, n - a.size + 1)))
    np.testing.assert_array_equal(mdl.am[:-1, 1:], np.eye(n - 1))
    np.testing.assert_array_equal(mdl.dv, -np.pad(a[1:], (0, n - a.size + 1)))


def test_a_shared_denominator_is_counted_once() -> None:
    row = [([0.0, 0.2], [1.0, -0.9], 3), ([0.0, 0.5], [1.0, -0.9], 0)]
    mdl = gpc_mr.prediction_model(row)
    np.testing.assert_allclose(mdl.a_tilde, np.convolve([1.0, -1.0], [1.0, -0.9]), atol=1e-12)


@pytest.mark.parametrize(
    ("d", "model"), [(MR_626, PLANT_626), (MR_627, CHAMBER_627)], ids=["6.26", "6.27"]
)
def test_predictions_6_16_to_6_18_are_the_plant_future(
    d: gpc_mr.PredictiveDesign, model: lti.DiscreteModel
) -> None:
    """Y = G U + f with f = F s_k: the plant's own future outputs under U (held after Nu)."""
    rng = np.random.default_rng(3)
    m, nu = d.m, d.control_horizon
    plant = DelayedLinearPlant(model, [0.0])
    s = np.zeros(d.n)  # at rest at 0
    u_prev = np.zeros(m)
    for _ in range(60):  # a random past, the observer driven by what the plant got
        s = observe(d, s, plant.output()[0], u_prev)
        u_prev = rng.uniform(-1.0, 1.0, m)
        plant.advance(u_prev)
    s = observe(d, s, plant.output()[0], u_prev)  # s_k from y_k and u_(k-1)
    plan = rng.uniform(-1.0, 1.0, m * nu)
    predicted = d.g @ plan + d.f @ s
    future = []
    for j in range(d.last):
        move = plan[min(j, nu - 1) * m : (min(j, nu - 1) + 1) * m]
        future.append(plant.advance(move)[0])  # y_(k+j+1)
    np.testing.assert_allclose(predicted, future[d.first - 1 :], rtol=1e-9, atol=1e-9)


# ------------------------------------------------------------------------- cost and law


def _least_squares_plan(d: gpc_mr.PredictiveDesign, f: Array, r: float, u_prev: Array) -> Array:
    """argmin of (6.19) written out term by term, as one stacked least-squares problem."""
    m, nu, ny = d.m, d.control_horizon, d.horizon
    rows, rhs = [np.sqrt(d.q) * d.g], [np.sqrt(d.q) * (r - f)]
    for i in range(m):
        for j in range(nu):
            if d.r_du[i]:  # sqrt(r_du) (u_i,(k+j) - u_i,(k+j-1))
                row = np.zeros(m * nu)
                row[j * m + i] = 1.0
                prev = u_prev[i] if j == 0 else 0.0
                if j:
                    row[(j - 1) * m + i] = -1.0
                rows.append(np.sqrt(d.r_du[i]) * row[None, :])
                rhs.append(np.array([np.sqrt(d.r_du[i]) * prev]))
            if d.r_u[i]:  # sqrt(r_u) (u_i,(k+j) - u_ref,i)
                row = np.zeros(m * nu)
                row[j * m + i] = 1.0
                rows.append(np.sqrt(d.r_u[i]) * row[None, :])
                rhs.append(np.array([np.sqrt(d.r_u[i]) * d.u_ref[i]]))
    assert ny == d.g.shape[0]
    plan, *_ = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)
    return np.asarray(plan)


@pytest.mark.parametrize("d", [MR_626, GPC_626, MR_627], ids=["mr-6.26", "gpc-6.26", "mr-6.27"])
def test_the_law_6_25_minimises_the_cost_6_19(d: gpc_mr.PredictiveDesign) -> None:
    rng = np.random.default_rng(5)
    ctrl = gpc_mr.GpcMr(d, 1.0)
    u0 = np.array([0.3, 0.0])
    ctrl.reset(np.array([1.0]), u0)
    s = d.model.steady_state(1.0, u0) - d.model.bm @ u0  # s_(k-1) at rest
    for _ in range(30):
        r, y, ua = rng.normal(size=1), rng.normal(size=1), rng.normal(size=2)
        s_before = s
        u = ctrl.step(r, y, ua)
        s = observe(d, s, float(y[0]), ua)
        plan = _least_squares_plan(d, d.f @ s, float(r[0]), ua)
        np.testing.assert_allclose(u, plan[:2], rtol=1e-7, atol=1e-7)
        # (6.25) in the thesis's terms, x_k = s_(k-1) + B̃ u_(k-1), e_k = y_k - H x_k.
        x = s_before + d.model.bm @ ua
        e = y[0] - x[0]
        u625 = d.k_r * r[0] - d.k_f @ x - d.k_e * e + d.k_p @ ua + d.k_ur @ d.u_ref
        np.testing.assert_allclose(u, u625, rtol=1e-9, atol=1e-9)


def test_gpc_mr_gains_have_the_structure_of_6_25() -> None:
    # K_p acts on u1_(k-1) only (r1 weights Δu1, nothing weights Δu2) and K_ur on u2_ref only.
    d = gpc_mr.design(ROW_627, 20, 10, r1=0.5, r2=0.1)
    assert np.all(d.k_p[:, 1] == 0.0) and np.any(d.k_p[:, 0] != 0.0)
    assert np.all(d.k_ur[:, 0] == 0.0) and np.any(d.k_ur[:, 1] != 0.0)
    # With r1 = 0 (the (6.26) tuning) there is no u1_(k-1) term at all.
    assert np.all(MR_626.k_p == 0.0)
    json.dumps(d.as_dict())  # ``chamber design --json`` can print it


def test_design_rejects_what_it_cannot_do() -> None:
    with pytest.raises(ValueError, match="two inputs"):
        gpc_mr.design(ROW_627[:1], 20, 10)
    with pytest.raises(ValueError, match="r2"):
        gpc_mr.design(ROW_627, 20, 10, r2=0.0)
    with pytest.raises(ValueError, match="control_horizon"):
        gpc_mr.design(ROW_627, 20, 21)
    with pytest.raises(ValueError, match="positive definite"):
        # Neither Δu nor the level of u1 is weighted and its moves after step 10 reach
        # no predicted output (the heater's dead time): those moves are free.
        gpc_mr.design(ROW_627, 12, 10, r1=0.0)


# ---------------------------------------------------------- §6.5.1, the simulation (6.26)

K_626 = 120
R_626 = np.where(np.arange(K_626) >= 1, 5.0, 0.0)  # the step of 5 at t = 1 min


def _disturbance(j: int) -> Array:
    # "an input disturbance of magnitude 1 is applied in u_j at time t = 20 min". Its sign
    # is read from "the input u2 increased its steady-state value for the GPC": of +-1 on
    # either input only -1 does that (+1 lowers it under either reading of the garbled
    # input index), so q = -1, tested on both inputs.
    q = np.zeros((K_626, 2))
    q[20:, j] = -1.0
    return q


def test_6_26_setpoint_step_gpc_mr_drives_u2_to_zero_the_gpc_leaves_it_near_5_5() -> None:
    y_mr, u_mr = run(gpc_mr.GpcMr(MR_626, TS_626), PLANT_626, R_626)
    y_gpc, u_gpc = run(gpc_mr.GpcMr(GPC_626, TS_626), PLANT_626, R_626)
    # Both track: y = 5 before the disturbance time.
    np.testing.assert_allclose(y_mr[15:20], 5.0, atol=1e-6)
    np.testing.assert_allclose(y_gpc[15:20], 5.0, atol=1e-3)
    # §6.5.1: "for GPC-MR the input u2 reached the desired value designated by its
    # reference, while for the GPC the signal stabilizes close to 5.5" (5.53 here).
    assert abs(u_mr[19, 1]) < 1e-6
    assert u_mr[19, 0] == pytest.approx(0.5, abs=1e-3)  # y = 10 u1: all of it from u1
    assert u_gpc[19, 1] == pytest.approx(5.5, abs=0.05)
    # "Both controllers were adjusted to present similar output response": ISEs within 5 %.
    ise_mr = float(np.sum((R_626[:20] - y_mr[:20]) ** 2))
    ise_gpc = float(np.sum((R_626[:20] - y_gpc[:20]) ** 2))
    assert ise_mr == pytest.approx(ise_gpc, rel=0.05)


@pytest.mark.parametrize("j", [0, 1], ids=["in-u1", "in-u2"])
def test_6_26_input_disturbance_u2_returns_to_zero_for_gpc_mr_only(j: int) -> None:
    y_mr, u_mr = run(gpc_mr.GpcMr(MR_626, TS_626), PLANT_626, R_626, _disturbance(j))
    y_gpc, u_gpc = run(gpc_mr.GpcMr(GPC_626, TS_626), PLANT_626, R_626, _disturbance(j))
    # Both reject it (integral action of the Δ in (6.13)).
    np.testing.assert_allclose(y_mr[-5:], 5.0, atol=1e-6)
    np.testing.assert_allclose(y_gpc[-5:], 5.0, atol=1e-4)
    # "the input u2 increased its steady-state value for the GPC"
    assert u_gpc[-1, 1] > u_gpc[19, 1] + 0.02
    # "For the GPC-MR, on the other hand, u2 quickly returned to zero": within 20 samples.
    assert np.max(np.abs(u_mr[20:, 1])) > 0.1  # it did act
    assert np.all(np.abs(u_mr[40:, 1]) < 1e-3)
    assert u_mr[-1, 0] == pytest.approx(0.5 + (1.0 if j == 0 else 0.5 / 0.53 / 10.0), abs=1e-6)


# ------------------------------------------------------------ §6.5.2, the chamber (6.27)


def test_6_27_chamber_tracks_heating_and_cooling_steps_with_u2_back_to_zero() -> None:
    # Fig. 53's programme as the prose gives it: steps at t = 0 and t = 70 min (heating,
    # then cooling; the levels are not in the text: +10 °C, then +5 °C), portholes open
    # from 117 to 125 min (a heat loss, taken as -0.1 of heater duty).
    k = np.arange(900)
    r = np.where(k < 350, 10.0, 5.0)
    q = np.zeros((900, 2))
    q[585:625, 0] = -0.1
    y, u = run(gpc_mr.GpcMr(MR_627, TS, 0.0, 1.0), CHAMBER_627, r, q, 0.0, 1.0)
    # Zero steady-state error, and u2 at its reference 0, at the end of every phase.
    for end, level in ((349, 10.0), (584, 5.0), (899, 5.0)):
        assert y[end] == pytest.approx(level, abs=1e-4)
        assert abs(u[end, 1]) < 1e-4
        # The heater alone holds it: y = 23.66 u1 in steady state.
        assert u[end, 0] == pytest.approx(level / 23.66, abs=1e-4)
    # "the humidifier can only contribute to speed up the cooling": it acts after the
    # step down, not while heating.
    assert np.max(u[:350, 1]) < 1e-9
    assert np.max(u[350:450, 1]) > 0.5
    assert np.all((u >= 0.0) & (u <= 1.0))


def test_6_27_after_a_long_saturation_the_aware_law_overshoots_less_than_the_naive() -> None:
    # Set-point 30 °C above the rest value (beyond the heater's 23.66) for 60 min: the
    # heater saturates at 1 throughout; then 10 °C, which it can hold.
    hold = 300
    r = np.where(np.arange(hold + 600) < hold, 30.0, 10.0)
    out = {}
    for cls in (gpc_mr.GpcMr, NaiveGpcMr):
        y, u = run(cls(MR_627, TS, 0.0, 1.0), CHAMBER_627, r, None, 0.0, 1.0)
        if cls is gpc_mr.GpcMr:
            assert np.all(u[5:hold, 0] == 1.0)  # saturated
        after = y[hold:]
        crossed = int(np.argmax(np.sign(after - 10.0) != np.sign(after[0] - 10.0)))
        out[cls.__name__] = float(np.max(np.abs(after[crossed:] - 10.0)))
        if cls is gpc_mr.GpcMr:
            assert y[-1] == pytest.approx(10.0, abs=1e-4)
    assert out["GpcMr"] < 0.05
    assert out["NaiveGpcMr"] > 10 * out["GpcMr"]


# ----------------------------------------------------------------- constrained (§6.4.5)


def _qp(d: gpc_mr.PredictiveDesign, ts: float, **limits: Any) -> ConstrainedPredictive:
    return ConstrainedPredictive(gpc_mr.qp_form(d), ts, Limits.of(d.m, **limits))


def test_unconstrained_qp_is_the_law_6_25() -> None:
    # Without active limits the QP's minimiser is (6.23): the same move.
    rng = np.random.default_rng(8)
    a = gpc_mr.GpcMr(MR_627, TS)
    b = _qp(MR_627, TS, u_min=-1e3, u_max=1e3)
    for c in (a, b):
        c.reset(np.array([2.0]), np.array([0.1, 0.0]))
    for _ in range(50):
        r, y, ua = 2.0 + rng.normal(size=1), 2.0 + rng.normal(size=1), rng.uniform(0, 1, 2)
        np.testing.assert_allclose(b.step(r, y, ua), a.step(r, y, ua), atol=1e-7)
        assert b.snapshot()["qp_status"] == float(QpStatus.OPTIMAL)


@pytest.mark.parametrize("seed", range(6))
def test_constrained_runs_never_leave_the_input_limits(seed: int) -> None:
    """Random set-point programmes, disturbances, noise and limits: amplitude and rate are
    kept exactly, whatever path (optimal, softened, fallback) each tick takes."""
    rng = np.random.default_rng(seed)
    u_min, u_max = np.array([0.0, 0.0]), np.array([1.0, rng.uniform(0.3, 1.0)])
    du = rng.uniform(0.02, 0.3, 2)
    y_max = rng.uniform(4.0, 12.0)
    ctrl = _qp(MR_627, TS, u_min=u_min, u_max=u_max, du_max=du, y_min=-2.0, y_max=y_max)
    plant = DelayedLinearPlant(CHAMBER_627, [0.0])
    ctrl.reset(np.zeros(1), np.zeros(2))
    u_prev = np.zeros(2)
    paths = set()
    for k in range(1500):
        if k % 150 == 0:
            r = np.array([rng.uniform(-2.0, 15.0)])
            q = np.array([rng.uniform(-0.4, 0.2), 0.0])
        y = plant.output() + rng.normal(0.0, 0.01)
        u = ctrl.step(r, y, u_prev)
        assert np.all(np.isfinite(u))
        assert np.all((u >= u_min) & (u <= u_max)), (k, u)
        assert np.all(np.abs(u - u_prev) <= du * (1 + 1e-12)), (k, u, u_prev)
        paths.add(ctrl.snapshot()["qp_status"])
        plant.advance(u + q)
        u_prev = u
    assert float(QpStatus.OPTIMAL) in paths


@pytest.mark.parametrize("seed", range(4))
def test_constrained_output_limits_hold_when_feasible(seed: int) -> None:
    # Nominal (the model is the plant, no noise, no disturbance): the planned output is the
    # plant's, so wherever every QP was solved with hard limits y stays within them.
    # The first step, 0 -> 5 °C, overshoots by 0.07 °C when only the inputs are limited.
    rng = np.random.default_rng(100 + seed)
    y_max = 5.03
    ctrl = _qp(MR_627, TS, u_min=0.0, u_max=1.0, du_max=0.05, y_max=y_max)
    free_run = _qp(MR_627, TS, u_min=0.0, u_max=1.0, du_max=0.05)
    r = np.repeat(np.concatenate([[5.0], rng.uniform([0.0, 3.0, 0.0], [2.0, 5.03, 5.03])]), 300)
    y, _ = run(ctrl, CHAMBER_627, r)
    y_free, _ = run(free_run, CHAMBER_627, r)
    assert np.max(y_free) > y_max + 0.01  # the limit binds: without it y goes past
    assert np.max(y) <= y_max + 1e-6


def test_an_infeasible_output_limit_is_softened() -> None:
    # At 8 °C with y_max = 5: the next samples cannot be pulled under 5 (the heater acts
    # after 10 samples, the humidifier is rate limited): the hard QP is infeasible.
    ctrl = _qp(MR_627, TS, u_min=0.0, u_max=1.0, du_max=0.05, y_max=5.0)
    ctrl.reset(np.array([8.0]), np.array([8.0 / 23.66, 0.0]))
    u = ctrl.step(np.array([8.0]), np.array([8.0]), np.array([8.0 / 23.66, 0.0]))
    snap = ctrl.snapshot()
    assert snap["qp_status"] == float(QpStatus.SOFTENED)
    assert np.all(np.isfinite(u)) and np.all((u >= 0.0) & (u <= 1.0))
    # Softened, not ignored: it cools as fast as the limits let it.
    assert u[0] == pytest.approx(8.0 / 23.66 - 0.05) and u[1] == pytest.approx(0.05)


def test_contradictory_input_limits_fall_back_to_the_clipped_unconstrained_move() -> None:
    # The actuator reports 1.5 (outside [0, 1]) with du_max = 0.1: no move can satisfy
    # both, even softened; the unconstrained move is clipped, amplitude last.
    ctrl = _qp(MR_627, TS, u_min=0.0, u_max=1.0, du_max=0.1, y_max=20.0)
    ctrl.reset(np.array([1.0]), np.array([0.05, 0.0]))
    u = ctrl.step(np.array([1.0]), np.array([1.0]), np.array([1.5, 0.0]))
    snap = ctrl.snapshot()
    assert snap["qp_status"] == float(QpStatus.FALLBACK)
    assert np.all((u >= 0.0) & (u <= 1.0))
    assert u[0] == 1.0  # the rate window [1.4, 1.6] clipped to the range
    unc = np.array([snap["u_unc_1"], snap["u_unc_2"]])
    assert np.all(np.isfinite(unc))
    # Next tick, told what the actuator really did, the QP is feasible again.
    ctrl.step(np.array([1.0]), np.array([1.0]), u)
    assert ctrl.snapshot()["qp_status"] == float(QpStatus.OPTIMAL)


def test_a_nan_measurement_gives_no_nan_duty() -> None:
    ctrl = _qp(MR_627, TS, u_min=0.0, u_max=1.0, du_max=0.1, y_max=20.0)
    ctrl.reset(np.array([1.0]), np.array([0.05, 0.0]))
    u = ctrl.step(np.array([1.0]), np.array([np.nan]), np.array([0.05, 0.0]))
    assert np.all(np.isfinite(u)) and np.all((u >= 0.0) & (u <= 1.0))
    assert ctrl.snapshot()["qp_status"] == float(QpStatus.FALLBACK)


def test_warm_start_takes_fewer_iterations_for_the_same_moves() -> None:
    k = np.arange(1200)
    r = np.select([k < 300, k < 600, k < 900], [5.0, 1.0, 4.0], 2.0)
    runs = {}
    for warm in (True, False):
        ctrl = ConstrainedPredictive(
            gpc_mr.qp_form(MR_627),
            TS,
            Limits.of(2, u_min=0.0, u_max=1.0, du_max=0.05, y_max=5.03),
            QpSettings(warm_start=warm),
        )
        plant = DelayedLinearPlant(CHAMBER_627, [0.0])
        ctrl.reset(np.zeros(1), np.zeros(2))
        u_prev, moves, iters = np.zeros(2), [], 0
        for rk in r:
            u = ctrl.step(np.array([rk]), plant.output(), u_prev)
            iters += int(ctrl.snapshot()["qp_iter"])
            plant.advance(u)
            moves.append(u)
            u_prev = u
        runs[warm] = (np.array(moves), iters)
    # The same moves to within DAQP's feasibility tolerance (primal_tol = 1e-6): a
    # constraint violated by less is not added, so the two may end on different (equally
    # acceptable) working sets.
    np.testing.assert_allclose(runs[True][0], runs[False][0], rtol=0, atol=1e-5)
    assert runs[True][1] < 0.5 * runs[False][1], (runs[True][1], runs[False][1])


def test_the_siso_gpc_qp_form_keeps_its_limits() -> None:
    # The same QP layer on a single-input GPC (docs/contract.md's gpc window d+1 .. d+N).
    d = gpc_mr.design_gpc(ROW_627[0], 10, 3, lam=0.5)
    assert (d.first, d.last) == (HEATER.delay + 1, HEATER.delay + 10)
    model = lti.DiscreteModel(((HEATER,),), TS)
    ctrl = _qp(d, TS, u_min=0.0, u_max=1.0, du_max=0.02)
    y, u = run(ctrl, model, np.full(600, 5.0))
    assert y[-1] == pytest.approx(5.0, abs=1e-3)
    assert np.all((u >= 0.0) & (u <= 1.0))
    assert np.all(np.abs(np.diff(u[:, 0], prepend=0.0)) <= 0.02 + 1e-12)
