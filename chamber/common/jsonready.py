"""The one JSON cleaning pass: what every payload, event and record goes through."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any


def jsonready(x: Any) -> Any:
    """``x`` as plain JSON values: mappings and sequences recursively, numpy scalars and
    arrays as Python numbers and lists, NaN and infinities as null (JSON has neither),
    anything else as its ``str``."""
    if isinstance(x, Mapping):
        return {str(k): jsonready(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonready(v) for v in x]
    if isinstance(x, bool | str | None):
        return x
    if isinstance(x, int):
        return x
    tolist = getattr(x, "tolist", None)  # numpy scalars and arrays
    if tolist is not None:
        return jsonready(tolist())
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    return str(x)


__all__ = ["jsonready"]
