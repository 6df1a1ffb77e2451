"""rfasim.units.to_si against hand-computed conversions."""

from __future__ import annotations

import math

import pytest

from rfasim.units import STANDARD_GRAVITY, mm, to_si


@pytest.mark.parametrize(
    ("value", "unit", "expected"),
    [
        (2.33, "mm", 2.33e-3),
        (40.0, "mm", 0.04),
        (1.0, "mm^2", 1e-6),
        (12.5, "mm^2", 1.25e-5),
        (1.0, "mm^3", 1e-9),
        (8.0, "mm^3", 8e-9),
        # gram-force: 1 gf = 1e-3 kg * 9.80665 m/s^2
        (10.0, "g", 0.0980665),
        (20.0, "g", 0.196133),
        (40.0, "g", 0.392266),
        # 17 mL/min = 17e-6 m^3 / 60 s
        (17.0, "mL/min", 2.8333333333e-7),
        (2.0, "mL/min", 3.3333333333e-8),
        (60.0, "mL/min", 1e-6),
        (180.0, "deg", math.pi),
        (90.0, "deg", math.pi / 2),
        (30.0, "deg", 0.5235987755982988),
        (1.0, "1/ms", 1e3),
        (8.87e70, "1/ms", 8.87e73),
        (467.6, "kJ/mol", 467600.0),
        (1.0, "kJ/mol", 1000.0),
        (10.3, "kPa", 10300.0),
        # identities
        (30.0, "W", 30.0),
        (121.0, "Ohm", 121.0),
        (0.5, "m/s", 0.5),
        (1.2, "S/m", 1.2),
    ],
)
def test_to_si(value, unit, expected):
    assert to_si(value, unit) == pytest.approx(expected, rel=1e-9)


def test_standard_gravity_is_the_conventional_value():
    assert STANDARD_GRAVITY == 9.80665


@pytest.mark.parametrize("unit", ["degC", "1/degC"])
def test_temperatures_stay_in_celsius(unit):
    assert to_si(37.0, unit) == 37.0


def test_zero_and_negative_values_scale_linearly():
    assert to_si(0.0, "mm") == 0.0
    assert to_si(-3.0, "mm") == pytest.approx(-3e-3)


@pytest.mark.parametrize("unit", ["furlong", "MM", "cm", "", "mm^4", "ml/min"])
def test_unknown_unit_raises_keyerror(unit):
    with pytest.raises(KeyError, match="unknown unit"):
        to_si(1.0, unit)


def test_mm_is_the_inverse_of_to_si_mm():
    assert mm(2.33e-3) == pytest.approx(2.33)
    assert mm(to_si(17.25, "mm")) == pytest.approx(17.25)
