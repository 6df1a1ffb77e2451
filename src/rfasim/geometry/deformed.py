"""The mesh of the deformed configuration: blood + pressed-in tissue + catheter (issue 3, item 3).

Input: the converged contact state (:class:`rfasim.physics.contact.ContactResult`: the tissue
displacement u on the contact stage's own block mesh, the catheter position). Output: one
conforming mesh on which the electrical, thermal and flow problems run, and the reference
(undeformed) position of every tissue vertex for the lesion metrics.

Construction (docs/contact.md, "Deformed configuration"):

1. **Frame.** The lab frame has the undeformed tissue surface at z = 0 and the tip-sphere centre
   above the origin; the contact stage's frame is shifted by the tip centre's (x, y).
2. **Cut.** The catheter is placed at the contact stage's depth δ and the blood–tissue plane is
   put at z_cut = −(δ − δ_cut), where the capsule surface below the plane has the contact area A
   (:func:`cut_depth`), so the mesh's tissue–electrode interface has the patch's area (at 0° it
   is the patch; tilted, the patch is shifted by ~0.1 mm up the shaft side relative to the cut:
   docs/contact.md). Tissue and blood are cut by the catheter as in the prescribed placement.
3. **Mesh motion.** Every vertex moves vertically by d: on the tissue top d = s(x, y) − z_cut,
   where s is the height of the deformed tissue surface X + u(X) (piecewise-linear
   interpolation of sampled surface points; 0 outside the block); d = 0 on the catheter, the
   chamber top and the tissue–board interface; elsewhere in blood and tissue d is the
   harmonic extension  −div(h⁻³ ∇d) = 0  (stiffer where elements are small, so the fine
   elements near the electrode move almost rigidly), with ∂d/∂n = 0 on the lateral walls
   (which stay vertical). Where the contact stage puts the surface on the electrode outside the
   cut (the shaft side when tilted), the vertex stops at BLOOD_FILM of its base gap: a thin
   blood film instead of a squeezed-shut element. The vertices themselves are moved
   (:func:`move_vertically`), which keeps the curved (second-order) catheter surfaces. Far from
   the catheter the surface returns to z = 0: the tissue is T thick and the blood H high there,
   as in the reference.
   Where the discrete harmonic extension squeezes a tetrahedron below the blood film's ratio
   (J < BLOOD_FILM, a thin wedge spanned by one layer of interior vertices), a local max–min
   smoothing moves those vertices (:func:`raise_smallest_jacobians`).
   Every tetrahedron's Jacobian 1 + ∂d/∂z must stay above ``MIN_JACOBIAN``. The wall layers
   (``mesh.wall_layer_count``, rfasim.geometry.layers) are inserted into the moved mesh, so that
   they follow the deformed tissue surface, and the mesh is curved again with the tissue surface
   straight.
4. **Reference coordinates.** For each tissue vertex at x (lab frame) the reference point X
   solves X + u(X) = x; fixed-point iteration X ← x − u(X) (|∇u| < 1), to ``INVERSE_TOLERANCE``.

Why a moved mesh rather than a remeshed spline surface: the deformed surface meets the
electrode tangentially at the rim of the contact patch (a zero-angle blood wedge that no
tetrahedral mesher can fill); the cut plane gives the wedge a finite angle in the base mesh
and the motion closes it smoothly, with a checked Jacobian, and keeps the pore/tissue
sliver handling of the prescribed placement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import ngsolve as ng
import numpy as np
from scipy.interpolate import LinearNDInterpolator

from rfasim.config.schema import Scenario
from rfasim.geometry import names
from rfasim.geometry.layers import curved_with_wall_layers
from rfasim.geometry.meshing import (
    WASHED_WALLS, MeshedDomain, generate_mesh, resolution_of, vertex_positions, wall_layer_thicknesses,
)
from rfasim.geometry.tissue import boundary_vertices, region_vertices
from rfasim.physics.contact import ContactResult, capsule_signed_distance
from rfasim.physics.fem import free_mask

#: shallowest cut [m]: keeps the cut plane from grazing the tip when the contact patch is tiny
MIN_CUT_DEPTH = 20e-6
#: a tissue-top vertex moved towards the catheter keeps at least this fraction of its gap
BLOOD_FILM = 0.25
#: Gauss–Seidel sweeps at most of the local smoothing that lifts Jacobians below BLOOD_FILM
SMOOTHING_MAX_SWEEPS = 20
#: smallest admissible tetrahedron Jacobian of the mesh motion (volume ratio moved / base)
MIN_JACOBIAN = 0.01
#: residual of X + u(X) = x at which the reference position counts as found [m]
INVERSE_TOLERANCE = 1e-9
INVERSE_MAX_ITERATIONS = 60
#: spacing of the surface samples of the deformed tissue top, as a fraction of the contact h
#: (piecewise-linear interpolation error ~ h²/(8R): ~1 µm)
SURFACE_SAMPLE_FRACTION = 0.2
#: radius [m] around the tip within which the surface is sampled at that fine spacing (1 mm beyond)
SURFACE_FINE_RADIUS = 6e-3
#: the lengths that netgen's geometry is built from (the indentation δ, the cut plane's height)
#: are rounded to this [m]: the contact stage's δ differs between thread counts in its last bits
#: (summation order; 5e-18 m at 20 g / 60°), and netgen meshes two geometries that differ by so
#: little differently (147 172 against 147 130 elements there, 3 % in V; docs/deformed.md).
#: 1 nm is ~1e-5 of the smallest element
GEOMETRY_LENGTH_QUANTUM = 1e-9


def geometry_length(length: float) -> float:
    """``length`` [m] rounded to :data:`GEOMETRY_LENGTH_QUANTUM` (for the mesher's geometry)."""
    return round(length / GEOMETRY_LENGTH_QUANTUM) * GEOMETRY_LENGTH_QUANTUM


#: u is used within this fraction of the block radius (the block mesh's faceted rim lies inside
#: the circle); beyond it u ≈ 2 % of δ (docs/contact.md) and is taken as 0
BLOCK_RADIUS_FRACTION = 0.95


class DeformedMeshError(RuntimeError):
    """The mesh motion inverted elements, or a reference position could not be found."""


@dataclass
class DeformedDomain:
    """The moved mesh (its vertices in the lab frame), its motion and the tissue's reference coordinates."""

    meshed: MeshedDomain
    motion: ng.GridFunction  # vertical vertex motion d [m] (scalar P1, on the mesh before any wall layers) that carried the base mesh's vertices
    reference_points: np.ndarray  # (nv, 3) [m]: reference position of tissue vertices, deformed position of the others
    cut_depth: float  # δ_cut [m]
    surface_z: float  # height of the cut plane in the base mesh [m]
    interface_area: float  # area of the mesh's tissue–electrode(+shaft) interface, deformed [m²]
    min_jacobian: float
    inverse_iterations: int
    inverse_residual: float  # max |X + u(X) − x| over tissue vertices [m]
    smoothed_vertices: int = 0  # vertices whose harmonic motion the local smoothing changed

    def diagnostics(self) -> dict[str, float]:
        return {
            "cut_depth_mm": self.cut_depth * 1e3,
            "mesh_interface_area_mm2": self.interface_area * 1e6,
            "mesh_min_jacobian": self.min_jacobian,
            "reference_map_iterations": self.inverse_iterations,
            "reference_map_residual_um": self.inverse_residual * 1e6,
            "mesh_smoothed_vertices": self.smoothed_vertices,
        }


def contact_frame_offset(contact: ContactResult) -> np.ndarray:
    """Lab frame = contact-stage frame minus this vector (the tip centre's horizontal position)."""
    return np.array([contact.tip_centre[0], contact.tip_centre[1], 0.0])


def displaced(contact: ContactResult, points: np.ndarray) -> np.ndarray:
    """X + u(X) (contact-stage frame) with u = 0 beyond BLOCK_RADIUS_FRACTION of the block radius."""
    out = np.array(points, dtype=float)
    inside = np.hypot(out[:, 0], out[:, 1]) < BLOCK_RADIUS_FRACTION * contact.block_radius
    if inside.any():
        out[inside] = contact.displaced_positions(out[inside])
    return out


def deformed_surface_samples(contact: ContactResult, spacing: float) -> np.ndarray:
    """Points X + u(X) (lab frame, (n, 3)) of the deformed tissue top, sampled on a grid of
    ``spacing`` near the tip (1 mm beyond) and on the block's rim."""
    offset = contact_frame_offset(contact)
    radius = BLOCK_RADIUS_FRACTION * contact.block_radius
    fine = np.arange(-SURFACE_FINE_RADIUS, SURFACE_FINE_RADIUS + spacing / 2, spacing)
    coarse = np.arange(-radius, radius + 0.5e-3, 1e-3)
    samples = []
    for ticks in (fine, coarse):
        x, y = np.meshgrid(ticks + offset[0], ticks + offset[1])
        samples.append(np.column_stack([x.ravel(), y.ravel()]))
    xy = np.vstack(samples)
    xy = xy[np.hypot(xy[:, 0], xy[:, 1]) < radius * (1 - 1e-6)]
    rim = np.linspace(0, 2 * math.pi, 720, endpoint=False)
    xy = np.vstack([xy, radius * (1 - 1e-6) * np.column_stack([np.cos(rim), np.sin(rim)])])
    return displaced(contact, np.column_stack([xy, np.zeros(len(xy))])) - offset


def surface_height(samples: np.ndarray) -> LinearNDInterpolator:
    """s(x, y): piecewise-linear height of the deformed tissue top through ``samples`` (0 beyond)."""
    return LinearNDInterpolator(samples[:, :2], samples[:, 2], fill_value=0.0)


def capsule_area_below(depth: float, radius: float, axis, length: float = 40e-3) -> float:
    """Area of the capsule surface (hemispherical tip + a cylinder of ``length`` up the axis)
    less than ``depth`` above its lowest point (tilt in [0°, 90°]), by midpoint quadrature."""
    axis = np.asarray(axis, dtype=float)
    tilt = math.acos(np.clip(axis[2], -1.0, 1.0))
    n = 1000
    phi = (np.arange(n) + 0.5) * 2 * math.pi / n
    polar = (np.arange(n) + 0.5) * (math.pi / 2) / n  # from the tip (−axis) to the equator
    # height above the tip-sphere centre of a surface point; the lowest point is at −radius
    p, f = np.meshgrid(polar, phi)
    height = radius * (-np.cos(p) * math.cos(tilt) + np.sin(p) * np.cos(f) * math.sin(tilt))
    area = np.sum((height + radius < depth) * radius**2 * np.sin(p)) * (math.pi / 2 / n) * (2 * math.pi / n)
    if tilt > 0:
        length = min(length, (depth + radius) / max(math.cos(tilt), 1e-12))  # beyond: all above depth
        t = (np.arange(n) + 0.5) * length / n
        tt, ff = np.meshgrid(t, phi)
        height = tt * math.cos(tilt) + radius * np.cos(ff) * math.sin(tilt)
        area += np.sum(height + radius < depth) * radius * (length / n) * (2 * math.pi / n)
    return float(area)


def cut_depth(contact: ContactResult, radius: float) -> float:
    """δ_cut: the depth of the horizontal cut whose capsule interface has the contact area A
    (bisection on :func:`capsule_area_below`), clamped to [MIN_CUT_DEPTH, δ]."""
    lo, hi = 0.0, contact.indentation
    if capsule_area_below(hi, radius, contact.axis) <= contact.contact_area:
        return hi
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if capsule_area_below(mid, radius, contact.axis) < contact.contact_area:
            lo = mid
        else:
            hi = mid
    return max(0.5 * (lo + hi), MIN_CUT_DEPTH)


def _limit_to_blood_film(base: np.ndarray, moved: np.ndarray, centre, axis, radius: float) -> np.ndarray:
    """Shorten each vertex motion so that the gap to the catheter keeps at least BLOOD_FILM of
    its base value (a vertex that the contact stage puts on the electrode stops just below it):
    bisection on the motion fraction t with g(base + t Δ) = BLOOD_FILM · g(base)."""
    floor = BLOOD_FILM * capsule_signed_distance(base, centre, axis, radius)
    short = capsule_signed_distance(moved, centre, axis, radius) < floor
    if not short.any():
        return moved
    lo, hi = np.zeros(short.sum()), np.ones(short.sum())
    start, step = base[short], moved[short] - base[short]
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        clear = capsule_signed_distance(start + mid[:, None] * step, centre, axis, radius) >= floor[short]
        lo, hi = np.where(clear, mid, lo), np.where(clear, hi, mid)
    out = moved.copy()
    out[short] = start + lo[:, None] * step
    return out


def _harmonic_motion(mesh: ng.Mesh, top_vertices: np.ndarray, top_motion: np.ndarray) -> tuple[ng.GridFunction, np.ndarray]:
    """Scalar P1 d: given on the tissue top, 0 on every other non-lateral boundary of blood and
    tissue and outside them, −div(h⁻³∇d) = 0 in blood ∪ tissue (module doc, step 3). Also
    returns the mask of the vertices the solve moves (free dofs)."""
    moving = f"{names.BLOOD}|{names.TISSUE}"
    sliding = {names.BLOOD_LATERAL, names.TISSUE_LATERAL}
    fixed = "|".join(sorted(set(mesh.GetBoundaries()) - sliding))
    space = ng.H1(mesh, order=1, dirichlet=fixed)
    free = space.FreeDofs()
    inside = np.zeros(mesh.nv, dtype=bool)
    for region in (names.BLOOD, names.TISSUE):
        inside[region_vertices(mesh, region)] = True
    for dof in np.flatnonzero(~inside):
        free[int(dof)] = False
    d, v = space.TnT()
    form = ng.BilinearForm(space, symmetric=True)
    form += ng.specialcf.mesh_size ** -3 * ng.grad(d) * ng.grad(v) * ng.dx(definedon=mesh.Materials(moving))
    form.Assemble()
    motion = ng.GridFunction(space, "mesh_motion_m")
    motion.vec.FV().NumPy()[top_vertices] = top_motion
    residual = motion.vec.CreateVector()
    residual.data = -form.mat * motion.vec
    motion.vec.data += form.mat.Inverse(free, inverse="sparsecholesky") * residual
    return motion, free_mask(free)[: mesh.nv]


def move_vertically(mesh: ng.Mesh, motion: np.ndarray) -> None:
    """Moves vertex i of ``mesh`` by (0, 0, motion[i]). A curved element's map is the P1
    interpolant of its vertices plus its high-order part, which netgen keeps: the moved mesh is
    the base mesh's map plus the P1 motion, what ``Mesh.SetDeformation`` with the motion gives
    (the same matrices to 4e-16), without evaluating a deformation at every integration point
    (1.6–2.3x the cost of each assembly; BENCHMARKS.md). Call before anything locates points in
    ``mesh``."""
    for point, dz in zip(mesh.ngmesh.Points(), motion):
        point[2] = point.p[2] + dz


def _with_wall_layers(meshed: MeshedDomain, scenario: Scenario, moved: np.ndarray) -> MeshedDomain:
    """The moved mesh with the scenario's wall layers (rfasim.geometry.layers), curved again. The
    tissue surface and the edges with moved vertices are left straight: the plane they were cut
    from is not where they are now, and the P1 motion of a plane carries no curvature (what
    :func:`move_vertically` kept of them: none)."""
    ngmesh = meshed.mesh.ngmesh
    for descriptor in ngmesh.FaceDescriptors():
        if descriptor.bcname == names.TISSUE_TOP:
            descriptor.surfnr = -1
    segments = ngmesh.Elements1D().NumPy()
    edges = ngmesh.EdgeDescriptors()
    for index in np.unique(segments["index"][moved[segments["nodes"].astype(np.int64) - 1].any(axis=1)]):
        edges[int(index) - 1].edgenr = -1
    _, mesh, _ = curved_with_wall_layers(ngmesh, WASHED_WALLS, names.BLOOD, wall_layer_thicknesses(scenario),
                                         meshed.tip_centre, scenario.mesh.si("wall_layer_radius_mm"),
                                         scenario.mesh.geometry_order)
    return replace(meshed, mesh=mesh)


def _tetrahedra(mesh: ng.Mesh) -> np.ndarray:
    """The vertex indices (ne, 4) of the mesh's tetrahedra."""
    return mesh.ngmesh.Elements3D().NumPy()["nodes"][:, :4].astype(np.int64) - 1


def vertical_gradients(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """(ne, 4): ∂λ_i/∂z of the four P1 barycentric functions of each (straight-sided) tetrahedron,
    so that a P1 vertical motion d has 1 + ∂d/∂z = 1 + Σ_i d_i ∂λ_i/∂z there."""
    inverse_edges = np.linalg.inv(points[tets[:, 1:]] - points[tets[:, :1]])  # ∇λ_i = column i of E⁻¹
    dz = inverse_edges[:, 2, :]
    return np.column_stack([-dz.sum(axis=1), dz])


def raise_smallest_jacobians(points: np.ndarray, tets: np.ndarray, motion: np.ndarray, movable: np.ndarray,
                             target: float = BLOOD_FILM, max_sweeps: int = SMOOTHING_MAX_SWEEPS) -> tuple[np.ndarray, np.ndarray]:
    """Local max–min smoothing of the P1 vertical motion ``motion`` (nv,): Gauss–Seidel sweeps
    over the ``movable`` vertices of tetrahedra with Jacobian J < ``target``. Each tetrahedron's
    J_e = α_e + β_e d_v is affine in the motion d_v of one of its vertices (β_e = ∂λ_v/∂z), so
    d_v is set to the maximiser of min_e J_e over its elements, within the range of its
    neighbours' motions (an intersection of a rising and a falling line, or a range end).
    Stops when a sweep raises no vertex's local minimum. Returns the new motion and the
    Jacobian 1 + ∂d/∂z of every tetrahedron under it."""
    gradients = vertical_gradients(points, tets)
    motion = motion.copy()
    jacobians = 1.0 + np.einsum("ei,ei->e", motion[tets], gradients)
    for _ in range(max_sweeps):
        vertices = np.unique(tets[jacobians < target])
        improved = False
        for vertex in vertices[movable[vertices]]:
            elements, local = np.nonzero(tets == vertex)
            slope = gradients[elements, local]
            offset = jacobians[elements] - slope * motion[vertex]
            neighbours = motion[tets[elements]]
            candidates = [neighbours.min(), neighbours.max(), motion[vertex]]
            rising, falling = slope > 0, slope < 0
            if rising.any() and falling.any():
                crossing = ((offset[falling][None, :] - offset[rising][:, None])
                            / (slope[rising][:, None] - slope[falling][None, :])).ravel()
                candidates.extend(crossing[(crossing > candidates[0]) & (crossing < candidates[1])])
            values = np.asarray(candidates)
            smallest = (offset[:, None] + slope[:, None] * values[None, :]).min(axis=0)
            best = int(np.argmax(smallest))
            if smallest[best] > smallest[2] + 1e-12:
                motion[vertex] = values[best]
                jacobians[elements] = offset + slope * values[best]
                improved = True
        if not improved:
            break
    return motion, jacobians


def reference_positions(contact: ContactResult, lab_points: np.ndarray) -> tuple[np.ndarray, int, float]:
    """X (lab frame) with X + u(X) = x for tissue points ``lab_points`` (n, 3): fixed point."""
    offset = contact_frame_offset(contact)
    target = lab_points + offset
    reference = target.copy()
    residual = math.inf
    for iteration in range(1, INVERSE_MAX_ITERATIONS + 1):
        mismatch = displaced(contact, reference) - target
        residual = float(np.abs(mismatch).max()) if len(mismatch) else 0.0
        if residual < INVERSE_TOLERANCE:
            return reference - offset, iteration, residual
        reference -= mismatch
    raise DeformedMeshError(
        f"reference positions of the tissue not found: residual {residual * 1e6:.3f} µm after {INVERSE_MAX_ITERATIONS} iterations"
    )


def deformed_mesh(scenario: Scenario, contact: ContactResult) -> DeformedDomain:
    """The mesh of blood + deformed tissue + catheter for ``contact`` (module doc, steps 1–4).
    Call inside ``ng.TaskManager()``."""
    radius = scenario.catheter.si("diameter_mm") / 2
    depth = geometry_length(contact.indentation)
    spacing = SURFACE_SAMPLE_FRACTION * resolution_of(scenario).contact_h_mm * 1e-3
    samples = deformed_surface_samples(contact, spacing)
    cut = cut_depth(contact, radius)
    surface_z = geometry_length(-(depth - cut))
    # the wall layers go into the moved mesh, where they can follow the deformed tissue surface
    placed = scenario.model_copy(update={"placement": scenario.placement.model_copy(update={"indentation_mm": depth * 1e3}),
                                         "mesh": scenario.mesh.model_copy(update={"wall_layer_count": 0})})
    meshed = generate_mesh(placed, surface_z)
    mesh = meshed.mesh

    height = surface_height(samples)
    points = np.asarray(mesh.ngmesh.Coordinates())
    top = np.setdiff1d(boundary_vertices(mesh, names.TISSUE_TOP),
                       boundary_vertices(mesh, names.ELECTRODE_TISSUE, names.SHAFT_TISSUE, names.PORE_OUTLET))
    moved = points[top].copy()
    moved[:, 2] = height(moved[:, 0], moved[:, 1])
    moved = _limit_to_blood_film(points[top], moved, meshed.tip_centre, meshed.axis, radius)
    motion, movable = _harmonic_motion(mesh, top, moved[:, 2] - points[top, 2])
    harmonic = motion.vec.FV().NumPy()[: mesh.nv].copy()
    tets = _tetrahedra(mesh)
    values, jacobians = raise_smallest_jacobians(points, tets, harmonic, movable)
    motion.vec.FV().NumPy()[: mesh.nv] = values
    worst = int(np.argmin(jacobians))
    jacobian, where = float(jacobians[worst]), points[tets[worst]].mean(axis=0)
    if not jacobian > MIN_JACOBIAN:
        raise DeformedMeshError(
            f"moving the mesh onto the deformed tissue surface degenerates an element (Jacobian {jacobian:.3f} "
            f"< {MIN_JACOBIAN} at x, y, z = {', '.join(f'{c * 1e3:.2f}' for c in where)} mm); try a finer mesh resolution"
        )
    move_vertically(mesh, values)
    if scenario.mesh.wall_layer_count:
        meshed = _with_wall_layers(meshed, scenario, values != 0)
        mesh = meshed.mesh

    lab = vertex_positions(mesh)
    tissue = region_vertices(mesh, names.TISSUE)
    reference = lab.copy()
    reference[tissue], iterations, residual = reference_positions(contact, lab[tissue])
    interface = ng.Integrate(1, mesh, ng.BND, definedon=mesh.Boundaries(f"{names.ELECTRODE_TISSUE}|{names.SHAFT_TISSUE}"))
    return DeformedDomain(meshed, motion, reference, cut, surface_z, float(interface), jacobian, iterations, residual,
                          int(np.count_nonzero(values != harmonic)))
