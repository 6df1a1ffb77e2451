"""The flat-plate convective heat transfer check (rfasim.verification.convection) against the
boundary-layer solutions it is built on: Blasius' wall shear, and the wall heat flux of the
pipeline's heat solver where the wall layer is resolved."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfasim.config import build_scenario
from rfasim.verification.convection import blasius_solution, flat_plate_nusselt, plate_mesh, velocity_field

#: a wall element size that resolves the thermal boundary layer (~0.1–0.3 mm) to within a few per cent
RESOLVED_H_MM = 0.0375


def test_blasius_solution_has_the_classic_wall_shear_and_free_stream():
    eta, f, fprime = blasius_solution()
    wall_shear = (fprime[1] - fprime[0]) / (eta[1] - eta[0])  # f''(0) = 0.33206 (Blasius, Howarth)
    assert wall_shear == pytest.approx(0.33206, rel=2e-3)
    assert fprime[-1] == pytest.approx(1.0, abs=1e-10) and f[0] == pytest.approx(0.0, abs=1e-12)
    assert eta[-1] - f[-1] == pytest.approx(1.7208, rel=1e-3)  # the displacement thickness, in η


def test_the_prescribed_velocity_is_the_boundary_layer_and_uniform_upstream():
    mesh = plate_mesh(0.3)
    speed, viscosity = 0.5, 2e-6
    field = velocity_field("blasius", speed, viscosity)
    eta, _, fprime = blasius_solution()
    x, y = 5e-3, 1e-4
    u, v = field(mesh(x, y))
    assert u == pytest.approx(speed * np.interp(y * math.sqrt(speed / (viscosity * x)), eta, fprime), rel=1e-3)
    assert 0 < v < 0.01 * speed  # the layer grows: a small outward velocity
    assert field(mesh(-1e-3, 1e-4)) == pytest.approx((speed, 0.0))


@pytest.mark.parametrize("profile", ["blasius", "slug"])
def test_the_resolved_wall_flux_matches_the_boundary_layer_solution(profile):
    # without the shock capturing (it adds crosswind diffusion at the wall), the Galerkin/SUPG
    # solution's consistent wall flux must be within 10 % of 0.332 Re^½ Pr^⅓ and 0.564 Pe^½
    scenario = build_scenario(overrides={"thermal": {"shock_capturing": 0.0}})
    windows = flat_plate_nusselt(scenario, RESOLVED_H_MM, profile)
    assert [(w.x_from_mm, w.x_to_mm) for w in windows] == [(2.0, 4.0), (4.0, 6.0), (6.0, 8.0)]
    for window in windows:
        assert window.ratio == pytest.approx(1.0, abs=0.1), window


def test_a_hotter_plate_loses_proportionally_more_heat():
    # the problem is linear in T_w − T_∞: the Nusselt number does not depend on the excess
    scenario = build_scenario()
    one, two = (flat_plate_nusselt(scenario, 0.3, "blasius", wall_excess_k=excess) for excess in (5.0, 20.0))
    for a, b in zip(one, two):
        assert a.measured == pytest.approx(b.measured, rel=1e-6)


WALL_LAYERS_MM = (0.02, 0.03, 0.045, 0.0675)  # mesh.wall_layer_count = 4 at the default first layer and growth


@pytest.mark.parametrize("profile", ["blasius", "slug"])
def test_wall_layers_resolve_the_wall_flux_at_the_pipelines_element_size(profile):
    # 0.6 mm is the medium lesion zone's h on the tissue surface: without layers the flux is far
    # off, with four layers within 10 % (no shock capturing: docs/validation.md)
    scenario = build_scenario(overrides={"thermal": {"shock_capturing": 0.0}})
    layered = flat_plate_nusselt(scenario, 0.6, profile, wall_layers_mm=WALL_LAYERS_MM)
    bare = flat_plate_nusselt(scenario, 0.6, profile)
    assert all(w.ratio == pytest.approx(1.0, abs=0.1) for w in layered), layered
    assert any(abs(w.ratio - 1.0) > 0.3 for w in bare), bare


def test_the_plate_mesh_grows_the_requested_layers_from_the_plate():
    mesh = plate_mesh(0.6, wall_layers_mm=WALL_LAYERS_MM)
    heights = sorted({round(v.point[1] * 1e3, 5) for v in mesh.vertices if 4e-3 < v.point[0] < 6e-3 and v.point[1] < 2e-4})
    assert heights[:5] == pytest.approx([0.0, 0.02, 0.05, 0.095, 0.1625], abs=1e-6)
