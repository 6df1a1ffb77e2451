"""The tissue's mesh entities in the reference (undeformed) configuration, as numpy arrays.

This is the hand-over from the mesh to the lesion metrics; the contact-mechanics stage will map
the deformed vertices back to their reference positions here.
"""

from __future__ import annotations

from dataclasses import dataclass

import ngsolve as ng
import numpy as np

from rfasim.geometry import names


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
        volume = ngmesh.Elements3D().NumPy()
        tissue_index = [i for i, name in materials.items() if name == names.TISSUE]
        in_tissue = np.isin(volume["index"], tissue_index)
        tets = volume["nodes"][in_tissue, :4].astype(np.int64) - 1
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
