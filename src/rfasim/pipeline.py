"""The pipeline, stage by stage: scenario → mesh → (flow) → electro-thermal + cell death → lesion.

Each stage takes and returns plain artefacts; this module only wires them together and times
them. Contact mechanics and blood flow plug in here when they land: until then the catheter is
placed at a prescribed indentation and the blood is still (velocity zero).
"""

from __future__ import annotations

import resource
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import ngsolve as ng
import numpy as np

from rfasim.config.schema import Scenario
from rfasim.geometry.meshing import generate_mesh
from rfasim.geometry.tissue import TissueTopology
from rfasim.lesion import LesionMetrics, measure_lesion
from rfasim.physics.checkpoint import CheckpointStore, mesh_fingerprint
from rfasim.physics.electrothermal import ElectroThermal, ElectroThermalResult


@dataclass(frozen=True)
class LesionReport:
    """The lesion by the cell-death criterion and, for comparison, by the isotherm."""

    damage: LesionMetrics
    isotherm: LesionMetrics


@dataclass
class StageLog:
    """Wall time [s] and process peak resident memory [MiB] after each stage."""

    rows: list[dict[str, float | str]] = field(default_factory=list)

    def timed(self, name: str, work: Callable[[], object]) -> object:
        start = time.perf_counter()
        value = work()
        peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        self.rows.append({"stage": name, "wall_time_s": time.perf_counter() - start, "peak_memory_mib": peak_mib})
        return value


def lesion_field(scenario: Scenario, state: np.ndarray) -> np.ndarray:
    """The nodal quantity whose superlevel set at ``lesion.threshold`` is the lesion."""
    alive, _, dead = state.T
    return dead if scenario.lesion.criterion == "dead" else 1.0 - alive


def measure(scenario: Scenario, tissue: TissueTopology, result: ElectroThermalResult) -> LesionReport:
    """D, W, V from the final cell-death state and from the peak-temperature isotherm."""

    def metrics(vertex_values: np.ndarray, threshold: float) -> LesionMetrics:
        values = np.zeros(len(tissue.reference_points))
        values[tissue.vertices] = vertex_values
        return measure_lesion(tissue.reference_points, tissue.tets, values, threshold, tissue.surface_triangles)

    return LesionReport(
        damage=metrics(lesion_field(scenario, result.final.state), scenario.lesion.threshold),
        isotherm=metrics(result.peak_tissue_temperature, scenario.lesion.isotherm_c),
    )


@dataclass
class RunResult:
    scenario: Scenario
    mesh: ng.Mesh
    indentation: float  # applied [m]
    solver: ElectroThermal
    electrothermal: ElectroThermalResult
    lesion: LesionReport
    stages: StageLog
    wall_time_s: float


def run_scenario(
    scenario: Scenario, on_step: Callable[[float, float], None] | None = None, threads: int = 2,
    checkpoint_folder: Path | None = None, resume: bool = False,
) -> RunResult:
    """Run every stage for ``scenario``; raises SolverDivergence rather than return a bad lesion.

    With ``checkpoint_folder`` the electro-thermal loop saves its state there every
    ``protocol.checkpoint_interval_s``; with ``resume`` it continues from the saved state."""
    start = time.perf_counter()
    log = StageLog()
    ng.SetNumThreads(threads)
    with ng.TaskManager():
        meshed = log.timed("geometry+mesh", lambda: generate_mesh(scenario))
        mesh = meshed.mesh
        solver = log.timed("setup", lambda: ElectroThermal(mesh, scenario, velocity=None))
        store = None
        if checkpoint_folder is not None:
            fingerprint = mesh_fingerprint(np.asarray(mesh.ngmesh.Coordinates()), mesh.ne)
            store = CheckpointStore(checkpoint_folder, scenario.protocol.checkpoint_interval_s, fingerprint)
        state = store.load() if resume and store is not None else None
        result = log.timed("electro-thermal", lambda: solver.run(on_step, store, state))
        lesion = log.timed("lesion", lambda: measure(scenario, solver.tissue, result))
    return RunResult(scenario, mesh, meshed.indentation, solver, result, lesion, log, time.perf_counter() - start)
