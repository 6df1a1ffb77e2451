"""Shared fixtures: coarse meshes are built once per session (each takes ~10 s)."""

from __future__ import annotations

import functools
import os
import shutil
import tempfile

import ngsolve as ng
import pytest

from rfasim.geometry.meshing import MESH_CACHE_ENV, MeshedDomain, generate_mesh
from rfasim.physics.flow import FlowField, FlowSolverSettings, solve_flow
from rfasim.threads import THREADS_ENV, thread_count
from rfasim.verification.checks import coarse_scenario

#: `make test` runs the suite in one pytest-xdist worker per core (by file: a module's fixtures are
#: built once); each worker and the CLI subprocesses it starts then use one NGSolve thread, since
#: two threads on a core already busy with another worker are 3-5x slower (BENCHMARKS.md)
if "PYTEST_XDIST_WORKER" in os.environ:
    os.environ.setdefault(THREADS_ENV, "1")
ng.SetNumThreads(thread_count())

#: one mesh cache for the session and every process it starts (CLI subprocesses, dask workers):
#: the suite meshes the same coarse domains many times (rfasim.geometry.meshing.cached_mesh_path)
_MESH_CACHE = None if os.environ.get(MESH_CACHE_ENV) else tempfile.mkdtemp(prefix="rfasim-test-meshes-")
if _MESH_CACHE is not None:
    os.environ[MESH_CACHE_ENV] = _MESH_CACHE


#: test files that share solves cached in the process (below) run in one pytest-xdist worker:
#: `make test` distributes the tests by group (--dist loadgroup), each other file its own group
SHARED_WORKER = {"test_flow": "coarse-flow", "test_coupling": "coarse-flow"}


@pytest.hookimpl(tryfirst=True)  # before xdist reads the groups
def pytest_collection_modifyitems(items):
    for item in items:
        module = item.module.__name__.rpartition(".")[2]
        item.add_marker(pytest.mark.xdist_group(SHARED_WORKER.get(module, module)))


def pytest_sessionfinish(session, exitstatus):
    if _MESH_CACHE is not None:
        shutil.rmtree(_MESH_CACHE, ignore_errors=True)

#: a protocol short enough for tests: 3 s of RF, 2 s of relaxation
SHORT_PROTOCOL = {"rf_duration_s": 3.0, "relaxation_s": 2.0, "time_step_rf_s": 0.5, "time_step_relaxation_s": 1.0}


def scenario(**sections):
    """A coarse scenario with the given section overrides; unless overridden, the catheter is at
    the prescribed indentation and the blood is still (the contact and flow stages have their
    own tests, and full-pipeline tests switch them on)."""
    return coarse_scenario(**sections)


@functools.lru_cache(maxsize=None)
def meshed_at(angle: float = 0.0, direction: str = "downstream") -> MeshedDomain:
    """The coarse meshed geometry of :func:`scenario` at a tilt (built once per session and
    shared by every module that needs it: meshing takes ~10 s)."""
    with ng.TaskManager():
        return generate_mesh(scenario(placement={"angle_deg": angle, "tilt_direction": direction}))


def _mesh(angle: float, direction: str) -> ng.Mesh:
    return meshed_at(angle, direction).mesh


@pytest.fixture(scope="session")
def coarse_mesh():
    """Coarse mesh of the default (0°) scenario."""
    return _mesh(0.0, "downstream")


@pytest.fixture(scope="session")
def mesh_at():
    """Factory: coarse mesh at a tilt angle and direction (cached)."""
    return _mesh


def vtu_arrays(path) -> dict:
    """Every DataArray of a .vtu file as written by NGSolve's VTKOutput (XML header, raw appended
    data: each array a UInt32 byte count and its values), by name; the header must parse as XML."""
    import xml.etree.ElementTree as ET

    import numpy as np

    data = open(path, "rb").read()
    head, _, appended = data.partition(b"<AppendedData")
    root = ET.fromstring(head.decode() + "</VTKFile>")
    assert root.tag == "VTKFile" and root.get("type") == "UnstructuredGrid"
    start = appended.index(b"_") + 1
    types = {"Float32": np.float32, "Float64": np.float64, "Int32": np.int32, "UInt8": np.uint8}
    arrays = {}
    for array in root.iter("DataArray"):
        offset = start + int(array.get("offset"))
        size = int(np.frombuffer(appended, np.uint32, 1, offset)[0])
        arrays[array.get("Name")] = np.frombuffer(appended, types[array.get("type")], size // np.dtype(types[array.get("type")]).itemsize, offset + 4)
    piece = root.find("UnstructuredGrid/Piece")
    assert len(arrays["Points"]) == 3 * int(piece.get("NumberOfPoints")) and len(arrays["types"]) == int(piece.get("NumberOfCells"))
    return arrays


#: mass conservation comes from the RT0 projection and the heat coupling needs a plausible
#: field, not a converged momentum: a few Picard steps
QUICK_FLOW = FlowSolverSettings(max_iterations=3)


@functools.lru_cache(maxsize=None)
def coarse_flow(irrigation_ml_min: float) -> FlowField:
    """The blood flow on the coarse 0° mesh with ``irrigation_ml_min`` of saline (QUICK_FLOW),
    solved once per worker for the files of SHARED_WORKER's "coarse-flow" group."""
    meshed = meshed_at()
    with ng.TaskManager():
        return solve_flow(meshed.mesh, scenario(), meshed, irrigation_ml_min, settings=QUICK_FLOW)
