"""Orthotropic, nearly incompressible Costa/Usyk-type law of the myocardium (paper eq. (2)).

    Ψ(F) = C (e^Q − 1) + κ (ln J)²,   J = det F,   Ē = ½ (J^{-2/3} FᵀF − I),
    Q = b_ff Ē_ff² + b_ss Ē_ss² + b_nn Ē_nn² + 2 (b_fs Ē_fs² + b_sn Ē_sn² + b_fn Ē_fn²),

with the components taken in the fibre (f = x) / sheet (s = y) / normal (n = z) frame of the
tissue slab (paper §2.1: fibres along x), so Ē_ff = Ē_xx, Ē_fs = Ē_xy, … .

Small-strain limit (used by the Hertz test): Ē ≈ ε_dev and ln J ≈ tr ε, so
Ψ ≈ C Q + κ (tr ε)².  Compared with linear elasticity Ψ = μ_ij-weighted ε_dev:ε_dev + (K/2)(tr ε)²:
  * shear moduli  μ_fs = C b_fs,  μ_sn = C b_sn,  μ_fn = C b_fn  (simple shear γ: Ē_fs = γ/2,
    Ψ = 2 C b_fs γ²/4 = ½ (C b_fs) γ²);
  * for an isotropic set (all six b equal to b): Q = b Ē:Ē, Ψ ≈ C b ε_dev:ε_dev, i.e. μ = C b;
  * small-strain bulk modulus K = 2 κ (κ(ln J)² ≈ κ (tr ε)² = ½ (2κ)(tr ε)²).

The same functions accept a 3×3 numpy array (tests, hand checks) or a 3×3 NGSolve
CoefficientFunction (the symbolic energy of the contact solver, differentiated exactly by NGSolve).
"""

from __future__ import annotations

from dataclasses import dataclass

import ngsolve as ng
import numpy as np

from rfasim.config.schema import MechanicsConfig


@dataclass(frozen=True)
class CostaCoefficients:
    """The six dimensionless b-coefficients of Q."""

    b_ff: float
    b_ss: float
    b_nn: float
    b_fs: float
    b_fn: float
    b_sn: float

    @classmethod
    def isotropic(cls, b: float) -> "CostaCoefficients":
        return cls(b, b, b, b, b, b)


#: candidate sets of model.md §4 (lit)
COEFFICIENT_SETS: dict[str, CostaCoefficients] = {
    "usyk2000": CostaCoefficients(b_ff=5.0, b_ss=6.0, b_nn=3.0, b_fs=10.0, b_fn=2.0, b_sn=2.0),
    "usyk2002": CostaCoefficients(b_ff=8.0, b_ss=6.0, b_nn=3.0, b_fs=12.0, b_fn=3.0, b_sn=3.0),
    "costa2001": CostaCoefficients(b_ff=18.5, b_ss=3.58, b_nn=3.58, b_fs=2.8, b_fn=2.8, b_sn=2.8),
}


def _is_cf(F) -> bool:
    return isinstance(F, ng.CoefficientFunction)


def _ops(F):
    if _is_cf(F):
        return F.trans * F, ng.Det(F), ng.log, ng.exp
    F = np.asarray(F, dtype=float)
    return F.T @ F, np.linalg.det(F), np.log, np.exp


@dataclass(frozen=True)
class CostaLaw:
    """Ψ = C (e^Q − 1) + κ (ln J)²; C and κ in Pa."""

    stiffness: float  # C [Pa]
    bulk_modulus: float  # κ [Pa]
    b: CostaCoefficients

    @classmethod
    def from_config(cls, mechanics: MechanicsConfig) -> "CostaLaw":
        return cls(
            stiffness=mechanics.si("stiffness_kpa"),
            bulk_modulus=mechanics.si("bulk_modulus_kpa"),
            b=COEFFICIENT_SETS[mechanics.coefficient_set],
        )

    # ------------------------------------------------------------------ small-strain moduli
    @property
    def small_strain_bulk_modulus(self) -> float:
        """K = 2κ."""
        return 2.0 * self.bulk_modulus

    def small_strain_shear_modulus(self, pair: str = "fs") -> float:
        """μ_pair = C b_pair for pair in {"fs", "fn", "sn"} (= C b for an isotropic set)."""
        return self.stiffness * getattr(self.b, f"b_{pair}")

    # ------------------------------------------------------------------ the law
    def isochoric_green_lagrange(self, F):
        """Ē = ½ (J^{-2/3} C − I) in the fibre/sheet/normal (= x/y/z) frame."""
        right_cauchy_green, J, _, _ = _ops(F)
        identity = ng.Id(3) if _is_cf(F) else np.eye(3)
        return 0.5 * (J ** (-2.0 / 3.0) * right_cauchy_green - identity)

    def exponent(self, F):
        """Q."""
        E = self.isochoric_green_lagrange(F)
        b = self.b
        return (
            b.b_ff * E[0, 0] ** 2
            + b.b_ss * E[1, 1] ** 2
            + b.b_nn * E[2, 2] ** 2
            + 2.0 * (b.b_fs * E[0, 1] ** 2 + b.b_sn * E[1, 2] ** 2 + b.b_fn * E[0, 2] ** 2)
        )

    def energy(self, F):
        """Ψ(F) per unit reference volume [J/m³]; NaN (numpy) / undefined (NGSolve) for J ≤ 0."""
        _, J, log, exp = _ops(F)
        return self.stiffness * (exp(self.exponent(F)) - 1.0) + self.bulk_modulus * log(J) ** 2

    def first_piola(self, F: np.ndarray, step: float = 1e-7) -> np.ndarray:
        """P = ∂Ψ/∂F by central differences (numpy only; for checks and post-processing)."""
        F = np.asarray(F, dtype=float)
        P = np.zeros((3, 3))
        for i in range(3):
            for j in range(3):
                d = np.zeros((3, 3))
                d[i, j] = step
                P[i, j] = (self.energy(F + d) - self.energy(F - d)) / (2 * step)
        return P

    def cauchy(self, F: np.ndarray) -> np.ndarray:
        """σ = J⁻¹ P Fᵀ (numpy only)."""
        F = np.asarray(F, dtype=float)
        return self.first_piola(F) @ F.T / np.linalg.det(F)
