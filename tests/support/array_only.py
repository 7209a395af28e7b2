"""A built loop whose controller is seen only through the Controller protocol (no
``step1``), so that `simulate` takes its array path: the fast SISO path must equal it."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from chamber.compose import app


class ArrayOnly:
    """The same controller without its scalar fast path."""

    def __init__(self, inner: Any) -> None:
        self.inner, self.ts = inner, inner.ts

    def reset(self, y0: np.ndarray, u0: np.ndarray) -> None:
        self.inner.reset(y0, u0)

    def step(self, r: np.ndarray, y: np.ndarray, u_applied: np.ndarray) -> np.ndarray:
        return self.inner.step(r, y, u_applied)  # type: ignore[no-any-return]

    def snapshot(self) -> dict[str, float]:
        return dict(self.inner.snapshot())

    def requested(self) -> np.ndarray:
        return self.inner.requested()  # type: ignore[no-any-return]

    def prediction(self) -> np.ndarray | None:
        return self.inner.prediction()  # type: ignore[no-any-return]


def array_only(built: app.Built) -> app.Built:
    return dataclasses.replace(built, controller=ArrayOnly(built.controller))
