"""Contact-stage outputs (rfasim.report.contact_output): the VTK file with displacement, Cauchy and
von Mises stress, and the PNG of the deformed tissue top, on a coarse 10 g / 0° solve."""

from __future__ import annotations

import functools

import ngsolve as ng
import numpy as np
import pytest

from rfasim.materials.costa import COEFFICIENT_SETS, CostaLaw
from rfasim.physics.contact import GRAM_FORCE, ContactSettings, ContactSolver
from rfasim.report.contact_output import cauchy_stress_cf, contact_figure, von_mises_cf, write_contact_vtk


RADIUS = 2.33e-3 / 2
LAW = CostaLaw(10.3e3, 500e3, COEFFICIENT_SETS["usyk2002"])


@functools.lru_cache(maxsize=None)
def coarse(angle: float = 0.0):
    solver = ContactSolver(LAW, RADIUS, angle, 20e-3, 40e-3, ContactSettings(contact_h_mm=0.6, block_radius_mm=10.0))
    with ng.TaskManager():
        return solver.solve_force(10 * GRAM_FORCE)


def _at(cf: ng.CoefficientFunction, mesh: ng.Mesh, point) -> np.ndarray:
    return np.asarray(cf(mesh(*point)), dtype=float)


def test_vtk_has_the_arrays(tmp_path):
    result = coarse()
    path = write_contact_vtk(result, tmp_path / "contact")
    assert path.suffix == ".vtu" and path.exists() and path.stat().st_size > 1000
    text = path.read_text(errors="replace")
    for name in ("displacement", "stress_xx", "stress_zz", "stress_xz", "von_mises"):
        assert f'Name="{name}"' in text, name


def test_stress_is_compressive_under_the_tip_and_vanishes_far_away():
    result = coarse()
    mesh = result.displacement.space.mesh
    sigma = cauchy_stress_cf(result)
    mises = von_mises_cf(sigma)
    under = _at(sigma, mesh, (0.0, 0.0, -0.3e-3)).reshape(3, 3)
    mean_pressure = result.force / result.contact_area
    print(f"σ under the tip [kPa]: {np.round(under / 1e3, 2).tolist()}, mean contact pressure {mean_pressure / 1e3:.2f} kPa")
    assert under[2, 2] < -0.3 * mean_pressure  # compressive, of the order of the contact pressure
    np.testing.assert_allclose(under, under.T, atol=1e-6 * abs(under[2, 2]))  # symmetric
    far = float(_at(mises, mesh, (7e-3, 0.0, -15e-3)))
    near = float(_at(mises, mesh, (0.0, 0.0, -0.3e-3)))
    assert far < 0.01 * near


def test_figure_is_a_png(tmp_path):
    for angle in (0.0, 60.0):
        path = contact_figure(coarse(angle), tmp_path / f"contact_{angle:g}.png")
        data = path.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_law_is_required_without_a_solved_law():
    result = coarse()
    bare = type(result)(**{**result.__dict__, "law": None})
    with pytest.raises(ValueError, match="law"):
        cauchy_stress_cf(bare)
    assert cauchy_stress_cf(bare, LAW) is not None
