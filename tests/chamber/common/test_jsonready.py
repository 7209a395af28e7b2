"""chamber.common.jsonready: the one cleaning pass every payload, event and record takes
before it is encoded as strict JSON."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from chamber.common.jsonready import jsonready


def test_numpy_scalars_and_arrays_become_python_numbers_and_lists() -> None:
    got = jsonready({"y": np.array([1.5, 2.0]), "k": np.int64(7), "ok": np.bool_(True)})
    assert got == {"y": [1.5, 2.0], "k": 7, "ok": True}
    assert type(got["k"]) is int and type(got["ok"]) is bool and type(got["y"][0]) is float
    assert jsonready(np.zeros((2, 2), dtype=np.float32)) == [[0.0, 0.0], [0.0, 0.0]]


def test_nan_and_infinities_become_null_wherever_they_are() -> None:
    got = jsonready([math.nan, math.inf, -math.inf, np.float64("nan"), np.array([1.0, np.inf])])
    assert got == [None, None, None, None, [1.0, None]]
    json.dumps(got, allow_nan=False)  # strict JSON


def test_mappings_get_string_keys_and_tuples_become_lists() -> None:
    assert jsonready({1: ("a", 2), ("x",): {"b": None}}) == {"1": ["a", 2], "('x',)": {"b": None}}


def test_plain_json_values_pass_unchanged() -> None:
    value = {"s": "text", "i": -3, "f": 0.25, "t": True, "n": None, "l": [1, [2, {"x": 3}]]}
    assert jsonready(value) == value
    assert type(jsonready(True)) is bool  # not taken for the int it also is


def test_anything_else_is_its_str() -> None:
    assert jsonready(Path("/var/lib/chamber")) == "/var/lib/chamber"
    assert jsonready({"e": ValueError("bad")}) == {"e": "bad"}
    assert jsonready({1, 2}) in ("{1, 2}", "{2, 1}")
