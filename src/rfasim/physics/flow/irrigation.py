"""The catheter problem: the chamber flow with the saline jets of the irrigated tip, and its
diagnostics (pore fluxes, the mean flow window)."""

from __future__ import annotations

import math
import time

import ngsolve as ng
import numpy as np

from rfasim.config.schema import Scenario
from rfasim.geometry import names
from rfasim.geometry.tissue import boundary_vertices
from rfasim.physics.flow.settings import FLUID, NO_SLIP, FlowField, FlowSolverSettings
from rfasim.physics.flow.momentum import MomentumLinearSolver, StabilisedNavierStokes, transient_linear_solver
from rfasim.physics.flow.probes import FlowProbes, probe_regions
from rfasim.physics.flow.projection import DivergenceFreeProjection


def _boundary_faces(mesh: ng.Mesh, boundary: str) -> list[tuple[int, np.ndarray]]:
    """(face number, centroid) of each surface element of ``boundary``."""
    points = mesh.ngmesh.Coordinates()
    faces = []
    for el in mesh.Elements(ng.BND):
        if el.mat == boundary:
            centroid = points[[v.nr for v in el.vertices]].mean(axis=0)
            faces.append((el.faces[0].nr, centroid))
    return faces


def _outflow_faces(mesh: ng.Mesh) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (nf, 3), outward unit normals (nf, 3)) of the do-nothing part of the chamber wall:
    the blood_lateral triangles with centroid x ≥ 0, the normal radial."""
    points = mesh.ngmesh.Coordinates()
    triangles = np.array([[v.nr for v in el.vertices] for el in mesh.Elements(ng.BND) if el.mat == names.BLOOD_LATERAL],
                         dtype=np.int64)
    centroids = points[triangles].mean(axis=1)
    outflow = centroids[:, 0] >= 0
    radial = centroids[outflow] * np.array([1.0, 1.0, 0.0])
    return triangles[outflow], radial / np.linalg.norm(radial, axis=1, keepdims=True)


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


def inlet_speed_space(mesh: ng.Mesh) -> ng.FESpace:
    """One value per face of the channel inlet: the space of :func:`inlet_normal_speed`."""
    return ng.SurfaceL2(mesh, order=0, definedon=mesh.Boundaries(names.IRRIGATION_INLET))


def inlet_normal_speed(mesh: ng.Mesh, profile: ng.CoefficientFunction, rate_m3_s: float) -> ng.GridFunction:
    """|w·n| [m/s] of the saline entering through the channel inlet, per inlet face: the face
    mean of the profile scaled so that the total is ``rate_m3_s`` exactly, which is the normal
    component of the advecting velocity there (RT0 or BDM1: constant per face, :func:`_prescribed_fluxes`), so the heat
    solver's inflow condition takes in exactly the enthalpy that the velocity carries; zero
    without irrigation."""
    speed = ng.GridFunction(inlet_speed_space(mesh), "inlet_speed")
    if rate_m3_s > 0:
        inlet = mesh.Boundaries(names.IRRIGATION_INLET)
        speed.Set(ng.Norm(profile), ng.BND, definedon=inlet)
        speed.vec.data *= rate_m3_s / ng.Integrate(speed, mesh, ng.BND, definedon=inlet)
    return speed


def catheter_reynolds(scenario: Scenario) -> float:
    f = scenario.flow
    return f.density * f.blood_velocity_m_s * scenario.catheter.si("diameter_mm") / f.dynamic_viscosity


class IrrigationFlow:
    """The flow problem on one mesh, solved for one irrigation rate after another.

    What does not depend on the rate is built once and shared by the phases: the momentum
    space, its assembly structure and its factorisation (the phases' matrices share the graph
    and the free dofs; the transient GMRes of a later phase is preconditioned by the earlier
    phase's factorisation), and the projection's factorisation. ``meshed_domain``: the
    :class:`rfasim.geometry.meshing.MeshedDomain` of ``mesh`` (catheter axis and tip centre).
    Call inside ``ng.TaskManager()``."""

    def __init__(self, mesh: ng.Mesh, scenario: Scenario, meshed_domain, settings: FlowSolverSettings = FlowSolverSettings()):
        flow = scenario.flow
        self.mesh, self.scenario = mesh, scenario
        self.inflow_speed = flow.blood_velocity_m_s
        self.tip, self.axis = meshed_domain.tip_centre, meshed_domain.axis
        points = mesh.ngmesh.Coordinates()
        # --- momentum (P1/P1 stabilised); inflow part of the lateral wall held strongly
        lateral = boundary_vertices(mesh, names.BLOOD_LATERAL)
        self.inflow_vertices = lateral[points[lateral, 0] < 0]
        self.blocked = _blocked_pore_faces(mesh)
        blocked_vertices = np.array(sorted({v for _, vs in self.blocked for v in vs}), dtype=np.int64)
        self.momentum = ns = StabilisedNavierStokes(mesh, flow.dynamic_viscosity / flow.density,
                                                    "|".join((*NO_SLIP, names.IRRIGATION_INLET)), FLUID, order=1,
                                                    settings=settings,
                                                    backflow_faces=_outflow_faces(mesh) if settings.backflow_stabilisation else None)
        self.scalar_ndof = ns.space.components[0].ndof // 3
        held = np.concatenate([self.inflow_vertices, blocked_vertices])
        for dof in np.concatenate([held + c * self.scalar_ndof for c in range(3)]):
            ns.freedofs[int(dof)] = False
        self._transient_solver: MomentumLinearSolver | None = None
        self._probes: FlowProbes | None = None
        self.projection = DivergenceFreeProjection(mesh, "|".join(NO_SLIP), method=settings.projection,
                                                   order=settings.projection_order)

    def _transient_linear_solver(self, settings: FlowSolverSettings) -> MomentumLinearSolver | None:
        if self._transient_solver is None:
            self._transient_solver = transient_linear_solver(self.momentum.freedofs, settings, self.momentum.velocity_dofs())
        return self._transient_solver

    def _flow_probes(self, settings: FlowSolverSettings) -> FlowProbes:
        if self._probes is None:
            regions = probe_regions(self.mesh, self.tip, settings.diagnostic_ball_radius_mm * 1e-3, settings.diagnostic_layer_mm * 1e-3)
            self._probes = FlowProbes(self.momentum.space.components[0], regions)
        self._probes.reset()
        return self._probes

    def solve(self, irrigation_ml_min: float, settings: FlowSolverSettings = FlowSolverSettings(),
              initial: FlowField | None = None, transient: tuple[float, int] | None = None) -> FlowField:
        """Flow for one irrigation rate [mL/min]: steady (Picard + pseudo-time) or, with
        ``settings.mode = "transient_mean"``, the mean of implicit-Euler steps (docs/flow.md).

        ``initial``: a previous FlowField (e.g. of another irrigation phase) to start from.
        ``transient = (dt, steps)`` runs implicit-Euler time steps from the initial state and
        returns the last one (for the steady-vs-transient study; overrides the mode)."""
        start = time.perf_counter()
        mesh, ns = self.mesh, self.momentum
        ns.restart(settings)
        rate = irrigation_ml_min * 1e-6 / 60.0
        profile = irrigation_profile(self.scenario, self.tip, self.axis, rate)
        u_boundary = ns.boundary.components[0]
        u_boundary.Set(profile, ng.BND, definedon=mesh.Boundaries(names.IRRIGATION_INLET))
        boundary_values = u_boundary.vec.FV().NumPy()
        boundary_values[self.inflow_vertices] = self.inflow_speed
        for c in (1, 2):
            boundary_values[self.inflow_vertices + c * self.scalar_ndof] = 0.0
        guess = ng.GridFunction(ns.space)
        if initial is not None:
            guess.components[0].vec.data = initial.velocity_h1.vec
            guess.components[1].vec.data = initial.pressure.vec
        else:
            # start from uniform flow: inflow speed everywhere in the blood, still saline
            guess.components[0].Set(ng.CF((self.inflow_speed, 0, 0)), definedon=mesh.Materials(names.BLOOD))
        fixed = ns.fixed_dofs()
        guess.vec.FV().NumPy()[fixed] = ns.boundary.vec.FV().NumPy()[fixed]
        setup_s = time.perf_counter() - start
        halves = probes = None
        if transient is not None:
            info = ns.transient(*transient, initial=guess)
        elif settings.mode == "steady":
            info = ns.steady(guess)
        elif settings.mode == "transient_mean":
            probes = self._flow_probes(settings)
            limit = settings.divergence_speed_factor * self.inflow_speed

            def record(t: float, state: ng.GridFunction) -> None:
                probes.record(t, state.components[0])
                name, value = probes.largest()
                if not abs(value) <= limit:
                    raise FloatingPointError(
                        f"the transient flow diverged at t = {1e3 * t:.0f} ms: the probe {name} reads {value:.3g} m/s, more "
                        f"than {settings.divergence_speed_factor:g} × the inflow speed (docs/flow.md, 'Backflow at the outflow')")

            def settled() -> bool:
                return probes.window_change(settings.average_steps, self.inflow_speed) <= settings.settle_tolerance

            info = ns.transient(settings.time_step_s, settings.steps, initial=guess, average_steps=settings.average_steps,
                                linear=self._transient_linear_solver(settings), on_step=record,
                                development=(settings.development_time_step_s, settings.development_steps),
                                settled=None if settings.settle_tolerance is None else settled, max_steps=settings.max_steps)
            info["converged"] = 1.0  # a mean over a window, not an iteration (see mean_window_change)
            halves = ns.halves
        else:
            raise ValueError(f"unknown flow mode {settings.mode!r}")
        momentum_s = time.perf_counter() - start - setup_s

        # --- divergence-free H(div) projection with exact boundary fluxes
        projection_start = time.perf_counter()
        flux_space = ng.HDiv(mesh, order=0, RT=True, definedon=FLUID)
        fluxes = _prescribed_fluxes(mesh, flux_space, profile, rate, self.axis, self.inflow_speed, self.blocked)
        timings: dict[str, float] = {}
        velocity = self.projection(ns.state.components[0], fluxes, timings=timings)
        projection_s = time.perf_counter() - projection_start

        velocity_h1 = ng.GridFunction(ns.space.components[0], "velocity_p1")
        velocity_h1.vec.data = ns.state.components[0].vec
        pressure = ng.GridFunction(ns.space.components[1], "pressure")
        pressure.vec.data = ns.state.components[1].vec
        field = FlowField(velocity, velocity_h1, pressure, irrigation_ml_min, inlet_normal_speed(mesh, profile, rate))
        field.diagnostics = {
            **{k: float(v) for k, v in info.items()},
            **flux_diagnostics(mesh, velocity, self.tip, self.axis),
            "flow_reynolds_catheter": catheter_reynolds(self.scenario),
            "irrigation_set_ml_min": irrigation_ml_min,
            "velocity_dofs": float(ns.space.ndof),
            "projection_dofs": float(flux_space.ndof),
            "setup_wall_s": setup_s,
            "momentum_wall_s": momentum_s,
            **{f"momentum_{k}": v for k, v in ns.timings.items()},
            "projection_wall_s": projection_s,
            **timings,
        }
        if probes is not None:
            field.probes = probes.series()
            field.diagnostics["probe_window_change"] = probes.window_change(int(info["average_steps"]), self.inflow_speed)
        if halves is not None:
            # how much the mean still depends on the window: first half vs second half of it,
            # relative L2 over the fluid and over a ball around the tip
            ball = tip_ball(mesh, self.tip, settings.diagnostic_ball_radius_mm * 1e-3)
            for name, region in (("", None), ("_tip", ball)):
                field.diagnostics[f"mean_window_change{name}"] = relative_l2_difference(
                    mesh, halves[0].components[0], halves[1].components[0], region) if info["average_steps"] >= 2 else math.nan
        field.diagnostics["wall_time_s"] = time.perf_counter() - start
        return field


def solve_flow(mesh: ng.Mesh, scenario: Scenario, meshed_domain, irrigation_ml_min: float,
               settings: FlowSolverSettings = FlowSolverSettings(), initial: FlowField | None = None,
               transient: tuple[float, int] | None = None) -> FlowField:
    """One irrigation rate on a new :class:`IrrigationFlow` (see :meth:`IrrigationFlow.solve`)."""
    return IrrigationFlow(mesh, scenario, meshed_domain, settings).solve(irrigation_ml_min, settings, initial, transient)


def tip_ball(mesh: ng.Mesh, tip, radius: float) -> ng.CoefficientFunction:
    """Indicator of the ball of ``radius`` [m] around ``tip``."""
    rel = ng.CF((ng.x, ng.y, ng.z)) - ng.CF(tuple(tip))
    return ng.IfPos(radius**2 - rel * rel, 1.0, 0.0)


def relative_l2_difference(mesh: ng.Mesh, a: ng.CoefficientFunction, b: ng.CoefficientFunction,
                           weight: ng.CoefficientFunction | None = None) -> float:
    """‖a − b‖ / ‖b‖ in L2 over the fluid (times ``weight``, e.g. :func:`tip_ball`)."""
    w = ng.CF(1.0) if weight is None else weight
    fluid = mesh.Materials(FLUID)
    diff = ng.Integrate(w * ng.InnerProduct(a - b, a - b), mesh, definedon=fluid)
    norm = ng.Integrate(w * ng.InnerProduct(b, b), mesh, definedon=fluid)
    return math.sqrt(max(diff, 0.0) / max(norm, 1e-300))


def _prescribed_fluxes(mesh: ng.Mesh, flux_space: ng.FESpace, profile: ng.CoefficientFunction, rate: float, axis,
                       inflow_speed: float, blocked) -> dict[int, float]:
    """RT0 dof → coefficient of the faces with a given flux: the channel inlet (scaled so the
    discrete flux is exactly ``rate``), the inflow part of the chamber wall, blocked pores (0)."""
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
    return fluxes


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
