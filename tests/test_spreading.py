"""The spreading resistance of a sphere (rfasim.verification.spreading) against its exact value."""

from __future__ import annotations

import math

import pytest

from rfasim.config import build_scenario
from rfasim.verification.spreading import spreading_resistance

SIGMA = 0.667  # S/m
OUTER_RADIUS = 20e-3  # m: a smaller ball than the domain keeps the test cheap


def exact_grounded(a: float, b: float) -> float:
    return (1 / a - 1 / b) / (4 * math.pi * SIGMA)


@pytest.mark.parametrize("order, tolerance", [(2, 0.005), (1, 0.08)])
def test_the_potential_solver_gives_the_spreading_resistance_of_a_sphere(order, tolerance):
    # P2 is within 0.5 % at the coarse preset; P1 within 8 % but below the exact value (its
    # energy is an upper bound of the true energy at fixed V, so V/I errs low)
    scenario = build_scenario(overrides={"mesh": {"resolution": "coarse", "element_order": order}})
    a = scenario.catheter.si("diameter_mm") / 2
    result = spreading_resistance(scenario, SIGMA, outer_radius=OUTER_RADIUS)
    assert result.exact == pytest.approx(exact_grounded(a, OUTER_RADIUS), rel=1e-12)
    assert result.ratio == pytest.approx(1.0, abs=tolerance)
    assert result.ratio < 1.0


def test_the_robin_condition_adds_its_resistance_in_series():
    scenario = build_scenario(overrides={"mesh": {"resolution": "coarse", "element_order": 2}})
    robin = 0.02  # Ω·m²
    grounded = spreading_resistance(scenario, SIGMA, outer_radius=OUTER_RADIUS)
    behind = spreading_resistance(scenario, SIGMA, robin=robin, outer_radius=OUTER_RADIUS)
    added = robin / (4 * math.pi * OUTER_RADIUS**2)
    assert behind.exact == pytest.approx(grounded.exact + added, rel=1e-12)
    assert behind.measured - grounded.measured == pytest.approx(added, rel=0.01)
