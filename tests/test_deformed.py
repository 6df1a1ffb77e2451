"""The mesh of the deformed configuration (geometry/deformed.py), coarse, 10 g at 0° and the
study's most deformed case, 20 g at 60°."""

from __future__ import annotations

import functools
import math

import ngsolve as ng
import numpy as np
import pytest

from rfasim.geometry import deformed, names
from rfasim.geometry.meshing import vertex_positions
from rfasim.geometry.tissue import region_vertices
from rfasim.lesion import measure_lesion
from rfasim.physics.contact import capsule_signed_distance, solve_contact
from rfasim.pipeline import contact_settings
from tests.conftest import scenario

#: whole coarse simulations or solver runs: skipped by the quick development subset (README)
pytestmark = pytest.mark.slow

RADIUS = 2.33e-3 / 2


CASES = [(10.0, 0.0), (20.0, 60.0)]


@functools.lru_cache(maxsize=None)
def _solved(grams: float, angle: float):
    sc = scenario(placement={"method": "mechanics", "contact_force_g": grams, "angle_deg": angle})
    with ng.TaskManager():
        _, contact = solve_contact(sc, contact_settings(sc))
        domain = deformed.deformed_mesh(sc, contact)
    return sc, contact, domain


def _case():
    return _solved(*CASES[0])


@pytest.fixture(params=CASES, ids=lambda case: f"{case[0]:g}g-{case[1]:g}deg", scope="module")
def case(request):
    return _solved(*request.param)


@pytest.mark.parametrize("depth_mm", [0.1, 0.4, 0.9])
def test_capsule_area_below_a_plane_matches_closed_forms(depth_mm):
    d = depth_mm * 1e-3
    assert deformed.capsule_area_below(d, RADIUS, (0, 0, 1)) == pytest.approx(2 * math.pi * RADIUS * d, rel=0.01)
    # lying flat (90°): half a sphere cap (2πRd / 2) + a cylinder strip of width 2R·acos(1 − d/R) along 40 mm
    lying = math.pi * RADIUS * d + 2 * RADIUS * math.acos(1 - d / RADIUS) * 40e-3
    assert deformed.capsule_area_below(d, RADIUS, (1, 0, 0)) == pytest.approx(lying, rel=0.01)


def _split_column():
    """A tetrahedron (base triangle at z = 0, apex at z = 1) split at an interior vertex p on the
    segment from the base centroid to the apex, at z = 0.1: one lower and three side tetrahedra."""
    base = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    centroid = base.mean(axis=0)
    points = np.vstack([base, centroid + [0, 0, 0.1], centroid + [0, 0, 1.0]])
    tets = np.array([[0, 1, 2, 3], [0, 1, 3, 4], [1, 2, 3, 4], [2, 0, 3, 4]])
    return points, tets


def test_local_smoothing_untangles_a_squeezed_column_to_uniform_compression():
    # the base rises by 0.5 and the apex stays: the best motion is the linear one, d = 0.5 (1 − z),
    # J = 0.5 in every tetrahedron (the volume-weighted mean of J is the volume ratio, 0.5), so
    # p moves by 0.45; left at 0 the lower tetrahedron is inverted (J = 1 − 0.5 / 0.1 = −4)
    points, tets = _split_column()
    motion = np.array([0.5, 0.5, 0.5, 0.0, 0.0])
    movable = np.array([False, False, False, True, False])
    before = 1 + np.einsum("ei,ei->e", motion[tets], deformed.vertical_gradients(points, tets))
    assert before.min() == pytest.approx(-4.0)
    smoothed, jacobians = deformed.raise_smallest_jacobians(points, tets, motion, movable)
    assert smoothed[3] == pytest.approx(0.45, abs=1e-12)
    after = 1 + np.einsum("ei,ei->e", smoothed[tets], deformed.vertical_gradients(points, tets))
    assert after == pytest.approx(np.full(4, 0.5), abs=1e-12)
    assert jacobians == pytest.approx(after, abs=1e-12)
    assert np.array_equal(smoothed[~movable], motion[~movable])


def test_local_smoothing_leaves_motions_above_the_target_alone():
    points, tets = _split_column()
    motion = np.array([0.1, 0.1, 0.1, 0.08, 0.0])  # J ≥ 0.8 everywhere
    smoothed, _ = deformed.raise_smallest_jacobians(points, tets, motion, np.ones(5, dtype=bool))
    assert np.array_equal(smoothed, motion)


def test_the_mesh_interface_has_the_contact_area_and_no_element_degenerates(case):
    _, contact, domain = case
    assert domain.interface_area == pytest.approx(contact.contact_area, rel=0.05)
    assert domain.min_jacobian > deformed.MIN_JACOBIAN
    assert domain.cut_depth < contact.indentation


def test_the_moved_tissue_surface_is_the_contact_stage_surface(case):
    sc, contact, domain = case
    mesh = domain.meshed.mesh
    points = vertex_positions(mesh)
    def vertices(boundary):
        return {v.nr for el in mesh.Elements(ng.BND) if el.mat == boundary for v in el.vertices}

    patch = vertices(names.ELECTRODE_TISSUE)
    top = sorted(vertices(names.TISSUE_TOP) - patch)
    # far from the catheter the tissue surface is back at z = 0 (the slab is T thick again)
    far = [v for v in top if np.hypot(*points[v, :2]) > 20e-3]
    assert np.abs(points[far, 2]).max() < 1e-6
    # near it, on the displaced surface X + u(X) of the contact stage: reference points on z = 0
    # (to the piecewise-linear sampling of the surface: within 1 % of the indentation)
    # within 0.1 mm of the electrode, at the rim where the real surface leaves it tangentially
    # and the mesh keeps a blood film (docs/deformed.md), within 5 % (20 g / 60°: 4.1 %)
    near = np.array([v for v in top if np.hypot(*points[v, :2]) < 5e-3])
    height = np.abs(domain.reference_points[near, 2])
    rim = capsule_signed_distance(points[near], domain.meshed.tip_centre, domain.meshed.axis, RADIUS) < 1e-4
    assert height[~rim].max() < 0.01 * contact.indentation
    assert height[rim].max(initial=0.0) < 0.05 * contact.indentation
    # the mesh's contact patch lies on the contact stage's surface too, up to where the real
    # surface leaves the electrode tangentially at the rim (docs/deformed.md)
    assert np.abs(domain.reference_points[sorted(patch), 2]).max() < 0.03 * contact.indentation
    # and nowhere inside the electrode
    gaps = capsule_signed_distance(points[top], domain.meshed.tip_centre, domain.meshed.axis, RADIUS)
    assert gaps.min() > -1e-9


def test_reference_positions_invert_the_displacement(case):
    sc, contact, domain = case
    mesh = domain.meshed.mesh
    tissue = region_vertices(mesh, names.TISSUE)
    assert domain.inverse_residual < deformed.INVERSE_TOLERANCE
    reference = domain.reference_points[tissue]
    lab = vertex_positions(mesh)[tissue]
    offset = deformed.contact_frame_offset(contact)
    assert np.abs(deformed.displaced(contact, reference + offset) - offset - lab).max() < 1e-8
    assert reference[:, 2].max() < 0.03 * contact.indentation  # below the reference top z = 0 (to the rim, above)
    # incompressible-ish tissue: the deformed tissue volume equals the reference slab's within 0.1 %
    slab = math.pi * sc.domain.si("radius_mm") ** 2 * sc.domain.si("tissue_thickness_mm")
    assert ng.Integrate(1, mesh, definedon=mesh.Materials(names.TISSUE)) == pytest.approx(slab, rel=1e-3)


def test_points_are_located_in_the_moved_mesh_at_their_lab_coordinates(case):
    """The vertices themselves moved: a point located at lab coordinates, on a vertical line through
    the tissue, blood and patch near the contact (where the motion varies most) and far from it,
    is found where it is (its z evaluated there is its own), and the motion was not trivial."""
    _, _, domain = case
    mesh = domain.meshed.mesh
    tip = np.asarray(domain.meshed.tip_centre)
    z = np.linspace(-3e-3, tip[2], 40)
    lab = np.vstack([np.column_stack([np.full_like(z, x), np.zeros_like(z), z]) for x in (tip[0], tip[0] + 1.5e-3, 15e-3)])
    located = np.asarray(ng.z(mesh(lab[:, 0], lab[:, 1], lab[:, 2]))).ravel()
    assert np.abs(located - lab[:, 2]).max() < 1e-12
    assert np.abs(domain.motion.vec.FV().NumPy()).max() > 0.5 * domain.cut_depth


def test_moving_the_vertices_is_the_p1_deformation_of_the_curved_mesh():
    """move_vertically keeps the curved elements' high-order part: on a curved cylinder, the matrix
    of a mass + stiffness form and the volume moments equal those of Mesh.SetDeformation with the
    same P1 vertical motion, to round-off."""
    from netgen.occ import Z, Cylinder, OCCGeometry

    def curved():
        mesh = ng.Mesh(OCCGeometry(Cylinder((0, 0, 0), Z, r=0.5, h=1.0)).GenerateMesh(maxh=0.3))
        mesh.Curve(2)
        return mesh

    def measured(mesh):
        space = ng.H1(mesh, order=1)
        u, v = space.TnT()
        form = ng.BilinearForm(space)
        form += (u * v + ng.grad(u) * ng.grad(v)) * ng.dx(bonus_intorder=2)
        form.Assemble()
        moments = [ng.Integrate(f, mesh, order=6) for f in (1.0, ng.z, ng.x * ng.x + ng.z * ng.z)]
        return form.mat.AsVector().FV().NumPy().copy(), np.array(moments)

    deformed_mesh, moved_mesh = curved(), curved()
    points = vertex_positions(moved_mesh)
    motion = 0.2 * points[:, 2] * (1 + points[:, 0])  # a P1 motion that is not affine in the mesh
    deformation = ng.GridFunction(ng.VectorH1(deformed_mesh, order=1))
    deformation.components[2].vec.FV().NumPy()[:] = motion
    deformed_mesh.SetDeformation(deformation)
    deformed.move_vertically(moved_mesh, motion)
    (matrix, moments), (moved_matrix, moved_moments) = measured(deformed_mesh), measured(moved_mesh)
    assert np.array_equal(vertex_positions(moved_mesh)[:, 2], points[:, 2] + motion)
    assert abs(moved_matrix - matrix).max() < 1e-13 * abs(matrix).max()
    assert moved_moments == pytest.approx(moments, rel=1e-13)
    undeformed = measured(curved())[1]
    assert abs(moments[1] - undeformed[1]) > 1e-3  # the motion moved the centroid


def test_lesion_metrics_use_the_reference_coordinates(case):
    """A field that is a half ball of radius 3 mm in *reference* coordinates measures as one."""
    _, contact, domain = case
    mesh = domain.meshed.mesh
    tissue = region_vertices(mesh, names.TISSUE)
    tets = np.asarray(mesh.ngmesh.Elements3D().NumPy()["nodes"][:, :4], dtype=np.int64) - 1
    tets = tets[np.all(np.isin(tets, tissue), axis=1)]
    values = np.zeros(mesh.nv)
    values[tissue] = 3e-3 - np.linalg.norm(domain.reference_points[tissue], axis=1)
    metrics = measure_lesion(domain.reference_points, tets, values, 0.0, np.zeros((0, 3), dtype=np.int64))
    assert metrics.depth == pytest.approx(3e-3, rel=0.03)
    assert metrics.volume == pytest.approx(2 / 3 * math.pi * 3e-3**3, rel=0.05)


def test_an_inverting_motion_is_refused_with_its_location(monkeypatch):
    sc, contact, _ = _case()
    monkeypatch.setattr(deformed, "MIN_JACOBIAN", 0.9999)
    with ng.TaskManager(), pytest.raises(deformed.DeformedMeshError, match=r"Jacobian .* at x, y, z = "):
        deformed.deformed_mesh(sc, contact)


def test_geometry_lengths_that_differ_in_their_last_bits_give_one_geometry():
    """The indentation of 20 g / 60° (medium) on one and on two threads (5e-18 m apart, and
    netgen meshed the two differently): rounded to the same length, within half a quantum."""
    from rfasim.geometry.deformed import GEOMETRY_LENGTH_QUANTUM, geometry_length

    one, two = 0.0008549881662695398, 0.0008549881662695343
    assert geometry_length(one) == geometry_length(two)
    assert abs(geometry_length(one) - one) <= GEOMETRY_LENGTH_QUANTUM / 2
    assert geometry_length(-0.00047959757256789) == geometry_length(-0.00047959757256791)
