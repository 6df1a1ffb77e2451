"""Thin element layers inserted at the walls the blood washes, into a finished tetrahedral mesh.

The thermal boundary layer of blood at the catheter and the tissue surface is ~0.05–0.25 mm thick
(Pr ≈ 24), far below the pipeline's 0.25–0.6 mm elements there; unresolved, the wall's heat
transfer is several times too large (docs/validation.md: heated flat plate, heated sphere).
netgen's own boundary layers (``GenerateMesh(boundary_layers=…)``) fail to mesh wherever the
tissue surface meets the catheter at a small angle or close to the sphere–cylinder seam, which
is the case from ~20° tilt (docs/calibration.md). These layers are built on the mesh instead, so
they do not depend on how the CAD faces meet:

1. **Growth.** Every wall vertex v gets the direction g_v, the mean of the blood-side unit normals
   of its wall triangles weighted by their angles at v (the angle-weighted pseudo-normal, which
   does not depend on how finely each face is meshed: at the contact rim it bisects the tissue
   surface and the electrode), and the stack height H·s_v/max(c_v, ½) along it (H the
   total thickness, c_v the smallest cosine between g_v and those normals, so that at a wedge or
   an edge the stack keeps its thickness normal to each face). The scale s_v is 1 within
   ``radius_full`` of the tip centre, falls linearly to 0 at 1.5 × ``radius_full``, is 0 where the
   wall meets another boundary of the blood or bends sharply (c_v < ``MIN_COSINE``), and is halved
   at the vertices of any blood tetrahedron that would keep less than ``MIN_KEPT_VOLUME`` of its
   volume (a slit, the wedge between tissue and catheter; where none of its own vertices has a
   stack left, at the wall vertices whose stacks push it) or layer tetrahedron that would invert,
   until none does. The blood vertices off the walls within PUSH_DEPTH stack heights of a wall
   move with the stack of their nearest wall vertex, fading linearly with distance, so that the
   elements the stacks push aside are squeezed over that depth, not only in their first layer.
2. **Insertion.** The blood tetrahedra are reconnected to the top of the stacks; between the wall
   and the top, one prism per wall triangle and layer, split into three tetrahedra by the order of
   the wall vertices' numbers (the same diagonal on a face shared by two prisms, so the mesh stays
   conforming; where s_v = 0 a prism collapses into a pyramid or a tetrahedron and its degenerate
   pieces are dropped). The wall's surface elements are kept, with their geometry.
3. **Curving.** netgen's offset-point identifications (layer point → its wall vertex, every vertex
   of the layers' wall triangles → itself) make ``Mesh.Curve`` copy the wall's curvature to the layers' faces and edges, so the
   thin curved elements do not invert (without them, hundreds of layer elements at a 0.3 mm
   electrode get negative Jacobians at geometry order 2). Where a curved element with a layer
   point or a pushed vertex still inverts (in a thin wedge, next to a wall vertex without a
   stack, or pushed against a curved wall), the layers are inserted again without the stacks
   that made or moved its points (:func:`curved_with_wall_layers`).
"""

from __future__ import annotations

from dataclasses import dataclass

import ngsolve as ng
import numpy as np
from netgen.meshing import IdentificationType, PointId
from scipy.spatial import cKDTree

#: blood tetrahedra keep at least this fraction of their volume when the stacks push them aside
MIN_KEPT_VOLUME = 0.3
#: the blood vertices within this many stack heights of a wall are pushed aside with it (fading out)
PUSH_DEPTH = 4.0
#: no layer at a wall vertex whose triangles' normals deviate from its growth direction by more (cos)
MIN_COSINE = 0.2
#: the stack height's stretch at wedges and edges is capped at 1/STRETCH_FLOOR
STRETCH_FLOOR = 0.5
#: a stack thinned below this fraction of its height is dropped
MIN_SCALE = 0.05
#: the scale is halved at most this often
MAX_THINNING = 40
#: the layers fall from full height at radius_full to none at TAPER × radius_full from the tip
TAPER = 1.5
#: insertions at most, each leaving out the stacks next to inverted curved elements
MAX_CURVING_ATTEMPTS = 5


class WallLayerError(RuntimeError):
    """The wall layers cannot be inserted into the mesh as configured."""


@dataclass(frozen=True)
class LayerReport:
    """What :func:`insert_wall_layers` did."""

    wall_vertices: int  # vertices of the wall triangles
    grown: int  # of them with a stack
    thinned: int  # of those with less than the full height (taper, wedges)
    tetrahedra: int  # layer tetrahedra added


def corner_volumes(corners: np.ndarray) -> np.ndarray:
    """(b − a) × (c − a) · (d − a) / 6 of each tetrahedron with corners (…, 4, 3) = (a, b, c, d) [m³]."""
    a, b, c, d = (corners[..., i, :] for i in range(4))
    return np.einsum("...j,...j->...", np.cross(b - a, c - a), d - a) / 6


def signed_volumes(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """:func:`corner_volumes` of the tetrahedra ``tets`` (…, 4) of the vertices ``points`` [m³]."""
    return corner_volumes(points[tets])


#: the three tetrahedra of the prism over a wall triangle (o0, o1, o2 in increasing number) between
#: the levels k − 1 and k, as (corner, upper level?) pairs, and the sign of each one's volume when
#: (o1 − o0) × (o2 − o0) points into the blood
PRISM_SPLIT = (((0, 0), (1, 0), (2, 0), (2, 1)), ((0, 0), (1, 0), (1, 1), (2, 1)), ((0, 0), (0, 1), (1, 1), (2, 1)))
PRISM_SIGNS = (1, -1, 1)


def _face_keys(faces: np.ndarray, count: int) -> np.ndarray:
    ordered = np.sort(faces, axis=1).astype(np.int64)
    return (ordered[:, 0] * count + ordered[:, 1]) * count + ordered[:, 2]


def _opposite_vertices(tets: np.ndarray, triangles: np.ndarray, count: int) -> np.ndarray:
    """For each triangle, the fourth vertex of the tetrahedron (of ``tets``) it is a face of."""
    faces = np.concatenate([tets[:, [1, 2, 3]], tets[:, [0, 2, 3]], tets[:, [0, 1, 3]], tets[:, [0, 1, 2]]])
    opposite = np.concatenate([tets[:, 0], tets[:, 1], tets[:, 2], tets[:, 3]])
    keys = _face_keys(faces, count)
    order = np.argsort(keys)
    wanted = _face_keys(triangles, count)
    where = np.minimum(np.searchsorted(keys[order], wanted), len(order) - 1)
    if not np.array_equal(keys[order][where], wanted):
        raise ValueError("a wall triangle is not a face of the domain the layers grow into")
    return opposite[order][where]


@dataclass(frozen=True)
class _Walls:
    """The walls of ``domain`` in a netgen mesh: its number, tetrahedra and wall triangles."""

    number: int
    inside: np.ndarray  # (ne,) bool: the element is in the domain
    wall: np.ndarray  # (m, 3) wall triangles, each with its vertices in increasing number
    elsewhere: np.ndarray  # (k, 3) the domain's other boundary triangles
    on_boundary: np.ndarray  # (nv,) bool: the vertex lies on a boundary or interface


def _walls(ngmesh, walls, domain: str) -> _Walls:
    volume = ngmesh.Elements3D().NumPy()
    numbers = [i for i in range(1, ngmesh.GetNDomains() + 1) if ngmesh.GetMaterial(i) == domain]
    if len(numbers) != 1:
        raise ValueError(f"expected one subdomain named {domain!r}, found {len(numbers)}")
    number = numbers[0]
    surface = ngmesh.Elements2D().NumPy()
    triangles = surface["nodes"][:, :3].astype(np.int64) - 1
    descriptor = surface["index"].astype(np.int64) - 1
    borders = np.array([fd.domin == number or fd.domout == number for fd in ngmesh.FaceDescriptors()])
    named = np.array([fd.bcname in walls for fd in ngmesh.FaceDescriptors()])
    on_boundary = np.zeros(len(ngmesh.Points()), dtype=bool)
    on_boundary[triangles.ravel()] = True
    return _Walls(number, volume["index"] == number, np.sort(triangles[(borders & named)[descriptor]], axis=1),
                  triangles[(borders & ~named)[descriptor]], on_boundary)


@dataclass(frozen=True)
class _Stacks:
    """The stacks' geometry: each wall vertex's top displacement and scale s_v, and the layer
    tetrahedra as (wall vertex, level) pairs with the sign their volume must have."""

    shift: np.ndarray  # (nv, 3) [m]
    push: np.ndarray  # (nv, 3) [m]: how far each blood vertex off the walls is pushed aside
    pusher: np.ndarray  # (nv,): the wall vertex whose stack pushes it, −1 where none does
    scale: np.ndarray  # (nv,)
    vertex: np.ndarray  # (P, 4) wall vertices of the layer tetrahedra
    level: np.ndarray  # (P, 4) their levels, 0 (the wall) … layers
    sign: np.ndarray  # (P,) ±1


def _stack_geometry(points: np.ndarray, fluid: np.ndarray, walls: _Walls, thicknesses: list[float], tip,
                    radius_full: float, excluded: np.ndarray) -> _Stacks:
    """The stacks of the module doc, step 1, for the domain's tetrahedra ``fluid``: thinned until
    every pushed blood tetrahedron keeps MIN_KEPT_VOLUME and every layer tetrahedron has the sign
    of its prism."""
    count = len(points)
    wall = walls.wall
    a, b, c = (points[wall[:, i]] for i in range(3))
    normal = np.cross(b - a, c - a)
    handed = np.where(np.einsum("ij,ij->i", normal, points[_opposite_vertices(fluid, wall, count)] - a) > 0, 1, -1)
    unit = handed[:, None] * normal / np.linalg.norm(normal, axis=1)[:, None]
    on_wall = np.zeros(count, dtype=bool)
    on_wall[wall.ravel()] = True
    growth = np.zeros((count, 3))
    for corner in range(3):
        here, one, other = (points[wall[:, (corner + k) % 3]] for k in range(3))
        u, v = one - here, other - here
        angle = np.arctan2(np.linalg.norm(np.cross(u, v), axis=1), np.einsum("ij,ij->i", u, v))
        np.add.at(growth, wall[:, corner], angle[:, None] * unit)
    growth[on_wall] /= np.linalg.norm(growth[on_wall], axis=1)[:, None]
    cosine = np.ones(count)
    for corner in range(3):
        np.minimum.at(cosine, wall[:, corner], np.einsum("ij,ij->i", unit, growth[wall[:, corner]]))

    layers = len(thicknesses)
    vertex = np.concatenate([np.stack([wall[:, corner] for corner, _ in piece], axis=1)
                             for _ in range(layers) for piece in PRISM_SPLIT])
    level = np.concatenate([np.tile([k + upper for _, upper in piece], (len(wall), 1))
                            for k in range(layers) for piece in PRISM_SPLIT])
    sign = np.concatenate([handed * piece_sign for _ in range(layers) for piece_sign in PRISM_SIGNS])
    fractions = np.concatenate([[0.0], np.cumsum(thicknesses) / sum(thicknesses)])

    distance = np.linalg.norm(points - np.asarray(tip), axis=1)
    scale = np.clip((TAPER * radius_full - distance) / ((TAPER - 1) * radius_full), 0.0, 1.0)
    scale[~on_wall | (cosine < MIN_COSINE)] = 0.0
    scale[walls.elsewhere.ravel()] = 0.0
    scale[excluded] = 0.0
    scale[scale < MIN_SCALE] = 0.0
    reach = sum(thicknesses) / np.maximum(cosine, STRETCH_FLOOR)
    # the blood vertices off the walls move with their nearest wall vertex's stack, less with distance
    free = np.zeros(count, dtype=bool)
    free[fluid.ravel()] = True
    free &= ~walls.on_boundary
    wall_vertices = np.flatnonzero(on_wall)
    distance_to_wall, nearest = cKDTree(points[wall_vertices]).query(points[free])
    weight = np.clip(1 - distance_to_wall / (PUSH_DEPTH * sum(thicknesses)), 0.0, 1.0)
    nearest_wall = np.full(count, -1)
    nearest_wall[free] = wall_vertices[nearest]
    before = signed_volumes(points, fluid)
    for _ in range(MAX_THINNING):
        shift = (reach * scale)[:, None] * growth
        push = np.zeros((count, 3))
        push[free] = weight[:, None] * shift[nearest_wall[free]]
        pusher = np.where(np.any(push != 0, axis=1), nearest_wall, -1)
        squeezed = np.zeros(count, dtype=bool)
        flattened = fluid[signed_volumes(points + shift + push, fluid) / before < MIN_KEPT_VOLUME]
        squeezed[flattened.ravel()] = True
        # one flattened only by the push of other vertices' stacks: those stacks are thinned
        pushers = pusher[flattened[~(scale[flattened] > 0).any(axis=1)].ravel()]
        squeezed[pushers[pushers >= 0]] = True
        # the layer tetrahedra that do not collapse (an unstacked vertex is the same point at every level)
        distinct = np.where(scale[vertex] > 0, vertex * (layers + 1) + level, vertex * (layers + 1))
        distinct.sort(axis=1)
        kept = (np.diff(distinct, axis=1) > 0).all(axis=1)
        volumes = corner_volumes(points[vertex] + fractions[level][..., None] * shift[vertex])
        squeezed[vertex[kept & (volumes * sign <= 0)].ravel()] = True
        squeezed &= scale > 0
        if not squeezed.any():
            return _Stacks(shift, push, pusher, scale, vertex[kept], level[kept], sign[kept])
        scale[squeezed] = np.where(scale[squeezed] * 0.5 < MIN_SCALE, 0.0, scale[squeezed] * 0.5)
    raise WallLayerError(f"wall layers: the stacks could not be thinned enough in {MAX_THINNING} halvings to keep "
                         "every element valid (mesh.wall_layer_count = 0 meshes without them)")


def insert_wall_layers(ngmesh, walls: set[str] | tuple[str, ...], domain: str, thicknesses: list[float],
                       tip: tuple[float, float, float], radius_full: float,
                       excluded: np.ndarray | None = None) -> tuple[LayerReport, np.ndarray]:
    """Insert ``thicknesses`` [m] (wall first) of element layers into ``domain`` at the faces named
    ``walls`` of the straight netgen mesh ``ngmesh`` (module doc), with no stack at the wall
    vertices ``excluded`` (0-based numbers); call before ``Mesh.Curve``. Also returns, for every
    point of the new mesh, the wall vertex whose stack made or moved it (−1: none)."""
    points = np.array(ngmesh.Coordinates(), dtype=float)
    count = len(points)
    volume = ngmesh.Elements3D().NumPy()
    found = _walls(ngmesh, walls, domain)
    fluid = volume["nodes"].astype(np.int64)[found.inside] - 1
    stacks = _stack_geometry(points, fluid, found, thicknesses, tip, radius_full,
                             np.zeros(0, dtype=np.int64) if excluded is None else excluded)
    grown = np.flatnonzero(stacks.scale > 0)
    # point numbers by (vertex, level): the wall vertex at level 0 and where it has no stack
    numbering = np.repeat(np.arange(count)[:, None], len(thicknesses) + 1, axis=1)
    numbering[grown, 1:] = count + np.arange(len(grown) * len(thicknesses)).reshape(len(thicknesses), len(grown)).T
    fractions = np.cumsum(thicknesses) / sum(thicknesses)
    new_points = np.concatenate([points[grown] + f * stacks.shift[grown] for f in fractions])
    layer = numbering[stacks.vertex, stacks.level]
    orientation = np.sign(np.median(signed_volumes(points, fluid)))  # netgen's orientation convention
    flipped = stacks.sign != orientation
    layer[flipped] = layer[flipped][:, [1, 0, 2, 3]]

    for point, (x, y, z) in zip(ngmesh.Points(), points + stacks.push):
        point[0], point[1], point[2] = x, y, z
    reconnected = numbering[:, -1][fluid]
    ngmesh.AddPoints(new_points)
    nodes = volume["nodes"]
    nodes[np.flatnonzero(found.inside)] = (reconnected + 1).astype(nodes.dtype)
    volume["nodes"] = nodes
    ngmesh.AddElements(3, found.number, (layer + 1).astype(np.int32), base=1)

    identification = ngmesh.GetNrIdentifications() + 1
    bases = np.unique(found.wall[(stacks.scale[found.wall] > 0).any(axis=1)])  # the vertices of the layers' wall triangles
    for vertex in bases:
        ngmesh.AddPointIdentification(PointId(int(vertex) + 1), PointId(int(vertex) + 1), identification,
                                      IdentificationType.OFFSET_POINT)
    for vertex in grown:
        for point in numbering[vertex, 1:]:
            ngmesh.AddPointIdentification(PointId(int(point) + 1), PointId(int(vertex) + 1), identification,
                                          IdentificationType.OFFSET_POINT)
    thinned = int(np.count_nonzero((stacks.scale > 0) & (stacks.scale < 1)))
    on_wall = np.unique(found.wall)
    return LayerReport(len(on_wall), len(grown), thinned, len(layer)), np.concatenate([stacks.pusher, np.tile(grown, len(thicknesses))])


def curved_with_wall_layers(ngmesh, walls, domain: str, thicknesses: list[float], tip: tuple[float, float, float],
                            radius_full: float, order: int):
    """A copy of ``ngmesh`` with :func:`insert_wall_layers`, and its NGSolve mesh curved to
    ``order``. Where a curved element with a layer point or a pushed vertex inverts (a Jacobian
    ≤ 0 at an integration point: the wall's curvature copied to a face of an element too thin for
    it, next to a wall vertex without a stack in a wedge, or an element pushed against a curved
    wall), the stacks that made or moved its points are left out and the layers inserted again,
    at most MAX_CURVING_ATTEMPTS times. Returns (ngmesh, mesh, report)."""
    excluded = np.zeros(0, dtype=np.int64)
    for _ in range(MAX_CURVING_ATTEMPTS):
        trial = ngmesh.Copy()
        report, source = insert_wall_layers(trial, walls, domain, thicknesses, tip, radius_full, excluded)
        mesh = ng.Mesh(trial)
        mesh.Curve(order)
        determinant = ng.Det(ng.specialcf.JacobianMatrix(3))
        inverted = np.flatnonzero(ng.Integrate(ng.IfPos(-determinant, 1.0, 0.0), mesh, element_wise=True).NumPy() > 0)
        culprits = source[trial.Elements3D().NumPy()["nodes"][inverted].astype(np.int64).ravel() - 1]
        culprits = culprits[culprits >= 0]
        if not len(culprits):
            return trial, mesh, report
        excluded = np.union1d(excluded, culprits)
    raise WallLayerError(f"wall layers: curved elements still invert after {MAX_CURVING_ATTEMPTS} insertions "
                         "(mesh.wall_layer_count = 0 meshes without them)")
