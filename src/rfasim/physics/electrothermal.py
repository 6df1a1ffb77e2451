"""The coupled electro-thermal transient with cell death inside the time loop.

Each step (semi-implicit, coefficients at Tⁿ): solve the potential with σ(Tⁿ) at the phase's
power, take q = σ|∇Φ|², advance the bioheat equation to Tⁿ⁺¹, then advance the three-state
cell-death ODE at every tissue vertex with T varying linearly from Tⁿ to Tⁿ⁺¹. The tissue
temperatures of every step are kept, so the lesion of another cell-death profile is a replay
(:func:`rfasim.physics.celldeath.replay`), not another transient.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Callable

import ngsolve as ng
import numpy as np

from rfasim.config.schema import CellDeathConfig, ProtocolSegment, Scenario, ThermalConfig
from rfasim.geometry import names
from rfasim.geometry.meshing import vertex_positions
from rfasim.geometry.tissue import TissueTopology, boundary_vertices, region_vertices
from rfasim.materials import laws_by_subdomain
from rfasim.physics.bioheat import HeatSolver
from rfasim.physics.checkpoint import CheckpointStore, LoopState
from rfasim.physics.celldeath import ArrheniusThreeState, CellDeathModel, ONeillThreeState, step_state
from rfasim.physics.electrical import ImpedanceReference, joule_heating, scenario_potential
from rfasim.physics.flow import AdvectingVelocity, FlowField
from rfasim.physics.flow.projection import advecting_space
from rfasim.physics.ledger import EnergyLedger, power_regions
from rfasim.physics.pointwise import FieldLaw, PiecewiseLaw
from rfasim.physics.series import FieldRecorder, FieldSeries
from rfasim.units import mm


#: the vertices of the tissue's upper surface (names.TISSUE_UPPER_SURFACE), for ElectroThermal.vertex_values
TISSUE_SURFACE = "tissue_surface"


class SolverDivergence(RuntimeError):
    """A field became non-finite or a solver failed; nothing downstream may use the state."""


def cell_death_model(config: CellDeathConfig, body_temperature_c: float) -> CellDeathModel:
    """The configured three-state model with its parameters in SI."""
    if config.model == "arrhenius_variable":
        p = config.arrhenius
        return ArrheniusThreeState(
            a1_low=p.si("a1_low"), e1_low=p.si("e1_low"), a1_high=p.si("a1_high"), e1_high=p.si("e1_high"),
            switch_temperature_c=p.switch_temperature_c, a2=p.si("a2"), e2=p.si("e2"), a3=p.si("a3"), e3=p.si("e3"),
            gas_constant=p.gas_constant, forward_temperature_offset_c=config.forward_offset_c,
        )
    p = config.oneill
    return ONeillThreeState(kf_bar=p.si("kf_bar"), kb=p.si("kb"), t_k=p.t_k, body_temperature_c=body_temperature_c)


def heat_stabilisation(thermal: ThermalConfig) -> dict:
    """HeatSolver's shock-capturing keywords for the scenario's [thermal] section: its β, length,
    form, and region (the saline channel, or the whole fluid)."""
    region = names.IRRIGATION if thermal.shock_capturing_region == "channel" else "|".join(names.FLUID)
    return {"shock_capturing": thermal.shock_capturing, "shock_capturing_length": thermal.shock_capturing_length,
            "shock_capturing_form": thermal.shock_capturing_form, "shock_capturing_region": region}


@dataclass(frozen=True)
class Step:
    """One time step of the protocol."""

    t_end: float
    dt: float
    #: the set power (a constant-power segment) or the power limit (temperature control) [W]; 0 after the RF
    power: float
    #: the saline flow through the catheter during the step [mL/min]
    irrigation_ml_min: float
    #: the index of its RF segment (protocol.rf_segments()); None after the RF
    segment: int | None = None

    @property
    def rf(self) -> bool:
        return self.segment is not None


def _equal_steps(start: float, duration: float, max_dt: float, **kind) -> list[Step]:
    count = max(1, math.ceil(duration / max_dt - 1e-9))
    return [Step(t_end=start + duration * (i + 1) / count, dt=duration / count, **kind) for i in range(count)]


def _graded_steps(start: float, duration: float, first_dt: float, growth: float, max_dt: float) -> list[Step]:
    """Steps dt_k = min(first_dt·2^⌊k/m⌋, max_dt), k = 0, 1, …, covering ``duration``: stretches
    of m = round(ln 2 / ln growth) equal steps (none for growth 1), each twice the one before, so
    on average each step is about ``growth`` times the one before, and Δt takes few values (a new
    Δt re-assembles the heat solver's SUPG parts, HeatSolver._refresh_phase_parts); growth^½
    doubles m, a nested refinement. A last remainder shorter than half a step joins the step
    before it."""
    stretch = math.inf if growth == 1 else max(1, round(math.log(2) / math.log(growth)))
    ends, t, k = [], 0.0, 0
    while duration - t > 1e-9 * duration:
        dt = min(first_dt * 2.0 ** (k // stretch), max_dt)
        t = min(t + dt, duration)
        ends.append(t)
        k += 1
    if len(ends) > 1 and ends[-1] - ends[-2] < 0.5 * (ends[-2] - (ends[-3] if len(ends) > 2 else 0.0)):
        del ends[-2]
    return [Step(t_end=start + end, dt=end - previous, power=0.0, irrigation_ml_min=0.0)
            for previous, end in zip([0.0, *ends[:-1]], ends)]


def segment_irrigation_ml_min(scenario: Scenario, segment: ProtocolSegment) -> float:
    """The saline flow of an RF segment [mL/min]: its own, or the flow section's RF rate."""
    return scenario.flow.irrigation_rf_ml_min if segment.irrigation_ml_min is None else segment.irrigation_ml_min


def protocol_steps(scenario: Scenario, rf_end: float | None = None) -> list[Step]:
    """Each RF segment in equal steps no longer than ``time_step_rf_s`` (a segment boundary is
    a step boundary); the relaxation's standby irrigation in equal steps no longer than
    ``time_step_relaxation_s`` (so an irrigation change falls on a step boundary); the rest of
    the relaxation, where the tissue cools ever more slowly, in steps growing by
    ``relaxation_step_growth`` from ``time_step_relaxation_s`` up to ``time_step_relaxation_max_s``.

    ``rf_end``: a generator cut-off ended the RF at this step end [s]; the RF steps stop there
    and the whole relaxation follows from it."""
    p, f = scenario.protocol, scenario.flow
    steps: list[Step] = []
    start = 0.0
    for index, segment in enumerate(p.rf_segments()):
        steps += _equal_steps(start, segment.duration_s, p.time_step_rf_s, power=segment.power_w,
                              irrigation_ml_min=segment_irrigation_ml_min(scenario, segment), segment=index)
        start += segment.duration_s
    if rf_end is not None:
        steps = [step for step in steps if step.t_end <= rf_end + 1e-9]
    off = steps[-1].t_end
    standby = min(f.standby_duration_s, p.relaxation_s)
    if standby > 0:
        steps += _equal_steps(off, standby, p.time_step_relaxation_s, power=0.0, irrigation_ml_min=f.irrigation_standby_ml_min)
    if p.relaxation_s - standby > 0:
        steps += _graded_steps(off + standby, p.relaxation_s - standby, p.time_step_relaxation_s,
                               p.relaxation_step_growth, p.time_step_relaxation_max_s)
    return steps


def controlled_power(segment: ProtocolSegment, thermistor_c: float, dt: float, integral_w: float) -> tuple[float, float]:
    """The generator's PI loop on the thermistor (a segment of mode temperature): the power [W]
    of a step of ``dt`` [s] from the thermistor temperature at its start, and the integral term
    [W] after it. With e = target − T_thermistor and I' = I + K_i·e·dt, the power is K_p·e + I'
    clipped to [0, power limit]; where it is clipped in the direction e pushes (during the rise,
    at the limit), I is held instead of I' (conditional integration: no wind-up)."""
    limit = segment.si("power_w")
    error = segment.target_temperature_c - thermistor_c
    proportional = segment.si("proportional_gain_w_per_k") * error
    integral = integral_w + segment.si("integral_gain_w_per_k_s") * error * dt
    output = proportional + integral
    if (output > limit and error > 0) or (output < 0 and error < 0):
        integral = integral_w
    return min(max(output, 0.0), limit), integral


def cutoff_event(scenario: Scenario, initial_impedance: float, impedance: float, thermistor_c: float) -> dict | None:
    """The generator cut-off that ends the RF after a step with these readings, or None: the
    impedance [Ω] more than ``cutoff_impedance_rise_ohm`` above the initial one, or the
    thermistor [°C] above ``cutoff_temperature_c`` (``generator_cutoffs`` off: None)."""
    p = scenario.protocol
    if not p.generator_cutoffs:
        return None
    rise = impedance - initial_impedance
    if math.isfinite(rise) and rise > p.si("cutoff_impedance_rise_ohm"):
        return {"reason": "impedance rise", "value": rise, "limit": p.cutoff_impedance_rise_ohm, "unit": "Ohm"}
    if thermistor_c > p.cutoff_temperature_c:
        return {"reason": "thermistor temperature", "value": thermistor_c, "limit": p.cutoff_temperature_c, "unit": "degC"}
    return None


@dataclass
class Snapshot:
    """Fields at one instant (for VTK and figures)."""

    time: float
    temperature: ng.GridFunction
    potential: ng.GridFunction | None
    state: np.ndarray  # (n_tissue_vertices, 3) cell-death states


@dataclass
class ElectroThermalResult:
    timeseries: list[dict[str, float]]
    rf_off: Snapshot
    final: Snapshot
    #: times [s] (0 and each step's end) and the tissue vertex temperatures [°C] then, shape (steps + 1, n)
    history_times: np.ndarray
    tissue_temperature_history: np.ndarray
    max_power_error: float
    initial_impedance: float
    first_exceedance_s: dict[str, float | None] = field(default_factory=dict)
    first_exceedance_location_mm: dict[str, list[float] | None] = field(default_factory=dict)
    #: the max over time at each blood vertex [°C] (ElectroThermal.blood_vertices' order)
    peak_blood_temperature: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: the generator cut-off that ended the RF (cutoff_event's reading and its time_s [s]), or None
    cutoff: dict | None = None
    #: the frames of the ParaView time series (output.field_interval_s)
    field_series: FieldSeries = field(default_factory=FieldSeries)

    @property
    def rf_end_s(self) -> float:
        """When the RF stopped [s]: the end of its last segment, or at a cut-off."""
        return self.rf_off.time

    @property
    def peak_tissue_temperature(self) -> np.ndarray:
        """The max over time at each tissue vertex [°C] (of the recorded history)."""
        return self.tissue_temperature_history.max(axis=0)


def safety_limits(scenario: Scenario) -> dict[str, tuple[str, float]]:
    """Each safety indicator's region and threshold [°C] (``[safety]``, model.md §8)."""
    s = scenario.safety
    return {"tissue_critical": (names.TISSUE, s.tissue_critical_c), "steam_pop": (names.TISSUE, s.steam_pop_c),
            "blood_char": (names.BLOOD, s.blood_char_c)}


class ElectroThermal:
    """Assembles the coupled problem on a mesh of the (deformed) configuration.

    ``flow``: the flow field of each irrigation rate [mL/min] of the protocol (empty: still
    blood); the field of the current phase advects heat. ``reference_points``: reference
    position of every mesh vertex (default: the mesh's own), for the lesion metrics."""

    def __init__(self, mesh: ng.Mesh, scenario: Scenario, flow: dict[float, FlowField] | None = None,
                 reference_points: np.ndarray | None = None):
        self.mesh = mesh
        self.scenario = scenario
        self.flow = flow or {}
        # the flow stage's H(div) space; a zero RT0 field where every phase is still blood (None)
        fields = [field for field in self.flow.values() if field is not None]
        space = fields[0].velocity.space if fields else advecting_space(mesh, 0)
        self.advecting = AdvectingVelocity(mesh, space) if self.flow else None
        order = scenario.mesh.element_order
        laws = laws_by_subdomain(scenario)

        def piecewise(prop: str) -> PiecewiseLaw:
            return PiecewiseLaw(mesh, {name: getattr(law, prop) for name, law in laws.items()})

        self.conductivity = piecewise("electrical_conductivity")
        #: σ(Tⁿ) of the step: one coefficient reading the lagged field, so that the potential
        #: solver keeps its form between steps (PotentialSolver._matrix); for P1 a FieldLaw,
        #: which its pointwise reassembly evaluates with numpy
        self._lagged = ng.GridFunction(ng.H1(mesh, order=order), "lagged temperature")
        self._sigma = FieldLaw(self.conductivity, self._lagged) if order == 1 else self.conductivity(self._lagged)
        self.potential = scenario_potential(mesh, scenario)
        thermal = scenario.thermal
        # the saline brings its temperature in with it, weakly, where and while it flows in
        # (bioheat module doc): no Dirichlet face on the channel inlet, whose rim is electrode metal
        inflow = None
        if self.advecting is not None:
            saline_heat_capacity = laws[names.IRRIGATION].heat_capacity(ng.CF(thermal.saline_temperature_c))
            inflow = (names.IRRIGATION_INLET, saline_heat_capacity * self.advecting.inlet_speed, thermal.saline_temperature_c)
        self.heat = HeatSolver(
            mesh, order, "|".join(names.BODY_TEMPERATURE_BOUNDARIES), piecewise("heat_capacity"), piecewise("thermal_conductivity"),
            None if self.advecting is None else self.advecting.field, **heat_stabilisation(thermal),
            advected_region="|".join(names.FLUID), inflow=inflow,
            constant_regions=tuple(name for name, law in laws.items() if law.constant_thermal_properties),
        )
        self.boundary_temperature = thermal.body_temperature_c  # [°C]
        self.ledger = EnergyLedger(self.heat, names.BODY_TEMPERATURE_BOUNDARIES, thermal.body_temperature_c,
                                   power_regions(scenario.domain.backing))
        self.tissue = TissueTopology.from_mesh(mesh, reference_points)
        blood = region_vertices(mesh, *names.blood_regions(scenario.domain.backing))
        self._region_vertices = {names.TISSUE: self.tissue.vertices, names.BLOOD: blood,
                                 TISSUE_SURFACE: boundary_vertices(mesh, *names.TISSUE_UPPER_SURFACE)}
        self._thermistor_volume = ng.Integrate(1, mesh, definedon=mesh.Materials(names.THERMISTOR))

    @property
    def blood_vertices(self) -> np.ndarray:
        """Indices of the vertices of the blood's elements."""
        return self._region_vertices[names.BLOOD]

    def vertex_values(self, gf: ng.GridFunction, region: str) -> np.ndarray:
        """Values at the vertices of ``region`` (a subdomain, or TISSUE_SURFACE: the tissue's upper
        surface, against blood, electrode, shaft and pores); H1 vertex dofs come first, in vertex order."""
        return gf.vec.FV().NumPy()[: self.mesh.nv][self._region_vertices[region]]

    def run(
        self, on_step: Callable[[float, float], None] | None = None, checkpoints: CheckpointStore | None = None,
        resume: LoopState | None = None,
    ) -> ElectroThermalResult:
        """March the protocol; save to ``checkpoints`` when due; continue from ``resume`` if given."""
        scenario = self.scenario
        model = cell_death_model(scenario.cell_death, scenario.thermal.body_temperature_c)
        segments = scenario.protocol.rf_segments()
        tissue_vertices = self.tissue.vertices
        limits = safety_limits(scenario)
        recorder = FieldRecorder(scenario.output)
        temperature = self.initial_temperature()
        impedance_reference = self.impedance_reference(temperature)
        if resume is None:
            initial = temperature.vec.FV().NumPy()
            resume = LoopState(
                steps_done=0, temperature=initial.copy(), cell_state=model.initial_state(len(tissue_vertices)),
                first_exceedance_s={key: None for key in limits}, first_exceedance_location_mm={key: None for key in limits},
                tissue_temperature_history=[initial[tissue_vertices].copy()],
                peak_blood_temperature=initial[: self.mesh.nv][self.blood_vertices].copy(),
            )
            recorder.after_step(resume, 0.0, initial, final=False)
        loop = resume
        steps = protocol_steps(scenario, None if loop.cutoff is None else loop.cutoff["time_s"])
        temperature.vec.FV().NumPy()[:] = loop.temperature
        rf_off: Snapshot | None = None
        if loop.rf_off_time is not None:
            rf_off = Snapshot(loop.rf_off_time, self._field(self.heat.space, loop.rf_off_temperature),
                              self._field(self.potential.space, loop.rf_off_potential), loop.rf_off_cell_state)
        t = steps[loop.steps_done - 1].t_end if loop.steps_done else 0.0
        thermistor = loop.timeseries[-1]["thermistor_c"] if loop.timeseries else self.thermistor_temperature(temperature)
        phase = None
        index = loop.steps_done
        while index < len(steps):
            step = steps[index]
            if self.advecting is not None and step.irrigation_ml_min != phase:
                self.advecting.assign(self.flow[step.irrigation_ml_min])
                self.heat.velocity_changed()
                phase = step.irrigation_ml_min
            segment = segments[step.segment] if step.rf else None
            power = step.power
            if segment is not None and segment.mode == "temperature":
                power, loop.control_integral_w = controlled_power(segment, thermistor, step.dt, loop.control_integral_w)
            potential_field = solution = None
            if power > 0:
                self._lagged.vec.data = temperature.vec
                sigma = self._sigma
                solution = self.potential.solve_at_power(sigma, power, integrate_power=False)  # the heat step integrates q
                potential_field = solution.potential
                source = joule_heating(sigma, potential_field)
                if math.isnan(loop.initial_impedance):
                    loop.initial_impedance = solution.impedance
                circuit = (solution.voltage, solution.current, solution.impedance)
                impedance_change = self.ledger.by_region(
                    self.potential.impedance_change_by_material(impedance_reference, sigma, solution))
                loop.rf_off_potential = potential_field.vec.FV().NumPy().copy()  # the last one solved, for RF off
            else:
                source = 0.0
                circuit = (0.0, 0.0, math.nan)
                impedance_change = dict.fromkeys(self.ledger.regions, math.nan)
            try:
                following = self.heat.step(temperature, step.dt, source, self.boundary_temperature)
            except FloatingPointError as error:
                raise SolverDivergence(f"t = {step.t_end:.2f} s: {error}") from None
            if solution is not None:
                solution = dataclasses.replace(solution, power_by_material=self.heat.source_power_by_material())
                loop.max_power_error = max(loop.max_power_error, solution.power_error)
            ledger = self.ledger.step(temperature, following, step.dt, solution)
            start = temperature.vec.FV().NumPy()[tissue_vertices]
            end = following.vec.FV().NumPy()[tissue_vertices]
            death = scenario.cell_death
            loop.cell_state = step_state(model, loop.cell_state, start, end, step.dt, death.max_substep_s, death.max_rate_step)
            if not np.all(np.isfinite(loop.cell_state)):
                raise SolverDivergence(f"t = {step.t_end:.2f} s: cell-death state became non-finite")
            loop.tissue_temperature_history.append(end.copy())
            temperature = following
            t = step.t_end
            row = (self._record(t, circuit, temperature) | self._segment_columns(step, segment) | ledger
                   | {f"impedance_change_{region}_ohm": value for region, value in impedance_change.items()})
            thermistor = row["thermistor_c"]
            loop.timeseries.append(row)
            values_by_region = {region: self.vertex_values(temperature, region) for region in (names.TISSUE, names.BLOOD)}
            loop.peak_blood_temperature = np.maximum(loop.peak_blood_temperature, values_by_region[names.BLOOD])
            for key, (region, limit) in limits.items():
                values = values_by_region[region]
                if loop.first_exceedance_s[key] is None and values.max() > limit:
                    hottest = self._region_vertices[region][int(np.argmax(values))]
                    loop.first_exceedance_s[key] = t
                    loop.first_exceedance_location_mm[key] = [mm(float(x)) for x in vertex_positions(self.mesh)[hottest]]
            if step.rf and loop.cutoff is None:
                event = cutoff_event(scenario, loop.initial_impedance, circuit[2], thermistor)
                if event is not None:  # the generator stops the RF: the relaxation follows from now
                    loop.cutoff = event | {"time_s": t}
                    steps = protocol_steps(scenario, t)
            if step.rf and (index + 1 == len(steps) or not steps[index + 1].rf):  # the last RF step
                rf_off = Snapshot(t, temperature, self._field(self.potential.space, loop.rf_off_potential), loop.cell_state.copy())
                loop.rf_off_time, loop.rf_off_cell_state = t, rf_off.state
                loop.rf_off_temperature = temperature.vec.FV().NumPy().copy()
            recorder.after_step(loop, t, temperature.vec.FV().NumPy(), final=index + 1 == len(steps))
            index += 1
            loop.steps_done = index
            if checkpoints is not None and checkpoints.due(t) and loop.steps_done < len(steps):
                loop.temperature = temperature.vec.FV().NumPy().copy()
                checkpoints.save(loop, t)
            if on_step is not None:
                on_step(t, steps[-1].t_end)
        final = Snapshot(t, temperature, None, loop.cell_state)
        return ElectroThermalResult(
            timeseries=loop.timeseries,
            rf_off=rf_off or final,
            final=final,
            history_times=np.array([0.0] + [row["time_s"] for row in loop.timeseries]),
            tissue_temperature_history=np.array(loop.tissue_temperature_history),
            max_power_error=loop.max_power_error,
            initial_impedance=loop.initial_impedance,
            first_exceedance_s=loop.first_exceedance_s,
            first_exceedance_location_mm=loop.first_exceedance_location_mm,
            peak_blood_temperature=np.asarray(loop.peak_blood_temperature),
            cutoff=loop.cutoff,
            field_series=FieldSeries.of(loop),
        )

    def impedance_reference(self, temperature: ng.GridFunction) -> ImpedanceReference:
        """The circuit at σ(``temperature``) (the start of the ablation): each RF step's
        ``impedance_change_<region>_ohm`` columns split the change of R_sys from it by region
        (rfasim.physics.electrical)."""
        frozen = self._field(self.heat.space, temperature.vec.FV().NumPy().copy())
        self._lagged.vec.data = temperature.vec
        reference = FieldLaw(self.conductivity, frozen) if isinstance(self._sigma, FieldLaw) else self.conductivity(frozen)
        return ImpedanceReference(reference, self.potential.solve_at_power(self._sigma, 1.0))

    def initial_temperature(self) -> ng.GridFunction:
        """Body temperature; with flow, the irrigation channel already holds saline (the catheter
        is flushed before RF; also what the lagged shock capturing needs, docs/flow.md)."""
        thermal = self.scenario.thermal
        temperature = self.heat.new_field(thermal.body_temperature_c)
        if self.advecting is not None:
            temperature.Set(self.mesh.MaterialCF({names.IRRIGATION: thermal.saline_temperature_c}, default=thermal.body_temperature_c))
        return temperature

    @staticmethod
    def _field(space: ng.FESpace, values: np.ndarray) -> ng.GridFunction:
        field = ng.GridFunction(space)
        field.vec.FV().NumPy()[:] = values
        return field

    def thermistor_temperature(self, temperature: ng.GridFunction) -> float:
        """The thermistor's reading [°C]: the mean temperature of its bead."""
        return ng.Integrate(temperature, self.mesh, definedon=self.mesh.Materials(names.THERMISTOR)) / self._thermistor_volume

    @staticmethod
    def _segment_columns(step: Step, segment: ProtocolSegment | None) -> dict[str, float]:
        """The step's RF segment (its index, NaN after the RF) and the thermistor target of a
        temperature-controlled one (else NaN)."""
        controlled = segment is not None and segment.mode == "temperature"
        return {"segment": float(step.segment) if step.rf else math.nan,
                "thermistor_target_c": segment.target_temperature_c if controlled else math.nan}

    def _record(self, t: float, circuit: tuple[float, float, float], temperature) -> dict[str, float]:
        voltage, current, impedance = circuit
        return {
            "time_s": t,
            "power_w": voltage * current,
            "voltage_v": voltage,
            "current_a": current,
            "impedance_ohm": impedance,
            "thermistor_c": self.thermistor_temperature(temperature),
            "max_tissue_temperature_c": float(self.vertex_values(temperature, names.TISSUE).max()),
            "max_blood_temperature_c": float(self.vertex_values(temperature, names.BLOOD).max()),
            "max_tissue_surface_temperature_c": float(self.vertex_values(temperature, TISSUE_SURFACE).max()),
        }
