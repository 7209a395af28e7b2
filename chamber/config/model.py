"""[model] and [plant]: a continuous or discrete transfer function (SISO or matrix), or a
continuous or discrete state space (docs/contract.md §2.3), with, for a state space, the
input ``bw`` of an unmatched disturbance.

Validated on the numbers alone: shapes, sizes (``MAX_ORDER``, ``MAX_CHANNELS``), finite
coefficients, delays >= 0 (whole samples for ``domain = "z"``). Sampling, and the dead time
against ``[limits] delay_samples``, is done by the composition layer
(``chamber.compose.models.sample_model``), which reads ``matrix()`` and ``shape()``.
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import model_validator

from chamber.config.base import Strict
from chamber.config.numbers import (
    MAX_CHANNELS,
    MAX_ORDER,
    KeyedError,
    Num,
    depth,
    numbers_only,
    per_output,
)


class ModelSection(Strict):
    """[model] / [plant]: a continuous or discrete TF (SISO or matrix), or a state space."""

    domain: Literal["s", "z"] = "s"
    num: Any = None
    den: Any = None
    delay: Any = None
    delay_steps: Any = None
    a: list[list[Num]] | None = None
    b: list[list[Num]] | None = None
    c: list[list[Num]] | None = None
    # A state space's unmatched disturbance input: x(k+1) = Ad x + Bd u(k-d) + Bw w(k).
    bw: list[list[Num]] | None = None
    # Extension: the output at rest (operating point), e.g. the chamber's 20.7 °C.
    y0: Num | list[Num] | None = None

    @model_validator(mode="after")
    def _shape(self) -> ModelSection:
        for name in ("num", "den", "delay", "delay_steps"):
            value = getattr(self, name)
            if value is not None and not numbers_only(value):
                raise KeyedError(name, "must hold finite numbers only")
        ss = self.a is not None or self.b is not None or self.c is not None
        tf = self.num is not None or self.den is not None
        if ss and tf:
            raise ValueError("give either num/den or a/b/c, not both")
        if ss:
            self._check_state_space()
            return self
        if self.bw is not None:
            raise KeyedError("bw", "needs a state-space model (a, b, c): bw enters its state")
        if not tf:
            raise ValueError("a model needs num and den (or a, b and c)")
        if self.num is None or self.den is None:
            raise ValueError("a transfer function needs both num and den")
        dn, dd = depth(self.num), depth(self.den)
        if dn not in (1, 3) or dd not in (1, 3) or dn != dd:
            raise ValueError(
                "num and den must both be coefficient lists (SISO) or both "
                "outputs x inputs x coefficients (MIMO)"
            )
        if self.domain == "s" and self.delay_steps is not None:
            raise ValueError("delay_steps is for domain = 'z'; a continuous model uses delay")
        if self.domain == "z" and self.delay is not None:
            raise ValueError("domain = 'z' takes delay_steps (whole samples), not delay")
        if dn == 3:
            _check_matrix(self.num, "num")
            _check_matrix(self.den, "den")
        else:
            _check_poly(self.num, "num")
            _check_poly(self.den, "den")
        try:
            num, _, _ = self.matrix()
        except ValueError as exc:
            text = str(exc)
            key = "num"
            if "delay" in text:
                key = "delay_steps" if self.domain == "z" else "delay"
            raise KeyedError(key, text) from None
        y0 = self.y0
        if isinstance(y0, list) and len(y0) not in (1, len(num)):
            raise KeyedError("y0", per_output(len(num), len(y0)))
        return self

    def _check_state_space(self) -> None:
        if self.a is None or self.b is None or self.c is None:
            raise ValueError("a state-space model needs a, b and c")
        n = len(self.a)
        if n == 0 or any(len(r) != n for r in self.a):
            raise KeyedError("a", "must be a square matrix")
        if n > MAX_ORDER:
            raise KeyedError("a", f"{n} states; at most {MAX_ORDER} are supported")
        if len(self.b) != n or len({len(r) for r in self.b}) != 1 or not self.b[0]:
            raise KeyedError("b", f"must have {n} rows of equal, non-zero length")
        if not self.c or any(len(r) != n for r in self.c):
            raise KeyedError("c", f"must have at least one row, each of {n} columns")
        if len(self.b[0]) > MAX_CHANNELS or len(self.c) > MAX_CHANNELS:
            raise KeyedError("b", f"at most {MAX_CHANNELS} inputs and outputs are supported")
        if self.bw is not None and (len(self.bw) != n or any(len(r) != 1 for r in self.bw)):
            raise KeyedError("bw", f"must be {n} x 1: one row per state, one column")
        if self.domain == "z":
            if self.delay is not None:
                raise ValueError("domain = 'z' takes delay_steps (whole samples), not delay")
            steps = self.delay_steps
            if steps is not None and not (
                isinstance(steps, int | float) and steps >= 0 and steps == int(steps)
            ):
                raise KeyedError(
                    "delay_steps", "must be one whole number of samples >= 0 (every input)"
                )
            return
        if self.delay_steps is not None:
            raise ValueError("delay_steps is for domain = 'z'; use delay")
        if self.delay is not None and not isinstance(self.delay, int | float):
            raise ValueError("a state-space model takes one input delay (a number)")

    def shape(self) -> tuple[int, int]:
        """(outputs, inputs), read off the validated section without sampling it."""
        if self.is_state_space:
            assert self.b is not None and self.c is not None
            return len(self.c), len(self.b[0])
        if depth(self.num) == 1:
            return 1, 1
        return len(self.num), len(self.num[0])

    @property
    def is_state_space(self) -> bool:
        return self.a is not None

    def matrix(self) -> tuple[list[list[list[float]]], list[list[list[float]]], list[list[float]]]:
        """(num, den, delay) as outputs x inputs, delays in time units or samples."""
        if depth(self.num) == 1:
            num = [[list(map(float, self.num))]]
            den = [[list(map(float, self.den))]]
        else:
            num = [[list(map(float, c)) for c in row] for row in self.num]
            den = [[list(map(float, c)) for c in row] for row in self.den]
        p, m = len(num), len(num[0])
        if len(den) != p or any(len(r) != m for r in num) or any(len(r) != m for r in den):
            raise ValueError(f"num and den must both be {p} x {m}")
        raw = self.delay_steps if self.domain == "z" else self.delay
        delay: list[list[float]]
        if raw is None:
            delay = [[0.0] * m for _ in range(p)]
        elif isinstance(raw, int | float):
            delay = [[float(raw)] * m for _ in range(p)]
        else:
            if (
                depth(raw) != 2
                or len(raw) != p
                or any(not isinstance(r, list) or len(r) != m for r in raw)
                or any(isinstance(x, list) for r in raw for x in r)
            ):
                raise ValueError(f"delay must be a number or a {p} x {m} matrix")
            delay = [[float(x) for x in row] for row in raw]
        for row in delay:
            for x in row:
                if not math.isfinite(x) or x < 0:
                    raise ValueError("delays must be finite and >= 0")
                if self.domain == "z" and x != int(x):
                    raise ValueError("delay_steps must be whole numbers of samples")
        return num, den, delay


def _check_poly(c: Any, key: str, zero_ok: bool = False) -> None:
    if not isinstance(c, list) or not c or any(isinstance(x, list) for x in c):
        raise KeyedError(key, "must be a non-empty list of coefficients (numbers)")
    if len(c) > MAX_ORDER + 1:
        raise KeyedError(key, f"{len(c)} coefficients; at most {MAX_ORDER + 1} are supported")
    if not zero_ok and not any(x != 0 for x in c):
        raise KeyedError(key, "must not be all zeros")


def _check_matrix(x: Any, key: str) -> None:
    """outputs x inputs x coefficients, every row as long, every entry a coefficient list."""
    if not x or len(x) > MAX_CHANNELS:
        raise KeyedError(key, f"needs 1 to {MAX_CHANNELS} rows (one per output)")
    m = len(x[0]) if isinstance(x[0], list) else 0
    for i, row in enumerate(x):
        if not isinstance(row, list) or len(row) != m or not 1 <= m <= MAX_CHANNELS:
            raise KeyedError(
                f"{key}[{i}]", f"every row needs the same number (1 to {MAX_CHANNELS}) of inputs"
            )
        for j, c in enumerate(row):
            if not isinstance(c, list) or any(isinstance(v, list) for v in c):
                raise KeyedError(f"{key}[{i}][{j}]", "must be a list of coefficients")
            # An element of a MIMO numerator may be zero: that input does not reach the output.
            _check_poly(c, f"{key}[{i}][{j}]", zero_ok=key == "num")


__all__ = ["ModelSection"]
