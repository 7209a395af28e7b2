"""The PI/PID baseline of controllers/pid.py.

References: a closed form worked by hand (P control of a first-order plant), the
closed-loop transfer functions of the discrete law built with numpy polynomials and run
through scipy.signal.lfilter, and the simple-pid library (its unfiltered
derivative-on-measurement PID with the integral summing e_k·h is the same discretization
as N = inf here). The plant of the saturation tests is the thermal chamber's temperature
channel, thesis (5.38): P22 = 23.66 e^(-1.86 s)/(36.71 s + 1), minutes, heater duty 0..1.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal as sig
from numpy.polynomial import polynomial as P
from simple_pid import PID

from controllers.pid import Pid
from sim_plant import lti
from sim_plant.plant import DelayedLinearPlant

TS = 0.2  # min
P22 = lti.sample_tf([23.66], [36.71, 1.0], TS, 1.86)
# SIMC (Skogestad 2003) for k e^(-theta s)/(tau s + 1) with tau_c = theta:
# Kp = tau / (k (tau_c + theta)) = 0.4171, Ti = min(tau, 4 (tau_c + theta)) = 14.88 min.
KP = 36.71 / (23.66 * 2 * 1.86)
TI = min(36.71, 4 * 2 * 1.86)


class NaivePositionalPi:
    """The textbook positional PI with no anti-windup: the integral sums every error.

    u_c = Kp e_k + I_k, I_k = I_(k-1) + Kp h/Ti e_k; ``u_applied`` is ignored.
    """

    def __init__(self, kp: float, ti: float, ts: float, u_min: float, u_max: float) -> None:
        self.ts = ts
        self.kp, self.ki = kp, kp * ts / ti
        self.u_min, self.u_max = u_min, u_max
        self.i = 0.0

    def reset(self, y0: np.ndarray, u0: np.ndarray) -> None:
        self.i = float(u0[0])

    def step1(self, r: float, y: float, u_applied: float) -> float:
        self.i += self.ki * (r - y)
        uc = self.kp * (r - y) + self.i
        return min(max(uc, self.u_min), self.u_max)


def closed_loop(
    ctrl: Pid | NaivePositionalPi,
    g: lti.DiscreteTF,
    r: np.ndarray,
    u_lim: tuple[float, float] = (-math.inf, math.inf),
    y0: float = 0.0,
    u0: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """docs/contract.md §3's loop: y_k read, u_k = sat(C(r_k, y_k, u_(k-1))), plant advanced."""
    plant = DelayedLinearPlant(lti.DiscreteModel(((g,),), TS), [y0])
    ctrl.reset(np.array([y0]), np.array([u0]))
    u_prev, ys, us = u0, [], []
    for rk in r:
        y = float(plant.output()[0])
        u = min(max(ctrl.step1(float(rk), y, u_prev), u_lim[0]), u_lim[1])
        plant.advance1(u)
        ys.append(y)
        us.append(u)
        u_prev = u
    return np.array(ys), np.array(us)


def setpoints(n: int) -> np.ndarray:
    """Steps up and down: 1 at k = 5, 3 at k = 500, -0.5 at k = 1000."""
    k = np.arange(n)
    return np.select([k >= 1000, k >= 500, k >= 5], [-0.5, 3.0, 1.0], 0.0)


# ------------------------------------------------------------------ linear responses


def test_p_control_of_a_first_order_plant_closed_form() -> None:
    # y_(k+1) = 0.9 y_k + 0.1 u_k, u_k = Kp (r - y_k), Kp = 2, r = 1 from k = 0:
    # y_(k+1) = 0.7 y_k + 0.2, so y_k = (2/3)(1 - 0.7^k) and u_k = 2 (1 - y_k).
    # The classic P offset: y settles at 2/3, a third short of the set-point.
    g = lti.DiscreteTF(np.array([0.0, 0.1]), np.array([1.0, -0.9]), 0)
    y, u = closed_loop(Pid(2.0, ts=1.0), g, np.ones(60))
    k = np.arange(60)
    np.testing.assert_allclose(y, (2.0 / 3.0) * (1.0 - 0.7**k), rtol=0, atol=1e-14)
    np.testing.assert_allclose(u, 2.0 * (1.0 - y), rtol=0, atol=1e-14)


def law_polynomials(
    kp: float, ti: float | None, td: float | None, n: float, beta: float, h: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Nr, Ny, Dc): Dc u = Nr r - Ny y, ascending powers of z^-1.

    From u = Kp beta r - Kp y + ki/(1 - z^-1) e - bd (1 - z^-1)/(1 - ad z^-1) y with
    ki = Kp h/Ti, ad = Td/(Td + N h), bd = Kp Td N/(Td + N h), multiplied by
    Dc = (1 - z^-1)(1 - ad z^-1).
    """
    ki = kp * h / ti if ti is not None else 0.0
    ad = td / (td + n * h) if td else 0.0
    bd = kp * td * n / (td + n * h) if td else 0.0
    diff = np.array([1.0, -1.0])
    filt = np.array([1.0, -ad])
    dc = P.polymul(diff, filt)
    nr = P.polymul(P.polyadd(kp * beta * diff, [ki]), filt)
    ny = P.polyadd(P.polymul(P.polyadd(kp * diff, [ki]), filt), bd * P.polymul(diff, diff))
    return nr, ny, dc


@pytest.mark.parametrize(
    ("kp", "ti", "td", "n", "beta"),
    [
        (KP, None, None, 10.0, 1.0),  # P
        (KP, TI, None, 10.0, 1.0),  # PI, SIMC
        (KP, TI, None, 10.0, 0.5),  # PI, set-point weight 1/2
        (1.2 * KP, TI, 0.9, 10.0, 1.0),  # PID, Td ~ theta/2
        (1.2 * KP, TI, 0.9, 5.0, 0.0),  # PID, I-P (no proportional kick at all)
        (1.2 * KP, None, 0.9, 8.0, 1.0),  # PD
    ],
)
def test_linear_response_matches_transfer_function_reference(
    kp: float, ti: float | None, td: float | None, n: float, beta: float
) -> None:
    # Unsaturated, the law is linear: Y/R = B Nr / (A Dc + B Ny), U/R = A Nr / (A Dc + B Ny)
    # with the plant B/A = P22 (its dead time and the fractional part's extra numerator
    # coefficient in B). Reference by scipy.signal.lfilter from rest.
    r = setpoints(1500)
    y, u = closed_loop(Pid(kp, ti, td, ts=TS, n=n, beta=beta), P22, r)
    nr, ny, dc = law_polynomials(kp, ti, td, n, beta, TS)
    b = P.polymul(np.concatenate([np.zeros(P22.delay), P22.num]), [1.0])
    a = P22.den
    char = P.polyadd(P.polymul(a, dc), P.polymul(b, ny))
    y_ref = sig.lfilter(P.polymul(b, nr), char, r)
    u_ref = sig.lfilter(P.polymul(a, nr), char, r)
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(u, u_ref, rtol=0, atol=1e-9)
    if ti is not None:
        assert abs(y[999] - 3.0) < 1e-3 and abs(y[-1] + 0.5) < 1e-3  # integral action


@pytest.mark.parametrize(("ti", "td"), [(TI, None), (TI, 0.9)])
def test_matches_simple_pid(ti: float, td: float | None) -> None:
    # simple-pid: P = Kp e, I += Ki e dt (clamped to the limits, here none), D = -Kd dy/dt,
    # u = P + I + D: the same law as Pid with N = inf, Ki = Kp/Ti, Kd = Kp Td. Its clock is
    # replaced by a constant; every call is given dt = Ts.
    kp = KP
    ref = PID(kp, kp / ti, kp * (td or 0.0), setpoint=0.0, sample_time=None, time_fn=lambda: 0.0)
    ours = Pid(kp, ti, td, ts=TS, n=math.inf)
    ours.reset(np.zeros(1), np.zeros(1))
    plant = DelayedLinearPlant(lti.DiscreteModel(((P22,),), TS))
    u_prev = 0.0
    for rk in setpoints(1200):
        y = float(plant.output()[0])
        ref.setpoint = float(rk)
        u_ref = ref(y, dt=TS)
        assert u_ref is not None
        u = ours.step1(float(rk), y, u_prev)
        assert u == pytest.approx(u_ref, rel=1e-12, abs=1e-12)
        plant.advance1(u)
        u_prev = u


# ------------------------------------------------------------------ windup


def test_large_step_saturates_without_overshoot_naive_pi_overshoots() -> None:
    # 20 °C above rest needs 0.845 of the heater at steady state; from rest the heater
    # runs flat out for about 50 min. The naive integral accumulates the whole time.
    r = np.full(1500, 20.0)
    y_v, u_v = closed_loop(Pid(KP, TI, ts=TS, u_min=0.0, u_max=1.0), P22, r, (0.0, 1.0))
    y_n, u_n = closed_loop(NaivePositionalPi(KP, TI, TS, 0.0, 1.0), P22, r, (0.0, 1.0))
    assert np.all((u_v >= 0.0) & (u_v <= 1.0))
    over_v, over_n = y_v.max() - 20.0, y_n.max() - 20.0
    assert over_v < 0.01  # measured: none at all
    assert over_n > 3.0  # measured: 3.6 °C
    # Both settle (zero steady-state error); the velocity form lets go of the heater
    # about three hours earlier.
    assert abs(y_v[-1] - 20.0) < 1e-4
    leave_v = int(np.flatnonzero(u_v < 1.0)[0])
    leave_n = int(np.flatnonzero(u_n < 1.0)[0])
    assert leave_n - leave_v > 500


def test_unreachable_setpoint_then_release() -> None:
    # 40 °C above rest is out of reach (gain 23.66) for 100 min, then 10 °C is asked.
    release = 500
    r = np.where(np.arange(1500) < release, 40.0, 10.0)
    y_v, u_v = closed_loop(Pid(KP, TI, ts=TS, u_min=0.0, u_max=1.0), P22, r, (0.0, 1.0))
    y_n, u_n = closed_loop(NaivePositionalPi(KP, TI, TS, 0.0, 1.0), P22, r, (0.0, 1.0))
    assert np.all(u_v[:release] == 1.0) and np.all(u_n[:release] == 1.0)
    # The velocity form lets go on the first tick after the release; the naive one keeps
    # the heater full on for 169 min while its integral unwinds.
    assert u_v[release] < 1.0
    assert int(np.flatnonzero(u_n[release:] < 1.0)[0]) * TS > 150.0
    # And it approaches 10 °C from above without undershoot, settled by the end.
    assert y_v[release:].min() > 10.0 - 1e-3
    assert abs(y_v[-1] - 10.0) < 1e-3
    ise_v = float(np.sum((y_v[release:] - 10.0) ** 2) * TS)
    ise_n = float(np.sum((y_n[release:] - 10.0) ** 2) * TS)
    assert ise_n > 15 * ise_v  # measured 32126 / 1488


def test_fed_its_own_request_it_is_the_naive_positional_pi() -> None:
    # The anti-windup is exactly the u_applied feedback: told its own unsaturated request
    # instead, the velocity form is the naive positional PI, windup and all.
    release = 500
    r = np.where(np.arange(1200) < release, 40.0, 10.0)
    pid = Pid(KP, TI, ts=TS, u_min=0.0, u_max=1.0)
    naive = NaivePositionalPi(KP, TI, TS, 0.0, 1.0)
    plant_a = DelayedLinearPlant(lti.DiscreteModel(((P22,),), TS))
    plant_b = DelayedLinearPlant(lti.DiscreteModel(((P22,),), TS))
    pid.reset(np.zeros(1), np.zeros(1))
    naive.reset(np.zeros(1), np.zeros(1))
    for rk in r:
        ua = pid.step1(float(rk), float(plant_a.output()[0]), pid.snapshot()["u_c"])
        ub = naive.step1(float(rk), float(plant_b.output()[0]), math.nan)
        assert ua == pytest.approx(ub, rel=1e-9, abs=1e-9)
        plant_a.advance1(ua)
        plant_b.advance1(ub)


def test_limits_applied_outside_the_controller_do_not_wind_it_up() -> None:
    # The controller has no limits of its own; the loop clamps to 0..0.5 (operating
    # limits or the driver's range). Told what was applied, it does not wind up either.
    release = 500
    r = np.where(np.arange(1500) < release, 40.0, 5.0)
    y, u = closed_loop(Pid(KP, TI, ts=TS), P22, r, (0.0, 0.5))
    assert np.all(u[:release] == 0.5)
    assert u[release] < 0.5
    assert abs(y[-1] - 5.0) < 1e-3


def test_p_only_bias_survives_saturation() -> None:
    # Without integral action the law is positional around the bias set at reset: a
    # saturation episode does not move its operating point.
    ctrl = Pid(0.5, ts=TS, u_min=0.0, u_max=1.0)
    ctrl.reset(np.array([20.0]), np.array([0.3]))
    assert ctrl.step1(20.0, 20.0, 0.3) == 0.3
    for _ in range(200):
        assert ctrl.step1(40.0, 20.0, 1.0) == 1.0  # request 10.3: saturated
    assert ctrl.step1(20.0, 20.0, 1.0) == pytest.approx(0.3, abs=1e-12)
    assert ctrl.step1(21.0, 20.0, 0.3) == pytest.approx(0.8, abs=1e-12)


# ------------------------------------------------------------------ bumpless, derivative


@pytest.mark.parametrize(("ti", "td", "beta"), [(TI, None, 1.0), (TI, 0.9, 0.5), (None, 0.9, 1.0)])
def test_bumpless_reset_exact(ti: float | None, td: float | None, beta: float) -> None:
    ctrl = Pid(KP, ti, td, ts=TS, beta=beta, u_min=0.0, u_max=1.0)
    for y0, u0 in [(20.7, 0.0), (31.25, 0.4375), (-3.0, 1.0)]:
        ctrl.reset(np.array([y0]), np.array([u0]))
        for _ in range(20):
            assert ctrl.step(np.array([y0]), np.array([y0]), np.array([u0]))[0] == u0


def test_bumpless_hand_over_from_manual() -> None:
    # The plant runs on a manual duty of 0.3 for 40 min; the controller is then reset on
    # the current reading and the duty being applied, with the set-point at the reading:
    # its first output is the manual duty, and it carries on from there smoothly.
    plant = DelayedLinearPlant(lti.DiscreteModel(((P22,),), TS), [20.7])
    for _ in range(200):
        plant.advance1(0.3)
    y_now = float(plant.output()[0])
    ctrl = Pid(KP, TI, 0.9, ts=TS, u_min=0.0, u_max=1.0)
    ctrl.reset(np.array([y_now]), np.array([0.3]))
    u = ctrl.step1(y_now, y_now, 0.3)
    assert u == 0.3
    u_prev, jumps = u, []
    for _ in range(50):
        plant.advance1(u_prev)
        u = ctrl.step1(y_now, float(plant.output()[0]), u_prev)
        jumps.append(abs(u - u_prev))
        u_prev = u
    assert max(jumps) < 0.05


def test_derivative_on_measurement_gives_no_setpoint_kick() -> None:
    # At a set-point step with the measurement steady, only P (weighted by beta) and I
    # move: Δu = Kp beta Δr + Kp h/Ti e. Derivative on the error would add
    # Kp Td N/(Td + N h) Δr = 3.60 Δr on top (here 10 times the proportional kick).
    kp, ti, td, n = KP, TI, 0.9, 10.0
    for beta in (1.0, 0.5, 0.0):
        ctrl = Pid(kp, ti, td, ts=TS, n=n, beta=beta)
        ctrl.reset(np.array([20.0]), np.array([0.4]))
        u_before = ctrl.step1(20.0, 20.0, 0.4)
        u_step = ctrl.step1(25.0, 20.0, u_before)
        assert ctrl.snapshot()["d"] == 0.0
        assert u_step - u_before == pytest.approx(kp * beta * 5.0 + kp * TS / ti * 5.0, rel=1e-12)
    # A change of the measurement does move the derivative, through the filter.
    ctrl = Pid(kp, ti, td, ts=TS, n=n)
    ctrl.reset(np.array([20.0]), np.array([0.4]))
    ctrl.step1(20.0, 21.0, 0.4)
    assert ctrl.snapshot()["d"] == pytest.approx(-kp * td * n / (td + n * TS) * 1.0, rel=1e-12)


def test_snapshot_terms_add_up_to_the_request() -> None:
    ctrl = Pid(KP, TI, 0.9, ts=TS, beta=0.7, u_min=0.0, u_max=1.0)
    y, _ = closed_loop(ctrl, P22, setpoints(10))
    s = ctrl.snapshot()
    assert set(s) == {"u_c", "p", "i", "d"}
    assert s["p"] + s["i"] + s["d"] == pytest.approx(s["u_c"], abs=1e-12)
    assert s["p"] == pytest.approx(KP * (0.7 * 1.0 - y[-1]), rel=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"kp": 0.0}, "kp"),
        ({"kp": math.nan}, "kp"),
        ({"ti": 0.0}, "ti"),
        ({"ti": -1.0}, "ti"),
        ({"td": -0.1}, "td"),
        ({"td": math.inf}, "td"),
        ({"n": 0.0}, "n"),
        ({"ts": 0.0}, "ts"),
        ({"beta": math.nan}, "beta"),
        ({"u_min": 1.0, "u_max": 1.0}, "u_min"),
    ],
)
def test_rejects_bad_parameters(kwargs: dict[str, float], match: str) -> None:
    args: dict[str, float] = {"kp": 1.0, "ts": TS} | kwargs
    with pytest.raises(ValueError, match=match):
        Pid(**args)


def test_infinite_ti_is_no_integral_and_design_info() -> None:
    a = Pid(KP, math.inf, ts=TS)
    assert not a.integrating and a.ti is None
    info = Pid(KP, TI, 0.9, ts=TS, n=math.inf).as_dict()
    assert info["type"] == "pid" and info["n"] is None
    assert info["ki"] == pytest.approx(KP * TS / TI) and info["bd"] == pytest.approx(KP * 0.9 / TS)
