"""Blood flow and saline irrigation: incompressible Navier–Stokes in the fluid subdomains.

Two stages (docs/flow.md):

1. **Momentum**: equal-order P1/P1 velocity–pressure with residual-based stabilisation
   (SUPG for the convection, PSPG for the pressure, LSIC grad-div), linearised by Picard
   (Oseen) iterations with an optional pseudo-time term; or implicit-Euler time stepping
   with the convecting velocity lagged by one step (the transient mode). Each linear system
   is solved by a sparse direct factorisation that is reused as a GMRes preconditioner for
   the following, slowly changing systems (:class:`rfasim.physics.fem.ReusedFactorization`).

       (u·∇)u − ν Δu + ∇p = 0,  div u = 0     in the fluid,
       u = (U, 0, 0) on the inflow part of the chamber wall (n_x < 0),
       ν ∂u/∂n − p n = 0 on the rest of it (do-nothing, zero pressure),
       u = parabolic profile of the irrigation rate on the channel inlet,
       u = 0 on the tissue, the catheter and the top of the chamber.

2. **Conservative projection**: the P1 velocity is L2-projected onto the exactly
   divergence-free lowest-order Raviart–Thomas fields (RT0, one flux per face) with the
   exact face fluxes on the inflow, the channel inlet (scaled so the discrete flux equals the
   set rate) and zero normal flux on the walls. The projected field is what advects heat:
   it is pointwise divergence-free, so the pore flux equals the irrigation rate and the
   chamber's inflow equals its outflow to solver precision, even where a pore is a single
   element across (where a P1 velocity cannot carry any flux at all).

Pressures are kinematic (p/ρ), velocities in m/s, lengths in m.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import ngsolve as ng
import numpy as np

from rfasim.config.schema import Scenario
from rfasim.geometry import names
from rfasim.physics.fem import ReusedFactorization

#: walls of the fluid (no slip); the channel inlet is a Dirichlet boundary too
NO_SLIP = (names.TISSUE_TOP, names.ELECTRODE_BLOOD, names.SHAFT_BLOOD, names.BLOOD_TOP, names.IRRIGATION_WALL)
FLUID = "|".join(names.FLUID)


@dataclass(frozen=True)
class FlowSolverSettings:
    """Numerical settings of the flow stage (not physics; candidates for the config)."""

    tolerance: float = 1e-4  # Picard: relative change of the velocity per iteration
    max_iterations: int = 15
    pseudo_time_step_s: float | None = 2e-3  # Picard with pseudo-time (None: plain Picard)
    pseudo_time_growth: float = 1.5  # the pseudo-time step grows by this factor per iteration
    verbose: bool = False
    krylov_tolerance: float = 1e-10
    krylov_max_iterations: int = 0  # 0: direct factorisation of every system (see _linear_solver)


@dataclass
class FlowField:
    """The velocity that advects heat, and what the flow stage measured."""

    velocity: ng.GridFunction  # RT0, exactly divergence-free; zero outside the fluid
    velocity_h1: ng.GridFunction  # P1 momentum solution (for VTK)
    pressure: ng.GridFunction  # kinematic pressure p/ρ [m²/s²] (times ρ for Pa)
    irrigation_ml_min: float
    diagnostics: dict[str, float] = field(default_factory=dict)


# --------------------------------------------------------------------------- momentum
class StabilisedNavierStokes:
    """P1/P1 (or Pk/Pk) SUPG/PSPG/LSIC Navier–Stokes on ``definedon`` (2D or 3D).

    ``dirichlet``: boundary names where the velocity is given (values set by the caller on
    :attr:`boundary`); ``extra_dirichlet``: further velocity dofs held fixed (e.g. the inflow
    part of one face); everything else is do-nothing (ν∂u/∂n − p n = 0)."""

    def __init__(self, mesh: ng.Mesh, viscosity: float, dirichlet: str, definedon: str | None = None, order: int = 1,
                 extra_dirichlet: np.ndarray | None = None, settings: FlowSolverSettings = FlowSolverSettings()):
        self.mesh = mesh
        self.nu = viscosity
        self.settings = settings
        kwargs = {"definedon": definedon} if definedon else {}
        velocity = ng.VectorH1(mesh, order=order, dirichlet=dirichlet, **kwargs)
        pressure = ng.H1(mesh, order=order, **kwargs)
        self.space = velocity * pressure
        free = self.space.FreeDofs()
        if extra_dirichlet is not None:
            for dof in extra_dirichlet:
                free[int(dof)] = False
        self.freedofs = free
        self.boundary = ng.GridFunction(self.space)  # Dirichlet values (and initial guess)
        self.state = ng.GridFunction(self.space)
        self.order = order

    def _form(self, wind: ng.CoefficientFunction, inv_dt: float, previous=None):
        """Oseen operator with convecting velocity ``wind``; ``inv_dt`` = 1/Δt (0: steady)."""
        (u, p), (v, q) = self.space.TnT()
        nu = self.nu
        h = ng.specialcf.mesh_size
        speed = ng.sqrt(ng.InnerProduct(wind, wind) + 1e-30)
        tau_m = 1 / ng.sqrt((2 * inv_dt) ** 2 + (2 * speed / h) ** 2 + 9 * (4 * nu / h**2) ** 2)
        tau_c = h**2 / (6 * tau_m)
        conv = lambda f: ng.grad(f) * wind  # noqa: E731  (w·∇)f
        residual = inv_dt * u + conv(u) + ng.grad(p)
        if self.order > 1:
            hesse = u.Operator("hesse")
            dim = self.mesh.dim
            residual = residual - nu * ng.CF(tuple(sum(hesse[i, j * dim + j] for j in range(dim)) for i in range(dim)))
        test = conv(v) + ng.grad(q)
        form = ng.BilinearForm(self.space)
        integrand = (inv_dt * u * v + conv(u) * v + nu * ng.InnerProduct(ng.grad(u), ng.grad(v))
                     - ng.div(v) * p + ng.div(u) * q + tau_m * residual * test + tau_c * ng.div(u) * ng.div(v))
        form += integrand.Compile() * ng.dx
        rhs = ng.LinearForm(self.space)
        if previous is not None and inv_dt > 0:
            rhs += inv_dt * previous * (v + tau_m * test) * ng.dx
        return form, rhs

    def _linear_solver(self) -> ReusedFactorization | None:
        """None: a fresh direct factorisation per system (cheapest for P1/P1 in 3D, where a
        factorisation costs about as much as two GMRes steps); else reuse one as a preconditioner."""
        s = self.settings
        if s.krylov_max_iterations <= 0:
            return None
        return ReusedFactorization(self.freedofs, symmetric=False, tolerance=s.krylov_tolerance,
                                   max_iterations=s.krylov_max_iterations)

    def _solve_linear(self, wind, inv_dt, previous, linear: ReusedFactorization) -> ng.GridFunction:
        form, rhs = self._form(wind, inv_dt, previous)
        form.Assemble()
        rhs.Assemble()
        solution = ng.GridFunction(self.space)
        solution.vec.data = self.boundary.vec
        r = rhs.vec.CreateVector()
        r.data = rhs.vec - form.mat * solution.vec
        if linear is None:
            solution.vec.data += form.mat.Inverse(self.freedofs, inverse="umfpack") * r
        else:
            solution.vec.data += linear.solve(form.mat, r)
        return solution

    def steady(self, initial: ng.GridFunction | None = None) -> dict[str, float]:
        """Picard iterations (with pseudo-time continuation) to the steady state in :attr:`state`."""
        s = self.settings
        linear = self._linear_solver()
        self.state.vec.data = (initial or self.boundary).vec
        dt = s.pseudo_time_step_s
        change = math.inf
        history = []
        for iteration in range(1, s.max_iterations + 1):
            previous = ng.GridFunction(self.space)
            previous.vec.data = self.state.vec
            inv_dt = 0.0 if dt is None else 1.0 / dt
            new = self._solve_linear(previous.components[0], inv_dt, previous.components[0], linear)
            diff = new.vec.CreateVector()
            diff.data = new.vec - self.state.vec
            velocity_dofs = self.space.Range(0)
            change = ng.Norm(diff[velocity_dofs]) / max(ng.Norm(new.vec[velocity_dofs]), 1e-300)
            history.append(change)
            if s.verbose:
                print(f"flow iteration {iteration}: change {change:.2e}", flush=True)
            self.state.vec.data = new.vec
            if not np.isfinite(change):
                raise FloatingPointError("flow solver produced non-finite values")
            if dt is not None:
                dt *= s.pseudo_time_growth
            if change < s.tolerance:
                break
        return {"iterations": iteration, "final_change": change, "converged": float(change < s.tolerance),
                **_counts(linear, iteration)}

    def transient(self, dt: float, steps: int, initial: ng.GridFunction | None = None, on_step=None) -> dict[str, float]:
        """Implicit Euler with the convecting velocity lagged by one step (linearly implicit)."""
        linear = self._linear_solver()
        if initial is not None:
            self.state.vec.data = initial.vec
        for step in range(1, steps + 1):
            previous = ng.GridFunction(self.space)
            previous.vec.data = self.state.vec
            self.state.vec.data = self._solve_linear(previous.components[0], 1.0 / dt, previous.components[0], linear).vec
            if on_step is not None:
                on_step(step * dt, self.state)
        return {"steps": steps, **_counts(linear, steps)}

    def boundary_force(self, boundary: str) -> np.ndarray:
        """Force per unit density exerted by the fluid on ``boundary`` (a Dirichlet boundary),
        from the residual of the steady Oseen operator at the solution (consistent with the
        discretisation; more accurate than integrating the stress over the boundary)."""
        form, _ = self._form(self.state.components[0], 0.0)
        form.Assemble()
        residual = self.state.vec.CreateVector()
        residual.data = form.mat * self.state.vec
        force = []
        for c in range(self.mesh.dim):
            probe = ng.GridFunction(self.space)
            unit = [0.0] * self.mesh.dim
            unit[c] = 1.0
            probe.components[0].Set(ng.CF(tuple(unit)), ng.BND, definedon=self.mesh.Boundaries(boundary))
            force.append(-ng.InnerProduct(residual, probe.vec))
        return np.array(force)


def _counts(linear: ReusedFactorization | None, systems: int) -> dict[str, int]:
    if linear is None:
        return {"factorizations": systems, "krylov_iterations": 0}
    return {"factorizations": linear.factorizations, "krylov_iterations": linear.iterations}


# --------------------------------------------------------------------------- projection
def divergence_free_projection(mesh: ng.Mesh, velocity: ng.CoefficientFunction, normal_flux_dofs: dict[int, float],
                               wall: str, definedon: str = FLUID):
    """L2 projection of ``velocity`` onto the divergence-free RT0 fields on ``definedon`` with the
    face fluxes of ``normal_flux_dofs`` (dof → coefficient) and zero flux through ``wall``;
    faces of the fluid boundary in neither are free (their Lagrange multiplier, a pressure,
    vanishes: the do-nothing outflow)."""
    flux_space = ng.HDiv(mesh, order=0, RT=True, dirichlet=wall, definedon=definedon)
    multiplier = ng.L2(mesh, order=0, definedon=definedon)
    space = flux_space * multiplier
    (u, phi), (v, psi) = space.TnT()
    form = ng.BilinearForm(space)
    form += (u * v + phi * ng.div(v) + psi * ng.div(u)) * ng.dx
    form.Assemble()
    rhs = ng.LinearForm(space)
    rhs += velocity * v * ng.dx
    rhs.Assemble()
    free = space.FreeDofs()
    solution = ng.GridFunction(space)
    for dof, value in normal_flux_dofs.items():
        free[dof] = False
        solution.vec[dof] = value
    r = rhs.vec.CreateVector()
    r.data = rhs.vec - form.mat * solution.vec
    solution.vec.data += form.mat.Inverse(free, inverse="umfpack") * r
    projected = ng.GridFunction(flux_space, "velocity")
    projected.vec.data = solution.components[0].vec
    return projected


# --------------------------------------------------------------------------- catheter problem
def _boundary_faces(mesh: ng.Mesh, boundary: str) -> list[tuple[int, np.ndarray]]:
    """(face number, centroid) of each surface element of ``boundary``."""
    points = mesh.ngmesh.Coordinates()
    faces = []
    for el in mesh.Elements(ng.BND):
        if el.mat == boundary:
            centroid = points[[v.nr for v in el.vertices]].mean(axis=0)
            faces.append((el.faces[0].nr, centroid))
    return faces


def _boundary_vertices(mesh: ng.Mesh, boundary: str) -> np.ndarray:
    vertices = set()
    for el in mesh.Elements(ng.BND):
        if el.mat == boundary:
            vertices.update(v.nr for v in el.vertices)
    return np.array(sorted(vertices), dtype=np.int64)


def _blocked_pore_faces(mesh: ng.Mesh) -> list[tuple[int, list[int]]]:
    """(face number, vertices) of pore outlets that open onto tissue (possible when the
    catheter is tilted or pressed in): walls for the flow, not outlets."""
    ngmesh = mesh.ngmesh
    material = {0: None} | {i: ngmesh.GetMaterial(i) for i in range(1, ngmesh.GetNDomains() + 1)}
    blocked_fd = {
        number for number, fd in enumerate(ngmesh.FaceDescriptors(), start=1)
        if fd.bcname == names.PORE_OUTLET and names.TISSUE in (material[fd.domin], material[fd.domout])
    }
    if not blocked_fd:
        return []
    index = ngmesh.Elements2D().NumPy()["index"]
    return [(el.faces[0].nr, [v.nr for v in el.vertices]) for i, el in enumerate(mesh.Elements(ng.BND))
            if index[i] in blocked_fd]


def _outward(mesh_normal: ng.CoefficientFunction, reference: ng.CoefficientFunction) -> ng.CoefficientFunction:
    """The boundary normal oriented along ``reference`` (interface normals have no fixed side)."""
    return ng.IfPos(mesh_normal * reference, 1.0, -1.0) * mesh_normal


def irrigation_profile(scenario: Scenario, tip_centre, axis, rate_m3_s: float) -> ng.CoefficientFunction:
    """Poiseuille profile of flux ``rate_m3_s`` down the channel (along −axis)."""
    radius = scenario.catheter.si("channel_diameter_mm") / 2
    a = ng.CF(tuple(axis))
    rel = ng.CF((ng.x, ng.y, ng.z)) - ng.CF(tuple(tip_centre))
    radial = rel - (rel * a) * a
    r2 = radial * radial
    peak = 2 * rate_m3_s / (math.pi * radius**2)  # mean velocity Q/(πr²), peak twice the mean
    return -peak * ng.IfPos(radius**2 - r2, 1 - r2 / radius**2, 0.0) * a


def catheter_reynolds(scenario: Scenario) -> float:
    f = scenario.flow
    return f.density * f.blood_velocity_m_s * scenario.catheter.si("diameter_mm") / f.dynamic_viscosity


def solve_flow(mesh: ng.Mesh, scenario: Scenario, meshed_domain, irrigation_ml_min: float,
               settings: FlowSolverSettings = FlowSolverSettings(), initial: FlowField | None = None,
               transient: tuple[float, int] | None = None) -> FlowField:
    """Steady (Picard + pseudo-time) flow for one irrigation rate [mL/min].

    ``meshed_domain``: the :class:`rfasim.geometry.meshing.MeshedDomain` of ``mesh`` (catheter
    axis and tip centre). ``initial``: a previous FlowField (e.g. of another irrigation phase)
    to start from. ``transient = (dt, steps)`` runs implicit-Euler time steps from the initial
    state instead (for the steady-vs-transient study). Call inside ``ng.TaskManager()``.
    """
    start = time.perf_counter()
    flow = scenario.flow
    nu = flow.dynamic_viscosity / flow.density
    inflow_speed = flow.blood_velocity_m_s
    rate = irrigation_ml_min * 1e-6 / 60.0
    tip, axis = meshed_domain.tip_centre, meshed_domain.axis
    points = mesh.ngmesh.Coordinates()

    # --- momentum (P1/P1 stabilised); inflow part of the lateral wall held strongly
    lateral = _boundary_vertices(mesh, names.BLOOD_LATERAL)
    inflow_vertices = lateral[points[lateral, 0] < 0]
    blocked = _blocked_pore_faces(mesh)
    blocked_vertices = np.array(sorted({v for _, vs in blocked for v in vs}), dtype=np.int64)
    ns = StabilisedNavierStokes(mesh, nu, "|".join((*NO_SLIP, names.IRRIGATION_INLET)), FLUID, order=1,
                                settings=settings)
    scalar_ndof = ns.space.components[0].ndof // 3
    held = np.concatenate([inflow_vertices, blocked_vertices])
    extra = np.concatenate([held + c * scalar_ndof for c in range(3)])
    for dof in extra:
        ns.freedofs[int(dof)] = False
    profile = irrigation_profile(scenario, tip, axis, rate)
    u_boundary = ns.boundary.components[0]
    u_boundary.Set(profile, ng.BND, definedon=mesh.Boundaries(names.IRRIGATION_INLET))
    for c in range(3):
        value = inflow_speed if c == 0 else 0.0
        for vertex in inflow_vertices:
            u_boundary.vec[int(vertex + c * scalar_ndof)] = value
    guess = ng.GridFunction(ns.space)
    if initial is not None:
        guess.components[0].vec.data = initial.velocity_h1.vec
        guess.components[1].vec.data = initial.pressure.vec
    else:
        # start from uniform flow: inflow speed everywhere in the blood, still saline
        guess.components[0].Set(ng.CF((inflow_speed, 0, 0)), definedon=mesh.Materials(names.BLOOD))
    fixed = ~ns.freedofs
    for i in range(ns.space.ndof):
        if fixed[i]:
            guess.vec[i] = ns.boundary.vec[i]
    if transient is None:
        info = ns.steady(guess)
    else:
        info = ns.transient(*transient, initial=guess)
    momentum_s = time.perf_counter() - start

    # --- divergence-free RT0 projection with exact boundary fluxes
    flux_space = ng.HDiv(mesh, order=0, RT=True, definedon=FLUID)
    fluxes: dict[int, float] = {}
    boundary_gf = ng.GridFunction(flux_space)
    boundary_gf.Set(profile, ng.BND, definedon=mesh.Boundaries(names.IRRIGATION_INLET))
    n = ng.specialcf.normal(3)
    inlet_dofs = [d for f, _ in _boundary_faces(mesh, names.IRRIGATION_INLET) for d in flux_space.GetDofNrs(ng.NodeId(ng.FACE, f))]
    down = -ng.CF(tuple(axis))
    set_rate = ng.Integrate(boundary_gf * _outward(n, down), mesh, definedon=mesh.Boundaries(names.IRRIGATION_INLET))
    scale = rate / set_rate if abs(set_rate) > 0 else 0.0
    for d in inlet_dofs:
        fluxes[d] = boundary_gf.vec[d] * scale
    uniform = ng.GridFunction(flux_space)
    uniform.Set(ng.CF((inflow_speed, 0, 0)), ng.BND, definedon=mesh.Boundaries(names.BLOOD_LATERAL))
    for f, centroid in _boundary_faces(mesh, names.BLOOD_LATERAL):
        if centroid[0] < 0:
            for d in flux_space.GetDofNrs(ng.NodeId(ng.FACE, f)):
                fluxes[d] = uniform.vec[d]
    for f, _ in blocked:
        for d in flux_space.GetDofNrs(ng.NodeId(ng.FACE, f)):
            fluxes[d] = 0.0
    velocity = divergence_free_projection(mesh, ns.state.components[0], fluxes, "|".join(NO_SLIP))

    velocity_h1 = ng.GridFunction(ns.space.components[0], "velocity_p1")
    velocity_h1.vec.data = ns.state.components[0].vec
    pressure = ng.GridFunction(ns.space.components[1], "pressure")
    pressure.vec.data = ns.state.components[1].vec
    field = FlowField(velocity, velocity_h1, pressure, irrigation_ml_min)
    field.diagnostics = {
        **{k: float(v) for k, v in info.items()},
        **flux_diagnostics(mesh, velocity, tip, axis),
        "flow_reynolds_catheter": catheter_reynolds(scenario),
        "irrigation_set_ml_min": irrigation_ml_min,
        "velocity_dofs": float(ns.space.ndof),
        "projection_dofs": float(flux_space.ndof),
        "momentum_wall_s": momentum_s,
        "wall_time_s": time.perf_counter() - start,
    }
    return field


def flux_diagnostics(mesh: ng.Mesh, velocity: ng.CoefficientFunction, tip, axis) -> dict[str, float]:
    """Pore outflux [mL/min], chamber inflow and outflow [m³/s], their relative imbalance, and
    the largest elementwise |div u| (relative to the inflow speed per metre)."""
    n = ng.specialcf.normal(3)
    rel = ng.CF((ng.x, ng.y, ng.z)) - ng.CF(tuple(tip))
    a = ng.CF(tuple(axis))
    radial = rel - (rel * a) * a
    pores = ng.Integrate(velocity * _outward(n, radial), mesh, definedon=mesh.Boundaries(names.PORE_OUTLET))
    outward = ng.CF((ng.x, ng.y, 0))
    un = velocity * _outward(n, outward)
    lateral = mesh.Boundaries(names.BLOOD_LATERAL)
    inflow = -ng.Integrate(ng.IfPos(-un, un, 0.0), mesh, definedon=lateral)
    outflow = ng.Integrate(ng.IfPos(un, un, 0.0), mesh, definedon=lateral)
    inlet_up = ng.Integrate(velocity * _outward(n, -a), mesh, definedon=mesh.Boundaries(names.IRRIGATION_INLET))
    total_in = inflow + inlet_up
    return {
        "irrigation_flux_ml_min": pores * 60e6,
        "inlet_flux_ml_min": inlet_up * 60e6,
        "chamber_inflow_m3_s": inflow,
        "chamber_outflow_m3_s": outflow,
        "mass_imbalance": (outflow - total_in) / max(total_in, 1e-300),
    }


# --------------------------------------------------------------------------- benchmark
#: Schäfer & Turek (1996), test case 2D-1 (steady, Re = 20): reference drag and lift coefficients
SCHAEFER_TUREK_2D1 = {"drag": 5.5795, "lift": 0.010618}


def schaefer_turek_2d1(maxh: float = 0.05, cylinder_h: float = 0.01, order: int = 2,
                       settings: FlowSolverSettings = FlowSolverSettings(pseudo_time_step_s=None)) -> dict[str, float]:
    """Flow around a cylinder in a channel (2.2 × 0.41 m, cylinder Ø 0.1 m at (0.2, 0.2)),
    parabolic inflow with U_max = 0.3 m/s, ν = 1e-3 m²/s, do-nothing outflow: c_D, c_L with the
    same momentum solver as the catheter problem."""
    from netgen.occ import OCCGeometry, X, Y, Circle, Rectangle

    channel = Rectangle(2.2, 0.41).Face()
    channel.edges.Min(X).name = "inlet"
    channel.edges.Max(X).name = "outlet"
    channel.edges.Min(Y).name = "wall"
    channel.edges.Max(Y).name = "wall"
    cylinder = Circle((0.2, 0.2), 0.05).Face()
    cylinder.edges.name = "cylinder"
    cylinder.edges.maxh = cylinder_h
    mesh = ng.Mesh(OCCGeometry(channel - cylinder, dim=2).GenerateMesh(maxh=maxh, grading=0.2))
    mesh.Curve(max(order, 2) + 1)
    start = time.perf_counter()
    ns = StabilisedNavierStokes(mesh, 1e-3, "inlet|wall|cylinder", order=order, settings=settings)
    ns.boundary.components[0].Set(ng.CF((4 * 0.3 * ng.y * (0.41 - ng.y) / 0.41**2, 0)), ng.BND,
                                  definedon=mesh.Boundaries("inlet"))
    info = ns.steady()
    force = ns.boundary_force("cylinder")
    scale = 2 / (0.2**2 * 0.1)  # 2/(ρ Ū² D), Ū = 2/3 U_max = 0.2 m/s
    return {"drag": scale * force[0], "lift": scale * force[1], "dofs": float(ns.space.ndof),
            "elements": float(mesh.ne), "wall_s": time.perf_counter() - start, **info}


# --------------------------------------------------------------------------- coupling helpers
def irrigation_rate_ml_min(scenario: Scenario, t: float) -> float:
    """Set irrigation at time ``t`` [s] (use the step's midpoint): RF rate while RF is on, the
    standby rate for ``standby_duration_s`` after, zero afterwards (paper §2.6)."""
    f, p = scenario.flow, scenario.protocol
    if t <= p.rf_duration_s:
        return f.irrigation_rf_ml_min
    if t <= p.rf_duration_s + f.standby_duration_s:
        return f.irrigation_standby_ml_min
    return 0.0


class AdvectingVelocity:
    """One RT0 field for the heat solver whose values are switched between irrigation phases:
    pass :attr:`field` as ``velocity`` to HeatSolver once, then :meth:`assign` a FlowField
    (or None for still blood) whenever the phase changes."""

    def __init__(self, mesh: ng.Mesh):
        self.field = ng.GridFunction(ng.HDiv(mesh, order=0, RT=True, definedon=FLUID), "velocity")

    def assign(self, flow: FlowField | None) -> None:
        if flow is None:
            self.field.vec[:] = 0.0
        else:
            self.field.vec.data = flow.velocity.vec
