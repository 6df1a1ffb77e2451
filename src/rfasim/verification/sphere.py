"""Convective heat transfer at a curved wall: a heated sphere in a uniform stream of blood.

The tip sphere (diameter d, the catheter's ``diameter_mm``) held at T_w in a box channel of
blood entering at T_∞ with speed U (``flow.blood_velocity_m_s``), with the pipeline's two flow
stages and its heat discretisation:

1. flow: the pipeline's momentum solver (``StabilisedNavierStokes``: P1/P1 SUPG/PSPG/LSIC,
   implicit Euler, the time mean of the scenario's flow window, ``pipeline.flow_settings``),
   then the divergence-free velocity that advects heat (RT0 or BDM1, ``DivergenceFreeProjection``):

       ∂u/∂t + (u·∇)u − ν Δu + ∇p = 0,  div u = 0   in the fluid,
       u = (U, 0, 0) on the inflow face and on the four lateral faces (a wall moving with the
       free stream: the flow solver has no slip condition), u = 0 on the sphere,
       ν ∂u/∂n − p n = 0 on the outflow face (do-nothing);

2. heat: the steady advection–diffusion equation with ``HeatSolver`` (P1, SUPG, the lagged
   shock capturing; blood's ρc and k) in the projected velocity w:

       ρc w·∇T − k ΔT = 0,   T = T_w on the sphere, T = T_∞ on the inflow face,
       k∇T·n = 0 on the lateral and outflow faces.

The heat leaving the sphere, Q, is the discrete reaction at the sphere's dofs (the consistent
flux, as in rfasim.verification.convection), and the mean Nusselt number

    Nu = Q d / (k A (T_w − T_∞)),   A = π d²,

is compared with Whitaker's correlation for a sphere (Whitaker 1972, AIChE J. 18:361; also
Incropera, Fundamentals of Heat and Mass Transfer, eq. 7.56), constant properties
((μ/μ_s)^¼ = 1):

    Nu = 2 + (0.4 Re^½ + 0.06 Re^⅔) Pr^0.4,   Re = ρUd/μ,  Pr = μc/k
    (valid for 0.71 ≤ Pr ≤ 380, 3.5 ≤ Re ≤ 7.6·10⁴; its data scatter by about ±30 %).

The heat discretisation alone is checked in Stokes' creeping flow past the sphere (no-slip,
analytic), against Acrivos & Goddard's high-Péclet asymptote (J. Fluid Mech. 23:273, 1965)

    Nu = 0.991 Pe^⅓ + 0.922,   Pe = ρcUd/k,

which separates the heat scheme's error from the flow's.

The mesh is the pipeline's around the electrode (rfasim.geometry.meshing: the preset's electrode
size on the sphere, its lesion-zone size within the zone radius, far-field size and grading,
curved to the geometry order), optionally with the pipeline's wall layers on the sphere
(rfasim.geometry.layers).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import ngsolve as ng
import numpy as np
from netgen.occ import Box, OCCGeometry, Pnt, Sphere, X

from rfasim.config.schema import Scenario
from rfasim.geometry import names
from rfasim.geometry.layers import curved_with_wall_layers
from rfasim.geometry.meshing import meshing_parameters, refine_walls, resolution_of, wall_layer_thicknesses
from rfasim.physics.bioheat import HeatSolver
from rfasim.physics.electrothermal import heat_stabilisation
from rfasim.physics.flow import DivergenceFreeProjection, FlowSolverSettings, StabilisedNavierStokes, transient_linear_solver

#: Whitaker's sphere correlation Nu = 2 + (A Re^½ + B Re^⅔) Pr^C (Whitaker 1972; Incropera eq. 7.56)
WHITAKER_CONDUCTION = 2.0
WHITAKER_A = 0.4
WHITAKER_B = 0.06
WHITAKER_PRANDTL_EXPONENT = 0.4
#: Acrivos & Goddard's creeping-flow sphere Nu = A Pe^⅓ + B (J. Fluid Mech. 23:273, 1965)
ACRIVOS_GODDARD_A = 0.991
ACRIVOS_GODDARD_B = 0.922
#: the channel in sphere diameters: inflow face upstream of the centre, outflow face downstream,
#: lateral faces (square cross-section) from the centre
UPSTREAM_D = 3.0
DOWNSTREAM_D = 8.0
LATERAL_D = 3.0
#: the sphere above the inflow temperature [K] (the answer is linear in it)
WALL_EXCESS_K = 10.0
#: implicit-Euler steps of STEADY_STEP_S for the steady temperature (constant properties: one
#: step is the steady state, the others let the lagged shock capturing settle)
STEADY_STEPS = 5
STEADY_STEP_S = 1e6
FLUID = names.BLOOD


def whitaker_nusselt(reynolds: float, prandtl: float) -> float:
    """Whitaker's mean Nusselt number of a sphere, constant properties."""
    return WHITAKER_CONDUCTION + (WHITAKER_A * reynolds**0.5 + WHITAKER_B * reynolds ** (2 / 3)) * prandtl**WHITAKER_PRANDTL_EXPONENT


def acrivos_goddard_nusselt(peclet: float) -> float:
    """Acrivos & Goddard's mean Nusselt number of a sphere in Stokes flow, Pe ≫ 1."""
    return ACRIVOS_GODDARD_A * peclet ** (1 / 3) + ACRIVOS_GODDARD_B


def stokes_velocity(scenario: Scenario) -> ng.CoefficientFunction:
    """Stokes' creeping flow past the sphere of radius a (centre at the origin), stream U along +x:
    u = U e_x − (3a/4) U (e_x/r + x r/r³) − (a³/4) U (e_x/r³ − 3 x r/r⁵) (zero on the sphere)."""
    a = scenario.catheter.si("diameter_mm") / 2
    speed = scenario.flow.blood_velocity_m_s
    x, y, z = ng.x, ng.y, ng.z
    r = ng.sqrt(x * x + y * y + z * z)
    position, axis = ng.CF((x, y, z)), ng.CF((1.0, 0.0, 0.0))
    return speed * (axis - (3 * a / 4) * (axis / r + x * position / r**3) - (a**3 / 4) * (axis / r**3 - 3 * x * position / r**5))


def peclet_number(scenario: Scenario) -> float:
    """Pe = ρcUd/k of blood."""
    blood = scenario.materials.blood
    return blood.density * blood.specific_heat * scenario.flow.blood_velocity_m_s * scenario.catheter.si("diameter_mm") / blood.thermal_conductivity


def flow_numbers(scenario: Scenario) -> tuple[float, float]:
    """Re = ρUd/μ (flow section) and Pr = μc/k (μ of the flow section, c and k of blood)."""
    f, blood = scenario.flow, scenario.materials.blood
    d = scenario.catheter.si("diameter_mm")
    return f.density * f.blood_velocity_m_s * d / f.dynamic_viscosity, f.dynamic_viscosity * blood.specific_heat / blood.thermal_conductivity


def sphere_mesh(scenario: Scenario, wall_layers: bool | None = None) -> ng.Mesh:
    """The channel minus the sphere (centre at the origin, flow along +x), meshed with the
    scenario's preset; wall layers of :func:`wall_layer_thicknesses` on the sphere when
    ``wall_layers`` (default: when ``mesh.wall_layer_count`` > 0), and the fluid at the sphere
    bisected ``mesh.wall_refinement_levels`` times as the pipeline's at the washed walls."""
    resolution = resolution_of(scenario)
    d = scenario.catheter.si("diameter_mm")
    thicknesses = wall_layer_thicknesses(scenario)
    wall_layers = bool(thicknesses) if wall_layers is None else wall_layers
    box = Box(Pnt(-UPSTREAM_D * d, -LATERAL_D * d, -LATERAL_D * d), Pnt(DOWNSTREAM_D * d, LATERAL_D * d, LATERAL_D * d))
    box.faces.name = "lateral"
    box.faces.Min(X).name = "inflow"
    box.faces.Max(X).name = "outflow"
    ball = Sphere(Pnt(0, 0, 0), d / 2)
    ball.faces.name = "sphere"
    ball.faces.maxh = resolution.electrode_h_mm * 1e-3
    body = box - ball
    body.solids.name = FLUID
    ngmesh = OCCGeometry(body).GenerateMesh(meshing_parameters(resolution, (0.0, 0.0, 0.0)))
    if wall_layers:
        ngmesh, _, _ = curved_with_wall_layers(ngmesh, ("sphere",), FLUID, thicknesses, (0.0, 0.0, 0.0),
                                               scenario.mesh.si("wall_layer_radius_mm"), scenario.mesh.geometry_order)
    mesh = ng.Mesh(ngmesh)
    refine_walls(mesh, scenario, (0.0, 0.0, 0.0), walls=("sphere",), fluid=FLUID)
    mesh.Curve(scenario.mesh.geometry_order)
    return mesh


def _boundary_face_dofs(mesh: ng.Mesh, space: ng.FESpace, boundary: str) -> list[int]:
    return [d for el in mesh.Elements(ng.BND) if el.mat == boundary
            for d in space.GetDofNrs(ng.NodeId(ng.FACE, el.faces[0].nr))]


@dataclass
class SphereFlow:
    velocity: ng.GridFunction  # RT0 or BDM1, the time mean projected (advects heat)
    velocity_h1: ng.GridFunction  # the P1 time mean
    diagnostics: dict[str, float] = field(default_factory=dict)


def sphere_flow(mesh: ng.Mesh, scenario: Scenario, settings: FlowSolverSettings) -> SphereFlow:
    """The time-mean flow of the scenario's fixed window (``settings.mode = "transient_mean"``:
    ``steps``, the last ``average_steps`` averaged; the pipeline's development steps and settling
    rule need the catheter's flow probes and are not used here) from the uniform stream, with the pipeline's linear solver (SuperLU reused as GMRes
    preconditioner), then its divergence-free velocity (settings.projection_order: RT0 or BDM1)
    with the inflow face's flux prescribed."""
    f = scenario.flow
    speed = f.blood_velocity_m_s
    start = time.perf_counter()
    ns = StabilisedNavierStokes(mesh, f.dynamic_viscosity / f.density, "inflow|lateral|sphere", FLUID, order=1,
                                settings=settings)
    stream = ng.CF((speed, 0.0, 0.0))
    ns.boundary.components[0].Set(stream, ng.BND, definedon=mesh.Boundaries("inflow|lateral"))
    guess = ng.GridFunction(ns.space)
    guess.components[0].Set(stream)
    fixed = ns.fixed_dofs()
    guess.vec.FV().NumPy()[fixed] = ns.boundary.vec.FV().NumPy()[fixed]
    linear = transient_linear_solver(ns.freedofs, settings, ns.velocity_dofs())
    if settings.mode == "transient_mean":
        info = ns.transient(settings.time_step_s, settings.steps, initial=guess, average_steps=settings.average_steps,
                            linear=linear)
    else:
        info = ns.steady(guess)
    momentum_s = time.perf_counter() - start

    projection_start = time.perf_counter()
    flux_space = ng.HDiv(mesh, order=0, RT=True, definedon=FLUID)
    uniform = ng.GridFunction(flux_space)
    uniform.Set(stream, ng.BND, definedon=mesh.Boundaries("inflow"))
    fluxes = {d: uniform.vec[d] for d in _boundary_face_dofs(mesh, flux_space, "inflow")}
    velocity = DivergenceFreeProjection(mesh, "sphere|lateral", FLUID, order=settings.projection_order)(
        ns.state.components[0], fluxes)
    velocity_h1 = ng.GridFunction(ns.space.components[0], "velocity_p1")
    velocity_h1.vec.data = ns.state.components[0].vec
    n = ng.specialcf.normal(3)
    diagnostics = {
        **{k: float(v) for k, v in info.items()},
        "momentum_dofs": float(ns.space.ndof),
        "momentum_wall_s": momentum_s,
        "projection_wall_s": time.perf_counter() - projection_start,
        "inflow_m3_s": -float(ng.Integrate(velocity * n, mesh, ng.BND, definedon=mesh.Boundaries("inflow"))),
        "outflow_m3_s": float(ng.Integrate(velocity * n, mesh, ng.BND, definedon=mesh.Boundaries("outflow"))),
    }
    drag_start = time.perf_counter()
    frontal_area = math.pi * scenario.catheter.si("diameter_mm") ** 2 / 4
    diagnostics["drag_coefficient"] = float(ns.boundary_force("sphere")[0]) / (0.5 * speed**2 * frontal_area)
    diagnostics["drag_wall_s"] = time.perf_counter() - drag_start
    return SphereFlow(velocity, velocity_h1, diagnostics)


@dataclass(frozen=True)
class SphereNusselt:
    measured: float
    expected: float
    reynolds: float
    prandtl: float
    history: tuple[float, ...]  # Nu after each steady step (the lagged shock capturing settling)
    #: the same Nu from the enthalpy leaving through the outflow face, ρc ∫ (w·n)(T − T_∞) ds
    #: (equal to the wall's in the continuum: no flux through the lateral faces)
    outflow_measured: float
    wall_s: float

    @property
    def ratio(self) -> float:
        return self.measured / self.expected


def sphere_nusselt(mesh: ng.Mesh, velocity: ng.CoefficientFunction, scenario: Scenario,
                   expected: float | None = None) -> SphereNusselt:
    """Nu of the sphere in ``velocity`` with the scenario's shock capturing, against ``expected``
    (default: Whitaker's, for the scenario's Navier–Stokes flow)."""
    start = time.perf_counter()
    blood, thermal = scenario.materials.blood, scenario.thermal
    rho_c, k = blood.density * blood.specific_heat, blood.thermal_conductivity
    ambient = thermal.body_temperature_c
    d = scenario.catheter.si("diameter_mm")
    solver = HeatSolver(mesh, scenario.mesh.element_order, "sphere|inflow", lambda _: ng.CF(rho_c), lambda _: ng.CF(k),
                        velocity, **heat_stabilisation(thermal))
    walls = mesh.BoundaryCF({"sphere": ambient + WALL_EXCESS_K}, default=ambient)
    sphere_dofs = np.zeros(solver.space.ndof, dtype=bool)
    for element in mesh.Elements(ng.BND):
        if element.mat == "sphere":
            sphere_dofs[list(solver.space.GetDofNrs(element))] = True
    temperature = solver.new_field(ambient)
    history = []
    for _ in range(STEADY_STEPS):
        temperature = solver.step(temperature, STEADY_STEP_S, 0.0, walls)
        heat = float(solver.reaction(temperature)[sphere_dofs].sum())  # W out of the sphere into the fluid
        history.append(heat * d / (k * math.pi * d**2 * WALL_EXCESS_K))
    n = ng.specialcf.normal(3)
    enthalpy = rho_c * ng.Integrate((velocity * n) * (temperature - ambient), mesh, ng.BND, definedon=mesh.Boundaries("outflow"))
    to_nusselt = d / (k * math.pi * d**2 * WALL_EXCESS_K)
    reynolds, prandtl = flow_numbers(scenario)
    expected = whitaker_nusselt(reynolds, prandtl) if expected is None else expected
    return SphereNusselt(history[-1], expected, reynolds, prandtl, tuple(history),
                         float(enthalpy) * to_nusselt, time.perf_counter() - start)


@dataclass(frozen=True)
class SphereVariant:
    """One mesh of the study: its flow, and Nu for each shock-capturing strength."""

    resolution: str
    electrode_h_mm: float
    wall_layers: int
    wall_refinement_levels: int
    elements: int
    vertices: int
    flow: dict[str, float]
    results: dict[str, SphereNusselt]  # by thermal.shock_capturing_region
    mesh_s: float
    flow_s: float


def heated_sphere(scenario: Scenario, shock_capturing_regions: tuple[str, ...] = ("fluid", "channel")) -> SphereVariant:
    """Mesh (the scenario's resolution and mesh.wall_layer_count), the time-mean flow of the
    scenario's first flow phase (``pipeline.flow_settings``), and Nu for each
    thermal.shock_capturing_region (the sphere's fluid is blood: "fluid" has the scenario's shock
    capturing in it, "channel" none). Call inside ``ng.TaskManager()``."""
    from rfasim.pipeline import flow_settings

    start = time.perf_counter()
    mesh = sphere_mesh(scenario)
    mesh_s = time.perf_counter() - start
    flow = sphere_flow(mesh, scenario, flow_settings(scenario, later_phase=False))
    flow_s = time.perf_counter() - start - mesh_s
    results = {}
    for region in shock_capturing_regions:
        settings = scenario.model_copy(update={"thermal": scenario.thermal.model_copy(update={"shock_capturing_region": region})})
        results[region] = sphere_nusselt(mesh, flow.velocity, settings)
    return SphereVariant(scenario.mesh.resolution, resolution_of(scenario).electrode_h_mm, scenario.mesh.wall_layer_count,
                         scenario.mesh.wall_refinement_levels, mesh.ne, mesh.nv, flow.diagnostics, results, mesh_s, flow_s)
