"""Decentralized control (controllers/decentralized.py) of the 2x2 thermal chamber.

The plant is thesis (5.38), minutes, sampled at Ts = 0.2 min (its sampled form (5.39) is
checked in test_lti.py):
    P11 = 10.6 e^(-0.22 s)/(2.738 s + 1)    P12 = -7.099 e^(-0.13 s)/(6.482 s + 1)
    P21 = -1.123/(2.829 s + 1)              P22 = 23.66 e^(-1.86 s)/(36.71 s + 1)
Each loop is an SDTC (chapter 3) designed on its diagonal element; both inputs are
heater duties in 0..1. The static interaction is small (relative gain 1.03 on the
diagonal) but not negligible: P12's gain is two thirds of P11's.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pytest
from support.designs import sdtc_design
from support.examples import sampled_538

from controllers import sdtc
from controllers.decentralized import Decentralized
from controllers.pid import Pid
from sim_plant import lti
from sim_plant.plant import DelayedLinearPlant

TS = 0.2
MODEL = sampled_538(TS)
ELEMENTS = MODEL.elements
# The same plant with its two inputs wired the other way round.
SWAPPED = lti.DiscreteModel(tuple((row[1], row[0]) for row in ELEMENTS), TS)


# Loop 1 (2.7 min lag, 1 sample of dead time) a little faster than loop 2 (36.7 min, 9.3
# samples); each first-order element with a fractional delay needs two set-point poles.
D1 = sdtc_design(ELEMENTS[0][0], [0.85, 0.5], [0.85, 0.9])
D2 = sdtc_design(ELEMENTS[1][1], [0.9, 0.5], [0.9, 0.95])


def two_sdtcs(pairing: list[int] | None = None) -> Decentralized:
    return Decentralized(
        [sdtc.Sdtc(D1, TS, 0.0, 1.0), sdtc.Sdtc(D2, TS, 0.0, 1.0)], pairing or [0, 1]
    )


def run(
    ctrl: Decentralized, model: lti.DiscreteModel, r: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The loop of docs/contract.md §3 from rest, inputs clamped to 0..1."""
    plant = DelayedLinearPlant(model)
    ctrl.reset(np.zeros(2), np.zeros(2))
    u_prev = np.zeros(2)
    ys, us = [], []
    for rk in r:
        y = plant.output()
        u = np.clip(ctrl.step(rk, y, u_prev), 0.0, 1.0)
        plant.advance(u)
        ys.append(y)
        us.append(u)
        u_prev = u
    return np.array(ys), np.array(us)


def schedule(n: int) -> np.ndarray:
    """r1: 2 at 1 min, 4 at 200 min; r2: 5 at 1 min, 10 at 100 min (rows per tick)."""
    t = np.arange(n) * TS
    r1 = np.select([t >= 200.0 - 1e-9, t >= 1.0 - 1e-9], [4.0, 2.0], 0.0)
    r2 = np.select([t >= 100.0 - 1e-9, t >= 1.0 - 1e-9], [10.0, 5.0], 0.0)
    return np.column_stack([r1, r2])


def test_two_sdtcs_track_steps_without_steady_state_error_despite_coupling() -> None:
    r = schedule(1500)
    y, u = run(two_sdtcs(), MODEL, r)
    assert np.all((u >= 0.0) & (u <= 1.0))
    assert np.any(u == 1.0)  # the step of r2 at 100 min saturates heater 2 for a while
    ends = [499, 999, 1499]  # the last tick before each change, and the end
    for k in ends:
        np.testing.assert_allclose(y[k], r[k], rtol=0, atol=1e-3)
    # The coupling is felt: when only r2 steps (100 min), y1 is pushed 0.5 away from its
    # set-point, and when only r1 steps (200 min), y2 moves too; both come back.
    assert np.max(np.abs(y[500:1000, 0] - 2.0)) > 0.3
    assert np.max(np.abs(y[1000:1500, 1] - 10.0)) > 0.01
    # At steady state each input is what the static gain matrix asks: u = G(1)^-1 r.
    g1 = np.array([[e.dc_gain() for e in row] for row in ELEMENTS])
    for k in ends:
        np.testing.assert_allclose(u[k], np.linalg.solve(g1, r[k]), rtol=0, atol=1e-4)


def test_non_identity_pairing_routes_each_loop_to_its_input() -> None:
    # On the plant with its inputs swapped, pairing [1, 0] (y1 by u2, y2 by u1) is the
    # same control system: identical outputs, the inputs in the other order.
    r = schedule(800)
    y, u = run(two_sdtcs([0, 1]), MODEL, r)
    y_s, u_s = run(two_sdtcs([1, 0]), SWAPPED, r)
    assert np.array_equal(y_s, y)
    assert np.array_equal(u_s, u[:, ::-1])


class Recorder:
    """A SISO stand-in that records what it is given and answers a fixed value."""

    def __init__(self, value: float, ts: float = TS, report_request: bool = True) -> None:
        self.ts = ts
        self.value = value
        self.report_request = report_request
        self.resets: list[tuple[list[float], list[float]]] = []
        self.calls: list[tuple[list[float], list[float], list[float]]] = []

    def reset(self, y0: np.ndarray, u0: np.ndarray) -> None:
        self.resets.append((y0.tolist(), u0.tolist()))

    def step(self, r: np.ndarray, y: np.ndarray, u_applied: np.ndarray) -> np.ndarray:
        self.calls.append((r.tolist(), y.tolist(), u_applied.tolist()))
        return np.array([self.value])

    def snapshot(self) -> Mapping[str, float]:
        base = {"x": self.value}
        return {"u_c": self.value + 100.0, **base} if self.report_request else base

    def requested(self) -> np.ndarray:
        return np.array([self.value + 100.0 if self.report_request else self.value])

    def prediction(self) -> np.ndarray | None:
        return None


class FastRecorder(Recorder):
    """With the float fast path, which Decentralized prefers."""

    def step1(self, r: float, y: float, u_applied: float) -> float:
        self.calls.append(([r], [y], [u_applied]))
        return self.value


def test_routing_reset_and_snapshot_with_a_permutation() -> None:
    loops = [Recorder(1.0), FastRecorder(2.0), Recorder(3.0, report_request=False)]
    pairing = [2, 0, 1]  # y1 by u3, y2 by u1, y3 by u2
    ctrl = Decentralized(loops, pairing)
    ctrl.reset(np.array([10.0, 20.0, 30.0]), np.array([0.1, 0.2, 0.3]))
    assert [lp.resets for lp in loops] == [
        [([10.0], [0.3])],
        [([20.0], [0.1])],
        [([30.0], [0.2])],
    ]
    u = ctrl.step(np.array([1.0, 2.0, 3.0]), np.array([11.0, 21.0, 31.0]), np.array([5, 6, 7.0]))
    assert [lp.calls for lp in loops] == [
        [([1.0], [11.0], [7.0])],
        [([2.0], [21.0], [5.0])],
        [([3.0], [31.0], [6.0])],
    ]
    assert u.tolist() == [2.0, 3.0, 1.0]  # u1 from loop 2, u2 from loop 3, u3 from loop 1
    snap = ctrl.snapshot()
    # Requests by input: u_c_1 is loop 2's, u_c_3 loop 1's; loop 3 reports none, so its
    # output is its request.
    assert snap == {
        "u_c_1": 102.0,
        "u_c_2": 3.0,
        "u_c_3": 101.0,
        "loop1.x": 1.0,
        "loop2.x": 2.0,
        "loop3.x": 3.0,
    }


def test_snapshot_reports_the_sdtc_requests_by_input() -> None:
    ctrl = two_sdtcs([1, 0])
    ctrl.reset(np.zeros(2), np.zeros(2))
    # A large error on loop 1 (which drives u2) saturates u2.
    u = ctrl.step(np.array([30.0, 0.0]), np.zeros(2), np.zeros(2))
    u = np.clip(u, 0.0, 1.0)
    snap = ctrl.snapshot()
    assert set(snap) == {
        *("u_c_1", "u_c_2", "y_pred_1", "y_pred_2"),
        *("loop1.v_y", "loop1.s_u", "loop2.v_y", "loop2.s_u"),
    }
    assert snap["u_c_2"] == ctrl.loops[0].snapshot()["u_c"] > 1.0
    assert u[1] == 1.0
    assert snap["u_c_1"] == ctrl.loops[1].snapshot()["u_c"] == u[0]


def test_loops_may_mix_controller_types() -> None:
    # A PI on the fast loop, the SDTC on the slow one: the protocol is all that is needed.
    pi = Pid(2.738 / (10.6 * 2 * 0.22), 4 * 2 * 0.22, ts=TS, u_min=0.0, u_max=1.0)  # SIMC
    ctrl = Decentralized([pi, sdtc.Sdtc(D2, TS, 0.0, 1.0)], [0, 1])
    r = schedule(1500)
    y, u = run(ctrl, MODEL, r)
    assert np.all((u >= 0.0) & (u <= 1.0))
    np.testing.assert_allclose(y[[499, 999, 1499]], r[[499, 999, 1499]], rtol=0, atol=1e-3)
    assert set(ctrl.snapshot()) >= {"u_c_1", "u_c_2", "loop1.p", "loop1.i", "loop2.v_y"}


@pytest.mark.parametrize(
    ("pairing", "match"),
    [
        ([0], "one input per loop"),
        ([0, 0], "permutation"),
        ([1, 2], "permutation"),
        ([-1, 0], "permutation"),
        ([0.0, 1.0], "whole numbers"),
        ([True, False], "whole numbers"),
    ],
)
def test_rejects_a_pairing_that_is_not_a_permutation(pairing: list[int], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Decentralized([Recorder(0.0), Recorder(0.0)], pairing)


def test_rejects_no_loops_and_mixed_sample_times() -> None:
    with pytest.raises(ValueError, match="at least one loop"):
        Decentralized([], [])
    with pytest.raises(ValueError, match="one sample time"):
        Decentralized([Recorder(0.0, ts=0.2), Recorder(0.0, ts=0.1)], [0, 1])
    assert Decentralized([Recorder(0.0), Recorder(0.0)], [1, 0]).ts == TS


def test_rejects_wrong_sizes() -> None:
    ctrl = Decentralized([Recorder(0.0), Recorder(0.0)], [0, 1])
    with pytest.raises(ValueError, match="y0 needs 2"):
        ctrl.reset(np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError, match="u_applied needs 2"):
        ctrl.step(np.zeros(2), np.zeros(2), np.zeros(1))

    class TwoOut(Recorder):
        def step(self, r: np.ndarray, y: np.ndarray, u_applied: np.ndarray) -> np.ndarray:
            return np.zeros(2)

    bad = Decentralized([Recorder(0.0), TwoOut(0.0)], [0, 1])
    with pytest.raises(ValueError, match="loop 2 returned 2"):
        bad.step(np.zeros(2), np.zeros(2), np.zeros(2))
