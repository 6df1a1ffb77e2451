"""Blood-flow stage: NS benchmark, mass conservation on the catheter mesh, coupling to heat."""

from __future__ import annotations

from dataclasses import replace

import ngsolve as ng
import numpy as np
import pytest
import scipy.sparse as sp

from rfasim.physics.flow import (
    SCHAEFER_TUREK_2D1,
    DivergenceFreeProjection,
    FlowSolverSettings,
    IrrigationFlow,
    StabilisedNavierStokes,
    divergence_free_projection,
    relative_l2_difference,
    schaefer_turek_2d1,
    solve_flow,
    sparse_factorisation,
    tip_ball,
)

#: a short transient mean: mass conservation does not depend on the window either
QUICK_MEAN = FlowSolverSettings(mode="transient_mean", steps=3, average_steps=2)
from rfasim.verification.checks import mass_balance_checks
from tests.conftest import coarse_flow, meshed_at, scenario

#: whole coarse simulations or solver runs: skipped by the quick development subset (README)
pytestmark = pytest.mark.slow


def test_schaefer_turek_2d1_coarse():
    """Coarse version of the docs' benchmark (docs/flow.md: 0.01 % drag, 1 % lift when refined)."""
    with ng.TaskManager():
        result = schaefer_turek_2d1(maxh=0.05, cylinder_h=0.01, order=2)
    assert result["converged"]
    assert result["drag"] == pytest.approx(SCHAEFER_TUREK_2D1["drag"], rel=0.01)
    assert result["lift"] == pytest.approx(SCHAEFER_TUREK_2D1["lift"], rel=0.2)


def test_the_stabilised_p1_flow_has_the_benchmark_drag():
    # the pipeline's order: SUPG/PSPG/LSIC P1 on the docs' mesh; drag within 2 % (+0.9 % measured)
    with ng.TaskManager():
        result = schaefer_turek_2d1(maxh=0.03, cylinder_h=0.005, order=1)
    assert result["converged"]
    assert result["drag"] == pytest.approx(SCHAEFER_TUREK_2D1["drag"], rel=0.02)
    assert abs(result["lift"]) < 2 * SCHAEFER_TUREK_2D1["lift"]


def _catheter():
    return scenario(), meshed_at()


def test_mass_conservation_on_the_catheter_mesh():
    """At 17 mL/min here; at 2 mL/min in test_later_phases_reuse_the_first_phase_factorisations."""
    d = coarse_flow(17.0).diagnostics
    assert [c.quantity for c in mass_balance_checks(d, 17.0) if not c.passed] == []
    assert d["chamber_inflow_m3_s"] > 0


def test_transient_mean_conserves_mass_and_reports_its_window():
    sc, meshed = _catheter()
    with ng.TaskManager():
        d = solve_flow(meshed.mesh, sc, meshed, 17.0, settings=QUICK_MEAN).diagnostics
    assert d["irrigation_flux_ml_min"] == pytest.approx(17.0, rel=0.01)
    assert abs(d["mass_imbalance"]) < 1e-3
    assert d["steps"] == 3 and d["average_steps"] == 2
    assert 0 < d["mean_window_change_tip"] < 1 and 0 < d["mean_window_change"] < 1
    assert 0 < d["probe_window_change"] < 1


def test_later_phases_reuse_the_first_phase_factorisations():
    """The phases of one IrrigationFlow share the momentum factorisation (GMRes preconditioned by
    it) and the projection's: the later phases factorise nothing and still conserve mass (the
    mass-balance checks of the validate report at 2 mL/min; at 0 mL/min the pores are shut). The
    rent-or-buy refresh is off here: it compares wall-clock times, so on a loaded machine it may
    legitimately refresh (tests/test_fem.py tests that rule with a clock of its own)."""
    sc, meshed = _catheter()
    settings = replace(QUICK_MEAN, transient_rent_or_buy=False)
    with ng.TaskManager():
        problem = IrrigationFlow(meshed.mesh, sc, meshed, settings)
        first = problem.solve(17.0, settings)
        projection_factor = problem.projection._inverse
        later = [problem.solve(rate, settings, initial=first) for rate in (2.0, 0.0)]
    assert first.diagnostics["factorizations"] >= 1
    assert problem.projection._inverse is projection_factor
    for flow, rate in zip(later, (2.0, 0.0)):
        d = flow.diagnostics
        assert d["factorizations"] == 0 and d["krylov_iterations"] > 0
        assert d["irrigation_flux_ml_min"] == pytest.approx(rate, abs=0.01 * 17.0)
        assert abs(d["mass_imbalance"]) < 1e-3
    assert [c.quantity for c in mass_balance_checks(later[0].diagnostics, 2.0) if not c.passed] == []
    assert later[0].diagnostics["chamber_inflow_m3_s"] > 0


def test_the_block_solver_gives_the_factorisation_flow_to_the_solvers_tolerance():
    """The first phase's short transient mean with the block-preconditioned FGMRes and with the
    reused factorisation: one preconditioner set-up per step and no factorisation, mass conserved,
    and the same mean velocity to the solvers' tolerance (each step's change to 1e-3 of its
    residual; measured 2e-4 in the RT0 velocity at medium, docs/flow.md)."""
    sc, meshed = _catheter()
    settings = replace(QUICK_MEAN, steps=6, average_steps=3)
    with ng.TaskManager():
        flows = {solver: solve_flow(meshed.mesh, sc, meshed, 17.0, settings=replace(settings, transient_solver=solver))
                 for solver in ("factorization", "block")}
        tip = tip_ball(meshed.mesh, meshed.tip_centre, 5e-3)
        difference = relative_l2_difference(meshed.mesh, flows["block"].velocity, flows["factorization"].velocity, tip)
    d = flows["block"].diagnostics
    assert d["factorizations"] == settings.steps and 0 < d["krylov_iterations"] < 20 * settings.steps
    assert d["irrigation_flux_ml_min"] == pytest.approx(17.0, rel=0.01)
    assert abs(d["mass_imbalance"]) < 1e-3
    assert difference < 5e-3


def test_the_block_solver_meets_its_tolerance_or_says_it_did_not():
    """On a channel's momentum system (the unit box, one implicit-Euler step from rest with the
    inflow held): |b − A x| ≤ tol |b| at the free dofs; with one iteration allowed and a tight
    tolerance, MomentumSolveError instead of a wrong answer."""
    from rfasim.physics.flow.block_solver import BlockPreconditionedSolver, MomentumSolveError

    mesh = _box(0.2)
    ns = StabilisedNavierStokes(mesh, viscosity=3e-3, dirichlet="wall|inlet")
    ns.boundary.components[0].Set(ng.CF((ng.y * (1 - ng.y) * ng.z * (1 - ng.z) * 16, 0, 0)),
                                  definedon=mesh.Boundaries("inlet"))
    ns.state.vec.data = ns.boundary.vec
    form, linear = ns._form(ns.state.components[0], 500.0, ns.state.components[0])
    form.Assemble()
    linear.Assemble()
    residual = linear.vec.CreateVector()
    residual.data = linear.vec - form.mat * ns.state.vec
    free = np.flatnonzero(np.array(list(ns.freedofs)))
    residual.FV().NumPy()[np.setdiff1d(np.arange(len(residual)), free)] = 0.0
    solver = BlockPreconditionedSolver(ns.freedofs, ns.velocity_dofs(), tolerance=1e-8, max_iterations=200)
    increment = solver.solve(form.mat, residual)
    check = residual.CreateVector()
    check.data = residual - form.mat * increment
    b = residual.FV().NumPy()[free]
    assert np.linalg.norm(check.FV().NumPy()[free]) <= 1e-8 * np.linalg.norm(b)
    assert 0 < solver.iterations < 200 and solver.factorizations == 1
    assert np.abs(increment.FV().NumPy()).max() > 0.1  # the step moved the fluid
    with pytest.raises(MomentumSolveError, match="relative residual"):
        BlockPreconditionedSolver(ns.freedofs, ns.velocity_dofs(), tolerance=1e-12, max_iterations=1).solve(form.mat, residual)
    # with a fallback (flow.linear_solver = "auto") the step is solved directly instead
    rescued = BlockPreconditionedSolver(ns.freedofs, ns.velocity_dofs(), tolerance=1e-12, max_iterations=1,
                                        fallback=lambda matrix, free: sparse_factorisation(matrix, free, "superlu"))
    direct = rescued.solve(form.mat, residual)
    check.data = residual - form.mat * direct
    assert rescued.fallbacks == 1 and np.linalg.norm(check.FV().NumPy()[free]) <= 1e-10 * np.linalg.norm(b)


def test_the_velocity_smoother_inverts_a_node_block_diagonal_velocity_block_exactly():
    """Hand-made free-dof system: 4 nodes × 3 velocity components (rows node by node) with dense,
    strongly coupled 3 × 3 node blocks in F and nothing else in F; 5 pressure rows with C = I and
    B = Bᵀ = 0. One symmetric block Gauss–Seidel sweep over the node blocks is then F⁻¹ itself
    (a sweep over single components is not: the off-diagonals are 0.9 of the diagonal), and the
    Schur AMG of S = C = I returns r_p, so P⁻¹ r = (F⁻¹ r_u, r_p)."""
    from scipy.linalg import block_diag

    from rfasim.physics.flow.block_solver import BlockTriangularPreconditioner

    rng = np.random.default_rng(3)
    blocks = [np.full((3, 3), 0.9) + 0.1 * np.eye(3) + 0.01 * rng.random((3, 3)) for _ in range(4)]
    F = sp.csr_matrix(block_diag(*blocks))  # noqa: N806
    zero = sp.csr_matrix((12, 5))
    velocity, pressure = np.array([0, 1, 2, 3, 4, 5, 9, 10, 11, 12, 13, 14]), np.array([6, 7, 8, 15, 16])
    preconditioner = BlockTriangularPreconditioner(F, zero, zero.T.tocsr(), sp.identity(5, format="csr"), velocity, pressure, 3)
    residual = rng.random(17)
    z = preconditioner(residual)
    assert np.allclose(z[velocity], np.linalg.solve(F.toarray(), residual[velocity]), rtol=1e-10, atol=0)
    assert np.allclose(z[pressure], residual[pressure], rtol=1e-12, atol=0)


def test_the_block_solver_takes_a_node_s_velocity_components_together():
    """velocity_dofs has one row per vertex and one column per component (VectorH1 numbers the
    components in turn); a node with some components held and others free is refused."""
    from rfasim.physics.flow.block_solver import BlockPreconditionedSolver

    ns = StabilisedNavierStokes(_box(0.5), viscosity=3e-3, dirichlet="wall|inlet")
    nodes = ns.velocity_dofs()
    assert nodes.shape == (ns.mesh.nv, 3) and list(nodes[1]) == [1, 1 + ns.mesh.nv, 1 + 2 * ns.mesh.nv]
    free_node = next(i for i in range(ns.mesh.nv) if ns.freedofs[int(nodes[i, 0])])
    ns.freedofs[int(nodes[free_node, 1])] = False
    with pytest.raises(ValueError, match="all free or all fixed"):
        BlockPreconditionedSolver(ns.freedofs, nodes, tolerance=1e-8, max_iterations=10)


def _box(maxh: float = 0.25) -> ng.Mesh:
    """Unit cube of fluid: inflow at x = 0, outflow at x = 1, walls elsewhere."""
    from netgen.occ import X, Box, OCCGeometry

    box = Box((0, 0, 0), (1, 1, 1)).mat("blood")
    box.faces.name = "wall"
    box.faces.Min(X).name = "inlet"
    box.faces.Max(X).name = "outlet"
    return ng.Mesh(OCCGeometry(box).GenerateMesh(maxh=maxh))


@pytest.mark.parametrize("viscous_length", ["min_height", "volume"])
def test_vectorised_assembly_equals_the_symbolic_forms_on_affine_elements(viscous_length):
    """Same operator and right-hand side (constant wind: τ is the same per element), with either
    viscous length of τ_M."""
    mesh = _box()
    ns = StabilisedNavierStokes(mesh, 1e-2, "inlet|wall", "blood", settings=FlowSolverSettings(viscous_length=viscous_length))
    ns.state.components[0].Set(ng.CF((0.5, -0.2, 0.1)))
    ns.state.components[1].Set(ng.x)
    from rfasim.physics.flow.vectorised import TetP1Operator

    rhs = ns.state.vec.CreateVector()
    matrix = TetP1Operator(mesh, ns.space, "blood", ns.nu, viscous_length).assemble(ns.state.vec, 100.0, rhs)
    form, linear = ns._form(ns.state.components[0], 100.0, ns.state.components[0])
    form.Assemble()
    linear.Assemble()
    a, b = matrix.AsVector().FV().NumPy(), form.mat.AsVector().FV().NumPy()
    assert np.linalg.norm(a - b) < 1e-12 * np.linalg.norm(b)
    r, s = rhs.FV().NumPy(), linear.vec.FV().NumPy()
    assert np.linalg.norm(r - s) < 1e-12 * np.linalg.norm(s)


@pytest.mark.parametrize("wind_x", [-0.3, 0.3])
def test_the_backflow_term_is_half_the_inflowing_normal_speed_times_the_face_mass(wind_x):
    """Directional do-nothing on the box's outlet (n = e_x): the operator gains ½ (w·n)⁻ ∫ u·v ds,
    i.e. 0.15 ∫ u·v ds where the wind flows back in at 0.3 m/s, nothing where it leaves."""
    from rfasim.physics.flow.vectorised import TetP1Operator

    mesh = _box()
    ns = StabilisedNavierStokes(mesh, 1e-2, "inlet|wall", "blood")
    ns.state.components[0].Set(ng.CF((wind_x, 0.2, 0.0)))
    outlet = [el for el in mesh.Elements(ng.BND) if el.mat == "outlet"]
    triangles = np.array([[v.nr for v in el.vertices] for el in outlet])
    rhs = ns.state.vec.CreateVector()
    plain = TetP1Operator(mesh, ns.space, "blood", ns.nu, "min_height")
    without = plain.assemble(ns.state.vec, 100.0, rhs).AsVector().FV().NumPy().copy()
    plain.set_backflow_faces(mesh, triangles, np.tile([1.0, 0.0, 0.0], (len(triangles), 1)))
    with_term = plain.assemble(ns.state.vec, 100.0, rhs)
    x = ns.state.vec.CreateVector()
    x.FV().NumPy()[:] = np.random.default_rng(1).standard_normal(len(x))
    difference = with_term.CreateColVector()
    difference.data = with_term * x
    with_term.AsVector().FV().NumPy()[:] = without
    difference.data -= with_term * x
    (u, _), (v, _) = ns.space.TnT()
    face_mass = ng.BilinearForm(ns.space)
    face_mass += 0.5 * max(-wind_x, 0.0) * u * v * ng.ds("outlet")
    face_mass.Assemble()
    expected = difference.CreateVector()
    expected.data = face_mass.mat * x
    assert np.linalg.norm(difference.FV().NumPy() - expected.FV().NumPy()) <= 1e-12 * max(np.linalg.norm(expected.FV().NumPy()), 1.0)
    if wind_x < 0:
        assert np.linalg.norm(expected.FV().NumPy()) > 0


def test_a_flow_whose_probes_exceed_the_divergence_limit_stops():
    """Here the limit is 0.1 × 0.5 m/s, which the uniform start exceeds at the first step."""
    sc, meshed = _catheter()
    with ng.TaskManager(), pytest.raises(FloatingPointError, match="diverged at t = 2 ms"):
        solve_flow(meshed.mesh, sc, meshed, 17.0, settings=replace(QUICK_MEAN, divergence_speed_factor=0.1))


def test_the_viscous_length_is_h_on_a_regular_tetrahedron_and_the_thickness_of_a_thin_one():
    """rfasim.physics.flow.stabilisation: h_ν = min(h, c·h_min) is ngsolve's h = (6V)^⅓ on the
    regular tetrahedron and c times the height of a flat one (a wall-layer element: 0.02 mm
    over a 0.3 mm triangle, where h is ~6 thicknesses); "volume" is h everywhere."""
    from netgen.meshing import Element3D, MeshPoint, Pnt
    from netgen.meshing import Mesh as NetgenMesh

    from rfasim.physics.flow.stabilisation import REGULAR_SIMPLEX_LENGTH_RATIO, smallest_height, viscous_length

    def one_tet(corners):
        ngmesh = NetgenMesh(dim=3)
        ngmesh.SetMaterial(1, "blood")
        points = [ngmesh.Add(MeshPoint(Pnt(*c))) for c in corners]
        ngmesh.Add(Element3D(1, points))
        return ng.Mesh(ngmesh)

    def length(mesh, kind):
        cf = viscous_length(ng.specialcf.mesh_size, smallest_height(3), 3, kind)
        return ng.Integrate(cf, mesh) / ng.Integrate(1, mesh)

    edge = 0.3
    regular = one_tet([(0, 0, 0), (edge, 0, 0), (edge / 2, edge * 3**0.5 / 2, 0),
                       (edge / 2, edge / (2 * 3**0.5), edge * (2 / 3) ** 0.5)])
    h_regular = (edge**3 / 2**0.5) ** (1 / 3)  # (6V)^⅓, V = a³/(6√2)
    assert length(regular, "min_height") == pytest.approx(h_regular, rel=1e-12)
    assert length(regular, "volume") == pytest.approx(h_regular, rel=1e-12)
    thickness = 0.02
    flat = one_tet([(0, 0, 0), (edge, 0, 0), (0, edge, 0), (0.1, 0.1, thickness)])
    assert length(flat, "min_height") == pytest.approx(REGULAR_SIMPLEX_LENGTH_RATIO[3] * thickness, rel=1e-12)
    assert length(flat, "volume") == pytest.approx((edge**2 * thickness) ** (1 / 3), rel=1e-12)


def _box_projection_problem():
    """The box, the fluxes of a parabolic inflow and a velocity to project."""
    mesh = _box()
    flux_space = ng.HDiv(mesh, order=0, RT=True, definedon="blood")
    inflow = ng.GridFunction(flux_space)
    inflow.Set(ng.CF((ng.y * (1 - ng.y) * ng.z * (1 - ng.z), 0, 0)), ng.BND, definedon=mesh.Boundaries("inlet"))
    fluxes = {d: inflow.vec[d] for el in mesh.Elements(ng.BND) if el.mat == "inlet"
              for d in flux_space.GetDofNrs(el.faces[0])}
    return mesh, fluxes, ng.CF((1 + ng.y, ng.z * ng.x, ng.sin(3 * ng.x)))


@pytest.mark.parametrize("order", [0, 1])
def test_hybrid_projection_equals_the_mixed_one(order):
    """Hybridised RT0 solve (condensed, sparse Cholesky) = the RT0/P0 saddle point, for the RT0
    projection and for BDM1's RT0 correction δ."""
    mesh, fluxes, velocity = _box_projection_problem()
    flux_space = ng.HDiv(mesh, order=0, RT=True, definedon="blood")
    inflow = ng.GridFunction(flux_space)
    for dof, value in fluxes.items():
        inflow.vec[dof] = value
    timings = {}
    fields = {m: divergence_free_projection(mesh, velocity, fluxes, "wall", definedon="blood", method=m, timings=timings,
                                            order=order)
              for m in ("mixed", "hybrid")}
    assert timings["projection_fallback_to_mixed"] == 0.0
    a, b = (fields[m].vec.FV().NumPy() for m in ("hybrid", "mixed"))
    assert np.linalg.norm(a - b) < 1e-10 * np.linalg.norm(b)
    n = ng.specialcf.normal(3)
    out = ng.Integrate(fields["hybrid"] * n, mesh, definedon=mesh.Boundaries("outlet"))
    assert out == pytest.approx(ng.Integrate(inflow * n, mesh, definedon=mesh.Boundaries("inlet")) * -1, rel=1e-10)


def test_the_bdm1_velocity_is_divergence_free_with_the_prescribed_fluxes():
    """The BDM1 velocity of a divergent field: every element's net outflux vanishes, each inlet
    face carries its prescribed flux and the outlet the whole inflow, as with RT0."""
    mesh, fluxes, velocity = _box_projection_problem()
    flux_space = ng.HDiv(mesh, order=0, RT=True, definedon="blood")
    inflow = ng.GridFunction(flux_space)
    for dof, value in fluxes.items():
        inflow.vec[dof] = value
    fields = {order: divergence_free_projection(mesh, velocity, fluxes, "wall", definedon="blood", order=order)
              for order in (0, 1)}
    bdm1 = fields[1]
    n = ng.specialcf.normal(3)
    net = ng.Integrate(ng.div(bdm1), mesh, element_wise=True).NumPy()
    inlet_flux = ng.Integrate(inflow * n, mesh, definedon=mesh.Boundaries("inlet"))
    assert np.abs(net).max() < 1e-12 * abs(inlet_flux)
    for field in (bdm1, fields[0]):  # face by face, the same flux as the RT0 projection
        assert ng.Integrate(field * n, mesh, definedon=mesh.Boundaries("outlet")) == pytest.approx(-inlet_flux, rel=1e-10)
    by_face = ng.Integrate((bdm1 - inflow) * n, mesh, ng.BND, definedon=mesh.Boundaries("inlet"), element_wise=True).NumPy()
    assert np.abs(by_face).max() < 1e-12 * abs(inlet_flux)


def test_bdm1_keeps_a_shear_flow_at_its_wall_and_rt0_slips():
    """w = (y, 0, 0) is divergence-free, tangential to every wall and zero at y = 0: BDM1 holds it,
    so its projection (inlet and outlet do-nothing) returns it; RT0 (a + b x per element) cannot,
    and slips at the wall y = 0 by about half the first element's velocity."""
    mesh = _box()
    shear = ng.CF((ng.y, 0, 0))
    wall_points = [mesh(x, 0.0, z) for x in (0.3, 0.5, 0.7) for z in (0.3, 0.5, 0.7)]
    results = {}
    for order in (0, 1):
        field = divergence_free_projection(mesh, shear, {}, "wall", definedon="blood", order=order)
        error = np.sqrt(ng.Integrate((field - shear) ** 2, mesh))
        slip = max(float(np.linalg.norm(field(point))) for point in wall_points)
        results[order] = error, slip
    assert results[1][0] < 1e-9 and results[1][1] < 1e-9
    assert results[0][0] > 1e-2 and results[0][1] > 1e-2


def _leaking(projection: DivergenceFreeProjection, fluxes: dict[int, float], factor: float):
    """``projection``'s hybrid solve, with the largest face flux not prescribed then multiplied by
    ``factor``: the defect a curved element inverted at its face points leaves (docs/flow.md)."""
    solve = projection._hybrid

    def leaking(velocity, normal_flux_dofs, prescribed, refactor, projected, base):
        assembled = solve(velocity, normal_flux_dofs, prescribed, refactor, projected, base)
        values = np.abs(projected.vec.FV().NumPy())
        values[list(fluxes)] = 0
        projected.vec[int(np.argmax(values))] *= factor
        return assembled

    return leaking


def test_a_hybrid_projection_that_loses_much_mass_is_redone_mixed(monkeypatch):
    """Where the hybrid field leaves an element with a net outflux beyond REPAIRABLE_DEFECT, the
    projection is the saddle point's, and stays so for the later calls."""
    mesh, fluxes, velocity = _box_projection_problem()
    mixed = divergence_free_projection(mesh, velocity, fluxes, "wall", definedon="blood", method="mixed")
    projection = DivergenceFreeProjection(mesh, "wall", definedon="blood", method="hybrid")
    monkeypatch.setattr(projection, "_hybrid", _leaking(projection, fluxes, 1 + 1e-2))
    for _ in range(2):
        field = projection(velocity, fluxes)
        assert projection.fallback and projection.method == "mixed" and projection.repairs == 0
        assert np.linalg.norm(field.vec.FV().NumPy() - mixed.vec.FV().NumPy()) < 1e-12 * np.linalg.norm(mixed.vec.FV().NumPy())


@pytest.mark.parametrize("order", [0, 1])
def test_a_small_hybrid_defect_is_repaired(monkeypatch, order):
    """A defect below REPAIRABLE_DEFECT (a face flux 1e-7 too large) is removed by the least
    face-flux correction: every element conserves mass to round-off again, the prescribed face
    fluxes and the walls are untouched, the field differs from the saddle point's by about the
    defect, and the projection stays hybrid for the later calls."""
    mesh, fluxes, velocity = _box_projection_problem()
    mixed = divergence_free_projection(mesh, velocity, fluxes, "wall", definedon="blood", method="mixed", order=order)
    projection = DivergenceFreeProjection(mesh, "wall", definedon="blood", method="hybrid", order=order)
    monkeypatch.setattr(projection, "_hybrid", _leaking(projection, fluxes, 1 + 1e-7))
    n = ng.specialcf.normal(3)
    prescribed = ng.GridFunction(ng.HDiv(mesh, order=0, RT=True, definedon="blood"))
    for dof, value in fluxes.items():
        prescribed.vec[dof] = value
    inflow = -ng.Integrate(prescribed * n, mesh, definedon=mesh.Boundaries("inlet"))
    for calls in (1, 2):
        timings = {}
        field = projection(velocity, fluxes, timings)
        assert projection.method == "hybrid" and not projection.fallback and projection.repairs == calls
        assert timings["projection_repairs"] == calls and timings["projection_fallback_to_mixed"] == 0.0
        net = ng.Integrate(ng.div(field), mesh, element_wise=True).NumPy()
        assert np.abs(net).max() < 1e-13 * inflow
        assert abs(ng.Integrate(field * n, mesh, definedon=mesh.Boundaries("wall"))) < 1e-12 * inflow  # the hybrid field's round-off: 1e-13
        assert ng.Integrate(field * n, mesh, definedon=mesh.Boundaries("outlet")) == pytest.approx(inflow, rel=1e-12)
        difference = np.linalg.norm(field.vec.FV().NumPy() - mixed.vec.FV().NumPy()) / np.linalg.norm(mixed.vec.FV().NumPy())
        assert 1e-10 < difference < 1e-5


def _channel(settings: FlowSolverSettings = FlowSolverSettings()) -> tuple[ng.Mesh, StabilisedNavierStokes]:
    """2D channel 2 × 0.5 (ν = 0.01, parabolic inflow of peak 0.2: Re ≈ 10), do-nothing outlet."""
    from netgen.occ import X, OCCGeometry, Rectangle

    face = Rectangle(2.0, 0.5).Face()
    face.edges.name = "wall"
    face.edges.Min(X).name = "inlet"
    face.edges.Max(X).name = "outlet"
    mesh = ng.Mesh(OCCGeometry(face, dim=2).GenerateMesh(maxh=0.08))
    ns = StabilisedNavierStokes(mesh, 0.01, "inlet|wall", order=1, settings=settings)
    ns.boundary.components[0].Set(ng.CF((16 * 0.2 * ng.y * (0.5 - ng.y), 0)), ng.BND, definedon=mesh.Boundaries("inlet"))
    return mesh, ns


def test_averaging_a_steady_flow_returns_it():
    """Channel flow (Re ≈ 10): the transient mean started from the steady state is that state.
    Steady here = the fixed point of the same implicit-Euler step (pseudo-time Picard with a
    constant step), since τ_M depends on Δt."""
    dt = 0.5
    mesh, ns = _channel(FlowSolverSettings(pseudo_time_step_s=dt, pseudo_time_growth=1.0, tolerance=1e-11, max_iterations=60))
    with ng.TaskManager():
        assert ns.steady()["converged"]
        steady = ng.GridFunction(ns.space)
        steady.vec.data = ns.state.vec
        info = ns.transient(dt, 6, initial=steady, average_steps=4)
    assert info["average_steps"] == 4
    u, u0 = ns.state.components[0], steady.components[0]
    difference = ng.Integrate((u - u0) ** 2, mesh) ** 0.5 / ng.Integrate(u0**2, mesh) ** 0.5
    assert difference < 1e-8
    halves = [h.components[0] for h in ns.halves]
    assert ng.Integrate((halves[0] - halves[1]) ** 2, mesh) ** 0.5 < 1e-8 * ng.Integrate(u0**2, mesh) ** 0.5


@pytest.mark.parametrize("answers, steps, settled", [([True], 6, 1.0), ([False, False, True], 14, 1.0), ([False] * 9, 18, 0.0)])
def test_the_window_moves_on_until_it_is_settled_and_averages_its_last_steps(answers, steps, settled):
    """From rest, 3 development steps of 0.2 s, then 6 steps of 0.05 s whose last 4 are the window.
    Each False of ``settled`` moves the window on by 4 steps, within max_steps = 18 steps of 0.05 s;
    the mean is that of the window's steps as on_step saw them."""
    _, ns = _channel()
    times, states = [], []

    def record(t, state):
        times.append(t)
        states.append(state.vec.FV().NumPy().copy())

    remaining = list(answers)
    with ng.TaskManager():
        info = ns.transient(0.05, 6, on_step=record, average_steps=4, development=(0.2, 3),
                            settled=lambda: remaining.pop(0), max_steps=18)
    assert info["development_steps"] == 3 and info["steps"] == steps and info["settled"] == settled
    assert np.allclose(np.diff(times), [0.2] * 2 + [0.05] * steps)
    assert np.allclose(ns.state.vec.FV().NumPy(), np.mean(states[-4:], axis=0), rtol=0, atol=1e-12)
    assert len(remaining) == len(answers) - (steps - 6) // 4 - 1


@pytest.mark.parametrize("misses, development_dts", [(1, [0.1] * 6), (2, [0.1, 0.05, 0.05] + [0.05] * 8), (3, [0.05] * 12)])
def test_a_development_step_the_block_solver_misses_is_retaken_in_halves(misses, development_dts):
    """3 development steps of 0.2 s, then 6 of 0.05 s, on the 2D channel with the block solver
    told to miss its first ``misses`` development solves that may be retaken: a miss at 0.2 s
    retakes the development left (0.6 s) in steps of 0.1 s, a miss at 0.1 s (here after one
    step of 0.1 s with two misses) in steps of 0.05 s; at 0.05 s = dt a step is not halved but
    solved with the solver's fallback, so a third planned miss never happens."""
    from rfasim.physics.flow.block_solver import BlockPreconditionedSolver, MomentumSolveError

    class Missing(BlockPreconditionedSolver):
        planned = misses
        pattern = [True, False, True]  # with two misses: the first 0.1 s step succeeds

        def solve(self, matrix, rhs, initial=None, fallback=True):
            if not fallback and self.planned > 0 and (misses != 2 or self.pattern.pop(0)):
                self.planned -= 1
                raise MomentumSolveError("planned miss")
            return super().solve(matrix, rhs, initial, fallback)

    _, ns = _channel()
    solver = Missing(ns.freedofs, ns.velocity_dofs(), tolerance=1e-6, max_iterations=200)
    times = []
    with ng.TaskManager():
        info = ns.transient(0.05, 6, on_step=lambda t, state: times.append(t), average_steps=4, development=(0.2, 3),
                            linear=solver)
    assert np.allclose(np.diff([0.0, *times]), development_dts + [0.05] * 6)
    assert info["development_halvings"] == min(misses, 2) and info["development_steps"] == len(development_dts)
    assert info["steps"] == 6 and sum(development_dts) == pytest.approx(0.6)


def test_a_solver_that_cannot_miss_is_never_asked_to_skip_its_fallback():
    """The factorisation-preconditioned GMRes (``can_miss`` False) takes the development steps as
    planned and is always allowed its fallback; ``fallback=False`` is for solvers that can miss."""
    from rfasim.physics.fem import ReusedFactorization

    asked = []

    class Recording(ReusedFactorization):
        def solve(self, matrix, rhs, initial=None, fallback=True):
            asked.append(fallback)
            return super().solve(matrix, rhs, initial, fallback)

    _, ns = _channel()
    solver = Recording(ns.freedofs, symmetric=False, tolerance=1e-8, max_iterations=30)
    times = []
    with ng.TaskManager():
        info = ns.transient(0.05, 4, on_step=lambda t, state: times.append(t), development=(0.2, 3), linear=solver)
    assert not solver.can_miss and asked == [True] * 7
    assert np.allclose(np.diff([0.0, *times]), [0.2] * 3 + [0.05] * 4) and info["development_halvings"] == 0


def test_a_flow_that_does_not_settle_stops_at_max_steps_and_says_so():
    """A tolerance no window meets: the first phase runs to max_steps and reports settled = 0."""
    sc, meshed = _catheter()
    with ng.TaskManager():
        d = solve_flow(meshed.mesh, sc, meshed, 17.0, settings=replace(QUICK_MEAN, settle_tolerance=1e-12, max_steps=6)).diagnostics
    assert d["steps"] == 5 and d["settled"] == 0.0 and d["probe_window_change"] > 1e-12


def test_velocity_is_divergence_free_and_zero_outside_the_fluid():
    sc, meshed = _catheter()
    mesh = meshed.mesh
    velocity = coarse_flow(17.0).velocity
    outside = mesh.Materials("tissue|electrode|shaft|board|thermistor")
    assert ng.Integrate(ng.InnerProduct(velocity, velocity), mesh, definedon=outside) == 0.0
    div2 = np.array(ng.Integrate(ng.div(velocity) ** 2, mesh, element_wise=True))
    volume = np.array(ng.Integrate(ng.CF(1.0), mesh, element_wise=True))
    speed = sc.flow.blood_velocity_m_s
    assert np.sqrt(div2.sum() / volume.sum()) < 1e-8 * speed / 1e-3
