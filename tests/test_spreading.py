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


def test_p2_gives_the_spreading_resistance_of_a_sphere_and_the_robin_condition_adds_in_series():
    # P2 is within 0.5 % at the coarse preset, below the exact value (at fixed V the discrete
    # energy is an upper bound of the exact one, so V/I errs low); behind the Robin condition
    # R_ext/(4πb²) adds in series
    scenario = build_scenario(overrides={"mesh": {"resolution": "coarse", "element_order": 2}})
    a = scenario.catheter.si("diameter_mm") / 2
    robin = 0.02  # Ω·m²
    grounded, behind = spreading_resistance(scenario, SIGMA, (None, robin), outer_radius=OUTER_RADIUS)
    assert grounded.exact == pytest.approx(exact_grounded(a, OUTER_RADIUS), rel=1e-12)
    assert 1.0 - 0.005 < grounded.ratio < 1.0
    added = robin / (4 * math.pi * OUTER_RADIUS**2)
    assert behind.exact == pytest.approx(grounded.exact + added, rel=1e-12)
    assert behind.measured - grounded.measured == pytest.approx(added, rel=0.01)


def test_p1_errs_low_by_a_few_per_cent_at_the_coarse_preset():
    # the pipeline's order: −5.9 % at coarse in the 40 mm ball (docs/validation.md)
    scenario = build_scenario(overrides={"mesh": {"resolution": "coarse", "element_order": 1}})
    (result,) = spreading_resistance(scenario, SIGMA, outer_radius=OUTER_RADIUS)
    assert 1.0 - 0.08 < result.ratio < 1.0
