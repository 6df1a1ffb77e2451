"""Bioheat solver: manufactured-solution convergence and energy balance."""

from __future__ import annotations

import math

import ngsolve as ng
import pytest

from rfasim.config import build_scenario
from rfasim.materials.tissue import Tissue
from rfasim.physics.bioheat import HeatSolver
from tests.mms import FACES, cube_mesh, divergence, errors, gradient, rates

HEAT_CAPACITY = 2.0
CONDUCTIVITY = 1 + ng.x**2 + 0.5 * ng.y * ng.z
SHAPE = ng.sin(math.pi * ng.x) * ng.cos(0.5 * math.pi * ng.y) * ng.exp(ng.z)


VELOCITY = ng.CF((1.0, 0.5, 0.0))


def solve_mms(h: float, order: int, steps: int = 2, dt: float = 0.5, velocity=None):
    """T*(x, t) = (1 + t)·s(x): implicit Euler is exact in time for it, so the error is spatial."""
    mesh = cube_mesh(h)
    solver = HeatSolver(mesh, order, FACES, lambda T: ng.CF(HEAT_CAPACITY), lambda T: CONDUCTIVITY, velocity)
    time = ng.Parameter(0.0)
    exact = (1 + time) * SHAPE
    source = HEAT_CAPACITY * SHAPE - (1 + time) * divergence(CONDUCTIVITY * gradient(SHAPE))
    if velocity is not None:
        source = source + HEAT_CAPACITY * (1 + time) * (velocity * gradient(SHAPE))
    temperature = solver.new_field(0.0)
    temperature.Set(exact)
    for n in range(1, steps + 1):
        time.Set(n * dt)
        temperature = solver.step(temperature, dt, source, exact)
    return solver.space.ndof, errors(mesh, temperature, exact, order)


@pytest.mark.parametrize("velocity", [None, VELOCITY], ids=["diffusion", "advection"])
@pytest.mark.parametrize("order, sizes", [(1, (0.4, 0.2, 0.1)), (2, (0.5, 0.25, 0.125))])
def test_heat_converges_at_the_optimal_rate(order, sizes, velocity):
    results = [solve_mms(h, order, velocity=velocity) for h in sizes]
    ndofs = [n for n, _ in results]
    l2 = rates(ndofs, [l2_error for _, (l2_error, _) in results])
    h1 = rates(ndofs, [h1_error for _, (_, h1_error) in results])
    assert l2[-1] > order + 1 - 0.25, l2
    assert h1[-1] > order - 0.2, h1


def test_energy_balance_with_insulated_boundary():
    """With no Dirichlet boundary, each step adds exactly Δt∫q: ∫ρc(Tⁿ)(Tⁿ⁺¹ − Tⁿ) = Δt∫q."""
    mesh = cube_mesh(0.3)
    tissue = Tissue(build_scenario().materials.tissue, 37.0)
    solver = HeatSolver(mesh, 1, "", tissue.heat_capacity, tissue.thermal_conductivity)
    source = 1e6 * (ng.x + 0.5)  # linear: the solver's quadrature integrates q·v exactly
    temperature = solver.new_field(37.0)
    dt = 2.0
    injected = dt * ng.Integrate(source, mesh)
    for _ in range(3):
        following = solver.step(temperature, dt, source, ng.CF(37.0))
        stored = ng.Integrate(tissue.heat_capacity(temperature) * (following - temperature), mesh, order=6)
        assert stored == pytest.approx(injected, rel=1e-8)
        temperature = following
    assert ng.Integrate(temperature, mesh) > 37.0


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
