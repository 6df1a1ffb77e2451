"""Convective heat transfer of the bioheat solver at a wall: laminar flow over a heated flat plate.

Steady 2D advection–diffusion with the pipeline's discretisation (``HeatSolver``: P1, SUPG and
the lagged shock capturing) and blood's properties, in a prescribed velocity field over a plate
held at T_w from x = 0 to L, the fluid entering at T_∞:

    ρc w·∇T − k ΔT = 0,   T = T_w on the plate, T = T_∞ at the inflow and the top,
    k∇T·n = 0 on the symmetry line upstream of the plate and at the outflow.

Two velocity fields, each with its analytic local Nusselt number Nu_x = q_w x / (k (T_w − T_∞)):
- ``blasius``: the laminar boundary layer, u = U f'(η), v = ½ √(νU/x) (η f' − f),
  η = y √(U/(νx)), f the Blasius solution (f''' + ½ f f'' = 0); Pohlhausen's
  Nu_x = 0.332 Re_x^½ Pr^⅓ (Pr ≳ 0.6) with Re_x = Ux/ν;
- ``slug``: u = U everywhere, the limit of a wall that slips (what a velocity without a
  tangential wall condition approaches in its first element layer); Nu_x = Pe_x^½ / √π
  = 0.564 Pe_x^½ with Pe_x = Ux/α.
The wall heat flux is the discrete reaction at the plate's dofs (the consistent flux), averaged
over windows away from the leading edge, where the boundary-layer solutions hold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import ngsolve as ng
import numpy as np
from netgen.meshing import BoundaryLayerParameters
from netgen.occ import Glue, OCCGeometry, WorkPlane, X, Y
from scipy.integrate import solve_bvp

from rfasim.config.schema import Scenario
from rfasim.geometry import names
from rfasim.physics.bioheat import HeatSolver
from rfasim.physics.electrothermal import heat_stabilisation

Profile = Literal["blasius", "slug"]

#: Pohlhausen's laminar flat-plate coefficient (Nu_x = C Re_x^½ Pr^⅓), e.g. Incropera eq. 7.23
POHLHAUSEN_COEFFICIENT = 0.332
#: the slug-flow (slipping wall) coefficient 1/√π (Nu_x = C Pe_x^½), Bejan, Convection Heat Transfer §3
SLUG_COEFFICIENT = 1.0 / math.sqrt(math.pi)
#: the similarity variable's range of the tabulated Blasius solution (f' = 1 to 1e-8 beyond it)
BLASIUS_ETA_MAX = 12.0
#: the prescribed field uses the Blasius solution at x ≥ this [m] (Re_x ≈ 4 for blood at 0.5 m/s)
#: and its x = BLASIUS_X_MIN_M profile before: the similarity solution's wall-normal velocity grows
#: as x^(−½) at the leading edge, where it does not hold (Re_x → 0), and element-mean SUPG weights
#: of the elements touching x = 0 made the wall flux downstream depend on their shape by up to 2x
BLASIUS_X_MIN_M = 2e-5


@dataclass(frozen=True)
class PlateGeometry:
    """The channel in mm: inflow at x = −upstream, plate on y = 0 from 0 to length, top at height."""

    length_mm: float = 10.0
    upstream_mm: float = 2.0
    height_mm: float = 3.0
    layer_mm: float = 1.0  # the refined wall layer: the thermal boundary layer is < 0.4 mm thick up to x = 10 mm


@dataclass(frozen=True)
class NusseltWindow:
    """The mean local Nusselt number over a window of the plate, measured and analytic."""

    x_from_mm: float
    x_to_mm: float
    measured: float
    expected: float

    @property
    def ratio(self) -> float:
        return self.measured / self.expected


def blasius_solution(points: int = 400) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """η, f(η), f'(η) of f''' + ½ f f'' = 0, f(0) = f'(0) = 0, f'(η_max) = 1 (scipy solve_bvp)."""
    eta = np.linspace(0.0, BLASIUS_ETA_MAX, points)

    def rhs(_, y):
        return np.vstack([y[1], y[2], -0.5 * y[0] * y[2]])

    def boundary(left, right):
        return np.array([left[0], left[1], right[1] - 1.0])

    guess = np.vstack([eta - 1.0 + np.exp(-eta), 1.0 - np.exp(-eta), np.exp(-eta)])
    solution = solve_bvp(rhs, boundary, eta, guess, tol=1e-10, max_nodes=100000)
    if not solution.success:
        raise RuntimeError(f"Blasius solution failed: {solution.message}")
    f, fprime, _ = solution.sol(eta)
    return eta, f, fprime


def _spline(eta: np.ndarray, values: np.ndarray) -> ng.BSpline:
    """A piecewise-linear NGSolve function of one variable through (eta, values)."""
    knots = [float(eta[0])] + [float(e) for e in eta] + [float(eta[-1])]
    return ng.BSpline(2, knots, [float(v) for v in values])


def velocity_field(profile: Profile, speed: float, viscosity: float) -> ng.CoefficientFunction:
    """The prescribed (u, v) [m/s]; upstream of the plate (x ≤ 0) uniform ``speed``."""
    if profile == "slug":
        return ng.CF((speed, 0.0))
    eta_table, f_table, fprime_table = blasius_solution()
    f_spline, fprime_spline = _spline(eta_table, f_table), _spline(eta_table, fprime_table)
    x_positive = ng.IfPos(ng.x - BLASIUS_X_MIN_M, ng.x, BLASIUS_X_MIN_M)
    eta = ng.y * ng.sqrt(speed / (viscosity * x_positive))
    inside = eta_table[-1] - eta
    f = ng.IfPos(inside, f_spline(eta), f_table[-1] + (eta - eta_table[-1]))
    fprime = ng.IfPos(inside, fprime_spline(eta), 1.0)
    u = ng.IfPos(ng.x, speed * fprime, speed)
    v = ng.IfPos(ng.x, 0.5 * ng.sqrt(viscosity * speed / x_positive) * (eta * fprime - f), 0.0)
    return ng.CF((u, v))


#: the element size above the wall layer [mm] (the pipeline's lesion zone at medium)
FAR_FIELD_H_MM = 0.6


def plate_mesh(h_mm: float, geometry: PlateGeometry = PlateGeometry(), wall_layers_mm: tuple[float, ...] = ()) -> ng.Mesh:
    """An unstructured triangle mesh of the channel (coordinates in m): element size ``h_mm`` in
    the wall layer (the strip 0 ≤ y ≤ ``geometry.layer_mm`` over the whole length, which holds the
    thermal boundary layer), at most FAR_FIELD_H_MM (or ``h_mm`` if larger) above it. With
    ``wall_layers_mm``, thin element layers of those thicknesses are grown from the plate (and the
    symmetry line upstream of it: netgen ends layers only on a boundary that leads into the fluid)
    and split into triangles, as the pipeline's mesh does at the tissue–blood interface
    (rfasim.geometry.meshing)."""
    mm = 1e-3
    g = geometry
    x0, x1, layer, height = -g.upstream_mm * mm, g.length_mm * mm, g.layer_mm * mm, g.height_mm * mm
    # one strip face whose bottom edge is split at the leading edge: no element edge along x = 0,
    # where the prescribed velocity jumps to the boundary layer's (singular) one
    strip = (WorkPlane().MoveTo(x0, 0.0).LineTo(0.0, 0.0, name="symmetry").LineTo(x1, 0.0, name="plate")
             .LineTo(x1, layer, name="outflow").LineTo(x0, layer).Close(name="inflow").Face())
    strip.maxh = h_mm * mm
    above = WorkPlane().MoveTo(x0, layer).Rectangle(x1 - x0, height - layer).Face()
    above.edges.Min(X).name = "inflow"
    above.edges.Max(X).name = "outflow"
    above.edges.Max(Y).name = "top"
    strip.name = above.name = names.BLOOD
    layers = ([BoundaryLayerParameters(boundary="plate|symmetry", thickness=[t * mm for t in wall_layers_mm], domain=names.BLOOD)]
              if wall_layers_mm else [])
    ngmesh = OCCGeometry(Glue([strip, above]), dim=2).GenerateMesh(maxh=max(h_mm, FAR_FIELD_H_MM) * mm, boundary_layers=layers)
    ngmesh.Split2Tets()
    return ng.Mesh(ngmesh)


def flat_plate_nusselt(
    scenario: Scenario, h_mm: float, profile: Profile, windows_mm: tuple[tuple[float, float], ...] = ((2.0, 4.0), (4.0, 6.0), (6.0, 8.0)),
    geometry: PlateGeometry = PlateGeometry(), wall_excess_k: float = 10.0, wall_layers_mm: tuple[float, ...] = (),
) -> list[NusseltWindow]:
    """The mean Nu_x over each window [mm] at mesh size ``h_mm``, against the analytic profile's.

    Blood's ρc, k (``materials.blood``), ν = μ/ρ and U (``flow``); the plate ``wall_excess_k``
    above T_∞ = body temperature. Constant properties, so three implicit Euler steps of 1e6 s
    give the steady state with the lagged shock capturing settled."""
    blood, flow = scenario.materials.blood, scenario.flow
    rho_c, k = blood.density * blood.specific_heat, blood.thermal_conductivity
    viscosity = flow.dynamic_viscosity / flow.density
    speed = flow.blood_velocity_m_s
    ambient = scenario.thermal.body_temperature_c
    mesh = plate_mesh(h_mm, geometry, wall_layers_mm)
    solver = HeatSolver(mesh, 1, "plate|inflow|top", lambda _: ng.CF(rho_c), lambda _: ng.CF(k),
                        velocity_field(profile, speed, viscosity), **heat_stabilisation(scenario.thermal))
    walls = mesh.BoundaryCF({"plate": ambient + wall_excess_k}, default=ambient)
    temperature = solver.new_field(ambient)
    for _ in range(3):
        temperature = solver.step(temperature, 1e6, 0.0, walls)
    heat_into_fluid = solver.reaction(temperature)  # W per metre of plate span, at each plate dof

    plate_dofs = np.zeros(solver.space.ndof, dtype=bool)
    for element in mesh.Elements(ng.BND):
        if element.mat == "plate":
            plate_dofs[[dof for dof in solver.space.GetDofNrs(element)]] = True
    x_of_dof = np.array([mesh.vertices[i].point[0] for i in range(mesh.nv)])
    diffusivity = k / rho_c
    results = []
    for x_from, x_to in windows_mm:
        inside = plate_dofs[: mesh.nv] & (x_of_dof >= x_from * 1e-3) & (x_of_dof <= x_to * 1e-3)
        indicator = ng.GridFunction(ng.H1(mesh, order=1))
        indicator.vec.FV().NumPy()[:] = inside.astype(float)
        weight = ng.Integrate(indicator, mesh, ng.BND, definedon=mesh.Boundaries("plate"))
        measured_flux = float(heat_into_fluid[: mesh.nv][inside].sum()) / weight  # W/m², the window's mean
        if profile == "blasius":
            coefficient = POHLHAUSEN_COEFFICIENT * (viscosity / diffusivity) ** (1 / 3) * math.sqrt(speed / viscosity)
        else:
            coefficient = SLUG_COEFFICIENT * math.sqrt(speed / diffusivity)
        # q(x) = k ΔT C / √x for both profiles (Nu_x = C √x); its window mean with the same weights
        exact_flux = k * wall_excess_k * coefficient / ng.sqrt(ng.IfPos(ng.x, ng.x, 1e-9))
        expected_flux = ng.Integrate(exact_flux * indicator, mesh, ng.BND, definedon=mesh.Boundaries("plate"), order=8) / weight
        # as Nusselt numbers at the window's centre, where Nu_x = C √x
        centre = 0.5 * (x_from + x_to) * 1e-3
        to_nusselt = centre / (k * wall_excess_k)
        results.append(NusseltWindow(x_from, x_to, measured_flux * to_nusselt, expected_flux * to_nusselt))
    return results
