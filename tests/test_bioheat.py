"""Bioheat solver: manufactured-solution convergence and energy balance."""

from __future__ import annotations


import math

import ngsolve as ng
import numpy as np
import pytest

from rfasim.config import build_scenario
from rfasim.materials.tissue import Tissue
from rfasim.physics.bioheat import HeatSolver
from rfasim.verification.checks import MMS_SIZES, energy_balance
from rfasim.verification.mms import FACES, convergence, cube_mesh, heat_error


@pytest.mark.parametrize("advected", [False, True], ids=["diffusion", "advection"])
@pytest.mark.parametrize("order, sizes", [(1, MMS_SIZES[1]), (2, MMS_SIZES[2])])
def test_heat_converges_at_the_optimal_rate(order, sizes, advected):
    study = convergence(heat_error, sizes, order, advected=advected)
    assert study.l2_rates[-1] > order + 1 - 0.25, study.l2_rates
    assert study.h1_rates[-1] > order - 0.2, study.h1_rates


def test_energy_balance_with_insulated_boundary():
    """With no Dirichlet boundary, each step adds exactly Δt∫q: ∫ρc(Tⁿ)(Tⁿ⁺¹ − Tⁿ) = Δt∫q."""
    (check,) = energy_balance()
    assert check.passed and check.measured < 1e-8


def test_uniform_state_is_steady():
    mesh = cube_mesh(0.4)
    tissue = Tissue(build_scenario().materials.tissue, 37.0)
    solver = HeatSolver(mesh, 1, FACES, tissue.heat_capacity, tissue.thermal_conductivity)
    following = solver.step(solver.new_field(37.0), 1.0, 0.0, ng.CF(37.0))
    assert max(abs(v - 37.0) for v in following.vec) < 1e-9


def _advected_front(stabilised: bool, h: float = 0.1, dt: float = 0.2, steps: int = 3) -> tuple[float, float]:
    """Saline-like front: T = 28 enters through x = 0 into a cube at 37 with w = (1, 0.2, 0),
    advection-dominated (cell Péclet 500, Courant 2, as for the irrigation jets); returns the
    extreme temperatures over all steps."""
    mesh = cube_mesh(h)
    solver = HeatSolver(
        mesh, 1, "back", lambda T: ng.CF(1.0), lambda T: ng.CF(1e-4), ng.CF((1.0, 0.2, 0.0)), stabilised=stabilised
    )
    temperature = solver.new_field(37.0)
    low, high = 37.0, 37.0
    for _ in range(steps):
        temperature = solver.step(temperature, dt, 0.0, ng.CF(28.0))
        values = temperature.vec.FV().NumPy()
        low, high = min(low, values.min()), max(high, values.max())
    return low, high


def test_supg_keeps_an_advected_front_free_of_oscillations():
    jump = 37.0 - 28.0
    low, high = _advected_front(stabilised=True)
    assert low > 28.0 - 0.02 * jump and high < 37.0 + 0.02 * jump, (low, high)
    galerkin_low, galerkin_high = _advected_front(stabilised=False)
    assert galerkin_low < 28.0 - 0.1 * jump or galerkin_high > 37.0 + 0.1 * jump, (galerkin_low, galerkin_high)


def test_supg_is_off_where_diffusion_dominates():
    """Cell Péclet ≤ 1 → τ = 0: the Galerkin scheme (and the MMS rates above) are untouched."""
    from rfasim.physics.bioheat import supg_weight

    mesh = cube_mesh(0.5)
    tau = supg_weight(ng.CF((1.0, 0.0, 0.0)), ng.CF(1.0), ng.CF(10.0), 1.0)
    assert ng.Integrate(tau, mesh) == 0.0
    tau = supg_weight(ng.CF((1.0, 0.0, 0.0)), ng.CF(1.0), ng.CF(1e-6), 1e3)
    assert ng.Integrate(tau, mesh) > 0.0


def test_the_gradient_direction_length_is_the_triangles_extent_along_the_gradient():
    # right triangle with legs a along x and b along y: ∇λ = (−1/a, −1/b), (1/a, 0), (0, 1/b), so
    # h_∇ = 2 / Σ|r·∇λ| is a for T = x, b for T = y, 2√2 / (2/a + 2/b) for T = x + y, and the
    # isotropic √(2·area) = √(ab) where ∇T = 0
    from netgen.meshing import Element2D, FaceDescriptor, Mesh as NetgenMesh, MeshPoint, Pnt
    from rfasim.physics.bioheat import GradientDirectionLength

    a, b = 2.0, 0.5
    netgen_mesh = NetgenMesh(dim=2)
    corners = [netgen_mesh.Add(MeshPoint(Pnt(x, y, 0))) for x, y in ((0, 0), (a, 0), (0, b))]
    netgen_mesh.Add(FaceDescriptor(bc=1))
    netgen_mesh.Add(Element2D(1, corners))
    mesh = ng.Mesh(netgen_mesh)
    length = GradientDirectionLength(mesh)
    field = ng.GridFunction(ng.H1(mesh, order=1))
    for expression, expected in ((ng.x, a), (ng.y, b), (ng.x + ng.y, 2 * math.sqrt(2) / (2 / a + 2 / b)), (ng.CF(1.0), math.sqrt(a * b))):
        field.Set(expression)
        length.update(field)
        assert length.field.vec.FV().NumPy()[0] == pytest.approx(expected, rel=1e-12)


def test_implicit_euler_with_lagged_coefficients_is_first_order_in_time():
    # T* = 1 + e^(−t) s(x) with ρc(T), k(x, T): the time error dominates the P3 space error, and
    # halving Δt must halve it (a coefficient frozen at T⁰ or a source at the old time level
    # changes the error's limit or its order)
    from rfasim.verification.checks import TIME_ORDER_SLACK, TIME_STEPS
    from rfasim.verification.mms import heat_time_error, observed_orders

    errs = [heat_time_error(dt) for dt in TIME_STEPS]
    assert errs[0] > errs[1] > errs[2] > 0
    assert observed_orders(TIME_STEPS, errs)[-1] == pytest.approx(1.0, abs=TIME_ORDER_SLACK)


def test_supg_and_the_residual_crosswind_term_converge_when_advection_dominates():
    # k × 1e-3: cell Péclet ~10², where τ, SUPG and the crosswind term act (the plain MMS above
    # runs at Pe < 1, where they vanish); steady T*: the L2 error must fall at least at order
    # p + ½ for SUPG alone and with the residual crosswind term (the advective one is not
    # consistent: an open result of `rfasim validate heat_advection_dominated`)
    from rfasim.verification.checks import (ADVECTION_DOMINATED_DIFFUSIVITY, ADVECTION_DOMINATED_DT,
                                            ADVECTION_DOMINATED_STEPS, SUPG_L2_ORDER_GAIN)

    for shock_capturing, form in ((0.0, "advective"), (0.5, "residual")):
        study = convergence(heat_error, MMS_SIZES[1], 1, advected=True, diffusivity_scale=ADVECTION_DOMINATED_DIFFUSIVITY,
                            shock_capturing=shock_capturing, shock_capturing_form=form, steady=True,
                            steps=ADVECTION_DOMINATED_STEPS, dt=ADVECTION_DOMINATED_DT)
        assert study.l2_rates[-1] >= 1 + SUPG_L2_ORDER_GAIN - 0.25, (form, study.l2_rates)
        assert study.l2[-1] < 0.1 * study.l2[0], (form, study.l2)


@pytest.mark.parametrize("pointwise", [True, False], ids=["pointwise", "symbolic"])
@pytest.mark.parametrize("advected", [None, "everywhere", "blood"], ids=["still", "advected", "advected-blood"])
def test_matrices_assembled_once_where_properties_are_constant_give_the_whole_assembly(advected, pointwise):
    """Two halves of a cylinder (curved elements, as on the catheter), tissue (ρc, k of T) below
    and a constant material above: the solver that assembles the constant half's mass and
    conductivity once (constant_regions) has the matrix and the temperatures of the one
    assembling everything each step, over steps of changing Δt and temperature (and with
    advection, stabilisation and crosswind diffusion). Advected in the constant half only
    ("blood"), the advective and SUPG terms are assembled only when Δt or the velocity changes;
    the velocity changes here between the steps of equal Δt. The split solver's right-hand side
    comes from the quadrature points (``pointwise``) or from a linear form; the whole one's from
    a linear form (rfasim.physics.pointwise)."""
    from netgen.occ import Z, Cylinder, Glue, OCCGeometry

    from rfasim.materials.constant import Constant
    from rfasim.physics.pointwise import PiecewiseLaw

    lower = Cylinder((0.5, 0.5, 0), Z, r=0.5, h=0.5).mat("tissue")
    upper = Cylinder((0.5, 0.5, 0.5), Z, r=0.5, h=0.5).mat("blood")
    mesh = ng.Mesh(OCCGeometry(Glue([lower, upper])).GenerateMesh(maxh=0.25))
    mesh.Curve(2)
    materials = build_scenario().materials
    laws = {"tissue": Tissue(materials.tissue, 37.0), "blood": Constant(materials.board)}
    def piecewise(prop):  # the split solver's pointwise terms evaluate it with numpy
        return PiecewiseLaw(mesh, {name: getattr(law, prop) for name, law in laws.items()})
    speed = ng.Parameter(1.0)
    velocity = None if advected is None else speed * ng.CF((1e-3, 2e-4, 0.0))
    region = "blood" if advected == "blood" else None
    solvers = [HeatSolver(mesh, 1, "", piecewise("heat_capacity"), piecewise("thermal_conductivity"), velocity,
                          advected_region=region, constant_regions=regions, pointwise=split)
               for regions, split in (((), False), (("blood",), pointwise))]
    whole_solver, split_solver = solvers
    for solver in solvers:
        solver.linear.max_iterations = 0
    assert split_solver.constant_regions == ("blood",) and whole_solver.constant_regions == ()
    assert split_solver._per_phase == (advected == "blood") and not whole_solver._per_phase
    # no element coefficient (τ, the crosswind diffusion) is set twice per step by the parts
    coefficients = [len(solver._step_coefficients) + len(solver._phase_coefficients) for solver in solvers]
    assert coefficients == ([0, 0] if advected is None else [2, 2])
    assert len(split_solver._phase_coefficients) == (1 if advected == "blood" else 0)  # τ
    source = 5e6 * ng.IfPos(0.5 - ng.z, 1.0, 0.2) * (1 + ng.x)
    heating = ng.Integrate(source, mesh)
    temperatures = [solver.new_field(37.0) for solver in solvers]
    heated = ((0.5, 1.0), (0.5, 1.0), (2.0, 1.0), (1.0, 1.0), (1.0, 3.0), (1.0, 3.0))
    cooling = ((1.0, 3.0), (4.0, 3.0), (4.0, 1.0))  # no source: the right-hand side from R Tⁿ and the tissue's mass
    for (dt, factor), q in [(step, source) for step in heated] + [(step, 0.0) for step in cooling]:
        if factor != speed.Get():
            speed.Set(factor)
            for solver in solvers:
                solver.velocity_changed()
        # both from the same Tⁿ: the systems compared are then those of one lagged field (each
        # solver's own solution differs within the Krylov tolerance, which the crosswind
        # diffusion's direction ∇Tⁿ/|∇Tⁿ| would amplify where ∇Tⁿ ≈ 0)
        previous = temperatures[0]
        temperatures = [solver.step(previous, dt, q, ng.CF(37.0)) for solver in solvers]
        # the stored heat over the constant half from M_c is the ledger's integral (order 2p + 2)
        stored = [solver.stored_heat(previous, temperatures[0], dt, order=4) for solver in solvers]
        assert abs(stored[1] - stored[0]) < 1e-11 * heating  # (0 in the cooling steps of the still case)
        whole, split = (solver.form.mat.AsVector().FV().NumPy() for solver in solvers)
        # round-off (a part at the wrong quadrature order is off by ~1e-5: session 18's bug)
        assert abs(split - whole).max() < 1e-10 * abs(whole).max()
        whole, split = (solver._rhs.FV().NumPy() for solver in solvers)
        assert abs(split - whole).max() < 1e-10 * abs(whole).max()
        values = [T.vec.FV().NumPy() for T in temperatures]
        # equal systems, each factorised (a Krylov solve's iterations would depend on the
        # rent-or-buy clock, which the two solvers read apart)
        assert abs(values[1] - values[0]).max() < 1e-10 * abs(values[0] - 37.0).max()
    assert abs(values[0] - 37.0).max() > 1.0  # the tissue heated: its coefficients changed between steps
    assert bool(split_solver._point_sets) == pointwise and not whole_solver._point_sets


def test_the_shock_capturing_acts_only_in_its_region():
    """shock_capturing_region = "irrigation" (thermal.shock_capturing_region = "channel"): the
    step's matrix is the one without shock capturing wherever a dof touches only blood, and the
    unrestricted one's wherever it touches only the channel."""
    from netgen.occ import Box, Glue, OCCGeometry, Pnt

    blood, channel = Box(Pnt(0, 0, 0), Pnt(1, 1, 1)).mat("blood"), Box(Pnt(1, 0, 0), Pnt(2, 1, 1)).mat("irrigation")
    mesh = ng.Mesh(OCCGeometry(Glue([blood, channel])).GenerateMesh(maxh=0.5))
    rho_c, k = 4e6, 0.5  # cell Péclet ~10⁶ at 1 m/s: the crosswind switch is on
    variants = {"none": (0.0, None), "everywhere": (0.5, None), "channel": (0.5, "irrigation")}
    matrices = {}
    for label, (beta, region) in variants.items():
        solver = HeatSolver(mesh, 1, "", lambda _: ng.CF(rho_c), lambda _: ng.CF(k), ng.CF((1.0, 0.5, 0.0)),
                            shock_capturing=beta, shock_capturing_region=region)
        lagged = solver.new_field(37.0)
        lagged.Set(37 + 5 * ng.x * ng.y)
        solver.step(lagged, 0.1, ng.CF(0.0), ng.CF(37.0))
        matrices[label] = solver.form.mat.AsVector().FV().NumPy().copy()
    rows, cols, _ = solver.form.mat.COO()
    x = np.array([p.point[0] for p in mesh.vertices])
    in_blood, in_channel = x < 1 - 1e-9, x > 1 + 1e-9
    only_blood, only_channel = in_blood[rows] & in_blood[cols], in_channel[rows] & in_channel[cols]
    assert np.abs(matrices["everywhere"] - matrices["none"])[only_blood].max() > 0  # the term is there
    assert np.array_equal(matrices["channel"][only_blood], matrices["none"][only_blood])
    assert np.allclose(matrices["channel"][only_channel], matrices["everywhere"][only_channel], rtol=1e-12, atol=0)
