"""The verification items of docs/validation.md: each returns measured-versus-expected rows.

Criteria: "at least" passes when measured ≥ expected − tolerance (convergence rates, which may
exceed the theoretical order); "at most" when measured ≤ expected + tolerance (an error band);
"within" when |measured − expected| ≤ tolerance; "within relative" when
|measured − expected| ≤ tolerance · |expected|. A non-finite measurement never passes.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import ngsolve as ng
import numpy as np

from rfasim.verification.mms import Convergence, convergence, heat_error, potential_error


@dataclass(frozen=True)
class Check:
    """One measured quantity beside its expected value."""

    section: str
    quantity: str
    measured: float
    expected: float
    tolerance: float
    criterion: str  # "at least" | "at most" | "within" | "within relative"
    unit: str = ""
    source: str = ""  # where the expected value comes from

    @property
    def passed(self) -> bool:
        if not math.isfinite(self.measured):
            return False
        if self.criterion == "at least":
            return self.measured >= self.expected - self.tolerance
        if self.criterion == "at most":
            return self.measured <= self.expected + self.tolerance
        if self.criterion == "within":
            return abs(self.measured - self.expected) <= self.tolerance
        if self.criterion == "within relative":
            return abs(self.measured - self.expected) <= self.tolerance * abs(self.expected)
        raise ValueError(f"unknown criterion {self.criterion!r}")

    def row(self) -> dict:
        numbers = {name: float(getattr(self, name)) for name in ("measured", "expected", "tolerance")}
        return asdict(self) | numbers | {"passed": bool(self.passed)}


#: mesh sizes of the manufactured-solution studies per element order (unit cube)
MMS_SIZES = {1: (0.4, 0.2, 0.1), 2: (0.5, 0.25, 0.125)}
#: how far below the theoretical order an observed rate may fall on these pre-asymptotic meshes
L2_RATE_SLACK = 0.25
H1_RATE_SLACK = 0.2


def rate_checks(section: str, study: Convergence, source: str) -> list[Check]:
    """The last-pair L2 and H1 rates of ``study`` against p + 1 and p."""
    p, ndofs = study.order, study.ndofs
    span = f"P{p}, ndof {ndofs[-2]} → {ndofs[-1]}"
    return [
        Check(section, f"L2 rate, {span}", float(study.l2_rates[-1]), p + 1, L2_RATE_SLACK, "at least", "", source),
        Check(section, f"H1 rate, {span}", float(study.h1_rates[-1]), p, H1_RATE_SLACK, "at least", "", source),
    ]


def potential_convergence() -> list[Check]:
    """Potential solver on the unit cube, manufactured solution φ* = sin(πx) cos(πy/2) eᶻ + 1
    with σ = 1 + x² + yz/2, Dirichlet faces (driven, ground) and Robin faces (R = 0.5 Ω·m²),
    P1 and P2 on three meshes each: the L2 error must fall at order p + 1 and the H1 error at
    order p (rates of the last mesh pair)."""
    section = "Electric potential: manufactured solution"
    return [check for p in (1, 2)
            for check in rate_checks(section, convergence(potential_error, MMS_SIZES[p], p), "a priori FEM estimate")]


def heat_convergence() -> list[Check]:
    """Bioheat solver on the unit cube, manufactured solution T* = (1 + t) sin(πx) cos(πy/2) eᶻ
    (implicit Euler is exact in time for it), ρc = 2, k = 1 + x² + yz/2, without and with the
    wind w = (1, 0.5, 0) (SUPG on), P1 and P2 on three meshes each: L2
    order p + 1, H1 order p."""
    checks = []
    for advected in (False, True):
        section = f"Heat: manufactured solution, {'advection–diffusion (SUPG)' if advected else 'diffusion'}"
        for p in (1, 2):
            study = convergence(heat_error, MMS_SIZES[p], p, advected=advected)
            checks += rate_checks(section, study, "a priori FEM estimate")
    return checks


#: k scale of the advection-dominated manufactured solution (cell Péclet ~10²–10³), and the
#: L2 order SUPG promises there: p + ½ (Johnson, Nävert & Pitkäranta 1984)
ADVECTION_DOMINATED_DIFFUSIVITY = 1e-3
ADVECTION_DOMINATED_STEPS, ADVECTION_DOMINATED_DT = 4, 1e3
SUPG_L2_ORDER_GAIN = 0.5


def heat_advection_dominated() -> list[Check]:
    """The steady heat MMS T* = sin(πx) cos(πy/2) eᶻ with the wind w = (1, 0.5, 0) and k scaled
    by 1e-3, so that advection dominates (cell Péclet 10²–10³) and the stabilisation acts
    (four implicit Euler steps of 1000: the steady state): SUPG alone, and SUPG with the lagged
    crosswind term at the configured β in its two forms (advective, residual), P1 and P2 on
    three meshes each; the L2 error must fall at least at order p + ½ (the SUPG estimate; the
    crosswind term is held to the same rate)."""
    from rfasim.config import build_scenario

    beta = build_scenario().thermal.shock_capturing
    checks = []
    for shock_capturing, form, label in ((0.0, "advective", "SUPG"), (beta, "advective", f"SUPG + advective crosswind β = {beta:g}"),
                                         (beta, "residual", f"SUPG + residual crosswind β = {beta:g}")):
        section = f"Heat: advection-dominated manufactured solution (k × {ADVECTION_DOMINATED_DIFFUSIVITY:g}), {label}"
        for p in (1, 2):
            study = convergence(heat_error, MMS_SIZES[p], p, advected=True, diffusivity_scale=ADVECTION_DOMINATED_DIFFUSIVITY,
                                shock_capturing=shock_capturing, shock_capturing_form=form, steady=True,
                                steps=ADVECTION_DOMINATED_STEPS, dt=ADVECTION_DOMINATED_DT)
            span = f"P{p}, ndof {study.ndofs[-2]} → {study.ndofs[-1]} (L2 errors {' / '.join(f'{e:.3g}' for e in study.l2)})"
            checks.append(Check(section, f"L2 rate, {span}", float(study.l2_rates[-1]), p + SUPG_L2_ORDER_GAIN,
                                L2_RATE_SLACK, "at least", "", "SUPG estimate O(h^(p+½))"))
    return checks


#: the time steps of the time-accuracy study, and how far its observed order may be from 1
TIME_STEPS = (0.2, 0.1, 0.05)
TIME_ORDER_SLACK = 0.1


def heat_time_convergence() -> list[Check]:
    """Bioheat solver in time: T* = 1 + e^(−t) sin(πx) cos(πy/2) eᶻ on the unit cube to t = 1, with
    temperature-dependent ρc = 2 (1 + 0.3 T) and k = (1 + x² + yz/2)(1 + 0.5 T), lagged at Tⁿ as in
    the pipeline; P3 on a fixed mesh (h 0.2), Δt = 0.2, 0.1, 0.05: implicit Euler with lagged
    coefficients is first order, so the L2 error at t = 1 must fall at order 1 ± 0.1."""
    from rfasim.verification.mms import heat_time_error, observed_orders

    errs = [heat_time_error(dt) for dt in TIME_STEPS]
    observed = observed_orders(TIME_STEPS, errs)
    section = "Heat: manufactured solution in time (temperature-dependent ρc and k)"
    levels = " / ".join(f"{e:.3g}" for e in errs)
    return [Check(section, f"order in Δt, {TIME_STEPS[-2]:g} → {TIME_STEPS[-1]:g} (L2 errors {levels})",
                  float(observed[-1]), 1.0, TIME_ORDER_SLACK, "within", "", "implicit Euler, lagged coefficients: order 1")]


def energy_balance() -> list[Check]:
    """Insulated cube, tissue properties: each step stores exactly what the source injects,
    ∫ρc(Tⁿ)(Tⁿ⁺¹ − Tⁿ) = Δt ∫q (q linear, so the quadrature is exact)."""
    from rfasim.config import build_scenario
    from rfasim.materials.tissue import Tissue
    from rfasim.physics.bioheat import HeatSolver
    from rfasim.verification.mms import cube_mesh

    mesh = cube_mesh(0.3)
    tissue = Tissue(build_scenario().materials.tissue, 37.0)
    solver = HeatSolver(mesh, 1, "", tissue.heat_capacity, tissue.thermal_conductivity)
    source = 1e6 * (ng.x + 0.5)
    dt = 2.0
    injected = dt * ng.Integrate(source, mesh)
    temperature = solver.new_field(37.0)
    worst = 0.0
    for _ in range(3):
        following = solver.step(temperature, dt, source, ng.CF(37.0))
        stored = ng.Integrate(tissue.heat_capacity(temperature) * (following - temperature), mesh, order=6)
        worst = max(worst, abs(stored / injected - 1))
        temperature = following
    return [Check("Heat: energy balance (insulated, 3 steps)", "max |stored / injected − 1|", worst, 0.0, 1e-8,
                  "within", "", "implicit Euler conserves energy exactly")]


def coarse_scenario(**sections):
    """The coarse default scenario at the prescribed indentation, still blood, no wall layers
    (still blood has no thermal boundary layer for them to resolve), plus overrides; the
    generator's cut-offs are off (in still blood the thermistor reads the unirrigated
    electrode, tens of kelvin above an irrigated one's: they would end most of these runs)."""
    from rfasim.config import build_scenario

    overrides = {"mesh": {"resolution": "coarse", "wall_layer_count": 0}, "placement": {"method": "prescribed"}, "flow": {"model": "still"},
                 "protocol": {"generator_cutoffs": False}}
    for name, values in sections.items():
        overrides[name] = overrides.get(name, {}) | values
    return build_scenario(overrides=overrides)


def power_balance_checks(problem, scenario) -> list[Check]:
    """For an :class:`~rfasim.physics.electrothermal.ElectroThermal` ``problem`` at body
    temperature: the constant-power scaling delivers P, which splits into Joule heat in the
    domain and the external resistance's share (∫σ|∇φ|² + ∫φ²/R = P); Kirchhoff: the electrode
    current leaves through ground and the Robin boundary; V·I = P."""
    solver = problem.potential
    sigma = problem.conductivity(problem.heat.new_field(scenario.thermal.body_temperature_c))
    state = solver.solve_at_power(sigma, scenario.protocol.power_w)
    to_ground = solver.ground_current(sigma, state.potential)
    through_robin = ng.Integrate(state.potential / solver.external_resistance, problem.mesh, ng.BND, definedon=solver.robin)
    section = "Electric potential: power and current balance (coarse catheter mesh, 37 °C)"
    power = scenario.protocol.power_w
    return [
        Check(section, "Joule + external power", state.power_volume + state.power_external, power, 1e-3,
              "within relative", "W", "constant-power constraint (paper §2.4)"),
        Check(section, "external share of the power", state.power_external / power, 0.0, 0.0, "at least", "",
              "R > 0 dissipates"),
        Check(section, "(ground + Robin current) / electrode current", (to_ground + through_robin) / state.current, 1.0,
              1e-6, "within", "", "Kirchhoff (charge conservation)"),
        Check(section, "ground current / electrode current", to_ground / state.current, 0.0, 1e-6, "within", "",
              "the board insulates (σ = 1e-10 S/m): the current leaves through Γout"),
        Check(section, "V · I (I from the discrete reaction at the electrode)", state.voltage * state.current, power,
              1e-6, "within relative", "W", "P = ΦᵀAΦ = V·I when the free-dof residual vanishes"),
    ]


def power_balance() -> list[Check]:
    """The electric problem on the coarse default catheter mesh at body temperature (37 °C): the
    constant-power scaling must deliver P = 30 W, split into Joule heat in the domain and the
    external resistance's share (∫σ|∇φ|² dV + ∫φ²/R dS = P); the electrode current must leave
    through ground and the Robin boundary (Kirchhoff), practically all through the Robin one
    since the board insulates; and the electrode's V·I equals P."""
    from rfasim.geometry.meshing import generate_mesh
    from rfasim.physics.electrothermal import ElectroThermal

    scenario = coarse_scenario()
    return power_balance_checks(ElectroThermal(generate_mesh(scenario).mesh, scenario), scenario)


def mass_balance_checks(diagnostics: dict, rate: float, space: str = "RT0") -> list[Check]:
    """The divergence-free advecting velocity (``space``: RT0 or BDM1) makes the pore outflow
    equal the set irrigation rate [mL/min] and the chamber's outflow equal its inflow (flow
    diagnostics of one phase)."""
    section = f"Blood flow: mass balance at {rate:g} mL/min (coarse catheter mesh, {space} advecting velocity)"
    return [
        Check(section, "pore outflow", diagnostics["irrigation_flux_ml_min"], rate, 0.01, "within relative", "mL/min",
              "set irrigation rate (paper §2.6); tolerance of issue 4"),
        Check(section, "(outflow − inflow) / inflow", diagnostics["mass_imbalance"], 0.0, 1e-3, "within", "",
              "incompressibility; tolerance of issue 4"),
    ]


def mass_balance() -> list[Check]:
    """Blood flow with saline irrigation at 17 and 2 mL/min on the coarse catheter mesh (3 Picard
    steps: mass conservation comes from the divergence-free RT0 or BDM1 velocity, not from
    converging the momentum): the pore outflow must equal the set irrigation rate and the
    chamber's outflow its inflow."""
    from rfasim.geometry.meshing import generate_mesh
    from rfasim.physics.flow import FlowSolverSettings, solve_flow
    from rfasim.physics.flow.projection import ADVECTING_SPACE_ORDERS

    scenario = coarse_scenario()
    meshed = generate_mesh(scenario)
    return [check for space, order in ADVECTING_SPACE_ORDERS.items() for rate in (17.0, 2.0)
            for check in mass_balance_checks(solve_flow(meshed.mesh, scenario, meshed, rate, settings=FlowSolverSettings(
                max_iterations=3, projection_order=order)).diagnostics, rate, space)]


def hertz_contact() -> list[Check]:
    """Rigid sphere (7 Fr tip) on a thick, nearly incompressible block of the Costa law in its
    small-strain limit (isotropic b = 0.1: μ = C b = 10.3 kPa, K = 2κ = 1 MPa, ν = 0.4949):
    Hertz F = (4/3) E* √R δ^{3/2}, E* = 2μ/(1 − ν), at δ/R = 0.03 and 0.06, and the exponent."""
    from rfasim.materials.costa import CostaCoefficients, CostaLaw
    from rfasim.physics.contact import ContactSettings, ContactSolver

    radius, thickness = 2.33e-3 / 2, 20e-3
    mu, bulk = 10.3e3, 1e6
    law = CostaLaw(stiffness=mu / 0.1, bulk_modulus=bulk / 2, b=CostaCoefficients.isotropic(0.1))
    nu = (3 * bulk - 2 * mu) / (2 * (3 * bulk + mu))
    e_star = 2 * mu / (1 - nu)
    settings = ContactSettings(
        push_direction="vertical", block_radius_mm=20.0, contact_h_mm=0.08, refine_indentation_mm=0.07,
        refine_margin_mm=0.02, refine_depth_mm=0.0, max_h_mm=5.0, grading=0.4, penalty_factor=300.0,
    )
    solver = ContactSolver(law, radius, 0.0, thickness, 40e-3, settings)
    section = "Contact: Hertz limit (sphere on a thick block, small strain)"
    checks, forces, depths = [], [], []
    for ratio in (0.03, 0.06):
        delta = ratio * radius
        state = solver.solve_displacement(delta)
        hertz = 4 / 3 * e_star * math.sqrt(radius) * delta**1.5
        force = state.force if state.converged else math.nan
        checks += [
            Check(section, f"force at δ/R = {ratio}", force * 1e3, hertz * 1e3, 0.05, "within relative", "mN",
                  "Hertz (finite thickness ~1.5 %, Dimitriadis 2002)"),
            Check(section, f"contact area at δ/R = {ratio}", state.contact_area * 1e6, math.pi * radius * delta * 1e6,
                  0.2, "within relative", "mm²", "Hertz a² = Rδ (the 1 µm gap tolerance widens the patch)"),
        ]
        forces.append(force)
        depths.append(delta)
    exponent = math.log(forces[1] / forces[0]) / math.log(depths[1] / depths[0])
    checks.append(Check(section, "exponent of F(δ)", exponent, 1.5, 0.1, "within", "", "Hertz F ∝ δ^{3/2}"))
    return checks


def tilted_lesion_reference() -> list[Check]:
    """The lesion metrics at tilt against closed forms: a rotated, offset ellipsoid (semi-axes
    3.6 / 2.4 / 2.0 mm, the long axis tilted 35° in the xz-plane, centred at (1.0, −0.5, −3.5) mm)
    interpolated in P1 on a structured box of 0.25 mm cubes (rfasim.verification.lesion_reference):
    V = 4/3 π a b c, D = −z₀ + h_z, W = 2 max(√(a² cos²θ + c² sin²θ), b), and the deepest point
    off the centre by (a² − c²) sinθ cosθ / h_z. V, D, W within 1 %, the offset within a quarter
    of the flat bottom's cells (0.3 mm)."""
    from rfasim.verification.lesion_reference import TiltedEllipsoid, measured_tilted_ellipsoid

    ellipsoid = TiltedEllipsoid()
    exact, got = ellipsoid.exact(), measured_tilted_ellipsoid(ellipsoid)
    section = "Lesion metrics: rotated, offset ellipsoid (a tilted lesion)"
    source = "closed form (rfasim.verification.lesion_reference)"
    checks = [Check(section, name, got[name] * scale, exact[name] * scale, 0.01, "within relative", unit, source)
              for name, scale, unit in (("volume", 1e9, "mm³"), ("depth", 1e3, "mm"), ("width", 1e3, "mm"))]
    checks.append(Check(section, "x offset of the deepest point from the centre", got["deepest_offset"] * 1e3,
                        exact["deepest_offset"] * 1e3, 0.3, "within", "mm", source))
    return checks


#: the tilt and force of the force-control item: the study's most tilted angle, the calibration force
FORCE_CONTROL_ANGLE_DEG = 60.0
FORCE_CONTROL_GRAMS = 10.0
#: how far from the vertical the resultant may point (a tenth of the tilt), and the matching
#: tolerance of its component along the axis (cos 55° − cos 60° ≈ 0.074)
RESULTANT_TILT_LIMIT_DEG = 5.0
RESULTANT_RATIO_TOLERANCE = 0.075


def force_control_at_tilt() -> list[Check]:
    """Force control at 60°, 10 g, for each force component (contact.force_component), coarse
    patch (contact_h 0.6 mm, the suite's), the default material and push along the axis: the
    controlled force meets the target within 1 %; the frictionless reaction is normal to the
    indented tissue, so the resultant points close to the vertical (its tilt at most 5°, a tenth
    of the catheter's) and its component along the tilted axis is cos 60° = 0.5 of its magnitude
    within 0.075; magnitude control indents less than push control (at most 0.85 of its δ)."""
    from dataclasses import replace as replaced

    from rfasim.config import build_scenario
    from rfasim.physics.contact import GRAM_FORCE, ContactSettings, solver_for

    scenario = build_scenario(overrides={"placement": {"angle_deg": FORCE_CONTROL_ANGLE_DEG}})
    base = ContactSettings(contact_h_mm=0.6, block_radius_mm=10.0)
    section = f"Contact: force control at {FORCE_CONTROL_ANGLE_DEG:g}°, {FORCE_CONTROL_GRAMS:g} g (coarse patch)"
    checks, indentation = [], {}
    for component in ("magnitude", "push", "vertical"):
        solver = solver_for(scenario, replaced(base, force_component=component))
        state = solver.solve_force(FORCE_CONTROL_GRAMS * GRAM_FORCE)
        vector = np.array(state.force_vector) if state.converged else np.full(3, math.nan)
        magnitude = float(np.linalg.norm(vector))
        forces = {"magnitude": magnitude, "push": float(vector @ np.array(state.push_direction)), "vertical": float(-vector[2])}
        tilt = math.degrees(math.acos(forces["vertical"] / magnitude)) if magnitude > 0 else math.nan
        indentation[component] = state.indentation * 1e3 if state.converged else math.nan
        checks += [
            Check(section, f"{component} control: the {component} force", forces[component] / GRAM_FORCE, FORCE_CONTROL_GRAMS,
                  0.01, "within relative", "g", "the target (contact.force_component)"),
            Check(section, f"{component} control: tilt of the resultant from the vertical", tilt, RESULTANT_TILT_LIMIT_DEG, 0.0,
                  "at most", "deg", "frictionless contact: the reaction is normal to the indented tissue, near the vertical"),
            Check(section, f"{component} control: push component / magnitude", forces["push"] / magnitude,
                  math.cos(math.radians(FORCE_CONTROL_ANGLE_DEG)), RESULTANT_RATIO_TOLERANCE, "within", "",
                  "cos of the catheter tilt for a vertical resultant"),
        ]
    checks.append(Check(section, "indentation, magnitude / push control", indentation["magnitude"] / indentation["push"],
                        0.85, 0.0, "at most", "", "10 g of resultant is less load than 10 g along the axis"))
    return checks


#: the deformed-mesh item's case: the study's most deformed one
DEFORMED_MESH_CASE = (20.0, 60.0)  # (g, deg)


def deformed_mesh_at_tilt() -> list[Check]:
    """The mesh of the deformed configuration and its reference map at 20 g / 60°, default
    resolution (contact with its default settings, then geometry/deformed.py): the mesh's
    tissue–electrode interface has the contact patch's area (within 5 %); no element degenerates
    (the smallest scaled Jacobian above deformed.MIN_JACOBIAN); the reference map inverts the
    contact displacement X + u(X) = x at every tissue vertex (to deformed.INVERSE_TOLERANCE); and
    the deformed tissue keeps the reference slab's volume π r² T (nearly incompressible: 0.1 %)."""
    from rfasim.config import build_scenario
    from rfasim.geometry import deformed, names
    from rfasim.physics.contact import solve_contact
    from rfasim.pipeline import contact_settings

    grams, angle = DEFORMED_MESH_CASE
    scenario = build_scenario(overrides={"placement": {"contact_force_g": grams, "angle_deg": angle}})
    _, contact = solve_contact(scenario, contact_settings(scenario))
    domain = deformed.deformed_mesh(scenario, contact)
    mesh = domain.meshed.mesh
    slab = math.pi * scenario.domain.si("radius_mm") ** 2 * scenario.domain.si("tissue_thickness_mm")
    volume = ng.Integrate(1, mesh, definedon=mesh.Materials(names.TISSUE))
    section = f"Deformed mesh, {grams:g} g / {angle:g}°, {scenario.mesh.resolution}"
    return [
        Check(section, "tissue–electrode interface area", domain.interface_area * 1e6, contact.contact_area * 1e6, 0.05,
              "within relative", "mm²", "the contact stage's patch"),
        Check(section, "smallest scaled Jacobian", domain.min_jacobian, deformed.MIN_JACOBIAN, 0.0, "at least", "",
              "no degenerate element (deformed.MIN_JACOBIAN)"),
        Check(section, "reference map residual max |X + u(X) − x|", domain.inverse_residual * 1e6, 0.0,
              deformed.INVERSE_TOLERANCE * 1e6, "at most", "µm", "the reference map inverts the displacement"),
        Check(section, "deformed tissue volume", volume * 1e9, slab * 1e9, 1e-3, "within relative", "mm³",
              "the reference slab π r² T (nearly incompressible tissue)"),
    ]


#: the benchmark's runs: (order, maxh, cylinder h) — P2 on the docs' refined mesh, and P1 (the
#: pipeline's stabilised order) on that mesh and one twice as fine
NAVIER_STOKES_BENCHMARK_RUNS = ((2, 0.03, 0.005), (1, 0.03, 0.005), (1, 0.015, 0.0025), (1, 0.0075, 0.00125))


def navier_stokes_benchmark() -> list[Check]:
    """Schäfer & Turek 2D-1 (steady, Re = 20) with the catheter problem's momentum solver: P2 on
    the docs' refined mesh (maxh 0.03, cylinder h 0.005; docs/flow.md), and the pipeline's P1
    (SUPG/PSPG/LSIC) on that mesh and one twice as fine."""
    from rfasim.physics.flow import SCHAEFER_TUREK_2D1, schaefer_turek_2d1

    section = "Blood flow: Schäfer–Turek 2D-1 benchmark"
    source = "Schäfer & Turek (1996) reference"
    checks = []
    for order, maxh, cylinder_h in NAVIER_STOKES_BENCHMARK_RUNS:
        result = schaefer_turek_2d1(maxh=maxh, cylinder_h=cylinder_h, order=order)
        ok = bool(result["converged"])
        label = f"P{order}, maxh {maxh:g}, cylinder h {cylinder_h:g} ({result['dofs']:.0f} dofs)"
        checks += [
            Check(section, f"drag coefficient c_D, {label}", result["drag"] if ok else math.nan, SCHAEFER_TUREK_2D1["drag"], 0.02,
                  "within relative", "", source),
            Check(section, f"lift coefficient c_L, {label}", result["lift"] if ok else math.nan, SCHAEFER_TUREK_2D1["lift"], 0.02,
                  "within relative", "", source),
        ]
    return checks


#: wall element sizes of the flat-plate check [mm]: the pipeline's at the tissue–blood interface
#: (medium preset: lesion zone, electrode, contact patch) and a refined one that verifies the check
FLAT_PLATE_SIZES_MM = {"medium lesion zone": 0.6, "medium electrode": 0.3, "medium contact patch": 0.25, "refined": 0.01875}
#: how far the wall heat flux may be from the boundary-layer solution (issue 15: 10 %)
NUSSELT_TOLERANCE = 0.10


#: the wall layers the flat-plate check grows at those sizes (mesh.wall_layer_* = 4 × 0.02 mm × 1.5ⁱ)
FLAT_PLATE_LAYER_COUNT = 4


def flat_plate_nusselt() -> list[Check]:
    """Laminar blood flow over a heated flat plate (rfasim.verification.convection): the mean local
    Nusselt number over x = 2–4, 4–6 and 6–8 mm against Pohlhausen's 0.332 Re_x^½ Pr^⅓ (Blasius
    velocity, Pr 24) and the slipping wall's 0.564 Pe_x^½ (uniform velocity): at the pipeline's
    interface element sizes as the pipeline meshes them (the defaults: mesh.wall_layer_count wall
    layers, no shock capturing in the blood), without the layers and with the shock capturing in
    the blood (thermal.shock_capturing_region = "fluid", the defaults before 2026-12-21), and at a
    refined size that verifies the check."""
    from rfasim.config import build_scenario
    from rfasim.geometry.meshing import wall_layer_thicknesses
    from rfasim.verification.convection import flat_plate_nusselt as nusselt

    scenario = build_scenario()
    shocked = build_scenario(overrides={"thermal": {"shock_capturing_region": "fluid"}})
    configured = tuple(t * 1e3 for t in wall_layer_thicknesses(scenario))
    pipeline = {label: h for label, h in FLAT_PLATE_SIZES_MM.items() if label != "refined"}
    variants = (
        (scenario, configured, pipeline, f"{len(configured)} wall layers, no shock capturing in the blood (the defaults)"),
        (shocked, configured, pipeline, f"{len(configured)} wall layers, shock capturing in the blood"),
        (shocked, (), pipeline, "no wall layers, shock capturing in the blood"),
        (scenario, (), {"refined": FLAT_PLATE_SIZES_MM["refined"]}, "no wall layers"),
    )
    checks = []
    for profile, reference in (("blasius", "Pohlhausen 0.332 Re_x^½ Pr^⅓ (laminar boundary layer)"),
                               ("slug", "0.564 Pe_x^½ (uniform velocity, a slipping wall)")):
        section = f"Convective heat transfer: heated flat plate, {profile} velocity"
        for settings, wall_layers, sizes, description in variants:
            for label, h in sizes.items():
                for window in nusselt(settings, h, profile, wall_layers_mm=wall_layers):
                    checks.append(Check(
                        section, f"Nu / Nu_ref, x {window.x_from_mm:g}–{window.x_to_mm:g} mm, wall h {h:g} mm ({label}), {description}",
                        window.ratio, 1.0, NUSSELT_TOLERANCE, "within relative", "", reference))
    return checks


def heated_sphere_nusselt() -> list[Check]:
    """A heated sphere (the tip, d = 2.33 mm) in a uniform stream of blood at the pipeline's
    0.5 m/s (Re 566, Pr 24; rfasim.verification.sphere): the mean Nusselt number of the heat
    scheme in Stokes' analytic creeping flow against Acrivos & Goddard (the heat discretisation
    alone), and in the pipeline's time-mean Navier–Stokes flow against Whitaker's correlation;
    on the coarse and medium presets' electrode sizes, with and without FLAT_PLATE_LAYER_COUNT
    wall layers on the sphere or one or two levels of wall refinement (mesh.wall_refinement_levels),
    with the shock capturing in the blood and without it (thermal.shock_capturing_region); with the
    layers, for both advecting velocities (flow.advecting_velocity_space: RT0, BDM1)."""
    from rfasim.config import build_scenario
    from rfasim.verification import sphere

    def variant(preset: str, layers: int, region: str = "channel", refinement: int = 0, space: str = "RT0"):
        return build_scenario(overrides={"mesh": {"resolution": preset, "wall_layer_count": layers, "wall_refinement_levels": refinement},
                                         "thermal": {"shock_capturing_region": region},
                                         "flow": {"advecting_velocity_space": space}})

    def describe(scenario, elements: int) -> str:
        m = scenario.mesh
        shock = "shock capturing" if scenario.thermal.shock_capturing_region == "fluid" else "no shock capturing"
        walls = f"{m.wall_layer_count} wall layers" if m.wall_layer_count or not m.wall_refinement_levels else \
            f"{m.wall_refinement_levels} wall refinement levels"
        return f"{m.resolution} electrode size ({elements} elements), {walls}, {shock}"

    meshes = [("coarse", 0, 0), ("coarse", FLAT_PLATE_LAYER_COUNT, 0), ("medium", 0, 0), ("medium", FLAT_PLATE_LAYER_COUNT, 0),
              ("medium", 0, 1), ("medium", 0, 2)]
    checks = []
    section = "Convective heat transfer: heated sphere, Stokes flow (heat scheme alone)"
    source = "Acrivos & Goddard 1965: 0.991 Pe^⅓ + 0.922"
    for preset, layers, refinement in meshes:
        mesh = sphere.sphere_mesh(variant(preset, layers, refinement=refinement))
        for region in ("fluid", "channel"):
            scenario = variant(preset, layers, region, refinement)
            expected = sphere.acrivos_goddard_nusselt(sphere.peclet_number(scenario))
            result = sphere.sphere_nusselt(mesh, sphere.stokes_velocity(scenario), scenario, expected)
            checks.append(Check(section, f"Nu / Nu_ref, {describe(scenario, mesh.ne)}", result.ratio, 1.0,
                                NUSSELT_TOLERANCE, "within relative", "", source))
    section = "Convective heat transfer: heated sphere, the pipeline's Navier–Stokes flow"
    source = "Whitaker 1972: 2 + (0.4 Re^½ + 0.06 Re^⅔) Pr^0.4"
    for layers, refinement, space in ((0, 0, "RT0"), (FLAT_PLATE_LAYER_COUNT, 0, "RT0"), (FLAT_PLATE_LAYER_COUNT, 0, "BDM1"),
                                      (0, 1, "RT0")):
        run = sphere.heated_sphere(variant("medium", layers, refinement=refinement, space=space))
        for region, result in run.results.items():
            scenario = variant("medium", layers, region, refinement, space)
            checks.append(Check(section, f"Nu / Nu_ref, {describe(scenario, run.elements)}, {space} advecting velocity, "
                                f"drag coefficient {run.flow['drag_coefficient']:.2f}", result.ratio, 1.0,
                                NUSSELT_TOLERANCE, "within relative", "", source))
    return checks


#: the pipeline's spreading resistance within this fraction of the exact sphere's
SPREADING_TOLERANCE = 0.02


def spreading_resistance() -> list[Check]:
    """Spreading resistance of the tip sphere (radius 1.165 mm, blood's σ at 37 °C) in a ball of
    the domain radius (rfasim.verification.spreading), meshed with the pipeline's presets: V/I of
    the potential solver against (1/a − 1/b)/(4πσ) when grounded at the ball, and
    + R_ext/(4πb²) behind the pipeline's Robin condition; P1 (the default order) at the coarse
    and medium presets, P2 at coarse."""
    from rfasim.config import build_scenario
    from rfasim.verification.spreading import spreading_resistance as resistance

    section = "Electric potential: spreading resistance of a sphere"
    checks = []
    for preset, order in (("coarse", 1), ("medium", 1), ("coarse", 2)):
        scenario = build_scenario(overrides={"mesh": {"resolution": preset, "element_order": order}})
        sigma = scenario.materials.blood.conductivity_at_body_temperature
        robins = (None, scenario.electrical.si("external_resistance_ohm_m2"))
        for robin, result in zip(robins, resistance(scenario, sigma, robins)):
            boundary = "grounded ball" if robin is None else "Robin condition"
            source = "(1/a − 1/b)/(4πσ)" + ("" if robin is None else " + R_ext/(4πb²)")
            checks.append(Check(section, f"V/I, P{order}, {preset} preset ({result.elements} elements), {boundary}",
                                result.measured, result.exact, SPREADING_TOLERANCE, "within relative", "Ω", source))
    return checks


#: the cases of the discretisation studies: the calibration case and the largest lesion of the study
DISCRETISATION_CASES = ((10.0, 0.0), (20.0, 60.0))
#: time-step levels, as factors on the default protocol steps (refinement ratio 2)
TIME_STEP_FACTORS = (2.0, 1.0, 0.5)
#: mesh levels, as factors on every mesh size of the default preset (refinement ratio 1.25;
#: the finest has ~2× the default's elements, as much as one run may take on a laptop)
MESH_FACTORS = (1.25, 1.0, 0.8)
#: the most a converged discretisation may still change D, W or V (issue 6 acceptance)
DISCRETISATION_TOLERANCE = 0.02


def _convergence_checks(levels_of, factors: tuple[float, ...], study: str, describe: Callable, default: str,
                        source: str, formal_order: float) -> list[Check]:
    """Per case of DISCRETISATION_CASES: Roache's grid-convergence index of D, W, V at the
    middle (``default``) level of the three ``levels_of(scenario, factors)``, at most
    DISCRETISATION_TOLERANCE; none (a failure) for a non-monotone triple or an observed order
    far from ``formal_order`` (rfasim.verification.discretisation). The section is ``study``,
    the case and ``describe(scenario, levels)``."""
    from rfasim.config import build_scenario
    from rfasim.verification.discretisation import LESION_QUANTITIES, grid_convergence_index

    checks = []
    ratio = factors[0] / factors[1]
    for force, angle in DISCRETISATION_CASES:
        scenario = build_scenario(overrides={"placement": {"contact_force_g": force, "angle_deg": angle}})
        levels = levels_of(scenario, factors, on_level=lambda level, case=(force, angle): print(
            f"  {study}, {case[0]:g} g / {case[1]:g}°, × {level.factor:g}: D / W / V {level.depth_mm:.4f} / "
            f"{level.width_mm:.4f} / {level.volume_mm3:.3f}, {level.elements} elements, {level.wall_time_s:.0f} s, "
            f"first flow phase {level.flow_steps} steps (settled: {level.flow_settled:g})", flush=True))
        section = f"{study}, {force:g} g / {angle:g}°, {describe(scenario, levels)}"
        for quantity in LESION_QUANTITIES:
            values = [getattr(level, quantity) for level in levels]
            convergence = grid_convergence_index(*values, ratio=ratio, formal_order=formal_order)
            name, unit = quantity.rsplit("_", 1)
            listed = " / ".join(f"{value:.4g}" for value in values)
            detail = convergence.reason or f"order {convergence.estimate.order:.2f}, extrapolated {convergence.estimate.extrapolated:.4g} {unit.replace('mm3', 'mm³')}"
            checks.append(Check(
                section, f"{name} GCI at the {default} (levels {listed}; {detail}; formal order {formal_order:g})",
                convergence.gci, 0.0, DISCRETISATION_TOLERANCE, "at most", "1", source,
            ))
    return checks


def time_step_convergence() -> list[Check]:
    """Time-step convergence of the lesion: D, W, V of 10 g / 0° (the calibration case) and of
    20 g / 60° at the default resolution, with every protocol step scaled by 2, 1 and ½ (RF,
    standby relaxation, the graded relaxation's first and longest step, its growth raised to the
    same power); the contact, mesh and flow are computed once per case. The grid-convergence index of
    the default step (Roache 1998: safety factor 1.25 on the Richardson error estimate at the
    observed order p) must be at most 2 %, and exists only for a monotone triple with p within
    [0.5, 2] (implicit Euler: formal order 1). Each row's quantity lists the three levels
    (coarse to fine)."""
    from rfasim.verification.discretisation import time_step_levels

    def describe(scenario, levels) -> str:
        p = scenario.protocol
        return (f"{scenario.mesh.resolution}; default Δt {p.time_step_rf_s:g} s (RF) / "
                f"{p.time_step_relaxation_s:g} s (relaxation)")

    return _convergence_checks(time_step_levels, TIME_STEP_FACTORS, "Time-step convergence", describe, "default Δt",
                               "grid-convergence index, Roache 1998 (implicit Euler: formal order 1)", formal_order=1.0)


def mesh_convergence() -> list[Check]:
    """Mesh convergence of the lesion: D, W, V of 10 g / 0° and 20 g / 60° with every mesh size
    of the default preset (contact patch, electrode, lesion zone, far field) scaled by 1.25, 1
    and 0.8, the whole pipeline rerun per level and R recalibrated at each mesh size on the
    calibration case (R_sys = 121 Ω at 37 °C, 10 g / 0°; kept for 20 g / 60°). The grid-
    convergence index of the default mesh (ratio 1.25, Roache's safety factor 1.25) must be at
    most 2 %, and exists only for a monotone triple with an observed order within [1, 4] (P1
    temperature: formal order 2). The section lists the levels' element counts."""
    from rfasim.verification.discretisation import mesh_levels

    def describe(scenario, levels) -> str:
        counts = " / ".join(f"{level.elements}" for level in levels)
        return f"{scenario.mesh.resolution} × {' / '.join(f'{f:g}' for f in MESH_FACTORS)} ({counts} elements)"

    return _convergence_checks(mesh_levels, MESH_FACTORS, "Mesh convergence", describe, "default mesh",
                               "grid-convergence index, Roache 1998 (P1 temperature: formal order 2)", formal_order=2.0)


#: how close the calibration case must come to the published lesion (issue 6 acceptance)
CALIBRATION_TOLERANCE = 0.03
#: how close R_sys at the start of ablation must come to its target with the default R
IMPEDANCE_TOLERANCE = 0.005


def calibration_case() -> list[Check]:
    """The calibration case, 10 g / 0°, run with the defaults (R calibrated, the unpublished
    choices at the values of docs/calibration.md) at the default resolution: the system resistance at the start of ablation
    against the paper's R_sys = 121 Ω (what R is calibrated on), and D, W, V against the one
    published Table 2 entry, within 3 %. The default cell-death profile (paper-10g0) has its one
    scalar fitted on this very lesion, so this item checks that the fit holds in a run of its
    own; it is not a validation (the literature profile's lesion: docs/calibration.md)."""
    from rfasim.config import build_scenario
    from rfasim.physics.calibration import calibration_scenario
    from rfasim.pipeline import run_scenario
    from rfasim.study import PUBLISHED

    scenario = calibration_scenario(build_scenario())
    placement = scenario.placement.contact_force_g, scenario.placement.angle_deg
    run = run_scenario(scenario, threads=None)
    section = f"Calibration case {placement[0]:g} g / {placement[1]:g}°, {scenario.mesh.resolution}"
    damage = run.lesion.damage.to_mm()
    checks = [Check(section, "R_sys at t = 0", run.electrothermal.initial_impedance,
                    scenario.electrical.target_system_resistance_ohm, IMPEDANCE_TOLERANCE, "within relative", "Ω",
                    "paper §2.4 (R tuned on it)")]
    for quantity, value in PUBLISHED[placement].items():
        name, unit = quantity.rsplit("_", 1)
        checks.append(Check(section, name, damage[quantity], value, CALIBRATION_TOLERANCE, "within relative",
                            unit.replace("mm3", "mm³"), "paper Table 2 (the published case)"))
    return checks


#: the resolution of the sensitivity study: one-at-a-time variants need ~20 full runs
SENSITIVITY_RESOLUTION = "coarse"
#: the most the lesion may move over κ's plausible range ("show the lesion is insensitive", model.md §4)
BULK_MODULUS_TOLERANCE = 0.02
#: the most the lesion may still grow when the relaxation is doubled ("long enough that the
#: lesion stops growing", model.md §6)
RELAXATION_TOLERANCE = 0.02


def sensitivity_study(out: Path) -> list[Check]:
    """One-at-a-time sensitivity of the calibration case (10 g / 0°) to the choices the paper
    does not publish, each moved over its plausible range with every other value at its default,
    on the coarse mesh (relative changes; ~20 full runs), R recalibrated on every variant that
    changes the mesh: the tornado chart figures/sensitivity_tornado.png and the table
    sensitivity.md (both written beside this report). Checked here: over κ = 100 kPa–1 MPa the
    lesion moves by at most 2 % (model.md §4 asks to show that it is insensitive to κ), and
    doubling the default relaxation moves it by at most 2 % (model.md §6: long enough that the
    lesion stops growing)."""
    from rfasim.config import build_scenario
    from rfasim.verification import sensitivity
    from rfasim.verification.discretisation import LESION_QUANTITIES

    scenario = build_scenario(overrides={"mesh": {"resolution": SENSITIVITY_RESOLUTION}})
    base, variants = sensitivity.sensitivity(scenario, on_variant=lambda name: print(f"  sensitivity: {name}", flush=True))
    (out / "figures").mkdir(parents=True, exist_ok=True)
    sensitivity.tornado_chart(out / "figures" / "sensitivity_tornado.png", scenario, base, variants)
    sensitivity.write_table(out / "sensitivity.md", scenario, base, variants)
    section = f"Sensitivity of the lesion, 10 g / 0°, {SENSITIVITY_RESOLUTION} (sensitivity.md)"
    spans = sensitivity.spans(base, variants)
    bulk = next(c.label for c in sensitivity.CHOICES if c.field == "bulk_modulus_kpa")
    longest = next(c for c in sensitivity.CHOICES if c.field == "relaxation_s").alternatives[-1]
    relaxed = next(v for v in variants if v.value == longest and v.label.startswith("relaxation")).relative_change(base)
    checks = [Check(section, f"largest |relative change| of {q.split('_')[0]} over κ = 100–1000 kPa", spans[bulk][q], 0.0,
                    BULK_MODULUS_TOLERANCE, "within", "", "model.md §4: the lesion must not depend on κ")
              for q in LESION_QUANTITIES]
    checks += [Check(section, f"relative change of {q.split('_')[0]}, relaxation {scenario.protocol.relaxation_s:g} s → "
                     f"{longest:g} s", relaxed[q], 0.0, RELAXATION_TOLERANCE, "within", "",
                     "model.md §6: the relaxation is long enough that the lesion stops growing")
               for q in LESION_QUANTITIES]
    return checks


#: items of the committed report that are known to fail: an open result, not a regression, with
#: where it is discussed (the report's test requires them to fail, so an entry goes once it passes)
OPEN_FAILURES: dict[str, str] = {
    "mesh_convergence": "no GCI of the default mesh exists (rerun 2026-12-25 with the settled flow window and the "
                        "projection repair, so that 0.8 h runs at 20 g / 60°): from medium to 0.8 h V grows by 3.9 % "
                        "(10 g / 0°: 129.2 / 131.7 / 136.8 mm³, the increments growing) and moves by −0.3 % (20 g / 60°: "
                        "243.0 / 250.3 / 249.6 mm³); W +0.8 % and −0.1 %, D within 0.1 %, none monotone. Medium is "
                        "within 2 % of 0.8 h at 20 g / 60° but not at 10 g / 0° (issue 16). One size at a time "
                        "(benchmarks/mesh_sensitivity.py) `electrode_h_mm` × 0.8 alone moves V at 10 g / 0° by +21 %: "
                        "the saline jets lift off the tissue surface, which they cool on the medium mesh (docs/flow.md)",
    "time_step_convergence": "V's grid-convergence index at the default steps is 3.1 % (10 g / 0°) and 2.9 % (20 g / 60°), "
                             "above 2 %: halving Δt still adds ~1 % to V (observed orders 0.67 and 0.71 against the formal 1); "
                             "D and W are within 1.2 % (rerun 2026-12-19 with the current physics)",
    "sensitivity": "κ = 100 kPa moves the lesion by more than 2 % (docs/calibration.md)",
    "heat_advection_dominated": "the default (advective) crosswind term β h ρc|w·∇Tⁿ|/|∇Tⁿ| adds an O(h) diffusion to "
                                "smooth solutions: L2 order 0.41 (P1) and 0.33 (P2), 15 % of |T| on the finest mesh, "
                                "against 2.5 and 3.4 for SUPG alone; the residual form reaches 2.09 (P1, pass) and "
                                "1.65 (P2) (docs/validation.md)",
    "navier_stokes_benchmark": "P1 (the pipeline's order): drag within 0.9 % (0.2 % on the finest mesh), but the small "
                               "lift is +29.8 %, −11.1 % and +10.5 % at maxh 0.03, 0.015, 0.0075: not monotone (with "
                               "τ_M's viscous length the volume one +15.7, −1.6, +13.3 %: neither converges); P2 within "
                               "1.0 % (docs/flow.md)",
    "spreading_resistance": "P1, the default order, underestimates the grounded sphere's spreading resistance by 5.9 % "
                            "(coarse) and 3.1 % (medium); behind the Robin condition by 2.6 and 1.4 %; P2 is within "
                            "0.12 % (docs/validation.md)",
    "flat_plate_nusselt": "the default mesh has no wall layers: netgen's layers on the catheter mesh leave 121 (coarse) and "
                          "161 (medium) elements with inverted curved integration points at the contact rim at 0°, fail to "
                          "mesh from ~20° tilt, and the flow's RT0 projection finds singular element matrices on the deformed one. "
                          "At the default mesh's interface sizes (0.25–0.6 mm) the wall heat flux is 0.15 to 5.2 times the "
                          "boundary-layer value; with 4 layers (0.02–0.07 mm) within 10 % without shock capturing, +20 to "
                          "+39 % with it (docs/calibration.md)",
    "heated_sphere_nusselt": "at the default mesh's electrode sizes (no wall layers) the sphere's heat transfer is "
                             "12.6× (coarse) and 4.8× (medium) Acrivos & Goddard's in Stokes flow and 9.5× Whitaker's in "
                             "the pipeline's flow (23× with the configured shock capturing); with 4 wall layers and no "
                             "shock capturing (the defaults) the heat scheme is within 4 % in Stokes flow, and in the "
                             "Navier–Stokes flow within 10 % of Whitaker's with the default BDM1 advecting velocity "
                             "(+7 %), not with RT0 (+14 %: it slips at the wall); the drag coefficient is 0.65 against "
                             "~0.54, and Nu does not settle under refinement of the layers alone (docs/flow.md, 'The "
                             "advecting velocity at the walls'; +24 % and 0.69 with τ_M's viscous length the volume one); "
                             "netgen's layers on the catheter invert when curved or fail to mesh from 60° tilt; the wall "
                             "refinement that meshes at every tilt (mesh.wall_refinement_levels) gives 2.5× (1 level) "
                             "and 1.4× (2 levels) in Stokes flow, 6.3× in the Navier–Stokes flow with 1 level "
                             "(docs/calibration.md)",
}

#: the items that write figures or tables beside the report: they are given its folder
WRITES_FILES = {"sensitivity"}

#: every verification item, by the name ``rfasim validate --only`` takes
CHECKS: dict[str, Callable[[], list[Check]]] = {
    "potential_convergence": potential_convergence,
    "heat_convergence": heat_convergence,
    "heat_time_convergence": heat_time_convergence,
    "heat_advection_dominated": heat_advection_dominated,
    "energy_balance": energy_balance,
    "power_balance": power_balance,
    "spreading_resistance": spreading_resistance,
    "mass_balance": mass_balance,
    "hertz_contact": hertz_contact,
    "force_control_at_tilt": force_control_at_tilt,
    "tilted_lesion_reference": tilted_lesion_reference,
    "deformed_mesh_at_tilt": deformed_mesh_at_tilt,
    "navier_stokes_benchmark": navier_stokes_benchmark,
    "flat_plate_nusselt": flat_plate_nusselt,
    "heated_sphere_nusselt": heated_sphere_nusselt,
    "time_step_convergence": time_step_convergence,
    "mesh_convergence": mesh_convergence,
    "calibration_case": calibration_case,
    "sensitivity": sensitivity_study,
}
