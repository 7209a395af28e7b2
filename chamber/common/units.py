"""The config's time units: seconds in one unit of ``[loop] time_unit``."""

from __future__ import annotations

SECONDS_PER_UNIT: dict[str, float] = {"s": 1.0, "min": 60.0}

__all__ = ["SECONDS_PER_UNIT"]
