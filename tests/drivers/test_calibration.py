"""Sensor calibrations (drivers/calibration.py) against their datasheet formulas."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.calibration import Calibration, HihHumidity, Linear, Lm35, Polynomial, from_spec

# ---------------------------------------------------------------------- LM35
# TI SNIS159 (LM35 datasheet): +10 mV/°C, 0 V at 0 °C.


@pytest.mark.parametrize(("volts", "temp_c"), [(0.0, 0.0), (0.25, 25.0), (1.0, 100.0)])
def test_lm35_is_10_mv_per_degree(volts: float, temp_c: float) -> None:
    assert Lm35().to_units(volts) == pytest.approx(temp_c)


def test_lm35_offset_is_a_trim_in_degrees() -> None:
    cal = Lm35(offset_c=-0.4)
    assert cal.to_units(0.25) == pytest.approx(24.6)
    assert cal.to_volts(24.6) == pytest.approx(0.25)


# ---------------------------------------------------------------------- HIH
# Honeywell HIH-4000 datasheet, "Voltage output (1st order curve fit)" at 25 °C:
#   Vout = Vsupply·(0.0062·RH + 0.16); True RH = RH / (1.0546 − 0.00216·T).
# At 5 V: 0 %RH → 0.8 V, 100 %RH → 3.9 V, 50 %RH → 2.35 V.


@pytest.mark.parametrize(("volts", "rh"), [(0.8, 0.0), (2.35, 50.0), (3.9, 100.0)])
def test_hih4000_at_5_v_supply(volts: float, rh: float) -> None:
    assert HihHumidity(supply_v=5.0).to_units(volts) == pytest.approx(rh, abs=1e-9)


def test_hih_is_ratiometric_in_the_supply() -> None:
    # 50 %RH at 3.3 V: 3.3·(0.0062·50 + 0.16) = 1.551 V
    assert HihHumidity(supply_v=3.3).to_units(1.551) == pytest.approx(50.0)


@pytest.mark.parametrize(
    ("temp_c", "rh_true"),
    [
        (25.0, 50.0 / (1.0546 - 0.00216 * 25.0)),  # 49.970…: the curve fit is at 25 °C
        (50.0, 50.0 / 0.9466),  # 52.82…
        (0.0, 50.0 / 1.0546),  # 47.41…
    ],
)
def test_hih_temperature_compensation(temp_c: float, rh_true: float) -> None:
    cal = HihHumidity(supply_v=5.0)
    assert cal.to_units(2.35, temp_c=temp_c) == pytest.approx(rh_true)
    assert cal.to_volts(rh_true, temp_c=temp_c) == pytest.approx(2.35)


def test_hih5030_preset() -> None:
    # HIH-5030 datasheet: Vout = Vsupply·(0.00636·RH + 0.1515); 50 %RH at 3.3 V = 1.54935 V
    cal = HihHumidity.hih5030(3.3)
    assert cal.to_units(1.54935) == pytest.approx(50.0)
    assert HihHumidity.hih4000() == HihHumidity()


def test_hih_is_not_clipped() -> None:
    # Below the 0 %RH output: the sensor or its wiring is wrong, and the caller sees it.
    assert HihHumidity().to_units(0.5) < 0.0


@pytest.mark.parametrize("bad", [{"supply_v": 0.0}, {"supply_v": -5.0}, {"slope": 0.0}])
def test_hih_rejects_impossible_parameters(bad: dict[str, float]) -> None:
    with pytest.raises(ValueError, match=next(iter(bad))):
        HihHumidity(**bad)


# ---------------------------------------------------------------------- linear, polynomial


def test_linear_and_inverse() -> None:
    cal = Linear(gain=100.0, offset=-50.0)
    assert cal.to_units(0.5) == pytest.approx(0.0)
    assert cal.to_units(1.0) == pytest.approx(50.0)
    assert cal.to_volts(50.0) == pytest.approx(1.0)


def test_linear_rejects_zero_gain() -> None:
    with pytest.raises(ValueError, match="gain"):
        Linear(0.0)


def test_polynomial_ascending_coefficients() -> None:
    cal = Polynomial((1.0, 2.0, 3.0))
    assert cal.to_units(2.0) == pytest.approx(1.0 + 2.0 * 2.0 + 3.0 * 4.0)
    # Cross-check against numpy's ascending-order evaluation.
    v = np.linspace(-10.0, 10.0, 21)
    coeffs = (0.5, -1.25, 0.01, 3e-4)
    expected = np.polynomial.polynomial.polyval(v, coeffs)
    got = [Polynomial(coeffs).to_units(float(x)) for x in v]
    assert got == pytest.approx(list(expected))


def test_polynomial_is_hashable_and_takes_a_list() -> None:
    cal = Polynomial([1.0, 2.0])  # type: ignore[arg-type]  # a config list is accepted
    assert cal.coeffs == (1.0, 2.0)
    assert hash(cal) == hash(Polynomial((1.0, 2.0)))


@pytest.mark.parametrize("coeffs", [(), (1.0, math.nan), (math.inf,)])
def test_polynomial_rejects_bad_coefficients(coeffs: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match="coeffs"):
        Polynomial(coeffs)


def test_every_calibration_satisfies_the_protocol() -> None:
    for cal in (Linear(1.0), Polynomial((0.0, 1.0)), Lm35(), HihHumidity()):
        assert isinstance(cal, Calibration)


# ---------------------------------------------------------------------- inverses


finite = st.floats(-1e3, 1e3, allow_nan=False)


@given(v=finite, gain=st.floats(0.01, 1e3), offset=finite)
def test_linear_round_trip(v: float, gain: float, offset: float) -> None:
    cal = Linear(gain, offset)
    assert cal.to_volts(cal.to_units(v)) == pytest.approx(v, rel=1e-9, abs=1e-6)


@given(v=st.floats(-10.0, 10.0), offset=st.floats(-5.0, 5.0))
def test_lm35_round_trip(v: float, offset: float) -> None:
    cal = Lm35(offset)
    assert cal.to_volts(cal.to_units(v)) == pytest.approx(v, abs=1e-9)


@given(
    v=st.floats(0.0, 5.0),
    supply=st.floats(2.7, 5.8),
    temp=st.none() | st.floats(-40.0, 85.0),
)
def test_hih_round_trip(v: float, supply: float, temp: float | None) -> None:
    cal = HihHumidity(supply_v=supply)
    assert cal.to_volts(cal.to_units(v, temp_c=temp), temp_c=temp) == pytest.approx(v, abs=1e-9)


# ---------------------------------------------------------------------- from_spec


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ({"type": "lm35"}, Lm35()),
        ({"type": "lm35", "offset": 0.5}, Lm35(0.5)),
        ({"type": "lm35", "gain": None, "offset": None, "coeffs": None}, Lm35()),  # a dump
        ({"type": "linear", "gain": 100.0, "offset": 0.0}, Linear(100.0, 0.0)),
        ({"type": "linear", "gain": 2}, Linear(2.0)),
        ({"type": "polynomial", "coeffs": [1.0, 2, 3.5]}, Polynomial((1.0, 2.0, 3.5))),
        ({"type": "hih", "supply_v": 5.0}, HihHumidity(5.0)),
        ({"type": "hih"}, HihHumidity()),
        ({"type": "HIH", "supply_v": 3.3, "zero": 0.1515, "slope": 0.00636}, HihHumidity.hih5030()),
    ],
)
def test_from_spec_builds(spec: dict[str, Any], expected: object) -> None:
    assert from_spec(spec) == expected


@pytest.mark.parametrize(
    ("spec", "key"),
    [
        ({}, "'type'"),
        ({"type": "thermistor"}, "'type'"),
        ({"type": 3}, "'type'"),
        ({"type": "linear"}, "'gain'"),
        ({"type": "linear", "gain": 1.0, "gian": 2.0}, "'gian'"),
        ({"type": "linear", "gain": "100"}, "'gain'"),
        ({"type": "linear", "gain": True}, "'gain'"),
        ({"type": "linear", "gain": 0.0}, "gain"),
        ({"type": "linear", "gain": None}, "'gain'"),
        ({"type": "linear", "gain": 1.0, "offset": [0.0]}, "'offset'"),
        ({"type": "polynomial"}, "'coeffs'"),
        ({"type": "polynomial", "coeffs": "1, 2"}, "'coeffs'"),
        ({"type": "polynomial", "coeffs": [1.0, "x"]}, r"'coeffs\[1\]'"),
        ({"type": "polynomial", "coeffs": []}, "coeffs"),
        ({"type": "lm35", "gain": 1.0}, "'gain'"),
        ({"type": "lm35", "offset_c": 1.0}, "'offset_c'"),
        ({"type": "hih", "supply_v": 0.0}, "supply_v"),
        ({"type": "hih", "supply": 5.0}, "'supply'"),
    ],
)
def test_from_spec_errors_name_the_key(spec: dict[str, Any], key: str) -> None:
    with pytest.raises(ValueError, match=key):
        from_spec(spec)


def test_from_spec_rejects_a_non_mapping() -> None:
    with pytest.raises(ValueError, match="mapping"):
        from_spec([("type", "lm35")])  # type: ignore[arg-type]
