"""The pipeline, stage by stage:

    scenario → contact mechanics → mesh of the deformed configuration → blood flow (per
    irrigation phase) → electro-thermal + cell death → lesion (in reference coordinates).

Each stage takes and returns plain artefacts; this module only wires them together and times
them. ``placement.method = "prescribed"`` replaces the first two stages by the catheter cut into
undeformed tissue at ``placement.indentation_mm``; ``flow.model = "still"`` skips the flow.
"""

from __future__ import annotations

import resource
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import ngsolve as ng
import numpy as np

from rfasim.config.schema import CELL_DEATH_PROFILES, Scenario
from rfasim.geometry.deformed import DeformedDomain, DeformedMeshError, deformed_mesh
from rfasim.geometry.layers import WallLayerError
from rfasim.geometry.meshing import MeshedDomain, MeshGenerationError, generate_mesh, resolution_of
from rfasim.geometry.tissue import TissueTopology
from rfasim.lesion import LesionMetrics, measure_lesion
from rfasim.physics.checkpoint import CheckpointStore, mesh_fingerprint
from rfasim.physics.contact import ContactDivergence, ContactResult, ContactSettings, solve_contact
from rfasim.physics.celldeath import replay, step_state
from rfasim.physics.electrothermal import ElectroThermal, ElectroThermalResult, SolverDivergence, cell_death_model, protocol_steps
from rfasim.physics.flow import FlowField, FlowSolverSettings, IrrigationFlow, MomentumSolveError
from rfasim.physics.flow.projection import ADVECTING_SPACE_ORDERS

#: what the mesh stages raise when they cannot mesh the scenario as configured
MESH_FAILURES = (DeformedMeshError, MeshGenerationError, WallLayerError)
#: what a stage raises when it cannot deliver a converged, finite state or its mesh (the CLI exits 3)
STAGE_FAILURES = (SolverDivergence, ContactDivergence, *MESH_FAILURES)


def failure_line(error: Exception, consequence: str) -> str:
    """The one line a stage failure gets: what failed, ``consequence``, and why."""
    return f"{'meshing failed' if isinstance(error, MESH_FAILURES) else 'solver diverged'}, {consequence}: {error}"


@dataclass(frozen=True)
class LesionReport:
    """The lesion by the cell-death criterion (the configured profile) and, for comparison, by the
    isotherm and by every cell-death calibration profile (the configured one is ``damage``)."""

    damage: LesionMetrics
    isotherm: LesionMetrics
    by_profile: dict[str, LesionMetrics] = field(default_factory=dict)
    #: the configured profile's lesion after each time step (the last is ``damage``)
    growth: tuple[LesionMetrics, ...] = ()


@dataclass
class StageLog:
    """Wall time [s] and process peak resident memory [MiB] after each stage."""

    rows: list[dict[str, float | str]] = field(default_factory=list)
    on_start: Callable[[str], None] | None = None  # told the name of each stage as it starts

    def timed(self, name: str, work: Callable[[], object]) -> object:
        if self.on_start is not None:
            self.on_start(name)
        start = time.perf_counter()
        value = work()
        peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        self.rows.append({"stage": name, "wall_time_s": time.perf_counter() - start, "peak_memory_mib": peak_mib})
        return value


def lesion_field(scenario: Scenario, state: np.ndarray) -> np.ndarray:
    """The nodal quantity whose superlevel set at ``lesion.threshold`` is the lesion."""
    alive, _, dead = state.T
    return dead if scenario.lesion.criterion == "dead" else 1.0 - alive


def replayed_state(scenario: Scenario, result: ElectroThermalResult, profile: str) -> np.ndarray:
    """The final cell-death state of ``result``'s temperature history under the calibration
    ``profile`` (:func:`rfasim.physics.celldeath.replay`, with the loop's substeps)."""
    config = scenario.cell_death.profile(profile)
    model = cell_death_model(config, scenario.thermal.body_temperature_c)
    return replay(model, result.history_times, result.tissue_temperature_history, config.max_substep_s, config.max_rate_step)


def damage_metrics(scenario: Scenario, tissue: TissueTopology, state: np.ndarray) -> LesionMetrics:
    """D, W, V of the cell-death state ``state`` (one row per tissue vertex)."""
    return _metrics(tissue, lesion_field(scenario, state), scenario.lesion.threshold)


def _metrics(tissue: TissueTopology, vertex_values: np.ndarray, threshold: float) -> LesionMetrics:
    values = np.zeros(len(tissue.reference_points))
    values[tissue.vertices] = vertex_values
    return measure_lesion(tissue.reference_points, tissue.tets, values, threshold, tissue.surface_triangles)


def measure(scenario: Scenario, tissue: TissueTopology, result: ElectroThermalResult) -> LesionReport:
    """D, W, V from the final cell-death state, from the peak-temperature isotherm, and from the
    final state of each other calibration profile that the model admits (replayed)."""
    configured = scenario.cell_death.calibration
    damage = damage_metrics(scenario, tissue, result.final.state)
    by_profile = {configured: damage}
    for profile in CELL_DEATH_PROFILES:
        if profile != configured and scenario.cell_death.admits(profile):
            by_profile[profile] = damage_metrics(scenario, tissue, replayed_state(scenario, result, profile))
    isotherm = _metrics(tissue, result.peak_tissue_temperature, scenario.lesion.isotherm_c)
    return LesionReport(damage, isotherm, by_profile, lesion_growth(scenario, tissue, result))


def lesion_growth(scenario: Scenario, tissue: TissueTopology, result: ElectroThermalResult) -> tuple[LesionMetrics, ...]:
    """The lesion after every time step: the configured cell-death model stepped through the
    recorded tissue temperatures with the loop's substeps (:func:`step_state`), so the last
    state is the loop's final one."""
    death = scenario.cell_death
    model = cell_death_model(death, scenario.thermal.body_temperature_c)
    times, temperatures = result.history_times, result.tissue_temperature_history
    state = model.initial_state(temperatures.shape[1])
    growth = []
    for i in range(len(times) - 1):
        state = step_state(model, state, temperatures[i], temperatures[i + 1], times[i + 1] - times[i],
                           death.max_substep_s, death.max_rate_step)
        growth.append(damage_metrics(scenario, tissue, state))
    return tuple(growth)


def contact_settings(scenario: Scenario) -> ContactSettings:
    """The contact stage's settings: the scenario's [contact] section, the resolution's patch h."""
    c = scenario.contact
    return ContactSettings(
        push_direction=c.push_direction, force_component=c.force_component, block_radius_mm=c.block_radius_mm,
        contact_h_mm=resolution_of(scenario).contact_h_mm, penalty_factor=c.penalty_factor,
        force_tolerance=c.force_tolerance,
    )


def irrigation_phases(scenario: Scenario) -> list[float]:
    """The distinct irrigation rates [mL/min] of the protocol's steps (each RF segment's, the
    standby's, none), in order of appearance. A cut-off only moves the relaxation's rates
    earlier, so these are all the rates any run of the scenario meets."""
    rates: list[float] = []
    for step in protocol_steps(scenario):
        if step.irrigation_ml_min not in rates:
            rates.append(step.irrigation_ml_min)
    return rates


def flow_settings(scenario: Scenario, later_phase: bool) -> FlowSolverSettings:
    """The flow solver settings of the scenario's [flow] section; a later irrigation phase starts
    from the previous phase's mean, without development steps, and runs the shorter ``phase_steps`` window."""
    f = scenario.flow
    steps, average, most = ((f.phase_steps, f.phase_average_steps, f.phase_max_steps) if later_phase
                            else (f.steps, f.average_steps, f.max_steps))
    return FlowSolverSettings(mode=f.solver, time_step_s=f.time_step_s, steps=steps, average_steps=average,
                              development_steps=0 if later_phase else f.development_steps,
                              development_time_step_s=f.development_time_step_s,
                              settle_tolerance=f.settle_tolerance or None, max_steps=most,
                              transient_solver=f.linear_solver_for(scenario.mesh.wall_layer_count),
                              transient_block_fallback=f.linear_solver == "auto",
                              viscous_length=f.viscous_stabilisation_length,
                              backflow_stabilisation=f.outflow == "directional_do_nothing",
                              projection_order=ADVECTING_SPACE_ORDERS[f.advecting_velocity_space])


def solve_flow_phases(scenario: Scenario, meshed: MeshedDomain, rates: list[float] | None = None) -> dict[float, FlowField]:
    """One flow field per irrigation rate [mL/min] (default: the scenario's phases), each started
    from the previous rate's field."""
    fields: dict[float, FlowField] = {}
    previous = None
    problem = IrrigationFlow(meshed.mesh, scenario, meshed, flow_settings(scenario, later_phase=False))
    for rate in irrigation_phases(scenario) if rates is None else rates:
        try:
            settings = flow_settings(scenario, later_phase=previous is not None)
            previous = problem.solve(rate, settings, initial=previous)
            if not previous.diagnostics["converged"]:
                raise SolverDivergence(
                    f"steady flow at {rate:g} mL/min did not converge (relative change "
                    f"{previous.diagnostics['final_change']:.1e} after {settings.max_iterations} iterations); "
                    "flow.solver = \"transient_mean\" is the default for this reason (docs/flow.md)"
                )
        except (FloatingPointError, MomentumSolveError) as error:
            raise SolverDivergence(f"flow at {rate:g} mL/min: {error}") from None
        fields[rate] = previous
    return fields


@dataclass
class RunResult:
    scenario: Scenario
    meshed: MeshedDomain  # the mesh the fields live on (moved onto the deformed tissue with mechanics)
    solver: ElectroThermal
    electrothermal: ElectroThermalResult
    lesion: LesionReport
    stages: StageLog
    wall_time_s: float
    contact: ContactResult | None = None
    deformed: DeformedDomain | None = None
    flow: dict[float, FlowField] = field(default_factory=dict)

    @property
    def mesh(self) -> ng.Mesh:
        return self.meshed.mesh

    @property
    def indentation(self) -> float:
        """Depth of the catheter's lowest point below the undeformed tissue surface [m]."""
        return self.meshed.indentation


@dataclass
class Configuration:
    """What the stages before the electro-thermal one deliver: the mesh of the (deformed)
    configuration, the contact and deformed-mesh artefacts and one flow field per irrigation phase.
    It depends on the scenario but not on its protocol time steps, so studies of those reuse it."""

    meshed: MeshedDomain
    contact: ContactResult | None = None
    deformed: DeformedDomain | None = None
    flow: dict[float, FlowField] = field(default_factory=dict)

    @property
    def reference_points(self) -> np.ndarray | None:
        return None if self.deformed is None else self.deformed.reference_points


def configure(scenario: Scenario, log: StageLog, flow: bool = True, rates: list[float] | None = None) -> Configuration:
    """Contact → deformed mesh (or the prescribed placement's mesh) → flow (unless ``flow`` is
    False) at the irrigation ``rates`` [mL/min] (default: the scenario's phases), timed in ``log``."""
    contact = deformed = None
    if scenario.placement.method == "mechanics":
        _, contact = log.timed("contact", lambda: solve_contact(scenario, contact_settings(scenario)))
        deformed = log.timed("deformed mesh", lambda: deformed_mesh(scenario, contact))
        meshed = deformed.meshed
    else:
        meshed = log.timed("geometry+mesh", lambda: generate_mesh(scenario))
    fields = {}
    if flow and scenario.flow.model == "navier_stokes":
        fields = log.timed("flow", lambda: solve_flow_phases(scenario, meshed, rates))
    return Configuration(meshed, contact, deformed, fields)


def run_scenario(
    scenario: Scenario, on_step: Callable[[float, float], None] | None = None, threads: int | None = None,
    checkpoint_folder: Path | None = None, resume: bool = False, on_stage: Callable[[str], None] | None = None,
    configuration: Configuration | None = None,
) -> RunResult:
    """Run every stage for ``scenario``; raises SolverDivergence rather than return a bad lesion.

    With ``checkpoint_folder`` the electro-thermal loop saves its state there every
    ``protocol.checkpoint_interval_s``; with ``resume`` it continues from the saved state
    (the stages before it are recomputed: they are deterministic). ``on_stage`` is told the
    name of each stage as it starts; ``threads`` None keeps the current TaskManager thread
    count. A given ``configuration`` (from :func:`configure` of a scenario that differs at most in
    its protocol) replaces the stages before the electro-thermal one."""
    start = time.perf_counter()
    log = StageLog(on_start=on_stage)
    if threads is not None:
        ng.SetNumThreads(threads)
    with ng.TaskManager():
        if configuration is None:
            configuration = configure(scenario, log)
        mesh = configuration.meshed.mesh
        solver = log.timed("setup", lambda: ElectroThermal(mesh, scenario, configuration.flow, configuration.reference_points))
        store = None
        if checkpoint_folder is not None:
            fingerprint = mesh_fingerprint(np.asarray(mesh.ngmesh.Coordinates()), mesh.ne)
            store = CheckpointStore(checkpoint_folder, scenario.protocol.checkpoint_interval_s, fingerprint)
        state = store.load() if resume and store is not None else None
        result = log.timed("electro-thermal", lambda: solver.run(on_step, store, state))
        lesion = log.timed("lesion", lambda: measure(scenario, solver.tissue, result))
    c = configuration
    return RunResult(scenario, c.meshed, solver, result, lesion, log, time.perf_counter() - start, c.contact, c.deformed, c.flow)
