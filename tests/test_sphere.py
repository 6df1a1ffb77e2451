"""The heated-sphere convection check (rfasim.verification.sphere): its reference numbers by hand,
and the heat scheme at a curved wall in Stokes' creeping flow on the coarse electrode size with
wall layers (the cheap part of `rfasim validate --only heated_sphere_nusselt`)."""

from __future__ import annotations

import math

import ngsolve as ng
import pytest

from rfasim.config import build_scenario
from rfasim.verification import sphere


def test_reference_numbers_by_hand():
    scenario = build_scenario()
    reynolds, prandtl = sphere.flow_numbers(scenario)
    f, blood, d = scenario.flow, scenario.materials.blood, scenario.catheter.si("diameter_mm")
    assert reynolds == pytest.approx(f.density * 0.5 * d / f.dynamic_viscosity) and 550 < reynolds < 580
    assert prandtl == pytest.approx(f.dynamic_viscosity * blood.specific_heat / blood.thermal_conductivity) and 20 < prandtl < 28
    assert sphere.whitaker_nusselt(100.0, 1.0) == pytest.approx(2 + 0.4 * 10 + 0.06 * 100 ** (2 / 3))
    assert sphere.whitaker_nusselt(reynolds, prandtl) == pytest.approx(2 + (0.4 * math.sqrt(reynolds) + 0.06 * reynolds ** (2 / 3)) * prandtl**0.4)
    peclet = sphere.peclet_number(scenario)
    assert peclet == pytest.approx(reynolds * prandtl, rel=1e-3)  # ρcUd/k = (ρUd/μ)(μc/k) with blood's ρ and the flow's
    assert sphere.acrivos_goddard_nusselt(1000.0) == pytest.approx(0.991 * 10 + 0.922)


def test_stokes_velocity_vanishes_on_the_sphere_and_is_the_stream_far_away():
    scenario = build_scenario()
    a, speed = scenario.catheter.si("diameter_mm") / 2, scenario.flow.blood_velocity_m_s
    mesh = sphere.sphere_mesh(build_scenario(overrides={"mesh": {"resolution": "coarse"}}))
    velocity = sphere.stokes_velocity(scenario)
    for point in ((a, 0, 0), (0, a, 0), (-a / math.sqrt(2), 0, a / math.sqrt(2))):
        assert max(abs(c) for c in velocity(mesh(*point))) < 1e-9 * speed
    far = velocity(mesh(7 * 2 * a, 2 * a, 0))
    assert far[0] == pytest.approx(speed, rel=0.15) and abs(far[1]) < 0.1 * speed


@pytest.mark.slow
def test_the_layered_coarse_mesh_gives_acrivos_and_goddard_in_stokes_flow():
    """Measured 1.01 (4 layers, no shock capturing); without the layers 12.6 (docs/validation.md)."""
    scenario = build_scenario(overrides={"mesh": {"resolution": "coarse", "wall_layer_count": 4}, "thermal": {"shock_capturing": 0.0}})
    with ng.TaskManager():
        mesh = sphere.sphere_mesh(scenario)
        result = sphere.sphere_nusselt(mesh, sphere.stokes_velocity(scenario), scenario,
                                       sphere.acrivos_goddard_nusselt(sphere.peclet_number(scenario)))
    assert result.ratio == pytest.approx(1.0, abs=0.05)
    assert result.outflow_measured == pytest.approx(result.measured, rel=0.05)  # what leaves the wall leaves the channel
