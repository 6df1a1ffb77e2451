"""The Costa/Usyk law (and, last, its small-strain limit through the contact solver: Hertz) Ψ = C(e^Q − 1) + κ(ln J)² at hand-computed deformations, in both of its
forms: numpy (hand checks) and NGSolve CoefficientFunction (what the contact solver
differentiates); the NGSolve derivative ∂Ψ/∂F is the exact one Newton uses."""

from __future__ import annotations

import math

import ngsolve as ng
import numpy as np
import pytest
from netgen.occ import Box, OCCGeometry, Pnt

from rfasim.config.schema import MechanicsConfig
from rfasim.materials.costa import COEFFICIENT_SETS, CostaCoefficients, CostaLaw
from rfasim.verification.checks import hertz_contact



LAW = CostaLaw(stiffness=10.3e3, bulk_modulus=500e3, b=COEFFICIENT_SETS["usyk2002"])


#: a MeshPoint holds a raw pointer to its mesh: keep the mesh alive for the whole module
_MESH = ng.Mesh(OCCGeometry(Box(Pnt(0, 0, 0), Pnt(1, 1, 1))).GenerateMesh(maxh=1))


@pytest.fixture(scope="module")
def point():
    return _MESH(0.5, 0.5, 0.5)


def ng_energy_and_piola(law: CostaLaw, F: np.ndarray, point) -> tuple[float, np.ndarray]:
    """Ψ and P = ∂Ψ/∂F from the NGSolve symbolic form (exact differentiation)."""
    Fcf = ng.CF(tuple(np.asarray(F, dtype=float).ravel()), dims=(3, 3))
    psi = law.energy(Fcf)
    return psi(point), np.array(psi.Diff(Fcf)(point)).reshape(3, 3)


def hand_diagonal(law: CostaLaw, stretches) -> tuple[float, float]:
    """Ψ and P_11 for F = diag(λ1, λ2, λ3), written out by hand:
    Ē_jj = ½(J^{-2/3} λ_j² − 1), Q = Σ b_jj Ē_jj², Ψ = C(e^Q − 1) + κ ln²J,
    ∂Ē_jj/∂λ1 = −⅓ J^{-2/3} λ_j²/λ1 + δ_1j J^{-2/3} λ1,
    P_11 = ∂Ψ/∂λ1 = C e^Q Σ_j 2 b_jj Ē_jj ∂Ē_jj/∂λ1 + 2κ ln J / λ1."""
    lam = np.asarray(stretches, dtype=float)
    J = lam.prod()
    b = np.array([law.b.b_ff, law.b.b_ss, law.b.b_nn])
    E = 0.5 * (J ** (-2 / 3) * lam**2 - 1)
    Q = float(b @ E**2)
    dE = -J ** (-2 / 3) * lam**2 / (3 * lam[0])
    dE[0] += J ** (-2 / 3) * lam[0]
    psi = law.stiffness * (math.exp(Q) - 1) + law.bulk_modulus * math.log(J) ** 2
    p11 = law.stiffness * math.exp(Q) * float(np.sum(2 * b * E * dE)) + 2 * law.bulk_modulus * math.log(J) / lam[0]
    return psi, p11


def rotation(axis, angle: float) -> np.ndarray:
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def test_zero_energy_and_stress_at_identity(point):
    psi, P = ng_energy_and_piola(LAW, np.eye(3), point)
    assert psi == pytest.approx(0.0, abs=1e-12)
    assert np.abs(P).max() < 1e-9
    assert LAW.energy(np.eye(3)) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("coefficients", sorted(COEFFICIENT_SETS))
def test_uniaxial_fibre_stretch_matches_hand_formula(coefficients, point):
    law = CostaLaw(10.3e3, 500e3, COEFFICIENT_SETS[coefficients])
    for stretches in ([1.2, 1.2**-0.5, 1.2**-0.5], [1.15, 0.95, 0.97], [0.9, 1.0, 1.0]):
        psi_hand, p11_hand = hand_diagonal(law, stretches)
        psi, P = ng_energy_and_piola(law, np.diag(stretches), point)
        assert psi == pytest.approx(psi_hand, rel=1e-12)
        assert P[0, 0] == pytest.approx(p11_hand, rel=1e-10)
        assert np.abs(P - np.diag(np.diag(P))).max() < 1e-8 * abs(P[0, 0])  # no shear stress
        assert law.energy(np.diag(stretches)) == pytest.approx(psi_hand, rel=1e-12)


def test_isochoric_uniaxial_energy_closed_form():
    """J = 1, F = diag(λ, λ^-½, λ^-½): Q = b_ff ¼(λ²−1)² + (b_ss + b_nn) ¼(1/λ − 1)²."""
    lam = 1.25
    b = LAW.b
    Q = b.b_ff * 0.25 * (lam**2 - 1) ** 2 + (b.b_ss + b.b_nn) * 0.25 * (1 / lam - 1) ** 2
    assert LAW.energy(np.diag([lam, lam**-0.5, lam**-0.5])) == pytest.approx(LAW.stiffness * (math.exp(Q) - 1), rel=1e-12)


def test_objectivity(point):
    F = np.array([[1.12, 0.07, -0.03], [0.02, 0.93, 0.05], [0.04, -0.06, 1.01]])
    psi, P = ng_energy_and_piola(LAW, F, point)
    for axis, angle in (([0, 0, 1], 0.7), ([1, 2, -1], 2.1), ([0.3, -1, 0.2], -1.3)):
        R = rotation(axis, angle)
        psi_r, P_r = ng_energy_and_piola(LAW, R @ F, point)
        assert psi_r == pytest.approx(psi, rel=1e-12)
        np.testing.assert_allclose(P_r, R @ P, rtol=0, atol=1e-9 * np.abs(P).max())  # P(RF) = R P(F)


def test_orthotropy_is_not_isotropy(point):
    """Rotating the *material* (F → F R) changes the energy of the fibre-aligned law."""
    F = np.diag([1.1, 1 / 1.1, 1.0])
    R = rotation([0, 0, 1], math.pi / 2)
    assert abs(LAW.energy(R.T @ F @ R) - LAW.energy(F)) > 0.01 * LAW.energy(F)


def test_small_strain_moduli(point):
    """Shear γ in the f–s plane: P_fs = C b_fs γ (μ_fs = C b_fs); isotropic set: μ = C b;
    dilation e: P_ii = 3 K e with K = 2κ."""
    gamma = 1e-6
    F = np.eye(3)
    F[0, 1] = gamma
    _, P = ng_energy_and_piola(LAW, F, point)
    assert P[0, 1] / gamma == pytest.approx(LAW.small_strain_shear_modulus("fs"), rel=1e-5)
    assert LAW.small_strain_shear_modulus("fs") == pytest.approx(10.3e3 * 12)
    iso = CostaLaw(10.3e3, 500e3, CostaCoefficients.isotropic(2.0))
    for i, j in ((0, 1), (1, 2), (0, 2)):
        F = np.eye(3)
        F[i, j] = gamma
        _, P = ng_energy_and_piola(iso, F, point)
        assert P[i, j] / gamma == pytest.approx(10.3e3 * 2.0, rel=1e-5)
    e = 1e-7
    _, P = ng_energy_and_piola(iso, (1 + e) * np.eye(3), point)
    assert P[0, 0] / e == pytest.approx(3 * iso.small_strain_bulk_modulus, rel=1e-5)
    assert iso.small_strain_bulk_modulus == pytest.approx(1e6)


def test_numpy_and_ngsolve_stress_agree(point):
    F = np.array([[1.05, 0.1, 0.0], [-0.04, 0.98, 0.02], [0.01, 0.0, 0.97]])
    _, P = ng_energy_and_piola(LAW, F, point)
    np.testing.assert_allclose(LAW.first_piola(F), P, rtol=0, atol=1e-6 * np.abs(P).max())
    sigma = LAW.cauchy(F)
    np.testing.assert_allclose(sigma, sigma.T, atol=1e-6 * np.abs(sigma).max())  # balance of angular momentum


def test_from_config_uses_model_sheet_values():
    law = CostaLaw.from_config(MechanicsConfig())
    assert law.stiffness == pytest.approx(10.3e3) and law.bulk_modulus == pytest.approx(500e3)
    assert law.b == CostaCoefficients(b_ff=8, b_ss=6, b_nn=3, b_fs=12, b_fn=3, b_sn=3)
    assert COEFFICIENT_SETS["usyk2000"] == CostaCoefficients(5, 6, 3, 10, 2, 2)
    assert COEFFICIENT_SETS["costa2001"] == CostaCoefficients(18.5, 3.58, 3.58, 2.8, 2.8, 2.8)


def test_hertz_limit_of_the_contact_solver():
    """Rigid sphere on a thick nearly incompressible block, small-strain limit of the law.

    Isotropic set b_ij = b: Q = b Ē:Ē and, for small strain, Ψ ≈ C b ε_dev:ε_dev + κ (tr ε)²,
    i.e. μ = C b and K = 2κ (derived in rfasim.materials.costa, checked above). With a small b
    (0.1) and C = 103 kPa the exponential stays linear (Q ~ 1e-3): μ = 10.3 kPa, K = 1 MPa,
    ν = 0.4949, E* = 2μ/(1 − ν). Hertz: F = (4/3) E* √R δ^{3/2} at δ/R = 0.03–0.06 (contact
    radius ≈ 0.2–0.3 mm, block 20 mm: finite-thickness correction ~1.5 %, Dimitriadis et al.
    2002), a² = Rδ, F ∝ δ^{3/2} (verification.checks.hertz_contact, the report's rows).
    """
    law = CostaLaw(stiffness=10.3e3 / 0.1, bulk_modulus=1e6 / 2, b=CostaCoefficients.isotropic(0.1))
    assert law.small_strain_shear_modulus() == pytest.approx(10.3e3)
    checks = hertz_contact()
    for check in checks:
        print(check.quantity, check.measured, check.expected)
    assert [c.quantity for c in checks if not c.passed] == []
    assert len(checks) == 5
