"""Small finite-element helpers shared by the solvers."""

from __future__ import annotations

import ngsolve as ng


def curved_quadrature_bonus(mesh: ng.Mesh) -> int:
    """Extra quadrature order for curved elements: the mapped integrands are rational, and the
    default rule misses ∫σ|∇Φ|² by ~0.04 % on the coarse mesh (geometry order 2)."""
    return 2 * (max(mesh.GetCurveOrder(), 1) - 1)
