"""Decentralized control: a square MIMO plant run as n SISO loops.

Output i is controlled by input j = pi(i), pi = ``pairing`` a permutation of 0..n-1 (for
the thermal chamber of thesis (5.38) the diagonal pairing, each loop designed on its
paired element P_i,pi(i)). Loop i is a SISO controller C_i, told the input its own
channel actually applied:

    u_pi(i),k = C_i(r_i,k, y_i,k, a_pi(i),(k-1)),   i = 0..n-1

Each loop sees the coupling P_i,j (j != pi(i)) as a load disturbance, which its own
integral action removes in steady state. Because every loop is driven by its own
channel's applied input, each keeps its anti-windup when any input saturates.

``reset`` hands loop i the operating point (y0_i, u0_pi(i)). ``requested()`` gives input
pi(i) loop i's request, ``prediction()`` output i loop i's prediction (NaN where a loop
has none). ``snapshot`` merges the loops': loop i's unsaturated request is reported as
``u_c_<pi(i)+1>`` (by input), its other internals as ``loop<i+1>.<key>``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from controllers.base import Controller, ScalarStep, scalar_step

Array = np.ndarray


class Decentralized:
    """n SISO controllers on a square n x n plant; loop i drives input pairing[i]."""

    def __init__(self, controllers: Sequence[Controller], pairing: Sequence[int]) -> None:
        loops = tuple(controllers)
        n = len(loops)
        if n == 0:
            raise ValueError("decentralized control needs at least one loop")
        pair = list(pairing)
        if len(pair) != n:
            raise ValueError(f"pairing needs one input per loop: {n} loops, {len(pair)} given")
        if any(isinstance(j, bool) or not isinstance(j, int | np.integer) for j in pair):
            raise ValueError("pairing must hold input indices (whole numbers)")
        if sorted(int(j) for j in pair) != list(range(n)):
            raise ValueError(
                f"pairing {pair} must be a permutation of 0..{n - 1}: "
                "every input driven by exactly one loop"
            )
        ts = float(loops[0].ts)
        for i, c in enumerate(loops):
            if not math.isclose(float(c.ts), ts, rel_tol=1e-12, abs_tol=0.0):
                raise ValueError(
                    f"loop {i + 1} samples every {c.ts:g}, loop 1 every {ts:g}: "
                    "the loops must share one sample time"
                )
        self.ts = ts
        self.loops = loops
        self.pairing = tuple(int(j) for j in pair)
        self.n = n
        # The float fast path of each loop when it has one (``scalar_step``): no array boxing.
        self._step1: list[ScalarStep | None] = [scalar_step(c) for c in loops]
        # Which loop drives input j, for the snapshot's input order.
        self._loop_of_input = [self.pairing.index(j) for j in range(n)]
        self._u = [0.0] * n

    def reset(self, y0: Array, u0: Array) -> None:
        y = self._vector(y0, "y0")
        u = self._vector(u0, "u0")
        for i, c in enumerate(self.loops):
            j = self.pairing[i]
            c.reset(np.array([y[i]]), np.array([u[j]]))
        self._u = u

    def step(self, r: Array, y: Array, u_applied: Array) -> Array:
        rs = self._vector(r, "r")
        ys = self._vector(y, "y")
        ua = self._vector(u_applied, "u_applied")
        u = [0.0] * self.n
        for i, c in enumerate(self.loops):
            j = self.pairing[i]
            step1 = self._step1[i]
            if step1 is not None:
                u[j] = step1(rs[i], ys[i], ua[j])
            else:
                out = np.asarray(
                    c.step(np.array([rs[i]]), np.array([ys[i]]), np.array([ua[j]])), dtype=float
                ).reshape(-1)
                if out.size != 1:
                    raise ValueError(f"loop {i + 1} returned {out.size} inputs; a loop drives one")
                u[j] = float(out[0])
        self._u = u
        return np.array(u)

    def requested(self) -> Array:
        """Input j's request is its loop's (``u_c``), by input."""
        return np.array(
            [float(self.loops[i].requested()[0]) for i in self._loop_of_input], dtype=float
        )

    def prediction(self) -> Array | None:
        """Output i's prediction is loop i's; None when no loop predicts."""
        preds = [c.prediction() for c in self.loops]
        if all(p is None for p in preds):
            return None
        return np.array([np.nan if p is None else float(p[0]) for p in preds])

    def snapshot(self) -> Mapping[str, float]:
        out: dict[str, float] = {}
        snaps = [c.snapshot() for c in self.loops]
        for j, i in enumerate(self._loop_of_input):
            # A loop that does not report its request saturates nowhere but in the loop:
            # its output is its request.
            out[f"u_c_{j + 1}"] = float(snaps[i].get("u_c", self._u[j]))
        for i, s in enumerate(snaps):
            for key, value in s.items():
                if key == "y_pred":  # loop i predicts output i
                    out[f"y_pred_{i + 1}"] = float(value)
                elif key != "u_c":
                    out[f"loop{i + 1}.{key}"] = float(value)
        return out

    def _vector(self, x: Array, name: str) -> list[float]:
        v: list[float] = np.asarray(x, dtype=float).reshape(-1).tolist()
        if len(v) != self.n:
            raise ValueError(f"{name} needs {self.n} values (one per loop), got {len(v)}")
        return v


__all__ = ["Decentralized"]
