"""Material laws against hand-computed numbers (paper Table 1 and §2.4).

Tissue:  ρc(T) = (3.643 − 0.003533 e^{0.06263 T})·1e6 J/(m³K)
         k(T)  = 0.5655 + 5.034e-12 e^{0.263 T}     W/(mK)
         σ_t(T) = 0.54 (1 + 0.015 (T − 37))          S/m
         all evaluated at min(T, 100 °C)
Blood:   σ_b(T) = 1.2 (1 + 0.011 (T − 37)) S/m, ρc = 1020·3454, k = 0.3
"""

from __future__ import annotations

import math

import ngsolve as ng
import numpy as np
import pytest
from netgen.occ import unit_cube

from rfasim.config import Scenario, build_scenario
from rfasim.geometry import names
from rfasim.materials import laws_by_subdomain
from rfasim.materials.blood import Blood
from rfasim.materials.constant import Constant
from rfasim.materials.tissue import Tissue

REL = 1e-9


def rho_c_hand(t: float) -> float:
    return (3.643 - 0.003533 * math.exp(0.06263 * t)) * 1e6


def k_hand(t: float) -> float:
    return 0.5655 + 5.034e-12 * math.exp(0.263 * t)


def sigma_t_hand(t: float) -> float:
    return 0.54 * (1 + 0.015 * (t - 37))


def sigma_b_hand(t: float) -> float:
    return 1.2 * (1 + 0.011 * (t - 37))


#: the same numbers worked out once on a calculator, to guard the hand formulas above
TABULATED = {
    # T: (ρc, k, σ_t)
    37.0: (3607145.91999, 0.56550008473, 0.54),
    60.0: (3491596.66502, 0.56553589882, 0.7263),
    90.0: (2651868.35272, 0.66136577728, 0.9693),
    100.0: (1788913.56033, 1.89551973542, 1.0503),
}


@pytest.fixture(scope="module")
def laws():
    return laws_by_subdomain(Scenario())


@pytest.fixture(scope="module")
def tissue(laws):
    return laws[names.TISSUE]


@pytest.fixture(scope="module")
def point():
    """A point of a trivial mesh, to evaluate CoefficientFunctions."""
    mesh = ng.Mesh(unit_cube.GenerateMesh(maxh=0.5))
    return mesh, mesh(0.5, 0.5, 0.5)


# --------------------------------------------------------------------------- tissue


@pytest.mark.parametrize("t", [37.0, 60.0, 90.0])
def test_tissue_laws_by_hand_formula(tissue, t):
    assert tissue.heat_capacity(t) == pytest.approx(rho_c_hand(t), rel=REL)
    assert tissue.thermal_conductivity(t) == pytest.approx(k_hand(t), rel=REL)
    assert tissue.electrical_conductivity(t) == pytest.approx(sigma_t_hand(t), rel=REL)


@pytest.mark.parametrize("t", sorted(TABULATED))
def test_tissue_laws_against_tabulated_numbers(tissue, t):
    rho_c, k, sigma = TABULATED[t]
    assert rho_c_hand(t) == pytest.approx(rho_c, rel=1e-10)
    assert tissue.heat_capacity(t) == pytest.approx(rho_c, rel=1e-10)
    assert tissue.thermal_conductivity(t) == pytest.approx(k, rel=1e-10)
    assert tissue.electrical_conductivity(t) == pytest.approx(sigma, rel=1e-10)


def test_tissue_at_body_temperature_has_the_nominal_conductivity(tissue):
    assert tissue.electrical_conductivity(37.0) == pytest.approx(0.54, rel=1e-15)


@pytest.mark.parametrize("t", [100.0, 105.0, 110.8, 130.0, 200.0, 1000.0])
def test_tissue_laws_are_capped_at_the_validity_limit(tissue, t):
    limit = Scenario().materials.tissue.law_validity_limit_c
    assert limit == 100.0
    assert tissue.heat_capacity(t) == pytest.approx(rho_c_hand(limit), rel=REL)
    assert tissue.thermal_conductivity(t) == pytest.approx(k_hand(limit), rel=REL)
    assert tissue.electrical_conductivity(t) == pytest.approx(sigma_t_hand(limit), rel=REL)


def test_values_at_130_equal_values_at_the_limit(tissue):
    for law in (tissue.heat_capacity, tissue.thermal_conductivity, tissue.electrical_conductivity):
        assert law(130.0) == law(100.0)


def test_uncapped_fit_would_turn_negative_above_110_8():
    # the reason for the cap: a − b e^{βT} = 0 at T = ln(a/b)/β
    assert math.log(3.643e6 / 3533.0) / 0.06263 == pytest.approx(110.78, abs=0.01)
    assert rho_c_hand(111.0) < 0


def test_tissue_heat_capacity_stays_positive_up_to_200(tissue):
    t = np.linspace(0.0, 200.0, 2001)
    rho_c = tissue.heat_capacity(t)
    assert rho_c.shape == t.shape
    assert np.all(rho_c > 0)
    assert rho_c.min() == pytest.approx(rho_c_hand(100.0), rel=REL)


def test_tissue_laws_on_arrays(tissue):
    t = np.array([37.0, 60.0, 90.0, 130.0])
    expected = np.array([sigma_t_hand(37.0), sigma_t_hand(60.0), sigma_t_hand(90.0), sigma_t_hand(100.0)])
    np.testing.assert_allclose(tissue.electrical_conductivity(t), expected, rtol=REL)
    np.testing.assert_allclose(tissue.heat_capacity(t), [rho_c_hand(min(x, 100.0)) for x in t], rtol=REL)


def test_a_lower_cap_is_honoured():
    s = build_scenario(overrides={"materials": {"tissue": {"law_validity_limit_c": 80.0}}})
    tissue = laws_by_subdomain(s)[names.TISSUE]
    assert tissue.heat_capacity(90.0) == pytest.approx(rho_c_hand(80.0), rel=REL)
    assert tissue.electrical_conductivity(90.0) == pytest.approx(sigma_t_hand(80.0), rel=REL)
    assert tissue.heat_capacity(70.0) == pytest.approx(rho_c_hand(70.0), rel=REL)


def test_the_reference_temperature_is_the_body_temperature():
    s = build_scenario(overrides={"thermal": {"body_temperature_c": 36.0}})
    laws = laws_by_subdomain(s)
    assert laws[names.TISSUE].electrical_conductivity(36.0) == pytest.approx(0.54, rel=1e-15)
    assert laws[names.TISSUE].electrical_conductivity(37.0) == pytest.approx(0.54 * 1.015, rel=REL)
    assert laws[names.BLOOD].electrical_conductivity(37.0) == pytest.approx(1.2 * 1.011, rel=REL)


# --------------------------------------------------------------------------- blood


def test_blood_conductivity_at_80(laws):
    assert sigma_b_hand(80.0) == pytest.approx(1.7676, rel=1e-12)
    assert laws[names.BLOOD].electrical_conductivity(80.0) == pytest.approx(1.7676, rel=REL)


@pytest.mark.parametrize("t", [20.0, 37.0, 60.0, 100.0])
def test_blood_laws(laws, t):
    blood = laws[names.BLOOD]
    assert blood.electrical_conductivity(t) == pytest.approx(sigma_b_hand(t), rel=REL)
    assert blood.heat_capacity(t) == pytest.approx(1020.0 * 3454.0, rel=REL)  # 3 523 080
    assert blood.thermal_conductivity(t) == pytest.approx(0.3, rel=REL)


# --------------------------------------------------------------------------- constant materials

CONSTANTS = {
    # subdomain: (ρc = ρ·c, k, σ)
    names.BOARD: (1185.0 * 1466.0, 0.209, 1e-10),  # 1 737 210
    names.ELECTRODE: (21500.0 * 132.0, 71.0, 4.6e6),  # 2 838 000
    names.THERMISTOR: (32.0 * 835.0, 0.038, 1e-5),  # 26 720
    names.SHAFT: (70.0 * 1045.0, 0.026, 1e-5),  # 73 150
}


@pytest.mark.parametrize("subdomain", sorted(CONSTANTS))
@pytest.mark.parametrize("t", [28.0, 37.0, 100.0, 150.0])
def test_constant_materials(laws, subdomain, t):
    rho_c, k, sigma = CONSTANTS[subdomain]
    law = laws[subdomain]
    assert law.heat_capacity(t) == pytest.approx(rho_c, rel=REL)
    assert law.thermal_conductivity(t) == pytest.approx(k, rel=REL)
    assert law.electrical_conductivity(t) == pytest.approx(sigma, rel=REL)


def test_constant_materials_spelled_out(laws):
    assert laws[names.BOARD].heat_capacity(37.0) == pytest.approx(1737210.0, rel=REL)
    assert laws[names.ELECTRODE].heat_capacity(37.0) == pytest.approx(2838000.0, rel=REL)
    assert laws[names.THERMISTOR].heat_capacity(37.0) == pytest.approx(26720.0, rel=REL)
    assert laws[names.SHAFT].heat_capacity(37.0) == pytest.approx(73150.0, rel=REL)


# --------------------------------------------------------------------------- composition


def test_every_subdomain_has_a_law(laws):
    assert set(laws) == set(names.SUBDOMAINS)


def test_irrigation_uses_the_blood_law(laws):
    irrigation, blood = laws[names.IRRIGATION], laws[names.BLOOD]
    assert isinstance(irrigation, Blood)
    assert irrigation == blood
    assert irrigation.electrical_conductivity(28.0) == pytest.approx(sigma_b_hand(28.0), rel=REL)
    assert irrigation.heat_capacity(28.0) == pytest.approx(1020.0 * 3454.0, rel=REL)


def test_law_kinds(laws):
    assert isinstance(laws[names.TISSUE], Tissue)
    for subdomain in CONSTANTS:
        assert isinstance(laws[subdomain], Constant)


# --------------------------------------------------------------------------- CoefficientFunctions


ALL_LAWS = ["heat_capacity", "thermal_conductivity", "electrical_conductivity"]


@pytest.mark.parametrize("subdomain", list(names.SUBDOMAINS))
@pytest.mark.parametrize("law_name", ALL_LAWS)
@pytest.mark.parametrize("t", [37.0, 60.0, 90.0, 130.0])
def test_coefficient_function_matches_float(laws, point, subdomain, law_name, t):
    _mesh, p = point
    law = getattr(laws[subdomain], law_name)
    cf = law(ng.CoefficientFunction(t))
    assert isinstance(cf, ng.CoefficientFunction)
    assert cf(p) == pytest.approx(law(t), rel=1e-12)


def test_coefficient_function_of_a_varying_temperature(tissue, point):
    """T = 37 + 60 x at x = 0.5 is 67 °C (below the cap); T = 37 + 180 x there is 127 °C (capped)."""
    _mesh, p = point
    below = tissue.heat_capacity(37.0 + 60.0 * ng.x)
    above = tissue.heat_capacity(37.0 + 180.0 * ng.x)
    assert below(p) == pytest.approx(rho_c_hand(67.0), rel=1e-12)
    assert above(p) == pytest.approx(rho_c_hand(100.0), rel=1e-12)
    sigma = tissue.electrical_conductivity(37.0 + 180.0 * ng.x)
    assert sigma(p) == pytest.approx(sigma_t_hand(100.0), rel=1e-12)


def test_coefficient_function_of_a_grid_function(tissue, point):
    mesh, p = point
    temperature = ng.GridFunction(ng.H1(mesh, order=1))
    temperature.Set(90.0)
    assert tissue.thermal_conductivity(temperature)(p) == pytest.approx(k_hand(90.0), rel=1e-10)
