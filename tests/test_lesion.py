"""Tests of rfasim.lesion against exact numbers.

Mesh used for the ellipsoid cases: structured box x, y in [-6, 6] mm, z in [-8, 0] mm,
spacing h = 0.25 mm (48 x 48 x 32 cubes, each split into 6 Kuhn tetrahedra: 442 368 tets).
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull, QhullError
from scipy.stats import qmc

from rfasim.lesion import (
    LesionMetrics,
    lesion_points,
    max_feret_diameter_2d,
    measure_lesion,
    superlevel_volume,
    tet_fraction_above,
    tet_volumes,
)

from rfasim.verification.lesion_reference import (TiltedEllipsoid, box_mesh, measured_tilted_ellipsoid, reference_box,
                                                   top_triangles)

MM = 1e-3


# --------------------------------------------------------------------------- helpers


def signed_volumes(points, tets):
    p = points[tets]
    return np.einsum("ij,ij->i", p[:, 1] - p[:, 0],
                     np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0])) / 6.0


def clipped_volume(tet_xyz, u, c):
    """Independent reference: volume of the polytope {u >= c} by explicit clipping + hull."""
    pts = [tet_xyz[i] for i in range(4) if u[i] >= c]
    for i, j in itertools.combinations(range(4), 2):
        if (u[i] >= c) != (u[j] >= c):
            hi, lo = (i, j) if u[i] >= c else (j, i)
            t = (u[hi] - c) / (u[hi] - u[lo])
            pts.append(tet_xyz[hi] + t * (tet_xyz[lo] - tet_xyz[hi]))
    if len(pts) < 4:
        return 0.0
    try:
        return ConvexHull(np.array(pts)).volume
    except QhullError:  # flat polytope
        return 0.0


def divided_difference_fraction_below(u, c):
    """The textbook truncated-power divided difference (distinct values only)."""
    return sum(
        max(c - u[i], 0.0) ** 3 / math.prod(u[j] - u[i] for j in range(4) if j != i)
        for i in range(4)
    )


# --------------------------------------------------------------------------- ellipsoid


H_ELL = 0.25 * MM
A_ELL, B_ELL, C_ELL = 3.6 * MM, 3.0 * MM, 4.0 * MM


@pytest.fixture(scope="module")
def ellipsoid_mesh():
    points, tets, top = reference_box(H_ELL)
    assert np.isclose(np.ptp(points[:, 0]), 12 * MM) and np.isclose(points[:, 2].min(), -8 * MM)
    return points, tets, top


def ellipsoid_exact(z0):
    """Exact metrics of {1 - (x/a)^2 - (y/b)^2 - ((z-z0)/c)^2 >= 0} ∩ {z <= 0}."""
    a, b, c = A_ELL, B_ELL, C_ELL
    s1 = (0.0 - z0) / c  # normalised height of the cut plane, in (-1, 1)
    shrink = math.sqrt(1.0 - s1**2)  # semi-axes of the surface ellipse = shrink * (a, b)
    depth = c - z0
    # projection of the part below z = 0: the full equatorial ellipse if the centre is in
    # the tissue, otherwise the surface ellipse (largest section)
    width = 2 * max(a, b) * (1.0 if z0 < 0 else shrink)
    # V = ∫ π a b (1 - s²) c ds from s = -1 to s1
    volume = math.pi * a * b * c * (s1 - s1**3 / 3.0 + 2.0 / 3.0)
    return dict(depth=depth, width=width, volume=volume,
                surface_length=2 * a * shrink, surface_width=2 * b * shrink)


@pytest.mark.parametrize("z0", [-1.0 * MM, 1.5 * MM])
def test_ellipsoid_cut_by_surface(ellipsoid_mesh, z0):
    points, tets, tris = ellipsoid_mesh
    x, y, z = points.T
    u = 1.0 - (x / A_ELL) ** 2 - (y / B_ELL) ** 2 - ((z - z0) / C_ELL) ** 2
    got = measure_lesion(points, tets, u, 0.0, tris, surface_level=0.0)
    exact = ellipsoid_exact(z0)
    for name, ref in exact.items():
        val = getattr(got, name)
        assert val == pytest.approx(ref, rel=0.01), (name, val, ref, val / ref - 1)
    # the P1 interpolant of this concave quadratic lies below u: the lesion is contained
    # in the exact one, so no metric may exceed the exact value
    for name, ref in exact.items():
        assert getattr(got, name) <= ref * (1 + 1e-12), name


def test_rotated_offset_ellipsoid_as_a_tilted_lesion():
    """A lesion skewed like a tilted one (rfasim.verification.lesion_reference): semi-axes
    (3.6, 2.4, 2.0) mm, the long axis tilted 35° in the xz-plane, centred off the axis at
    (1.0, −0.5, −3.5) mm, inside the tissue; D, W, V against their closed forms."""
    ellipsoid = TiltedEllipsoid()
    exact, got = ellipsoid.exact(), measured_tilted_ellipsoid(ellipsoid)
    for name in ("volume", "depth", "width", "surface_width"):
        assert got[name] == pytest.approx(exact[name], rel=0.01, abs=1e-12), (name, got[name], exact[name])
        assert got[name] <= exact[name] * (1 + 1e-12), name  # the P1 interpolant of a concave quadratic lies below it
    # the skew: the deepest point lies off the centre (+1.60 mm), within a quarter of the flat bottom's mesh cells
    assert exact["deepest_offset"] == pytest.approx(1.60 * MM, abs=0.005 * MM)
    assert got["deepest_offset"] == pytest.approx(exact["deepest_offset"], abs=0.3 * MM)


def test_ellipsoid_numbers_are_what_the_docstring_says():
    e = ellipsoid_exact(-1.0 * MM)
    assert e["depth"] == pytest.approx(5.0 * MM)
    assert e["width"] == pytest.approx(7.2 * MM)
    assert e["surface_length"] == pytest.approx(7.2 * MM * math.sqrt(15) / 4)
    e = ellipsoid_exact(1.5 * MM)
    assert e["depth"] == pytest.approx(2.5 * MM)
    assert e["width"] == pytest.approx(e["surface_length"])


# --------------------------------------------------------------------------- single tet


coord = st.floats(-1.0, 1.0, allow_nan=False)
tet_coords = st.lists(coord, min_size=12, max_size=12).map(lambda v: np.array(v).reshape(4, 3))
tied_values = st.lists(st.integers(-3, 3).map(float), min_size=4, max_size=4)
float_values = st.lists(st.floats(-10.0, 10.0, allow_nan=False), min_size=4, max_size=4)
values4 = st.one_of(tied_values, float_values)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(xyz=tet_coords, u=values4, data=st.data())
def test_single_tet_fraction_matches_clipping(xyz, u, data):
    vol = tet_volumes(xyz, np.array([[0, 1, 2, 3]]))[0]
    assume(vol > 1e-2)
    c = data.draw(st.one_of(st.sampled_from(u), st.floats(-11.0, 11.0, allow_nan=False)))
    frac = float(tet_fraction_above(np.array(u), c))
    assert 0.0 <= frac <= 1.0
    ref = clipped_volume(xyz, u, c)
    assert frac * vol == pytest.approx(ref, rel=1e-9, abs=1e-9 * vol)
    # and through the mesh-level entry point
    vmesh = superlevel_volume(xyz, np.array([[0, 1, 2, 3]]), np.array(u), c)
    assert vmesh == pytest.approx(ref, rel=1e-9, abs=1e-9 * vol)


@settings(max_examples=300, deadline=None)
@given(u=st.lists(st.floats(-5.0, 5.0), min_size=4, max_size=4, unique=True),
       c=st.floats(-6.0, 6.0))
def test_single_tet_fraction_matches_divided_difference(u, c):
    assume(min(abs(p - q) for p, q in itertools.combinations(u, 2)) > 0.05)
    below = divided_difference_fraction_below(u, c)
    assert float(tet_fraction_above(np.array(u), c)) == pytest.approx(1.0 - below, abs=1e-9)


def test_single_tet_fraction_quasi_monte_carlo():
    """Sobol' points mapped uniformly into a tet (sorted-uniform barycentrics)."""
    s = np.sort(qmc.Sobol(3, scramble=True, seed=1).random_base2(17), axis=1)
    bary = np.column_stack([s[:, 0], s[:, 1] - s[:, 0], s[:, 2] - s[:, 1], 1.0 - s[:, 2]])
    for u, c in [([0.0, 1.0, 2.0, 3.0], 0.7), ([0.0, 1.0, 2.0, 3.0], 1.5),
                 ([0.0, 1.0, 2.0, 3.0], 2.6), ([1.0, 1.0, -2.0, 4.0], 1.0),
                 ([0.5, 0.5, 0.5, 0.5], 0.5), ([2.0, -1.0, 2.0, -1.0], 0.0)]:
        mc = np.mean(bary @ np.array(u) >= c)
        assert float(tet_fraction_above(np.array(u), c)) == pytest.approx(mc, abs=2e-3)


def test_tet_fraction_ties_and_constant():
    f = tet_fraction_above
    assert float(f(np.array([1.0, 1.0, 1.0, 1.0]), 1.0)) == 1.0  # constant == c: inside
    assert float(f(np.array([1.0, 1.0, 1.0, 1.0]), 1.0 + 1e-9)) == 0.0
    assert float(f(np.array([0.0, 0.0, 1.0, 1.0]), 0.0)) == 1.0
    assert float(f(np.array([0.0, 0.0, 1.0, 1.0]), 1.0)) == 0.0
    assert float(f(np.array([0.0, 0.0, 1.0, 1.0]), 0.5)) == pytest.approx(0.5)
    assert float(f(np.array([0.0, 0.0, 0.0, 1.0]), 0.5)) == pytest.approx(0.125)
    assert float(f(np.array([0.0, 1.0, 1.0, 1.0]), 0.5)) == pytest.approx(0.875)
    # huge values: no overflow of the cubes
    assert float(f(np.array([0.0, 1e200, 2e200, 3e200]), 1.5e200)) == pytest.approx(
        1.0 - divided_difference_fraction_below([0.0, 1.0, 2.0, 3.0], 1.5))


# --------------------------------------------------------------------------- linear field


def test_linear_field_exact_depth_volume_and_extents():
    h = 1.0 * MM
    x = np.linspace(-5 * MM, 5 * MM, 11)
    z = np.linspace(-8 * MM, 0.0, 9)
    points, tets = box_mesh(x, x, z)
    tris = top_triangles(points, tets, 0.0)
    # jitter interior coordinates (boundaries stay flat) so the tets are general
    rng = np.random.default_rng(0)
    interior = np.column_stack([
        np.abs(points[:, 0]) < 5 * MM - 1e-12,
        np.abs(points[:, 1]) < 5 * MM - 1e-12,
        (points[:, 2] < -1e-12) & (points[:, 2] > -8 * MM + 1e-12),
    ])
    sv0 = signed_volumes(points, tets)
    points = points + interior * rng.uniform(-0.1 * h, 0.1 * h, points.shape)
    sv = signed_volumes(points, tets)
    assert np.all(np.sign(sv) == np.sign(sv0))  # no tet inverted by the jitter
    assert np.sum(np.abs(sv)) == pytest.approx(1e-4 * 8e-3, rel=1e-12)

    area = (10 * MM) ** 2
    depth_of = -points[:, 2]  # depth below the surface z = 0
    d = 3.3 * MM

    # u = -depth = z, threshold -d: the lesion is the top slab {depth <= d}
    m = measure_lesion(points, tets, -depth_of, -d, tris)
    assert m.depth == pytest.approx(d, rel=1e-12)
    assert m.volume == pytest.approx(area * d, rel=1e-12)
    assert m.width == pytest.approx(10 * MM * math.sqrt(2), rel=1e-12)
    assert m.surface_length == pytest.approx(10 * MM, rel=1e-12)
    assert m.surface_width == pytest.approx(10 * MM, rel=1e-12)
    # surface level shifts the depth only
    m2 = measure_lesion(points, tets, -depth_of, -d, tris, surface_level=1 * MM)
    assert m2.depth == pytest.approx(d + 1 * MM, rel=1e-12)
    assert m2.volume == m.volume

    # u = -z = depth, threshold d: the lesion is the bottom slab {depth >= d}
    m = measure_lesion(points, tets, depth_of, d, tris)
    assert m.depth == pytest.approx(8 * MM, rel=1e-12)
    assert m.volume == pytest.approx(area * (8 * MM - d), rel=1e-12)
    assert m.width == pytest.approx(10 * MM * math.sqrt(2), rel=1e-12)
    assert m.surface_length == 0.0 and m.surface_width == 0.0

    # thresholds on the grid planes z = -2 mm (jittered layer) and z = -8 mm (the flat
    # bottom: a whole layer of vertices ties exactly with the threshold)
    for z_cut in (-2 * MM, -8 * MM):
        m = measure_lesion(points, tets, points[:, 2], z_cut, tris)
        assert m.depth == pytest.approx(-z_cut, rel=1e-12)
        assert m.volume == pytest.approx(area * -z_cut, rel=1e-12)
    m = measure_lesion(points, tets, points[:, 2], 0.0, tris)  # only the surface plane
    assert m.depth == 0.0 and m.volume == 0.0
    assert m.surface_length == pytest.approx(10 * MM, rel=1e-12)


def test_to_mm_and_frozen():
    m = LesionMetrics(depth=5e-3, width=7.2e-3, volume=1.5e-7, surface_width=2e-3,
                      surface_length=3e-3)
    assert m.to_mm() == pytest.approx({"depth_mm": 5.0, "width_mm": 7.2, "volume_mm3": 150.0,
                                       "surface_width_mm": 2.0, "surface_length_mm": 3.0})
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.depth = 1.0  # type: ignore[misc]


# --------------------------------------------------------------------------- Feret diameter


@settings(max_examples=300, deadline=None)
@given(st.one_of(
    st.lists(st.tuples(st.integers(-3, 3), st.integers(-3, 3)), min_size=1, max_size=30),
    st.lists(st.tuples(st.floats(-1, 1), st.floats(-1, 1)), min_size=1, max_size=60),
    st.lists(st.floats(-1, 1), min_size=1, max_size=20).map(  # collinear
        lambda t: [(0.3 + 2 * s, -0.1 + 0.5 * s) for s in t]),
))
def test_feret_diameter_matches_brute_force(pts):
    p = np.array(pts, dtype=float)
    brute = np.sqrt(np.max(np.sum((p[:, None, :] - p[None, :, :]) ** 2, axis=-1)))
    assert max_feret_diameter_2d(p) == pytest.approx(brute, rel=1e-12, abs=1e-14)


def test_feret_diameter_many_hull_vertices():
    t = np.linspace(0, 2 * np.pi, 5000, endpoint=False)
    p = np.column_stack([3.0 * np.cos(t), 2.0 * np.sin(t)])
    assert max_feret_diameter_2d(p) == pytest.approx(6.0, rel=1e-12)
    assert max_feret_diameter_2d(np.zeros((0, 2))) == 0.0


# --------------------------------------------------------------------------- edge cases


def _small_mesh():
    g = np.linspace(-1 * MM, 1 * MM, 3)
    points, tets = box_mesh(g, g, np.linspace(-2 * MM, 0.0, 3))
    return points, tets, top_triangles(points, tets, 0.0)


def test_empty_lesion_gives_zeros():
    points, tets, tris = _small_mesh()
    u = np.zeros(len(points))
    m = measure_lesion(points, tets, u, 1.0, tris)
    assert m == LesionMetrics(0.0, 0.0, 0.0, 0.0, 0.0)
    assert lesion_points(points, tets, u, 1.0).shape == (0, 3)
    # no tets / no surface triangles at all
    m = measure_lesion(points, np.zeros((0, 4), int), u, -1.0, np.zeros((0, 3), int))
    assert m == LesionMetrics(0.0, 0.0, 0.0, 0.0, 0.0)


def test_vertices_outside_the_tissue_are_ignored():
    points, tets, tris = _small_mesh()
    points = np.vstack([points, [[0.0, 0.0, -50 * MM]]])  # e.g. a blood/electrode node
    u = np.zeros(len(points))
    u[-1] = 10.0
    assert measure_lesion(points, tets, u, 1.0, tris) == LesionMetrics(0.0, 0.0, 0.0, 0.0, 0.0)


def test_single_hot_vertex_on_surface():
    points, tets, tris = _small_mesh()
    u = np.zeros(len(points))
    centre = int(np.argmin(np.sum(points**2, axis=1)))  # (0, 0, 0)
    u[centre] = 1.0
    m = measure_lesion(points, tets, u, 0.5, tris)
    # the lesion is the star of the vertex scaled by 1/2 towards it
    assert m.depth == pytest.approx(0.5 * MM)
    assert m.surface_length == pytest.approx(1.0 * MM)
    assert m.surface_width == pytest.approx(1.0 * MM)
    star = np.any(tets == centre, axis=1)
    assert m.volume == pytest.approx(tet_volumes(points, tets[star]).sum() / 8)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_values_raise(bad):
    points, tets, tris = _small_mesh()
    u = np.zeros(len(points))
    u[3] = bad
    with pytest.raises(ValueError, match="NaN"):
        measure_lesion(points, tets, u, 0.5, tris)
    with pytest.raises(ValueError):
        measure_lesion(points, tets, np.zeros(len(points)), bad, tris)
    p = points.copy()
    p[0, 0] = bad
    with pytest.raises(ValueError):
        measure_lesion(p, tets, np.zeros(len(points)), 0.5, tris)


def test_malformed_input_raises():
    points, tets, tris = _small_mesh()
    u = np.zeros(len(points))
    with pytest.raises(ValueError, match="values"):
        measure_lesion(points, tets, u[:-1], 0.5, tris)
    with pytest.raises(ValueError, match="points"):
        measure_lesion(points[:, :2], tets, u, 0.5, tris)
    with pytest.raises(ValueError, match="tets"):
        measure_lesion(points, tets[:, :3], u, 0.5, tris)
    with pytest.raises(ValueError, match="tets"):
        measure_lesion(points, tets.astype(float), u, 0.5, tris)
    with pytest.raises(ValueError, match="out of range"):
        measure_lesion(points, tets + len(points), u, 0.5, tris)
    with pytest.raises(ValueError, match="surface_triangles"):
        measure_lesion(points, tets, u, 0.5, tris[:, :2])
