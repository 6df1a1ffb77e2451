"""An exact reference for the lesion metrics at tilt: a rotated, offset ellipsoid on a structured
tetrahedral box (issue 18). The lesion of a tilted catheter is skewed and off the axis; the
ellipsoid {1 − (ξ/a)² − (η/b)² − (ζ/c)² ≥ 0}, its long axis tilted by θ in the xz-plane and its
centre at (x₀, y₀, z₀) below the surface z = 0, has closed-form metrics:

    V = 4/3 π a b c;   D = −z₀ + √(a² sin²θ + c² cos²θ)  (its half-extent along z);
    W = 2 max(√(a² cos²θ + c² sin²θ), b)  (its shadow on the xy-plane is the ellipse of the
    top-left 2×2 block of M⁻¹ = R diag(a², b², c²) Rᵀ);
    the deepest point at x − x₀ = (a² − c²) sinθ cosθ / h_z, h_z the half-extent along z.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

MM = 1e-3


def box_mesh(x, y, z) -> tuple[np.ndarray, np.ndarray]:
    """Structured tetrahedral mesh of the box spanned by the 1-D grids x, y, z: every cube split
    into 6 tetrahedra along its main diagonal (Kuhn/Freudenthal, conforming across cubes).
    Returns (points (n, 3), tets (m, 4))."""
    nx, ny, nz = len(x), len(y), len(z)
    X, Y, Z = np.meshgrid(x, y, z, indexing="ij")
    points = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    idx = np.arange(nx * ny * nz).reshape(nx, ny, nz)
    i, j, k = (a.ravel() for a in np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), np.arange(nz - 1), indexing="ij"))
    tets = []
    for perm in itertools.permutations(range(3)):
        off = np.zeros(3, dtype=int)
        verts = [idx[i, j, k]]
        for axis in perm:
            off[axis] += 1
            verts.append(idx[i + off[0], j + off[1], k + off[2]])
        tets.append(np.stack(verts, axis=1))
    return points, np.concatenate(tets, axis=0)


def top_triangles(points: np.ndarray, tets: np.ndarray, z_top: float) -> np.ndarray:
    """Faces of ``tets`` whose three vertices lie on the plane z = z_top."""
    faces = np.concatenate([tets[:, [0, 1, 2]], tets[:, [0, 1, 3]], tets[:, [0, 2, 3]], tets[:, [1, 2, 3]]], axis=0)
    on_top = np.all(np.isclose(points[faces, 2], z_top, rtol=0.0, atol=1e-12), axis=1)
    return faces[on_top]


@dataclass(frozen=True)
class TiltedEllipsoid:
    """Semi-axes a (long, tilted), b (along y), c [m]; tilt θ [deg] of the long axis from x
    towards −z; centre [m], inside the tissue z < 0."""

    a: float = 3.6 * MM
    b: float = 2.4 * MM
    c: float = 2.0 * MM
    tilt_deg: float = 35.0
    centre: tuple[float, float, float] = (1.0 * MM, -0.5 * MM, -3.5 * MM)

    def field(self, points: np.ndarray) -> np.ndarray:
        """u = 1 − (ξ/a)² − (η/b)² − (ζ/c)² at ``points``: the lesion is u ≥ 0."""
        theta = math.radians(self.tilt_deg)
        dx, dy, dz = (points - np.asarray(self.centre)).T
        along = math.cos(theta) * dx - math.sin(theta) * dz
        across = math.sin(theta) * dx + math.cos(theta) * dz
        return 1.0 - (along / self.a) ** 2 - (dy / self.b) ** 2 - (across / self.c) ** 2

    def half_height(self) -> float:
        theta = math.radians(self.tilt_deg)
        return math.hypot(self.a * math.sin(theta), self.c * math.cos(theta))

    def exact(self) -> dict[str, float]:
        """V [m³], D, W [m], the surface width (0: buried) and the deepest point's x offset [m]."""
        theta = math.radians(self.tilt_deg)
        return {
            "volume": 4.0 / 3.0 * math.pi * self.a * self.b * self.c,
            "depth": -self.centre[2] + self.half_height(),
            "width": 2 * max(math.hypot(self.a * math.cos(theta), self.c * math.sin(theta)), self.b),
            "surface_width": 0.0,
            "deepest_offset": (self.a**2 - self.c**2) * math.sin(theta) * math.cos(theta) / self.half_height(),
        }


def reference_box(spacing: float = 0.25 * MM) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tissue box of the lesion references, 12 × 12 × 8 mm below z = 0, in cubes of side
    ``spacing``: (points, tets, the top surface's triangles)."""
    x = np.linspace(-6 * MM, 6 * MM, round(12 * MM / spacing) + 1)
    z = np.linspace(-8 * MM, 0.0, round(8 * MM / spacing) + 1)
    points, tets = box_mesh(x, x, z)
    return points, tets, top_triangles(points, tets, 0.0)


def measured_tilted_ellipsoid(ellipsoid: TiltedEllipsoid, spacing: float = 0.25 * MM) -> dict[str, float]:
    """The metrics of :func:`rfasim.lesion.measure_lesion` for the ellipsoid's P1 interpolant on
    :func:`reference_box` (the keys of :meth:`TiltedEllipsoid.exact`)."""
    from rfasim.lesion import lesion_points, measure_lesion

    points, tets, top = reference_box(spacing)
    u = ellipsoid.field(points)
    metrics = measure_lesion(points, tets, u, 0.0, top, surface_level=0.0)
    lp = lesion_points(points, tets, u, 0.0)
    return {
        "volume": metrics.volume, "depth": metrics.depth, "width": metrics.width,
        "surface_width": metrics.surface_width,
        "deepest_offset": float(lp[np.argmin(lp[:, 2]), 0] - ellipsoid.centre[0]),
    }
