"""Potential solver: manufactured-solution convergence, power balance, current conservation."""

from __future__ import annotations

import math

import ngsolve as ng
import numpy as np
import pytest

from rfasim.geometry import names
from rfasim.physics.electrothermal import ElectroThermal
from tests.conftest import SHORT_PROTOCOL, scenario
from tests.mms import cube_mesh, divergence, errors, gradient, rates

SIGMA = 1 + ng.x**2 + 0.5 * ng.y * ng.z
EXACT = ng.sin(math.pi * ng.x) * ng.cos(0.5 * math.pi * ng.y) * ng.exp(ng.z) + 1
ROBIN_R = 0.5


def solve_mms(h: float, order: int):
    from rfasim.physics.electrical import PotentialSolver

    mesh = cube_mesh(h)
    solver = PotentialSolver(mesh, order, driven="left", ground="right", robin="front|back|bottom|top", external_resistance=ROBIN_R)
    source = -divergence(SIGMA * gradient(EXACT))
    normal = ng.specialcf.normal(3)
    robin_data = -SIGMA * gradient(EXACT) * normal - EXACT / ROBIN_R
    uh, _ = solver.solve(SIGMA, EXACT, source=source, robin_data=robin_data)
    return solver.space.ndof, errors(mesh, uh, EXACT, order)


@pytest.mark.parametrize("order, sizes", [(1, (0.4, 0.2, 0.1)), (2, (0.5, 0.25, 0.125))])
def test_potential_converges_at_the_optimal_rate(order, sizes):
    results = [solve_mms(h, order) for h in sizes]
    ndofs = [n for n, _ in results]
    l2 = rates(ndofs, [l2_error for _, (l2_error, _) in results])
    h1 = rates(ndofs, [h1_error for _, (_, h1_error) in results])
    assert l2[-1] > order + 1 - 0.25, l2
    assert h1[-1] > order - 0.2, h1


@pytest.fixture(scope="module")
def coarse_problem(coarse_mesh):
    s = scenario(protocol=SHORT_PROTOCOL)
    return ElectroThermal(coarse_mesh, s), s


def test_current_is_conserved(coarse_problem):
    """Kirchhoff: electrode current = current to ground + current through the Robin boundary."""
    problem, s = coarse_problem
    solver = problem.potential
    sigma = problem.conductivity(problem.heat.new_field(s.thermal.body_temperature_c))
    state = solver.solve_at_power(sigma, s.protocol.power_w)
    matrix = solver._forms(sigma).mat
    flux = state.potential.vec.CreateVector()
    flux.data = matrix * state.potential.vec
    ground = np.flatnonzero(np.array(solver.space.GetDofs(solver.ground), dtype=bool))
    to_ground = -float(np.sum(flux.FV().NumPy()[ground]))
    through_robin = ng.Integrate(state.potential / solver.external_resistance, problem.mesh, ng.BND, definedon=solver.robin)
    assert state.current == pytest.approx(to_ground + through_robin, rel=1e-6)
    # the board is an insulator (σ = 1e-10 S/m): practically all current leaves through Γout
    assert to_ground < 1e-6 * state.current


def test_power_is_met_at_every_step(coarse_problem):
    problem, s = coarse_problem
    result = problem.run()
    assert result.max_power_error < 1e-3
    rf = [row for row in result.timeseries if row["time_s"] <= s.protocol.rf_duration_s + 1e-9]
    for row in rf:
        assert row["power_w"] == pytest.approx(s.protocol.power_w, rel=1e-3)
        assert row["impedance_ohm"] == pytest.approx(row["voltage_v"] ** 2 / row["power_w"], rel=1e-6)
    # impedance drops as the tissue and blood heat up (σ grows with T)
    assert rf[-1]["impedance_ohm"] < rf[0]["impedance_ohm"]


def test_power_integral_splits_into_volume_and_external_parts(coarse_problem):
    problem, s = coarse_problem
    sigma = problem.conductivity(problem.heat.new_field(s.thermal.body_temperature_c))
    state = problem.potential.solve_at_power(sigma, s.protocol.power_w)
    assert state.power_volume + state.power_external == pytest.approx(s.protocol.power_w, rel=1e-3)
    assert state.power_external > 0
    assert state.power_error < 1e-3
    # R_sys = V/I = V²/P
    assert state.impedance == pytest.approx(state.voltage**2 / s.protocol.power_w, rel=1e-6)


def test_calibration_hits_the_target_system_resistance(coarse_problem):
    from rfasim.physics.calibration import calibrate_external_resistance, system_resistance

    problem, s = coarse_problem
    sigma = problem.conductivity(problem.heat.new_field(s.thermal.body_temperature_c))
    resistance, achieved = calibrate_external_resistance(problem.mesh, s, sigma, rtol=1e-8)
    assert achieved == pytest.approx(s.electrical.target_system_resistance_ohm, rel=1e-4)
    # R_sys grows with R (what makes the root unique)
    assert system_resistance(problem.mesh, s, sigma, 2 * resistance) > achieved
    # the committed default (calibrated on the medium mesh) is within the coarse-to-medium spread
    assert resistance == pytest.approx(s.electrical.external_resistance_ohm_m2, rel=0.05)


def test_electrode_is_an_equipotential(coarse_problem):
    problem, s = coarse_problem
    sigma = problem.conductivity(problem.heat.new_field(s.thermal.body_temperature_c))
    state = problem.potential.solve_at_power(sigma, s.protocol.power_w)
    mesh = problem.mesh
    on_surface = ng.Integrate(state.potential, mesh, ng.BND, definedon=mesh.Boundaries(names.ELECTRODE_BLOOD))
    area = ng.Integrate(1, mesh, ng.BND, definedon=mesh.Boundaries(names.ELECTRODE_BLOOD))
    assert on_surface / area == pytest.approx(state.voltage, rel=1e-4)
