"""Spreading resistance of a spherical electrode: the potential solver against the exact answer.

A sphere of radius a (the catheter's tip radius) held at V in a conducting ball of radius b,
with σ constant, either grounded at r = b or with the pipeline's Robin condition
−σ∂Φ/∂n = Φ/R there. The potential is Φ = A/r + B and the resistance V/I is

    R = (1/a − 1/b) / (4πσ)                 (grounded),
    R = (1/a − 1/b) / (4πσ) + R_ext/(4πb²)  (Robin, R_ext in Ω·m²).

The ball is meshed as the pipeline meshes the catheter's surroundings (rfasim.geometry.meshing:
the preset's electrode size on the sphere, its lesion-zone size within the zone radius, its
far-field size and grading; curved to the scenario's geometry order), so the error is the
discretisation error of the spreading resistance the pipeline's impedance is made of.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import ngsolve as ng
from netgen.occ import OCCGeometry, Pnt, Sphere

from rfasim.config.schema import Scenario
from rfasim.geometry.meshing import meshing_parameters, resolution_of
from rfasim.physics.electrical import PotentialSolver

#: a boundary name that no face carries (the solver's unused Robin or ground region)
NO_BOUNDARY = "no_such_boundary"


@dataclass(frozen=True)
class SpreadingResistance:
    measured: float  # V/I of the solver [Ω]
    exact: float  # [Ω]
    elements: int

    @property
    def ratio(self) -> float:
        return self.measured / self.exact


def sphere_in_ball_mesh(scenario: Scenario, outer_radius: float) -> ng.Mesh:
    """The ball r ≤ ``outer_radius`` [m] minus the tip sphere, meshed with the scenario's preset."""
    resolution = resolution_of(scenario)
    radius = scenario.catheter.si("diameter_mm") / 2
    electrode, ball = Sphere(Pnt(0, 0, 0), radius), Sphere(Pnt(0, 0, 0), outer_radius)
    electrode.faces.name, ball.faces.name = "electrode", "outer"
    body = ball - electrode
    body.faces.Nearest(Pnt(radius, 0, 0)).maxh = resolution.electrode_h_mm * 1e-3
    mesh = ng.Mesh(OCCGeometry(body).GenerateMesh(meshing_parameters(resolution, (0.0, 0.0, 0.0))))
    mesh.Curve(scenario.mesh.geometry_order)
    return mesh


def spreading_resistance(scenario: Scenario, conductivity: float, robins: Sequence[float | None] = (None,),
                         outer_radius: float | None = None) -> list[SpreadingResistance]:
    """V/I of the tip sphere at the scenario's mesh preset and element order, on one mesh, for each
    of ``robins``: None grounds the outer radius (default: the domain radius), a value R_ext
    [Ω·m²] puts the Robin condition there."""
    b = outer_radius or scenario.domain.si("radius_mm")
    a = scenario.catheter.si("diameter_mm") / 2
    mesh = sphere_in_ball_mesh(scenario, b)
    order = scenario.mesh.element_order
    grounded = (1 / a - 1 / b) / (4 * math.pi * conductivity)
    results = []
    for robin in robins:
        if robin is None:
            solver = PotentialSolver(mesh, order, "electrode", "outer", NO_BOUNDARY, external_resistance=1.0)
            exact = grounded
        else:
            solver = PotentialSolver(mesh, order, "electrode", NO_BOUNDARY, "outer", external_resistance=robin)
            exact = grounded + robin / (4 * math.pi * b * b)
        state = solver.solve_at_power(ng.CF(conductivity), 1.0)
        results.append(SpreadingResistance(state.impedance, exact, mesh.ne))
    return results
