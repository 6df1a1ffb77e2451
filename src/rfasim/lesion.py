"""Lesion metrics of a piecewise-linear (P1) nodal field on a tetrahedral mesh.

Pure numpy/scipy; no finite-element library is needed. Everything is measured in the
**reference (undeformed) configuration**, in SI units (metres).

Inputs
------
``points`` (n, 3)
    vertex coordinates in the reference configuration;
``tets`` (m, 4)
    vertex indices of the tissue tetrahedra (only vertices referenced by ``tets`` belong to
    the tissue; other rows of ``points`` are ignored for the volumetric metrics);
``values`` (n,)
    nodal field ``u``; the lesion is the superlevel set ``L = {u_h >= c}`` of its P1
    interpolant ``u_h`` for the threshold ``c``;
``surface_triangles`` (k, 3)
    vertex indices of the triangles of the tissue's upper boundary;
``surface_level``
    ``z`` of the undeformed tissue surface; depth increases downwards (``-z``).

Definitions
-----------
*Lesion point set* ``P``: the tissue vertices with ``u >= c`` plus the points where tet
edges cross ``u = c`` (linear interpolation along the edge, for edges with one end
``>= c`` and the other ``< c``). Inside one tetrahedron ``{u_h >= c}`` is a convex polytope
whose vertices are exactly such points, so the extreme of any linear functional over ``L``
is attained on ``P``: depth and width below are exact for the P1 field (no sampling).

*Depth* ``D = max_{p in P} (surface_level - z_p)``; ``0`` when the lesion is empty.

*Width* ``W``: the largest horizontal extent, i.e. the maximum Feret (caliper) diameter of
the projection of ``P`` on the ``xy``-plane, computed as the diameter of its 2-D convex
hull (``scipy.spatial.ConvexHull`` + rotating calipers). Fewer than three points and
coincident or collinear points are handled directly. ``0`` when the lesion is empty.

*Volume* ``V = sum_T |T| * (1 - F_T(c))``, the exact volume of ``{u_h >= c}``. For a linear
function on a tetrahedron with vertex values ``u_i`` the volume fraction where ``u <= c`` is
the truncated-power divided difference

    ``F(c) = sum_i (c - u_i)_+^3 / prod_{j != i} (u_j - u_i)``.

That expression is singular for tied values and cancels badly for near ties, so it is
evaluated in an equivalent, tie-free form. With the sorted shifted values
``w_0 <= w_1 <= w_2 <= w_3`` (``w_i = u_i - c``) and, for an edge ``(i, j)`` crossing the
level, ``r_ij = -w_i / (w_j - w_i)`` (the fraction of the edge below ``c``, from ``i``) and
``s_ij = 1 - r_ij``, the fraction *above* the threshold is

* ``1``                                     if ``w_0 >= 0``;
* ``1 - r_01 r_02 r_03``                    if ``w_0 < 0 <= w_1`` (corner tet below);
* ``s_02 s_12 + r_02 s_03 s_13 + s_02 r_12 s_13``   if ``w_1 < 0 < w_2`` (wedge: the
  above-part coned from vertex 3 into three tets);
* ``s_30 s_31 s_32`` with ``s_3i = w_3 / (w_3 - w_i)``   if ``w_2 <= 0 < w_3`` (corner tet
  above);
* ``0``                                     if ``w_3 <= 0``.

These agree with ``1 - F(c)`` for distinct values (the wedge formula is the divided
difference with the common factor ``u_1 - u_0`` cancelled analytically). Every factor lies
in [0, 1] and every denominator is strictly positive in its branch, so ties,
constant tets and a threshold equal to vertex values need no special treatment. A tet
that is constant and equal to ``c`` counts as inside (``u >= c``). Tet volumes come from
the reference coordinates. Fully vectorised over tets.

*Surface lesion*: the same construction restricted to ``surface_triangles``: the
triangle vertices with ``u >= c`` plus the crossings on triangle edges.
``surface_length`` is its extent along ``x`` (``max x - min x``), ``surface_width`` its
extent along ``y``; both ``0`` when the surface lesion is empty.

Invalid input (NaN/inf in ``values``, ``points`` or ``threshold``; shape mismatches;
non-integer or out-of-range indices) raises :class:`ValueError`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from rfasim.units import SI_FACTOR

__all__ = [
    "LesionMetrics",
    "measure_lesion",
    "lesion_points",
    "superlevel_volume",
    "tet_fraction_above",
    "tet_volumes",
    "max_feret_diameter_2d",
]

#: the six edges of a tetrahedron as local vertex pairs
_TET_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])
#: the three edges of a triangle
_TRI_EDGES = np.array([[0, 1], [1, 2], [2, 0]])


@dataclass(frozen=True)
class LesionMetrics:
    """Lesion dimensions in SI units (m, m³); see the module docstring for definitions."""

    depth: float
    width: float
    volume: float
    surface_width: float
    surface_length: float

    def to_mm(self) -> dict[str, float]:
        """The metrics in millimetres (volume in mm³), keyed with their unit."""
        mm, mm3 = SI_FACTOR["mm"], SI_FACTOR["mm^3"]
        return {
            "depth_mm": self.depth / mm,
            "width_mm": self.width / mm,
            "volume_mm3": self.volume / mm3,
            "surface_width_mm": self.surface_width / mm,
            "surface_length_mm": self.surface_length / mm,
        }


# --------------------------------------------------------------------------- validation


def _as_points(points) -> np.ndarray:
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (n, 3); got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("points contain NaN or inf")
    return pts


def _as_cells(cells, width: int, n_points: int, name: str) -> np.ndarray:
    arr = np.asarray(cells)
    if arr.size == 0:
        return np.zeros((0, width), dtype=np.intp)
    if arr.ndim != 2 or arr.shape[1] != width:
        raise ValueError(f"{name} must have shape (m, {width}); got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{name} must be an integer array; got dtype {arr.dtype}")
    if arr.min() < 0 or arr.max() >= n_points:
        raise ValueError(
            f"{name} index out of range [0, {n_points}): min {arr.min()}, max {arr.max()}"
        )
    return arr.astype(np.intp, copy=False)


def _as_values(values, n_points: int) -> np.ndarray:
    vals = np.asarray(values, dtype=float)
    if vals.ndim != 1 or vals.shape[0] != n_points:
        raise ValueError(f"values must have shape ({n_points},) to match points; got {vals.shape}")
    if not np.all(np.isfinite(vals)):
        bad = int(np.count_nonzero(~np.isfinite(vals)))
        raise ValueError(f"values contain {bad} NaN/inf entries; refusing to measure a lesion")
    return vals


def _as_scalar(x, name: str) -> float:
    arr = np.asarray(x, dtype=float)
    if arr.ndim != 0:
        raise ValueError(f"{name} must be a scalar; got shape {arr.shape}")
    val = float(arr)
    if not np.isfinite(val):
        raise ValueError(f"{name} must be finite; got {val}")
    return val


# --------------------------------------------------------------------------- volume


def tet_volumes(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Unsigned volumes of the tetrahedra ``tets`` (m, 4) of ``points`` (n, 3)."""
    p = np.asarray(points, dtype=float)
    t = np.asarray(tets, dtype=np.intp)
    p0 = p[t[:, 0]]
    e1 = p[t[:, 1]] - p0
    e2 = p[t[:, 2]] - p0
    e3 = p[t[:, 3]] - p0
    det = (
        e1[:, 0] * (e2[:, 1] * e3[:, 2] - e2[:, 2] * e3[:, 1])
        - e1[:, 1] * (e2[:, 0] * e3[:, 2] - e2[:, 2] * e3[:, 0])
        + e1[:, 2] * (e2[:, 0] * e3[:, 1] - e2[:, 1] * e3[:, 0])
    )
    return np.abs(det) / 6.0


def tet_fraction_above(tet_values, threshold: float) -> np.ndarray:
    """Volume fraction of each tet where its linear interpolant is ``>= threshold``.

    ``tet_values`` is (m, 4) (or (4,)); returns (m,) in [0, 1] (a numpy float for (4,)).
    Exact (up to rounding) for any values, ties included; see the module docstring.
    """
    w = np.asarray(tet_values, dtype=float)
    single = w.ndim == 1
    w = np.atleast_2d(w)
    if w.shape[-1] != 4:
        raise ValueError(f"tet_values must have shape (m, 4); got {w.shape}")
    w = np.sort(w - float(threshold), axis=1)
    # the fraction is scale invariant: normalise so that sums like a + w stay finite
    scale = np.max(np.abs(w), axis=1)
    w = w / np.where(scale > 0.0, scale, 1.0)[:, None]
    w0, w1, w2, w3 = w.T

    out = np.zeros(w.shape[0])
    out[w0 >= 0.0] = 1.0

    # Below, r_ij = fraction of edge (i, j) on the '< c' side of the crossing, measured from
    # the lower vertex i, and s_ij = 1 - r_ij; every factor lies in [0, 1] and every
    # denominator is > 0 in its branch, so nothing overflows, underflows to 0/0 or cancels.

    # one vertex strictly below: w0 < 0 <= w1  -> corner tet r01 r02 r03 below the level
    m = (w0 < 0.0) & (w1 >= 0.0)
    if np.any(m):
        a = -w0[m]
        out[m] = 1.0 - (a / (a + w1[m])) * (a / (a + w2[m])) * (a / (a + w3[m]))

    # two below, two strictly above: w1 < 0 < w2  -> wedge around edge (2, 3); coning from
    # vertex 3 over its faces gives three tets: s02 s12 + r02 s03 s13 + s02 r12 s13, which
    # equals the divided difference with the factor (u1 - u0) cancelled analytically
    m = (w1 < 0.0) & (w2 > 0.0)
    if np.any(m):
        a, b, p, q = -w0[m], -w1[m], w2[m], w3[m]
        s02, s03, s12, s13 = p / (a + p), q / (a + q), p / (b + p), q / (b + q)
        r02, r12 = a / (a + p), b / (b + p)
        out[m] = s02 * s12 + r02 * s03 * s13 + s02 * r12 * s13

    # one vertex strictly above: w2 <= 0 < w3  -> corner tet s30 s31 s32 above the level
    m = (w2 <= 0.0) & (w3 > 0.0)
    if np.any(m):
        q = w3[m]
        out[m] = (q / (q - w0[m])) * (q / (q - w1[m])) * (q / (q - w2[m]))

    np.clip(out, 0.0, 1.0, out=out)
    return out[0] if single else out


def superlevel_volume(points, tets, values, threshold: float) -> float:
    """Exact volume of ``{u_h >= threshold}`` for the P1 field ``values`` on ``tets``."""
    pts = _as_points(points)
    t = _as_cells(tets, 4, pts.shape[0], "tets")
    vals = _as_values(values, pts.shape[0])
    c = _as_scalar(threshold, "threshold")
    if t.shape[0] == 0:
        return 0.0
    return float(np.dot(tet_volumes(pts, t), tet_fraction_above(vals[t], c)))


# --------------------------------------------------------------------------- point sets


def _crossings(pts: np.ndarray, vals: np.ndarray, cells: np.ndarray, edges: np.ndarray,
               c: float) -> np.ndarray:
    """Points where cell edges cross ``u = c`` (one end ``>= c``, the other ``< c``)."""
    if cells.shape[0] == 0:
        return np.zeros((0, 3))
    cv = vals[cells]
    above = cv >= c
    # only cells straddling the level can contribute; keeps the work small on big meshes
    mixed = np.any(above, axis=1) & ~np.all(above, axis=1)
    if not np.any(mixed):
        return np.zeros((0, 3))
    cells, cv, above = cells[mixed], cv[mixed], above[mixed]
    ia = cells[:, edges[:, 0]].ravel()
    ib = cells[:, edges[:, 1]].ravel()
    ua = cv[:, edges[:, 0]].ravel()
    ub = cv[:, edges[:, 1]].ravel()
    cross = (above[:, edges[:, 0]] != above[:, edges[:, 1]]).ravel()
    ia, ib, ua, ub = ia[cross], ib[cross], ua[cross], ub[cross]
    # orient every edge from its '>= c' end (hi) to its '< c' end (lo): t in [0, 1)
    swap = ua < c
    hi = np.where(swap, ib, ia)
    lo = np.where(swap, ia, ib)
    uh = np.where(swap, ub, ua)
    ul = np.where(swap, ua, ub)
    # deduplicate edges shared by several cells
    keep = np.unique(hi.astype(np.int64) * pts.shape[0] + lo, return_index=True)[1]
    hi, lo, uh, ul = hi[keep], lo[keep], uh[keep], ul[keep]
    t = (uh - c) / (uh - ul)  # uh >= c > ul, so the denominator is > 0
    return pts[hi] + t[:, None] * (pts[lo] - pts[hi])


def _point_set(pts, vals, cells, edges, c) -> np.ndarray:
    if cells.shape[0] == 0:
        return np.zeros((0, 3))
    used = np.zeros(pts.shape[0], dtype=bool)
    used[cells.ravel()] = True
    verts = pts[used & (vals >= c)]
    return np.concatenate([verts, _crossings(pts, vals, cells, edges, c)], axis=0)


def lesion_points(points, tets, values, threshold: float) -> np.ndarray:
    """The lesion point set ``P`` (vertices with ``u >= c`` and edge crossings), (p, 3)."""
    pts = _as_points(points)
    t = _as_cells(tets, 4, pts.shape[0], "tets")
    vals = _as_values(values, pts.shape[0])
    c = _as_scalar(threshold, "threshold")
    return _point_set(pts, vals, t, _TET_EDGES, c)


# --------------------------------------------------------------------------- Feret diameter


def _farthest_pair_collinear(p: np.ndarray) -> float:
    """Diameter of (nearly) collinear points: farthest from the farthest point."""
    d0 = np.sum((p - p[0]) ** 2, axis=1)
    q = p[int(np.argmax(d0))]
    return float(np.sqrt(np.max(np.sum((p - q) ** 2, axis=1))))


def _convex_polygon_diameter(poly: np.ndarray) -> float:
    """Diameter of a strictly convex polygon with counter-clockwise vertices (rotating calipers)."""
    h = poly.shape[0]
    x, y = poly[:, 0], poly[:, 1]

    def area2(i: int, k: int, j: int) -> float:  # twice the signed area of (i, k, j)
        return (x[k] - x[i]) * (y[j] - y[i]) - (y[k] - y[i]) * (x[j] - x[i])

    best = 0.0
    j = 1
    for i in range(h):
        i2 = (i + 1) % h
        steps = 0
        while steps < h and area2(i, i2, (j + 1) % h) > area2(i, i2, j):
            j = (j + 1) % h
            steps += 1
        for k in (i, i2):
            d = (x[k] - x[j]) ** 2 + (y[k] - y[j]) ** 2
            if d > best:
                best = d
    return float(np.sqrt(best))


def max_feret_diameter_2d(points2d) -> float:
    """Maximum Feret (caliper) diameter of a 2-D point set = max pairwise distance.

    Uses the convex hull and rotating calipers; degenerate sets (fewer than three points,
    coincident or collinear points, where Qhull fails) are handled directly. Empty input
    gives 0.
    """
    p = np.asarray(points2d, dtype=float)
    if p.size == 0:
        return 0.0
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"points2d must have shape (n, 2); got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points2d contain NaN or inf")
    if p.shape[0] < 3:
        return _farthest_pair_collinear(p)
    q = p - p.mean(axis=0)
    try:
        hull = ConvexHull(q)
    except QhullError:  # all coincident or collinear (or numerically so)
        return _farthest_pair_collinear(p)
    poly = q[hull.vertices]  # counter-clockwise for 2-D hulls
    if poly.shape[0] < 3:
        return _farthest_pair_collinear(poly)
    return _convex_polygon_diameter(poly)


# --------------------------------------------------------------------------- main entry


def measure_lesion(points, tets, values, threshold: float, surface_triangles,
                   surface_level: float = 0.0) -> LesionMetrics:
    """Depth, width, volume and surface extents of ``{u_h >= threshold}``.

    All inputs in SI, reference configuration; see the module docstring for the exact
    definitions. Raises :class:`ValueError` on non-finite values or malformed arrays.
    """
    pts = _as_points(points)
    n = pts.shape[0]
    t = _as_cells(tets, 4, n, "tets")
    tri = _as_cells(surface_triangles, 3, n, "surface_triangles")
    vals = _as_values(values, n)
    c = _as_scalar(threshold, "threshold")
    z_s = _as_scalar(surface_level, "surface_level")

    volume = 0.0
    if t.shape[0]:
        volume = float(np.dot(tet_volumes(pts, t), tet_fraction_above(vals[t], c)))

    lp = _point_set(pts, vals, t, _TET_EDGES, c)
    if lp.shape[0]:
        depth = float(np.max(z_s - lp[:, 2]))
        width = max_feret_diameter_2d(lp[:, :2])
    else:
        depth = width = 0.0

    sp = _point_set(pts, vals, tri, _TRI_EDGES, c)
    if sp.shape[0]:
        surface_length = float(np.ptp(sp[:, 0]))
        surface_width = float(np.ptp(sp[:, 1]))
    else:
        surface_length = surface_width = 0.0

    return LesionMetrics(
        depth=depth,
        width=width,
        volume=volume,
        surface_width=surface_width,
        surface_length=surface_length,
    )
