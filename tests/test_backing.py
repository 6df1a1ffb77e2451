"""What lies below the wall (issue 17): the paper's PMMA board, or blood as behind an atrial
septum (``domain.backing``), on a 3 mm coarse wall."""

from __future__ import annotations

import math

import ngsolve as ng
import pytest

from rfasim.geometry import names
from rfasim.geometry.meshing import generate_mesh
from rfasim.materials import laws_by_subdomain
from rfasim.physics.electrothermal import ElectroThermal
from rfasim.verification.checks import power_balance_checks
from tests.conftest import SHORT_PROTOCOL, scenario

pytestmark = pytest.mark.slow

THIN_WALL = {"tissue_thickness_mm": 3.0}


def thin_wall(backing: str):
    return scenario(domain=THIN_WALL | {"backing": backing}, protocol=SHORT_PROTOCOL)


@pytest.fixture(scope="module")
def problems():
    """The 3 mm wall on the board and on blood: the same mesh (the backing changes no geometry)."""
    with ng.TaskManager():
        mesh = generate_mesh(thin_wall("board")).mesh
        return {backing: (ElectroThermal(mesh, thin_wall(backing)), thin_wall(backing)) for backing in ("board", "blood")}


def test_the_layer_below_has_blood_properties_only_when_it_is_blood():
    body = 37.0
    board, blood = (laws_by_subdomain(thin_wall(backing)) for backing in ("board", "blood"))
    assert board[names.BOARD].electrical_conductivity(body) == pytest.approx(1e-10)
    for prop in ("electrical_conductivity", "thermal_conductivity", "heat_capacity"):
        assert getattr(blood[names.BOARD], prop)(body) == pytest.approx(getattr(blood[names.BLOOD], prop)(body))
    assert names.blood_regions("blood") == (names.BLOOD, names.BOARD) and names.blood_regions("board") == (names.BLOOD,)


def _body_temperature_state(problem, s):
    sigma = problem.conductivity(problem.heat.new_field(s.thermal.body_temperature_c))
    return sigma, problem.potential.solve_at_power(sigma, s.protocol.power_w)


def test_blood_below_carries_current_out_through_its_own_boundaries(problems):
    """Kirchhoff and the power split close with blood below; nothing is grounded, a share of the
    current leaves through that blood's side and bottom, and R is scaled by the Γout areas (by
    hand: blood top πr², sides 2πr·h, h = 40, 3 mm; below: 2πr·20 mm + πr²; r = 40 mm)."""
    r, paper_area = 40.0, math.pi * 40.0**2 + 2 * math.pi * 40.0 * (40.0 + 3.0)
    added_area = 2 * math.pi * r * 20.0 + math.pi * r**2
    board, _ = problems["board"]
    for backing, (problem, s) in problems.items():
        assert [c.quantity for c in power_balance_checks(problem, s) if not c.passed] == []
        sigma, state = _body_temperature_state(problem, s)
        if backing == "blood":  # the Robin current −σ∇Φ·n = Φ/R through the blood's side and bottom
            below = ng.Integrate(state.potential / problem.potential.external_resistance, problem.mesh, ng.BND,
                                 definedon=problem.mesh.Boundaries(f"{names.BOARD_LATERAL}|{names.BOARD_BOTTOM}"))
            assert problem.potential.ground is None and problem.potential.ground_current(sigma, state.potential) == 0.0
            assert 0.01 < below / state.current < 0.9
            assert problem.potential.external_resistance / board.potential.external_resistance == pytest.approx(
                1 + added_area / paper_area, rel=2e-3)
        else:  # the board's sides are insulated and PMMA barely conducts to the ground below it
            assert abs(problem.potential.ground_current(sigma, state.potential)) < 1e-6 * state.current


def test_the_backing_matters_below_a_thin_wall_and_hardly_below_the_papers_slab(problems, coarse_mesh):
    """With the scaled R, blood 20 mm below the electrode moves R_sys by < 1 % (it is the same
    body outside); below 3 mm of tissue it is a conducting path: R_sys falls by > 2 %."""
    def impedance(problem, s) -> float:
        return _body_temperature_state(problem, s)[1].impedance

    thin = {backing: impedance(*problems[backing]) for backing in problems}
    paper = {backing: impedance(ElectroThermal(coarse_mesh, scenario(domain={"backing": backing})),
                                scenario(domain={"backing": backing})) for backing in ("board", "blood")}
    assert paper["blood"] == pytest.approx(paper["board"], rel=0.01)
    assert thin["blood"] < 0.98 * thin["board"]


def test_a_run_with_blood_below_balances_its_ledger_and_counts_that_blood_as_blood(problems):
    problem, s = problems["blood"]
    result = problem.run()
    rf = [row for row in result.timeseries if row["time_s"] <= s.protocol.rf_duration_s + 1e-9]
    assert max(row["ledger_imbalance"] for row in result.timeseries) <= 0.01
    for row in rf:
        assert row["power_catheter_and_board_w"] < 1e-3 * row["power_blood_w"]
        parts = sum(row[f"power_{region}_w"] for region in ("tissue", "blood", "saline", "catheter_and_board", "external"))
        assert parts == pytest.approx(s.protocol.power_w, rel=1e-3)
    sigma, state = _body_temperature_state(problem, s)
    below = ng.Integrate(sigma * ng.grad(state.potential) ** 2, problem.mesh, definedon=problem.mesh.Materials(names.BOARD))
    assert 1e-3 * s.protocol.power_w < below < rf[0]["power_blood_w"]  # the blood below is part of the ledger's blood
