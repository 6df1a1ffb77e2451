"""The wall layers inserted into a tetrahedral mesh (rfasim.geometry.layers), on a ball in a box."""

from __future__ import annotations

import ngsolve as ng
import numpy as np
import pytest
from netgen.occ import Box, OCCGeometry, Pnt, Sphere

from rfasim.geometry.layers import MIN_SCALE, TAPER, insert_wall_layers, signed_volumes

MM = 1e-3
RADIUS = 1.0 * MM
THICKNESSES = [0.02 * MM, 0.03 * MM, 0.045 * MM]


def ball_in_box(half: float = 3.0 * MM):
    box = Box(Pnt(-half, -half, -half), Pnt(half, half, half))
    box.faces.name = "outer"
    ball = Sphere(Pnt(0, 0, 0), RADIUS)
    ball.faces.name = "ball"
    body = box - ball
    body.solids.name = "fluid"
    return OCCGeometry(body).GenerateMesh(maxh=0.4 * MM)


def arrays(ngmesh):
    points = np.array(ngmesh.Coordinates(), dtype=float)
    tets = ngmesh.Elements3D().NumPy()["nodes"].astype(np.int64) - 1
    triangles = ngmesh.Elements2D().NumPy()["nodes"][:, :3].astype(np.int64) - 1
    return points, tets, triangles


@pytest.fixture(scope="module")
def layered():
    before = ball_in_box()
    points, tets, _ = arrays(before)
    original = (len(points), len(tets), float(np.abs(signed_volumes(points, tets)).sum()))
    report, _ = insert_wall_layers(before, ("ball",), "fluid", THICKNESSES, (0.0, 0.0, 0.0), 10 * MM)
    return before, original, report


def test_every_ball_vertex_gets_a_stack_of_three_layers(layered):
    ngmesh, (vertices, elements, _), report = layered
    points, tets, _ = arrays(ngmesh)
    assert report.grown == report.wall_vertices > 0
    assert len(points) == vertices + 3 * report.grown
    assert len(tets) == elements + report.tetrahedra
    # three tetrahedra per wall triangle and layer
    triangles = ngmesh.Elements2D().NumPy()
    ball = sum(1 for fd in ngmesh.FaceDescriptors() if fd.bcname == "ball")
    assert ball == 1
    ball_triangles = int(np.count_nonzero(triangles["index"] == [i for i, fd in enumerate(ngmesh.FaceDescriptors(), 1)
                                                                 if fd.bcname == "ball"][0]))
    assert report.tetrahedra == 3 * 3 * ball_triangles


def test_the_layers_stack_up_at_their_thicknesses_along_the_normal(layered):
    ngmesh, (vertices, _, _), report = layered
    points, _, _ = arrays(ngmesh)
    for level, height in enumerate(np.cumsum(THICKNESSES)):
        stack = points[vertices + level * report.grown: vertices + (level + 1) * report.grown]
        # radial, and stretched by 1/cos of the largest tilt of a vertex's triangles against its
        # normal (~0.2 rad for 0.4 mm triangles on a 1 mm ball) to keep the height normal to them
        radial = np.linalg.norm(stack, axis=1) - RADIUS
        assert np.all(radial > height) and np.all(radial < 1.05 * height)


def test_the_mesh_stays_conforming_oriented_and_fills_the_same_volume(layered):
    ngmesh, (_, _, total), _ = layered
    points, tets, triangles = arrays(ngmesh)
    volumes = signed_volumes(points, tets)
    assert np.all(np.sign(volumes) == np.sign(volumes[0]))
    assert np.abs(volumes).sum() == pytest.approx(total, rel=1e-12)
    faces = np.sort(np.concatenate([tets[:, [1, 2, 3]], tets[:, [0, 2, 3]], tets[:, [0, 1, 3]], tets[:, [0, 1, 2]]]), axis=1)
    unique, counts = np.unique(faces, axis=0, return_counts=True)
    assert counts.max() == 2  # no face shared by three elements
    boundary = {tuple(f) for f in unique[counts == 1]}
    assert boundary == {tuple(sorted(t)) for t in triangles}  # the only open faces are the surface elements


def test_curved_layers_have_no_inverted_element_and_keep_the_ball(layered):
    ngmesh, _, _ = layered
    mesh = ng.Mesh(ngmesh)
    mesh.Curve(2)
    det = ng.Det(ng.specialcf.JacobianMatrix(3))
    negative = ng.Integrate(ng.IfPos(-det, 1.0, 0.0), mesh, element_wise=True).NumPy()
    assert np.count_nonzero(negative) == 0
    assert ng.Integrate(1, mesh, ng.BND, definedon=mesh.Boundaries("ball")) == pytest.approx(4 * np.pi * RADIUS**2, rel=1e-3)


def test_the_layers_taper_to_none_beyond_their_radius():
    ngmesh = ball_in_box(half=4.0 * MM)
    points, _, _ = arrays(ngmesh)
    # full height within 0.5 mm of a point on the ball's equator, none beyond 0.75 mm
    centre = (RADIUS, 0.0, 0.0)
    report, _ = insert_wall_layers(ngmesh, ("ball",), "fluid", THICKNESSES, centre, 0.5 * MM)
    distance = np.linalg.norm(points - np.asarray(centre), axis=1)
    on_ball = np.abs(np.linalg.norm(points, axis=1) - RADIUS) < 1e-9
    reach = (TAPER - (TAPER - 1) * MIN_SCALE) * 0.5 * MM  # where the taper falls below MIN_SCALE
    assert report.grown == np.count_nonzero(on_ball & (distance < reach))
    assert 0 < report.grown < report.wall_vertices
    assert report.thinned > 0
