"""Reference values as the thesis prints them: a computed value must round to the printed
digits (within half a unit of the last printed digit)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from decimal import Decimal


def assert_printed(value: float, printed: str) -> None:
    """value rounds to the printed number: within half a unit of its last printed digit."""
    exp = Decimal(printed).as_tuple().exponent
    assert isinstance(exp, int)
    half_ulp = 0.5 * 10.0**exp
    assert abs(value - float(printed)) <= half_ulp * (1 + 1e-9), (value, printed)


def assert_printed_all(values: Iterable[float], printed: Sequence[str]) -> None:
    """``assert_printed`` element by element, the same number of each."""
    got = [float(v) for v in values]
    assert len(got) == len(printed), (got, printed)
    for v, p in zip(got, printed, strict=True):
        assert_printed(v, p)
