"""Classic GPC (thesis §2.2.2): the Diophantine predictor, the gains and the saturated law.

Equation numbers are the thesis's. The plant throughout is the temperature channel P22 of
the thermal chamber (5.38), 23.66 e^(-1.86 s)/(36.71 s + 1), minutes, sampled exactly at
Ts = 0.2 min: d = 9 whole samples plus a fraction, which shows as the second numerator
coefficient of (5.39)'s 0.09006 (z + 0.4274) z^-10 / (z - 0.9946).
"""

from __future__ import annotations

import numpy as np
import pytest

from controllers import carima, gpc, poly
from controllers.base import Controller
from sim_plant import lti
from sim_plant.plant import DelayedLinearPlant

TS = 0.2
P22 = lti.sample_tf([23.66], [36.71, 1.0], TS, 1.86)
MODEL = lti.DiscreteModel(((P22,),), TS)
# An integrating, second-order element with a fractional delay, to exercise na = 2.
P_INT = lti.sample_tf([1.0], [1.0, 1.0, 0.0], TS, 1.3)


def a_tilde(e: lti.DiscreteTF) -> np.ndarray:
    return poly.mul(np.array([1.0, -1.0]), e.den)


@pytest.mark.parametrize("element", [P22, P_INT], ids=["P22", "integrating"])
def test_diophantine_identity(element: lti.DiscreteTF) -> None:
    # (2.46): 1 = E_j Ã + z^-j F_j for every j, deg E_j = j - 1, deg F_j = deg Ã - 1.
    at = a_tilde(element)
    es, fs = carima.diophantine(at, 40)
    for j, (e, f) in enumerate(zip(es, fs, strict=True), start=1):
        assert e.size == j and f.size == at.size - 1
        lhs = poly.add(poly.mul(e, at), poly.shift(f, j))
        np.testing.assert_allclose(lhs, np.eye(1, lhs.size)[0], atol=1e-12)


def test_g_holds_the_step_response() -> None:
    # (2.49)-(2.51): G's first column is the step response g_0, g_1, ... of B/A after the
    # delay: a unit step at k = 0 reaches the output from k = d + 1.
    d = gpc.design(P22.num, P22.den, P22.delay, horizon=30, control_horizon=4)
    plant = DelayedLinearPlant(MODEL)
    y = [float(plant.advance(np.ones(1))[0]) for _ in range(P22.delay + 31)]
    # y[k] is y_(k+1); ŷ(k+j) for j = d+1..d+N sits at y[d .. d+N-1].
    np.testing.assert_allclose(d.g[:, 0], y[P22.delay : P22.delay + 30], rtol=1e-12)
    # Each further column is the first shifted down by one move (Toeplitz, Nu = 4).
    for c in range(1, 4):
        np.testing.assert_array_equal(d.g[c:, c], d.g[:-c, 0])
        assert not np.any(d.g[:c, c])


@pytest.mark.parametrize("element", [P22, P_INT], ids=["P22", "integrating"])
def test_free_response_is_the_model_future_with_held_input(element: lti.DiscreteTF) -> None:
    # (2.50)-(2.51): f = F y + H Δu_past is what the noise-free model outputs when the
    # input stays at its last value. Checked against a simulation of the plant itself.
    b, at, dd = element.num[1:], a_tilde(element), element.delay
    steps = list(range(1, dd + 25))
    pred = carima.diophantine_prediction(b, at, dd, steps)
    model = lti.DiscreteModel(((element,),), TS)
    rng = np.random.default_rng(3)
    u_hist = rng.uniform(-1.0, 1.0, 60)
    plant = DelayedLinearPlant(model)
    ys = [float(plant.output()[0])]
    for u in u_hist:
        ys.append(float(plant.advance(np.array([u]))[0]))
    # At k = len(u_hist): y_k = ys[-1]; the last applied input is u_hist[-1].
    y_past = np.array(ys[::-1][: pred.fy.shape[1]])
    du = np.diff(np.concatenate([[0.0], u_hist]))[::-1]
    du_past = du[: pred.hdu.shape[1]]
    f = pred.fy @ y_past + pred.hdu @ du_past
    future = [float(plant.advance(np.array([u_hist[-1]]))[0]) for _ in steps]
    np.testing.assert_allclose(f, future, rtol=0, atol=1e-10)


def test_gain_is_the_first_row_of_the_least_squares_solution() -> None:
    # (2.53)-(2.54): Δu* = (Gᵀ G + λ I)^-1 Gᵀ (w - f), of which the law applies the first.
    d = gpc.design(P22.num, P22.den, P22.delay, horizon=15, control_horizon=3, lam=0.7)
    full = np.linalg.solve(d.g.T @ d.g + 0.7 * np.eye(3), d.g.T)
    np.testing.assert_allclose(d.k, full[0], rtol=1e-12)
    assert d.kr == pytest.approx(float(np.sum(d.k)), rel=1e-14)
    # F_j(1) = 1 (Ã(1) = 0 in (2.46)), so at rest (y constant, Δu = 0) f = y: Σ k_y = k_r.
    assert float(np.sum(d.ky)) == pytest.approx(d.kr, rel=1e-12)
    assert d.as_dict()["n1"] == P22.delay + 1
    assert d.as_dict()["n2"] == P22.delay + 15


def test_leading_numerator_zeros_are_dead_time() -> None:
    a = gpc.design(P22.num, P22.den, P22.delay, horizon=10)
    b = gpc.design(np.concatenate([[0.0, 0.0], P22.num[1:]]), P22.den, P22.delay - 1, horizon=10)
    assert b.delay_steps == a.delay_steps
    np.testing.assert_allclose(b.k, a.k, rtol=1e-13)


def closed_loop(
    ctrl: Controller, model: lti.DiscreteModel, r: np.ndarray, q: np.ndarray, lim: float
) -> tuple[np.ndarray, np.ndarray]:
    plant = DelayedLinearPlant(model)
    ctrl.reset(np.zeros(1), np.zeros(1))
    u = np.zeros(1)
    ys, us = [], []
    for k in range(r.size):
        y = plant.output()
        u = np.clip(ctrl.step(np.array([r[k]]), y, u), -lim, lim)
        plant.advance(u + q[k])
        ys.append(float(y[0]))
        us.append(float(u[0]))
    return np.array(ys), np.array(us)


def test_tracks_and_rejects_an_input_step_without_offset() -> None:
    # The Δ in (2.42) is integral action: a step set-point and a step load leave no error.
    d = gpc.design(P22.num, P22.den, P22.delay, horizon=10, control_horizon=3, lam=0.5)
    k_end = 1200
    r = np.where(np.arange(k_end) >= 10, 5.0, 0.0)
    q = np.where(np.arange(k_end) >= 400, -0.05, 0.0)
    y, _ = closed_loop(gpc.Gpc(d, TS), MODEL, r, q, np.inf)
    assert abs(y[399] - 5.0) < 1e-6
    assert abs(y[-1] - 5.0) < 1e-6
    assert np.max(y[:400]) < 5.0 * 1.03  # λ = 0.5, Nu = 3: well damped (1.8 % here)
    assert np.min(y[400:]) < 5.0 - 0.05  # the load was felt, and removed


class ToldItsRequest(gpc.Gpc):
    """Wired wrongly: its past increments are its own requests, not what was applied."""

    def step1(self, r: float, y: float, u_applied: float) -> float:
        return super().step1(r, y, self._unsat)


class RequestIntegrator(gpc.Gpc):
    """The textbook u_k = u_(k-1) + Δu_k on the request, the free response on the plant."""

    def step1(self, r: float, y: float, u_applied: float) -> float:
        base = self._unsat
        super().step1(r, y, u_applied)  # sets _unsat = u_applied + Δu_k
        uc = base + (self._unsat - u_applied)
        self._unsat = uc
        return min(max(uc, self.u_min), self.u_max)


def test_saturation_aware_law_does_not_wind_up() -> None:
    # Past increments from the applied input and the request built on the applied input:
    # after a long saturation the output reaches the new set-point without overshoot.
    # Integrating the request instead winds up (the input stays at the limit long after
    # it should leave it, and the output overshoots); told its own requests, the free
    # response describes inputs the plant never got and the loop limit-cycles.
    d = gpc.design(P22.num, P22.den, P22.delay, horizon=10, control_horizon=1)
    k_end, hold = 1500, 150
    r = np.where(np.arange(k_end) < hold, 40.0, 18.0)  # 40 needs u = 1.69 > 1
    q = np.zeros(k_end)
    y_ok, u_ok = closed_loop(gpc.Gpc(d, TS, 0.0, 1.0), MODEL, r, q, 1.0)
    y_int, u_int = closed_loop(RequestIntegrator(d, TS, 0.0, 1.0), MODEL, r, q, 1.0)
    y_told, u_told = closed_loop(ToldItsRequest(d, TS, 0.0, 1.0), MODEL, r, q, 1.0)
    assert np.all(u_ok[:hold] == 1.0) and np.all(u_int[:hold] == 1.0)
    assert np.max(y_ok) < 18.0 + 1e-6  # no overshoot at all (λ = 0, one move)
    assert y_ok[-1] == pytest.approx(18.0, abs=1e-9)
    assert np.max(y_int) > 23.0  # wound up: at the limit until the output nears 23.66
    assert np.flatnonzero(u_int[hold:] < 1.0)[0] > 5 * np.flatnonzero(u_ok[hold:] < 1.0)[0]
    assert set(np.unique(u_told[1200:])) == {0.0, 1.0}  # still slamming between limits
    assert np.max(np.abs(y_told[1200:] - 18.0)) > 1.0


def test_prediction_in_the_snapshot() -> None:
    # y_pred = ŷ(k+d|k): at rest it is the output; it leads the output by d samples.
    d = gpc.design(P22.num, P22.den, P22.delay, horizon=10, control_horizon=2, lam=0.2)
    c = gpc.Gpc(d, TS)
    plant = DelayedLinearPlant(MODEL)
    c.reset(np.zeros(1), np.zeros(1))
    u = np.zeros(1)
    preds, ys = [], []
    for k in range(200):
        y = plant.output()
        u = c.step(np.array([3.0 if k >= 5 else 0.0]), y, u)
        plant.advance(u)
        preds.append(c.snapshot()["y_pred"])
        ys.append(float(y[0]))
    # The prediction at k is the output at k + d (nominal, no disturbance). At k only
    # Δu up to k-1 are known, and the output at k + d depends on u up to k - 1: exact.
    np.testing.assert_allclose(preds[: 200 - P22.delay], ys[P22.delay :], atol=1e-9)


def test_rejects_bad_tuning() -> None:
    with pytest.raises(ValueError, match="horizon"):
        gpc.design(P22.num, P22.den, P22.delay, horizon=0)
    with pytest.raises(ValueError, match="control_horizon"):
        gpc.design(P22.num, P22.den, P22.delay, horizon=3, control_horizon=4)
    with pytest.raises(ValueError, match="lambda"):
        gpc.design(P22.num, P22.den, P22.delay, horizon=3, lam=-1.0)
    with pytest.raises(ValueError, match="strictly causal"):
        gpc.design([1.0, 0.5], P22.den, P22.delay, horizon=3)
