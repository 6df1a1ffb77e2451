"""The element lengths of the momentum solver's stabilisation parameters (SUPG/PSPG/LSIC):

    τ_M = (4/Δt² + 4|w|²/h² + 9 (4ν/h_ν²)²)^(−½),   τ_C = h² / (6 τ_M),

with h = |det J|^(1/d) (ngsolve's ``specialcf.mesh_size``) and h_ν the length of the viscous
limit. In a wall layer (rfasim.geometry.layers: 0.02 mm thick, 0.3 mm wide) h is ~6 layer
thicknesses, so with h_ν = h the viscous limit, which governs there, is ~6⁴ ≈ 1300× too weak,
τ_M up to ~36× too large, and the PSPG/SUPG terms smear the boundary layer (the heated sphere's drag 0.69 against
0.65 with h_ν = c·h_min, Nu/Nu_Whitaker 1.24 against 1.14), and the block preconditioner's
FGMRes does not converge on the layers (docs/flow.md, "Stabilisation in the wall layers").
h_ν = min(h, c·h_min), h_min the smallest height and c = h/h_min of the regular simplex, is the
wall-normal thickness in a layer and h on a regular element.
"""

from __future__ import annotations

import ngsolve as ng
import numpy as np

#: h / h_min of the regular triangle and tetrahedron (h_min: √3/2 and √(2/3) of the edge)
REGULAR_SIMPLEX_LENGTH_RATIO = {2: (3**0.5 / 2) ** 0.5 / (3**0.5 / 2), 3: 2 ** (-1 / 6) / (2 / 3) ** 0.5}


def smallest_height(dim: int) -> ng.CoefficientFunction:
    """The element's smallest height 1 / max_k |∇λ_k| (λ_k its barycentric coordinates: the rows
    of J⁻¹ and minus their sum), pointwise from the Jacobian J."""
    inverse = ng.Inv(ng.specialcf.JacobianMatrix(dim))
    rows = [ng.CF(tuple(inverse[k, j] for j in range(dim))) for k in range(dim)]
    largest = ng.Norm(sum(rows[1:], rows[0]))
    for row in rows:
        largest = ng.IfPos(ng.Norm(row) - largest, ng.Norm(row), largest)
    return 1 / largest


def viscous_length(h, h_min, dim: int, kind: str):
    """h_ν (module doc) for FlowSolverSettings.viscous_length ``kind``: "volume" h itself, "min_height"
    min(h, c·h_min); numpy arrays or coefficient functions."""
    if kind == "volume":
        return h
    scaled = REGULAR_SIMPLEX_LENGTH_RATIO[dim] * h_min
    return np.minimum(h, scaled) if isinstance(h, np.ndarray) else ng.IfPos(h - scaled, scaled, h)
