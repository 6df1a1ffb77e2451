"""The tissue's mesh entities in the reference (undeformed) configuration, as numpy arrays.

This is the hand-over from the mesh to the lesion metrics; the contact-mechanics stage will map
the deformed vertices back to their reference positions here.
"""

from __future__ import annotations

from dataclasses import dataclass

import ngsolve as ng
import numpy as np

from rfasim.geometry import names


def region_tets(mesh: ng.Mesh, *regions: str) -> np.ndarray:
    """(m, 4) vertex indices of the tetrahedra of the subdomains ``regions``."""
    ngmesh = mesh.ngmesh
    indices = [i for i in range(1, ngmesh.GetNDomains() + 1) if ngmesh.GetMaterial(i) in regions]
    volume = ngmesh.Elements3D().NumPy()
    return volume["nodes"][np.isin(volume["index"], indices), :4].astype(np.int64) - 1


def region_vertices(mesh: ng.Mesh, *regions: str) -> np.ndarray:
    """Sorted indices of the vertices of the subdomains ``regions``."""
    return np.unique(region_tets(mesh, *regions))


def boundary_vertices(mesh: ng.Mesh, *boundaries: str) -> np.ndarray:
    """Sorted indices of the vertices of the surface elements of the named boundaries."""
    ngmesh = mesh.ngmesh
    faces = [i for i, fd in enumerate(ngmesh.FaceDescriptors(), start=1) if fd.bcname in boundaries]
    surface = ngmesh.Elements2D().NumPy()
    return np.unique(surface["nodes"][np.isin(surface["index"], faces), :3].astype(np.int64) - 1)


@dataclass(frozen=True)
class TissueTopology:
    """Reference coordinates of all mesh vertices [m], tissue tetrahedra and upper-surface triangles."""

    reference_points: np.ndarray  # (nv, 3)
    tets: np.ndarray  # (m, 4) vertex indices
    surface_triangles: np.ndarray  # (k, 3) triangles of the tissue's blood/electrode-facing boundary
    vertices: np.ndarray  # sorted indices of the vertices of tissue tetrahedra

    @classmethod
    def from_mesh(cls, mesh: ng.Mesh, reference_points: np.ndarray | None = None) -> "TissueTopology":
        ngmesh = mesh.ngmesh
        materials = {i: ngmesh.GetMaterial(i) for i in range(1, ngmesh.GetNDomains() + 1)}
        tets = region_tets(mesh, names.TISSUE)
        faces = []
        for number, fd in enumerate(ngmesh.FaceDescriptors(), start=1):
            touches_tissue = names.TISSUE in (materials.get(fd.domin), materials.get(fd.domout))
            if touches_tissue and fd.bcname in names.TISSUE_UPPER_SURFACE:
                faces.append(number)
        surface = ngmesh.Elements2D().NumPy()
        triangles = surface["nodes"][np.isin(surface["index"], faces), :3].astype(np.int64) - 1
        points = ngmesh.Coordinates() if reference_points is None else reference_points
        return cls(
            reference_points=np.asarray(points, dtype=float),
            tets=tets,
            surface_triangles=triangles,
            vertices=np.unique(tets),
        )
