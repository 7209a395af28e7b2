"""The config's numbers and sizes, and the error a validator raises about one sub-key.

Every number in a config file is a TOML number: lax validation would read ``true`` as 1.0
and ``"0.2"`` as 0.2, so anything else is refused. NaN is never a value (a NaN limit
compares false with everything and would silently disable whatever it limits), and
infinity only where a key says so (docs/contract.md §2.1): ``Num`` is finite, ``NumOrInf``
the exception. Counts, indices, horizons and seeds are ``Index``: TOML integers, never
``1.0`` or ``true``.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import BeforeValidator

#: Model sizes the designs are built for (a chamber model has a handful of states; the
#: bounds keep root finding and the design matrices small and the error clear).
MAX_ORDER = 30
MAX_CHANNELS = 8


class KeyedError(ValueError):
    """A validator's error about one sub-key: ``parse`` appends ``key`` to the location."""

    def __init__(self, key: str, problem: str) -> None:
        self.key = key
        super().__init__(problem)


def _number(x: Any) -> Any:
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise ValueError("must be a number")
    if isinstance(x, float) and math.isnan(x):
        raise ValueError("must be a number, not nan")
    return x


def _finite_number(x: Any) -> Any:
    x = _number(x)
    if not math.isfinite(x):
        raise ValueError(f"must be a finite number, not {x}")
    return x


def _whole(x: Any) -> Any:
    if isinstance(x, bool) or not isinstance(x, int):
        raise ValueError("must be a whole number")
    return x


#: The config's number: finite, whatever the key.
Num = Annotated[float, BeforeValidator(_finite_number)]
#: A number for the few keys documented to take ``inf`` (never NaN).
NumOrInf = Annotated[float, BeforeValidator(_number)]
#: A count, an index, a horizon or a seed: a TOML integer.
Index = Annotated[int, BeforeValidator(_whole)]
#: One value for every channel, or one per channel.
Limit = Num | list[Num]


def numbers_only(x: Any, depth: int = 0) -> bool:
    """Finite numbers only, at any depth (bounded: TOML arrays nest a few levels here)."""
    if depth > 8:
        return False
    if isinstance(x, list):
        return all(numbers_only(v, depth + 1) for v in x)
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def depth(x: Any) -> int:
    """How deeply ``x`` nests lists, read down the first items (``[[1.0]]`` is 2)."""
    d = 0
    while isinstance(x, list):
        if not x:
            return d + 1
        x = x[0]
        d += 1
    return d


def per_output(p: int, got: int) -> str:
    """The problem of a per-output list of ``got`` values for a model of ``p`` outputs."""
    if p == 1:
        return f"needs one value (the model has one output), got {got}"
    return f"needs 1 or {p} values (one per output), got {got}"


def values(v: float | list[float] | None) -> list[float]:
    """A per-channel key's values: none, the one number, or the list."""
    return [] if v is None else v if isinstance(v, list) else [v]


__all__ = [
    "MAX_CHANNELS",
    "MAX_ORDER",
    "Index",
    "KeyedError",
    "Limit",
    "Num",
    "NumOrInf",
    "depth",
    "numbers_only",
    "per_output",
    "values",
]
