"""Meshing of the assembled shape: local refinement near the electrode, named boundaries.

Boundary names are assigned from the mesh topology (which two subdomains a face separates, or
where an outer face lies), so no name depends on how OpenCascade splits or merges faces.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import fcntl
import hashlib
import json
import os
from contextlib import contextmanager
from pathlib import Path

import ngsolve as ng

import netgen.meshing
import numpy as np
from scipy.spatial import cKDTree
from netgen.meshing import MeshingParameters
from netgen.occ import OCCGeometry

from rfasim.config.schema import Scenario
from rfasim.geometry import names
from rfasim.geometry.domain import assemble
from rfasim.geometry.layers import curved_with_wall_layers
from rfasim.provenance import source_fingerprint


@dataclass(frozen=True)
class Resolution:
    """Mesh-size preset (lengths in mm)."""

    electrode_h_mm: float  # on the electrode and irrigation surfaces
    zone_h_mm: float  # inside the lesion zone around the tip
    zone_radius_mm: float  # radius of the lesion zone (ball around the tip)
    max_h_mm: float  # far field
    grading: float  # netgen's growth limit of neighbouring elements
    contact_h_mm: float  # mesh size of the contact-mechanics block on the contact patch


RESOLUTIONS: dict[str, Resolution] = {
    "coarse": Resolution(electrode_h_mm=0.5, zone_h_mm=1.0, zone_radius_mm=7.0, max_h_mm=10.0, grading=0.4, contact_h_mm=0.6),
    "medium": Resolution(electrode_h_mm=0.3, zone_h_mm=0.6, zone_radius_mm=8.0, max_h_mm=8.0, grading=0.3, contact_h_mm=0.25),
    "fine": Resolution(electrode_h_mm=0.2, zone_h_mm=0.4, zone_radius_mm=9.0, max_h_mm=6.0, grading=0.3, contact_h_mm=0.15),
}


#: the preset's sizes that ``mesh.size_factor`` scales (the lesion zone's radius and the grading stay)
SCALED_SIZES = ("electrode_h_mm", "zone_h_mm", "max_h_mm", "contact_h_mm")


def resolution_of(scenario: Scenario) -> Resolution:
    """The scenario's preset with its :data:`SCALED_SIZES` scaled by ``mesh.size_factor``."""
    preset, factor = RESOLUTIONS[scenario.mesh.resolution], scenario.mesh.size_factor
    return replace(preset, **{name: getattr(preset, name) * factor for name in SCALED_SIZES})


def meshing_parameters(resolution: Resolution, tip: tuple[float, float, float]) -> MeshingParameters:
    """The preset's far-field size and grading, and its lesion-zone size in a ball around ``tip`` [m]."""
    mm = 1e-3
    params = MeshingParameters(maxh=resolution.max_h_mm * mm, grading=resolution.grading)
    step = resolution.zone_h_mm
    radius = resolution.zone_radius_mm
    ticks = np.arange(-radius, radius + step / 2, step)
    for x in ticks:
        for y in ticks:
            for z in ticks:
                if x * x + y * y + z * z <= radius * radius:
                    params.RestrictH(tip[0] + x * mm, tip[1] + y * mm, tip[2] + z * mm, resolution.zone_h_mm * mm)
    return params


def name_boundaries(ngmesh, scenario: Scenario) -> None:
    """Name every face descriptor by the subdomains it separates (outer faces by position)."""
    material = {0: None} | {i: ngmesh.GetMaterial(i) for i in range(1, ngmesh.GetNDomains() + 1)}
    d = scenario.domain
    z_top = d.si("blood_height_mm")
    z_bottom = -d.si("tissue_thickness_mm") - d.si("board_thickness_mm")
    tol = 1e-6 * (z_top - z_bottom)
    points = ngmesh.Coordinates()
    surface = ngmesh.Elements2D().NumPy()
    face_index = surface["index"]
    nodes = surface["nodes"][:, :3].astype(np.int64) - 1
    for number, descriptor in enumerate(ngmesh.FaceDescriptors(), start=1):
        inner, outer = material[descriptor.domin], material[descriptor.domout]
        if inner is not None and outer is not None:
            name = names.INTERFACES.get(frozenset({inner, outer}))
            if name is None:
                raise RuntimeError(f"unexpected interface between {inner} and {outer}")
        else:
            solid = inner or outer
            z = points[nodes[face_index == number].ravel(), 2]
            if solid == names.BLOOD:
                name = names.BLOOD_TOP if z.min() > z_top - tol else names.BLOOD_LATERAL
            elif solid == names.BOARD:
                name = names.BOARD_BOTTOM if z.max() < z_bottom + tol else names.BOARD_LATERAL
            elif solid == names.TISSUE:
                name = names.TISSUE_LATERAL
            elif solid == names.SHAFT:
                name = names.SHAFT_EXIT
            else:
                raise RuntimeError(f"subdomain {solid} unexpectedly touches the outer boundary")
        ngmesh.SetBCName(number - 1, name)


class MeshGenerationError(RuntimeError):
    """netgen could not mesh the scenario's domain as configured."""


@dataclass(frozen=True)
class MeshedDomain:
    """The mesh and the placement it was built for."""

    mesh: ng.Mesh
    indentation: float  # applied indentation [m] (see domain.assemble)
    tip_centre: tuple[float, float, float]  # centre of the electrode's tip sphere [m]
    axis: tuple[float, float, float]  # unit vector along the catheter, from the tip up the shaft


def wall_layer_thicknesses(scenario: Scenario) -> list[float]:
    """Thicknesses [m] of the element layers at the washed walls, from the wall into the
    blood: the first ``mesh.wall_layer_first_mm`` × ``mesh.size_factor``, each next one
    ``mesh.wall_layer_growth`` times thicker."""
    m = scenario.mesh
    first = m.si("wall_layer_first_mm") * m.size_factor
    return [first * m.wall_layer_growth**i for i in range(m.wall_layer_count)]


def generate_mesh(scenario: Scenario, surface_z: float = 0.0) -> MeshedDomain:
    """Mesh of the whole domain for the scenario's placement and resolution, curved to
    ``mesh.geometry_order``, with named subdomains and boundaries (blood–tissue plane at
    ``surface_z`` [m], see domain.layers), and thin element layers on the blood side of the
    walls the blood washes near the tip (:func:`wall_layer_thicknesses`, rfasim.geometry.layers:
    prisms split into tetrahedra, so that every stage sees a tetrahedral mesh). With
    ``RFASIM_MESH_CACHE`` set, a domain meshed before is loaded instead (:func:`cached_mesh_path`):
    the same vertices and elements, curved again from the same shape."""
    resolution = resolution_of(scenario)
    mm = 1e-3

    shape, catheter, indentation = assemble(scenario, surface_z)
    for solid in shape.solids:
        if solid.name in (names.ELECTRODE, names.IRRIGATION, names.THERMISTOR):
            solid.maxh = resolution.electrode_h_mm * mm
            for face in solid.faces:
                face.maxh = resolution.electrode_h_mm * mm
    cached = cached_mesh_path(scenario, surface_z)
    if cached is None:
        ngmesh = _generated(scenario, resolution, shape, catheter)
    else:
        with _generation_lock(cached):  # processes meshing the same domain at once: one meshes, the others load
            if not cached.exists():
                _save_atomically(_generated(scenario, resolution, shape, catheter), cached)
        # loaded also right after saving: the file rounds the coordinates at ~1e-17 m, and every
        # process must see the same vertices (the checkpoints' mesh fingerprint)
        ngmesh = netgen.meshing.Mesh()
        ngmesh.Load(str(cached))
        ngmesh.SetGeometry(OCCGeometry(shape))  # the same shape: its faces carry the curving
    mesh = ng.Mesh(ngmesh)
    refine_walls(mesh, scenario, catheter.tip_centre)
    mesh.Curve(scenario.mesh.geometry_order)
    return MeshedDomain(mesh, indentation, catheter.tip_centre, catheter.axis)


#: a folder in which generate_mesh keeps the netgen meshes it made, by scenario and source code,
#: for processes that mesh the same domains again (the test suite sets it); unset: no cache
MESH_CACHE_ENV = "RFASIM_MESH_CACHE"


#: the mesh settings applied after netgen's mesh is made or loaded (refine_walls, Curve) or not
#: used by meshing at all: not part of the cache key
_SETTINGS_AFTER_MESHING = ("element_order", "geometry_order", "wall_refinement_levels", "wall_refinement_band_mm",
                           "wall_refinement_radius_mm")


def cached_mesh_path(scenario: Scenario, surface_z: float) -> Path | None:
    """Where the uncurved, unrefined mesh of this domain is kept (None: no cache): named by a hash
    of everything it depends on (the domain, catheter and placement sections, the mesh section
    but for the settings applied after meshing, the surface height and the package's source
    fingerprint)."""
    folder = os.environ.get(MESH_CACHE_ENV)
    if not folder:
        return None
    data = scenario.model_dump(mode="json")
    inputs = {key: data[key] for key in ("domain", "catheter", "placement")}
    inputs["mesh"] = {key: value for key, value in data["mesh"].items() if key not in _SETTINGS_AFTER_MESHING}
    inputs |= {"surface_z": surface_z, "source": source_fingerprint()}
    return Path(folder) / f"{hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest()[:40]}.vol"


@contextmanager
def _generation_lock(path: Path):
    """An exclusive lock (``flock``) on a file beside ``path``, held while the block runs."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(f".{path.stem}.lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _save_atomically(ngmesh, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.stem}.{os.getpid()}.vol")
    ngmesh.Save(str(temporary))
    os.replace(temporary, path)


def _generated(scenario: Scenario, resolution: Resolution, shape, catheter):
    """netgen's mesh of ``shape``, its boundaries named, with the scenario's wall layers."""
    ngmesh = OCCGeometry(shape).GenerateMesh(meshing_parameters(resolution, catheter.tip_centre))
    name_boundaries(ngmesh, scenario)
    thicknesses = wall_layer_thicknesses(scenario)
    if thicknesses:
        ngmesh, _, _ = curved_with_wall_layers(ngmesh, WASHED_WALLS, names.BLOOD, thicknesses, catheter.tip_centre,
                                               scenario.mesh.si("wall_layer_radius_mm"), scenario.mesh.geometry_order)
    return ngmesh


#: the walls washed by blood, whose thermal boundary layer (~0.05–0.1 mm at blood's Pr ≈ 24 and
#: the catheter's Re ≈ 570) the wall refinement resolves
WASHED_WALLS = (names.ELECTRODE_BLOOD, names.SHAFT_BLOOD, names.PORE_OUTLET, names.TISSUE_TOP)


def refine_walls(mesh: ng.Mesh, scenario: Scenario, tip: tuple[float, float, float],
                 walls: tuple[str, ...] = WASHED_WALLS, fluid: str = names.BLOOD) -> None:
    """Bisect, ``mesh.wall_refinement_levels`` times, every ``fluid`` element with a vertex
    closer than the band (``mesh.wall_refinement_band_mm`` × ``size_factor``, halved at each
    level) to a vertex of ``walls`` within ``mesh.wall_refinement_radius_mm`` of ``tip`` [m].
    netgen's refinement keeps the mesh conforming (it bisects neighbours as needed) and puts the
    new boundary vertices on the geometry; call it before curving."""
    band = scenario.mesh.si("wall_refinement_band_mm") * scenario.mesh.size_factor
    radius = scenario.mesh.si("wall_refinement_radius_mm")
    for level in range(scenario.mesh.wall_refinement_levels):
        points = np.array(mesh.ngmesh.Coordinates(), dtype=float)
        wall = np.zeros(len(points), dtype=bool)
        for element in mesh.Elements(ng.BND):
            if element.mat in walls:
                wall[[v.nr for v in element.vertices]] = True
        wall &= np.linalg.norm(points - np.asarray(tip), axis=1) < radius
        distance, _ = cKDTree(points[wall]).query(points, distance_upper_bound=band / 2**level)
        near = np.isfinite(distance)
        for element in mesh.Elements(ng.VOL):
            mesh.SetRefinementFlag(element, element.mat == fluid and bool(near[[v.nr for v in element.vertices]].any()))
        mesh.Refine()


def mesh_statistics(mesh: ng.Mesh) -> dict[str, int]:
    """Element and vertex counts (for logs and benchmarks)."""
    return {"elements": mesh.ne, "vertices": mesh.nv}



def vertex_positions(mesh: ng.Mesh) -> np.ndarray:
    """Vertex coordinates (nv, 3) [m] of ``mesh`` (a copy)."""
    return np.array(mesh.ngmesh.Coordinates(), dtype=float)
