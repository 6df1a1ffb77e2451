"""Finite-element fields for output: damage and lesion as P1 functions, |E|, VTK files."""

from __future__ import annotations

from pathlib import Path

import ngsolve as ng
import numpy as np

from rfasim.physics.electrothermal import Snapshot
from rfasim.pipeline import RunResult, lesion_field


def vertex_field(mesh: ng.Mesh, vertices: np.ndarray, values: np.ndarray, name: str) -> ng.GridFunction:
    """A P1 function with ``values`` at ``vertices`` and 0 at every other vertex."""
    field = ng.GridFunction(ng.H1(mesh, order=1), name)
    data = np.zeros(mesh.nv)
    data[vertices] = values
    field.vec.FV().NumPy()[:] = data
    return field


def snapshot_fields(run: RunResult, snapshot: Snapshot) -> dict[str, ng.CoefficientFunction]:
    """T, Φ, |E|, dead fraction, the lesion criterion quantity and the lesion indicator at one instant."""
    mesh, tissue = run.mesh, run.solver.tissue
    criterion = lesion_field(run.scenario, snapshot.state)
    fields: dict[str, ng.CoefficientFunction] = {"temperature_c": snapshot.temperature}
    if snapshot.potential is not None:
        fields["potential_v"] = snapshot.potential
        fields["electric_field_v_per_m"] = ng.Norm(ng.grad(snapshot.potential))
    fields["dead_fraction"] = vertex_field(mesh, tissue.vertices, snapshot.state[:, 2], "dead_fraction")
    fields["lesion_field"] = vertex_field(mesh, tissue.vertices, criterion, "lesion_field")
    fields["lesion"] = vertex_field(
        mesh, tissue.vertices, (criterion >= run.scenario.lesion.threshold).astype(float), "lesion"
    )
    return fields


def flow_fields(run: RunResult) -> dict[str, ng.CoefficientFunction]:
    """Velocity [m/s] (the divergence-free field that advects heat) and pressure [Pa] of every
    irrigation phase."""
    density = run.scenario.flow.density
    fields: dict[str, ng.CoefficientFunction] = {}
    for rate, flow in run.flow.items():
        fields[f"velocity_m_s_irrigation_{rate:g}_ml_min"] = flow.velocity
        fields[f"pressure_pa_irrigation_{rate:g}_ml_min"] = density * flow.pressure
    return fields


def write_vtk(mesh: ng.Mesh, fields: dict[str, ng.CoefficientFunction], path: Path) -> Path:
    """A ParaView-readable .vtu file of ``fields`` (``path`` without suffix)."""
    ng.VTKOutput(ma=mesh, coefs=list(fields.values()), names=list(fields), filename=str(path), subdivision=0).Do()
    return path.with_suffix(".vtu")
