"""The constrained predictive controller: one wrapper for every predictive law's QP form.

A law (GPC-DTC, GPC-MR, the SISO GPC on the GPC-MR observer) describes its constrained
tick as a ``QpForm``: the cost's Hq and dynamic matrix G, and the affine maps of one
vector z = [carried state; applied input; measurement; reference; 1] that give the new
state, the QP's linear term h, the free response, the unconstrained move and the rows
reported beside the move (a prediction, an innovation). ``ConstrainedPredictive`` fills z,
and controllers.qp (``AffineQp``) does the product and the solve.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers.qp import DEFAULT_SETTINGS, AffineQp, Limits, MpcQp, QpSettings, TickMaps

Array = np.ndarray


@dataclass(frozen=True)
class QpForm:
    """A predictive law's cost as the positional QP of controllers/qp.py, and its tick.

    ``u_slot``, ``y_slot`` and ``r_slot`` are where a tick writes u_applied, y and r in z;
    the ``maps.extra_z`` rows are reported under ``extra_keys``, and are the output
    prediction when ``predicts``; ``rest(y0, u0)`` gives (carried state, u0, extra rows)
    at rest.
    """

    design: Any
    n: int  # outputs
    m: int  # inputs
    hess: Array  # Hq (m Nu square)
    g: Array  # the dynamic matrix of the positional moves
    maps: TickMaps
    u_slot: slice
    y_slot: slice
    r_slot: slice
    extra_keys: tuple[str, ...]
    predicts: bool
    rest: Callable[[Array, Array], tuple[Array, Array, Array]]


class ConstrainedPredictive:
    """The constrained form of a predictive law: a QP each tick under ``limits``.

    The output is the QP's first move; it is also the request (``u_c`` / ``u_c_j`` in the
    snapshot: the QP plans within the limits, so the loop's clip leaves it alone), beside
    the unconstrained law's ``u_unc_j``, the path ``qp_status`` (0 optimal, 1 output
    limits softened, 2 fallback: the clipped unconstrained move), the solver's
    ``qp_iter`` and ``qp_exitflag``, and the form's extra rows. The observer is driven by
    ``u_applied``, as in the saturation-aware laws.
    """

    def __init__(
        self, form: QpForm, ts: float, limits: Limits, settings: QpSettings = DEFAULT_SETTINGS
    ) -> None:
        if not ts > 0:
            raise ValueError("the sample time must be positive")
        if limits.m != form.m or limits.n != form.n:
            raise ValueError(
                f"the limits are for {limits.m} inputs and {limits.n} outputs, the model "
                f"has {form.m} and {form.n}"
            )
        self.ts = float(ts)
        self.form = form
        self.design = form.design
        self.limits = limits
        self.n, self.m = form.n, form.m
        self._core = AffineQp(MpcQp(form.hess, form.g, form.m, limits, settings), form.maps)
        self.qp = self._core.qp
        self._s_u, self._s_y, self._s_r = form.u_slot, form.y_slot, form.r_slot
        self.reset(np.zeros(form.n), np.clip(np.zeros(form.m), limits.u_min, limits.u_max))

    def reset(self, y0: Array, u0: Array) -> None:
        """At rest at (y0, u0), as the form's ``rest`` gives it."""
        state, u, extra = self.form.rest(y0, u0)
        self._core.reset(state, u)
        self._core.extra[:] = extra

    def step(self, r: Array, y: Array, u_applied: Array) -> Array:
        core = self._core
        z = core.z
        z[self._s_u] = u_applied
        z[self._s_y] = y
        z[self._s_r] = r
        return np.array(core.step(np.asarray(u_applied, dtype=float).tolist()))

    def requested(self) -> Array:
        return np.array(self._core.u, dtype=float)

    def prediction(self) -> Array | None:
        return self._core.extra.copy() if self.form.predicts else None

    def problem(self) -> tuple[Array, Array, Array, Array, Array, int]:
        """The last tick's QP as DAQP received it (``AffineQp.problem``)."""
        return self._core.problem()

    def snapshot(self) -> Mapping[str, float]:
        snap = self._core.snapshot()
        snap.update(zip(self.form.extra_keys, self._core.extra.tolist(), strict=True))
        return snap


__all__ = ["ConstrainedPredictive", "QpForm"]
