"""Small array helpers shared by the control laws."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

Array = np.ndarray


def floats(a: Array | Sequence[float]) -> list[float]:
    """The entries of ``a``, flattened, as Python floats (for ``as_dict``)."""
    return [float(x) for x in np.asarray(a).reshape(-1)]


def siso_point(y0: Array, u0: Array) -> tuple[float, float]:
    """(y0, u0) of a SISO law's ``reset`` as floats: the first entry of each array."""
    return float(np.asarray(y0).reshape(-1)[0]), float(np.asarray(u0).reshape(-1)[0])


def per_channel(
    value: float | Sequence[float] | Array | None,
    m: int,
    name: str,
    channel: str = "input",
    default: float = float("nan"),
) -> Array:
    """A scalar, or one value per channel, as m floats (None: ``default``); NaN is refused."""
    if value is None:
        return np.full(m, default)
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size == 1:
        arr = np.full(m, float(arr[0]))
    if arr.size != m:
        raise ValueError(f"{name} needs 1 or {m} values (one per {channel}), got {arr.size}")
    if np.any(np.isnan(arr)):
        raise ValueError(f"{name} must not be NaN")
    return arr
