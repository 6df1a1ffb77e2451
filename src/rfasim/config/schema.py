"""Typed, validated scenario configuration.

Every physical parameter is a field with its unit and its source in the field metadata
(``unit``, ``source``); values are in user units (mm, °C, g, mL/min, …) and are converted to SI
only through :meth:`Section.si` (→ :func:`rfasim.units.to_si`).

Source tags follow ``shared/reference/model.md``: *paper* (seed paper), *lit* (published value,
reference given), *3rd* (third-party code, unverified), *choose* (not published; our choice,
justified in docs/model.md), *calibrated* (fitted as the paper says; how in docs/model.md).
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, SerializerFunctionWrapHandler, model_serializer, model_validator

from rfasim.units import to_si


def quantity(default: Any, unit: str, source: str, description: str, **bounds: Any) -> Any:
    """A config field carrying ``unit`` and ``source`` metadata (bounds are pydantic's ge/gt/le/lt)."""
    return Field(default, description=description, json_schema_extra={"unit": unit, "source": source}, **bounds)


def option(default: Any, description: str, source: str = "choose") -> Any:
    """A dimensionless choice (model name, count, flag)."""
    return Field(default, description=description, json_schema_extra={"unit": "1", "source": source})


class Section(BaseModel):
    """A config section: unknown keys, wrong types (no "30" for 30) and non-finite numbers are
    errors; values are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False, validate_default=True)

    def si(self, name: str) -> float:
        """The field ``name`` converted to SI by its declared unit."""
        field = type(self).model_fields[name]
        return to_si(float(getattr(self, name)), field.json_schema_extra["unit"])


# --------------------------------------------------------------------------- geometry
class DomainConfig(Section):
    """The layered cylinder: blood over tissue over a PMMA board (paper §2.1)."""

    radius_mm: float = quantity(40.0, "mm", "paper §2.1", "radius of the cylindrical domain", gt=0)
    blood_height_mm: float = quantity(40.0, "mm", "paper §2.1", "height of the blood layer", gt=0)
    tissue_thickness_mm: float = quantity(
        20.0, "mm", "paper §2.1 (an atrial wall is ~1.5–4 mm)", "thickness of the tissue slab (the wall)", ge=1.5,
    )
    board_thickness_mm: float = quantity(
        20.0, "mm", "paper §2.1", "thickness of the layer below the wall (the PMMA board, or the blood with backing = 'blood')", gt=0,
    )
    backing: Literal["board", "blood"] = option(
        "board",
        "what lies below the wall: 'board', the paper's PMMA board on an electrically grounded bottom (the ex vivo "
        "set-up); 'blood', a still blood pool as behind an interatrial septum (blood's properties, no flow, its outer "
        "boundaries at body temperature and on the Robin condition like the blood above, no ground; the tissue's "
        "bottom stays fixed in the contact mechanics; docs/model.md)",
        "paper §2.1 (board); choose (blood, issue 17)",
    )


class CatheterConfig(Section):
    """7 Fr irrigated catheter with a hemispherical-tip electrode (paper §2.1)."""

    diameter_mm: float = quantity(2.33, "mm", "paper §2.1 (7 Fr)", "catheter and electrode diameter", gt=0)
    electrode_length_mm: float = quantity(
        3.5, "mm", "lit (ThermoCool/TactiCath class, model.md §1; range studied in docs/calibration.md)", "electrode length including the hemispherical tip", gt=0
    )
    channel_diameter_mm: float = quantity(0.8, "mm", "choose", "diameter of the central irrigation channel", gt=0)
    channel_bottom_mm: float = quantity(1.2, "mm", "choose", "height of the channel's closed end above the tip", gt=0)
    pore_count: int = option(6, "number of irrigation pores", source="paper §2.1")
    pore_diameter_mm: float = quantity(0.4, "mm", "choose (mid-range of 0.3–0.5 mm, docs/calibration.md)", "diameter of each irrigation pore", gt=0)
    pore_height_mm: float = quantity(1.5, "mm", "choose", "height of the pore axes above the tip", gt=0)
    thermistor_diameter_mm: float = quantity(0.5, "mm", "choose", "diameter of the spherical thermistor bead", gt=0)
    thermistor_height_mm: float = quantity(0.6, "mm", "choose", "height of the thermistor centre above the tip", gt=0)

    @model_validator(mode="after")
    def _fits_inside_electrode(self) -> "CatheterConfig":
        r = self.diameter_mm / 2
        if self.pore_count < 1:
            raise ValueError("catheter.pore_count must be at least 1")
        if self.electrode_length_mm <= r:
            raise ValueError("catheter.electrode_length_mm must exceed the tip radius")
        if self.channel_diameter_mm >= self.diameter_mm:
            raise ValueError("catheter.channel_diameter_mm must be smaller than diameter_mm")
        pore_r = self.pore_diameter_mm / 2
        if not (r < self.pore_height_mm - pore_r and self.pore_height_mm + pore_r < self.electrode_length_mm):
            raise ValueError("catheter pores must lie on the cylindrical part of the electrode")
        if self.channel_bottom_mm >= self.pore_height_mm - pore_r:
            raise ValueError("catheter.channel_bottom_mm must lie below the pores")
        bead_r = self.thermistor_diameter_mm / 2
        if not (bead_r < self.thermistor_height_mm and self.thermistor_height_mm + bead_r < self.channel_bottom_mm):
            raise ValueError("catheter thermistor must sit between the tip and the channel")
        return self


class PlacementConfig(Section):
    """How the catheter meets the tissue."""

    method: Literal["mechanics", "prescribed"] = option(
        "mechanics", "mechanics: push the catheter to contact_force_g (contact stage, paper §2.2); "
        "prescribed: place it at indentation_mm, the tissue cut by the catheter, not deformed (tests, comparisons)"
    )
    angle_deg: float = quantity(0.0, "deg", "paper §2.6", "tilt of the catheter axis from the vertical", ge=0, le=90)
    tilt_direction: Literal["downstream", "upstream"] = option(
        "downstream", "the shaft leans towards +x (downstream of the blood flow) or −x"
    )
    contact_force_g: float = quantity(10.0, "g", "paper §2.6", "contact force (method = mechanics)", gt=0)
    indentation_mm: float = quantity(
        0.7, "mm", "lit (Ijima et al. MBEC 2024: 0.7 ± 0.3 mm at 10 g)",
        "depth of the electrode tip below the undeformed tissue surface (method = prescribed)", ge=0,
    )

    @property
    def signed_angle_deg(self) -> float:
        """Rotation angle about +y: positive tilts the shaft towards +x."""
        return self.angle_deg if self.tilt_direction == "downstream" else -self.angle_deg


# --------------------------------------------------------------------------- materials
class ConstantMaterial(Section):
    """A material with temperature-independent properties."""

    density: float = quantity(1000.0, "kg/m^3", "", "mass density ρ", gt=0)
    specific_heat: float = quantity(1000.0, "J/(kg*K)", "", "specific heat c", gt=0)
    electrical_conductivity: float = quantity(1.0, "S/m", "", "electrical conductivity σ", gt=0)
    thermal_conductivity: float = quantity(1.0, "W/(m*K)", "", "thermal conductivity k", gt=0)


class BloodMaterial(Section):
    """Blood (paper Table 1): σ_b(T) = σ0 (1 + α (T − T_b))."""

    density: float = quantity(1020.0, "kg/m^3", "paper Table 1", "mass density ρ", gt=0)
    specific_heat: float = quantity(3454.0, "J/(kg*K)", "paper Table 1", "specific heat c", gt=0)
    thermal_conductivity: float = quantity(0.3, "W/(m*K)", "paper Table 1", "thermal conductivity k", gt=0)
    conductivity_at_body_temperature: float = quantity(1.2, "S/m", "paper §2.4", "σ0 at T_b", gt=0)
    conductivity_temperature_coefficient: float = quantity(0.011, "1/degC", "paper §2.4", "α of σ_b(T)")


class TissueMaterial(Section):
    """Porcine ventricle (paper §2.4): ρc(T) = a − b e^{βT}; k(T) = k0 + k1 e^{γT}; σ_t(T) = σ0 (1 + α (T − T_b))."""

    heat_capacity_constant: float = quantity(3.643e6, "J/(m^3*K)", "paper §2.4", "a of ρc(T)", gt=0)
    heat_capacity_exponential: float = quantity(0.003533e6, "J/(m^3*K)", "paper §2.4", "b of ρc(T)")
    heat_capacity_rate: float = quantity(0.06263, "1/degC", "paper §2.4", "β of ρc(T)")
    thermal_conductivity_constant: float = quantity(0.5655, "W/(m*K)", "paper §2.4", "k0 of k(T)", gt=0)
    thermal_conductivity_exponential: float = quantity(5.034e-12, "W/(m*K)", "paper §2.4", "k1 of k(T)")
    thermal_conductivity_rate: float = quantity(0.263, "1/degC", "paper §2.4", "γ of k(T)")
    conductivity_at_body_temperature: float = quantity(0.54, "S/m", "paper §2.4", "σ0 at T_b", gt=0)
    conductivity_temperature_coefficient: float = quantity(0.015, "1/degC", "paper §2.4", "α of σ_t(T)")
    law_validity_limit_c: float = quantity(
        100.0, "degC", "choose (fits valid up to vaporisation; ρc(T) turns negative above 110.8 °C)",
        "temperature above which the T-dependent laws are evaluated at this cap", gt=37, le=110,
    )


def _constant(rho: float, c: float, sigma: float, k: float, source: str) -> Any:
    def make() -> ConstantMaterial:
        return ConstantMaterial(density=rho, specific_heat=c, electrical_conductivity=sigma, thermal_conductivity=k)

    return Field(default_factory=make, description=f"constant properties ({source})", json_schema_extra={"source": source})


class MaterialsConfig(Section):
    """Table 1 of the paper plus the catheter shaft."""

    blood: BloodMaterial = Field(default_factory=BloodMaterial)
    tissue: TissueMaterial = Field(default_factory=TissueMaterial)
    board: ConstantMaterial = _constant(1185.0, 1466.0, 1e-10, 0.209, "paper Table 1 (PMMA)")
    electrode: ConstantMaterial = _constant(21500.0, 132.0, 4.6e6, 71.0, "paper Table 1 (Pt–Ir)")
    thermistor: ConstantMaterial = _constant(32.0, 835.0, 1e-5, 0.038, "paper Table 1")
    shaft: ConstantMaterial = _constant(
        70.0, 1045.0, 1e-5, 0.026, "lit (polyurethane as in Berjano-group RFA models); choose"
    )


# --------------------------------------------------------------------------- physics
class ElectricalConfig(Section):
    """Quasi-static potential with a Robin condition −σ∇Φ·n = Φ/R on Γout (paper §2.3)."""

    external_resistance_ohm_m2: float = quantity(
        1.36834, "Ohm*m^2", "calibrated (rfasim calibrate --resolution medium, on the contact-deformed mesh with its wall layers: R_sys = 121 Ω at 30 W, 10 g, 0°)",
        "R of the Robin condition: resistance per unit area of everything outside the domain", gt=0,
    )
    target_system_resistance_ohm: float = quantity(
        121.0, "Ohm", "paper §2.3", "R_sys = V²/P at the start of ablation in the calibration case", gt=0
    )
    calibration_contact_force_g: float = quantity(
        10.0, "g", "paper §2.4", "contact force of the calibration case: R is tuned there and kept for every scenario", gt=0
    )
    calibration_angle_deg: float = quantity(0.0, "deg", "paper §2.4 (model.md §7)", "tilt of the calibration case", ge=0, le=90)


class ThermalConfig(Section):
    """Thermal boundary conditions (paper §2.3)."""

    body_temperature_c: float = quantity(37.0, "degC", "paper §2.4", "T_b: initial temperature and outer boundaries")
    saline_temperature_c: float = quantity(28.0, "degC", "paper §2.3 (ref. [4])", "temperature of the irrigation saline")
    shock_capturing: float = quantity(
        0.5, "1", "choose (no undershoot below the saline temperature, docs/flow.md)",
        "β of the lagged shock-capturing diffusion of the advected heat, in thermal.shock_capturing_region", ge=0,
    )
    shock_capturing_region: Literal["channel", "fluid"] = option(
        "channel", "where the shock capturing acts: the saline channel only (its undershoot below the saline "
        "temperature is why it exists, docs/flow.md), or the blood as well. In the blood it adds +20 to +60 % to the "
        "wall heat flux of the heated flat plate and sphere, which pass without it (docs/validation.md)",
        source="docs/validation.md (flat_plate_nusselt, heated_sphere_nusselt)",
    )
    shock_capturing_length: Literal["isotropic", "gradient"] = option(
        "isotropic", "element length of the shock capturing: isotropic |det J|^(1/3), or gradient, the element's "
        "extent along ∇T (for thin wall layers; docs/validation.md, heated flat plate)",
    )
    shock_capturing_form: Literal["advective", "residual"] = option(
        "advective", "strength of the shock capturing: advective ρc|w·∇T| (an O(h) diffusion even on smooth fields), or "
        "residual, the lagged strong residual capped by it (consistent: docs/validation.md, heat_advection_dominated)",
    )


class FlowConfig(Section):
    """Blood and saline flow (paper §2.3, §2.6)."""

    model: Literal["navier_stokes", "still"] = option(
        "navier_stokes", "navier_stokes: blood flow and irrigation advect heat (flow stage); still: no flow (comparisons)"
    )
    blood_velocity_m_s: float = quantity(0.5, "m/s", "paper §2.6", "inflow velocity along +x", ge=0)
    dynamic_viscosity: float = quantity(2.1e-3, "Pa*s", "lit (Berjano-group models, model.md §3; 2.1–3.5 mPa·s studied, docs/calibration.md)", "blood viscosity μ", gt=0)
    density: float = quantity(1020.0, "kg/m^3", "paper Table 1", "fluid density", gt=0)
    irrigation_rf_ml_min: float = quantity(17.0, "mL/min", "paper §2.6", "saline flow while RF is on", ge=0)
    irrigation_standby_ml_min: float = quantity(2.0, "mL/min", "paper §2.6", "saline flow early in relaxation", ge=0)
    standby_duration_s: float = quantity(30.0, "s", "paper §2.6", "duration of standby irrigation after RF off", ge=0)
    solver: Literal["transient_mean", "steady"] = option(
        "transient_mean", "transient_mean: mean of implicit-Euler steps (no steady state exists at Re ≈ 570); "
        "steady: Picard iterations (docs/flow.md, 'Steady or transient')"
    )
    linear_solver: Literal["auto", "factorization", "block"] = option(
        "auto", "the transient steps' linear solver: block: flexible GMRes with a block preconditioner (Gauss-Seidel, "
        "AMG) rebuilt every step, memory and time ~linear in the dofs; factorization: GMRes preconditioned by a reused "
        "sparse factorisation (19.6 GB at the fine mesh); both stop at the same residual (docs/flow.md, 'Linear solvers'); "
        "auto: block, or factorization with mesh.wall_layer_count > 0 and viscous_stabilisation_length = \"volume\" "
        "(the block preconditioner does not converge on the thin layer elements then); with block, a step on which "
        "it misses its tolerance is solved by the factorisation of that step's matrix (one of validate mesh_convergence's "
        "finer meshes: 1.4e-3 after 100 iterations at 17 mL/min)"
    )
    viscous_stabilisation_length: Literal["min_height", "volume"] = option(
        "min_height", "the element length of the viscous limit of the momentum stabilisation τ_M "
        "(rfasim.physics.flow.stabilisation): min_height: the smallest element height scaled to ngsolve's h on a regular "
        "element (the wall-normal thickness in a wall layer); volume: ngsolve's h = |det J|^(1/3) (~6 layer thicknesses "
        "in a wall layer: the heated sphere's drag 0.69 and Nu 1.24 × Whitaker's, against 0.65 and 1.14, and the block "
        "flow solver does not converge on the layers)",
        source="docs/flow.md, 'Stabilisation in the wall layers'",
    )
    advecting_velocity_space: Literal["RT0", "BDM1"] = option(
        "BDM1", "the H(div) space of the divergence-free velocity that advects heat (rfasim.physics.flow.projection): "
        "RT0, the L2 projection of the flow's P1 solution, slips at the no-slip walls by about the velocity half an "
        "element out (the heated sphere's Nusselt number 1.14 × Whitaker's at the pipeline's mesh); BDM1, the P1 "
        "solution itself plus the least RT0 correction of its divergence (one more solve with the RT0 projection's "
        "factorisation), keeps the walls up to that correction (1.07 ×; the default since 2026-12-24)",
        source="docs/flow.md, 'The advecting velocity at the walls'",
    )
    outflow: Literal["do_nothing", "directional_do_nothing"] = option(
        "directional_do_nothing", "the open part of the chamber wall (model.md: zero pressure): do_nothing, "
        "ν∂u/∂n − p n = 0; directional_do_nothing, the same where the flow leaves and −½ (u·n)⁻ u added where it "
        "re-enters (Braack & Mucha 2014), which keeps a wake crossing it from feeding energy in: with do_nothing the "
        "flow at 60° diverges after ~160 ms where the shaft's wake crosses the outflow (docs/flow.md, 'Backflow at the outflow')",
        source="Braack & Mucha, J. Comput. Math. 32 (2014) 507-521; docs/flow.md",
    )
    time_step_s: float = quantity(2e-3, "s", "choose (window study, docs/flow.md)", "time step of the transient flow", gt=0)
    steps: int = option(40, "transient steps of the first irrigation phase (development + averaging)")
    average_steps: int = option(20, "the last this many steps are averaged")
    phase_steps: int = option(12, "transient steps of a later phase, started from the previous phase's mean (docs/flow.md)")
    phase_average_steps: int = option(6, "the last this many of them are averaged")
    development_steps: int = option(
        20, "steps of development_time_step_s before the first phase's steps: the flow develops from the uniform start "
        "in fewer, larger steps, and the steps of time_step_s that follow finish it and give its mean (20 g / 60°: V within "
        "0.1 % of the 640 ms run's, against −6 % with the fixed window alone; docs/flow.md, 'A settled window')",
        source="choose (docs/flow.md, 'A settled window')")
    development_time_step_s: float = quantity(8e-3, "s", "choose (docs/flow.md, 'A settled window')",
                                              "time step of the development steps; halved for the rest of the development "
                                              "(down to time_step_s) where the block solver misses its tolerance on one "
                                              "(the level above medium; summary.json's development_halvings)", gt=0)
    settle_tolerance: float = quantity(
        0.01, "1", "choose (docs/flow.md, 'A settled window')",
        "a phase's window moves on by average_steps (phase_average_steps) steps until the flow probes' window change "
        "(summary.json's probe_window_change: the largest change of a probe's mean between the halves of the window, "
        "relative to the inflow speed) is at most this, within max_steps (phase_max_steps) steps; 0: the windows are fixed", ge=0)
    max_steps: int = option(320, "the most steps of time_step_s of the first phase with settle_tolerance")
    phase_max_steps: int = option(48, "the most steps of a later phase with settle_tolerance")

    @model_validator(mode="after")
    def _windows(self) -> "FlowConfig":
        for steps, average in ((self.steps, self.average_steps), (self.phase_steps, self.phase_average_steps)):
            if not 1 <= average <= steps:
                raise ValueError("flow.average_steps (phase_average_steps) must lie between 1 and steps (phase_steps)")
        if self.development_steps < 0:
            raise ValueError("flow.development_steps must not be negative")
        if self.max_steps < self.steps or self.phase_max_steps < self.phase_steps:
            raise ValueError("flow.max_steps (phase_max_steps) must be at least steps (phase_steps)")
        return self

    def linear_solver_for(self, wall_layers: int) -> str:
        """The transient steps' linear solver that ``linear_solver`` means with ``wall_layers`` layers."""
        if self.linear_solver == "auto":
            return "factorization" if wall_layers and self.viscous_stabilisation_length == "volume" else "block"
        return self.linear_solver


class MechanicsConfig(Section):
    """Orthotropic hyperelastic tissue Ψ = C(e^Q − 1) + κ(ln J)² (used by the contact-mechanics stage)."""

    stiffness_kpa: float = quantity(10.3, "kPa", "paper §2.4 (identified on ref. [1])", "C", gt=0)
    bulk_modulus_kpa: float = quantity(500.0, "kPa", "choose (κ ≫ C, model.md §4; lesion within ~1 % from 500 kPa up, docs/calibration.md)", "κ", gt=0)
    coefficient_set: Literal["usyk2000", "usyk2002", "costa2001"] = option(
        "usyk2002", "b-coefficients of Q (model.md §4)", source="lit (fenicsx-pulse defaults; the three sets compared in docs/calibration.md)"
    )


class ContactConfig(Section):
    """Modelling and numerical choices of the contact stage (docs/contact.md)."""

    push_direction: Literal["axis", "vertical"] = option(
        "axis", "the catheter is pushed along its axis (towards the tip) or straight down"
    )
    force_component: Literal["push", "vertical", "magnitude"] = option(
        "magnitude", "which force of the electrode on the tissue equals contact_force_g: the magnitude of the resultant, "
        "its component along the push, or its vertical component (docs/contact.md)",
        source="model.md §2.1: a contact-force catheter (TactiCath, SmartTouch) measures the tip force vector and displays its magnitude",
    )
    block_radius_mm: float = quantity(15.0, "mm", "choose (block-size study, docs/contact.md)", "radius of the solved tissue block", gt=0)
    penalty_factor: float = quantity(100.0, "1", "choose (penetration ≤ 1 % of δ, docs/contact.md)", "penalty ε = factor · C·max(b) / h", gt=0)
    force_tolerance: float = quantity(0.004, "1", "choose (acceptance: 1 %)", "relative tolerance on the contact force", gt=0, lt=0.01)


class ProtocolSegment(Section):
    """One segment of RF delivery (``[[protocol.segments]]``): constant power, or temperature
    control, a PI loop on the thermistor temperature as generators run it (docs/protocols.md)."""

    duration_s: float = quantity(30.0, "s", "paper §2.6", "duration of the segment", gt=0)
    mode: Literal["power", "temperature"] = option(
        "power", "power: constant power_w, kept exact by the constant-power constraint; temperature: the power of "
        "each step set by a PI loop on the thermistor temperature (target_temperature_c), at most power_w",
    )
    power_w: float = quantity(30.0, "W", "paper §2.6", "the power (mode power) or the power limit (mode temperature)", gt=0)
    target_temperature_c: float = quantity(
        60.0, "degC", "lit (QMODE+ of the QDOT MICRO catheter: 60 °C, docs/protocols.md)",
        "thermistor temperature the PI loop holds (mode temperature; must exceed the body temperature)",
    )
    proportional_gain_w_per_k: float = quantity(
        2.0, "W/K", "choose (docs/protocols.md: holds the thermistor within 1 °C, tests/test_protocol.py)",
        "proportional gain of the PI loop: watts per kelvin below the target (mode temperature)", ge=0,
    )
    integral_gain_w_per_k_s: float = quantity(
        2.0, "W/(K*s)", "choose (as proportional_gain_w_per_k)",
        "integral gain of the PI loop: watts per kelvin-second below the target (mode temperature)", gt=0,
    )
    irrigation_ml_min: float | None = quantity(
        None, "mL/min", "paper §2.6 (unset: flow.irrigation_rf_ml_min)", "saline flow during the segment", ge=0,
    )

    @model_serializer(mode="wrap")
    def _without_unset(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        """The segment as it is written: an unset irrigation rate (the flow section's) is left out."""
        return {key: value for key, value in handler(self).items() if value is not None}


#: the protocol presets (``protocol.preset``, ``rfasim run --protocol``): their segments and the
#: cut-off values they set (where the scenario gives none); sources in docs/protocols.md
PROTOCOL_PRESETS: dict[str, dict[str, Any]] = {
    # the seed paper's protocol (§2.6): 30 W for 30 s at 17 mL/min
    "paper": {"segments": (ProtocolSegment(duration_s=30.0, power_w=30.0, irrigation_ml_min=17.0),)},
    # high-power short-duration: 50 W for 10 s, within the 50 W / 7–11 s of the HPSD arms pooled by Pranata et al.
    # (Arrhythm Electrophysiol Rev, meta-analysis of VHPSD vs conventional ablation), irrigated as the paper's catheter at RF
    "hpsd": {"segments": (ProtocolSegment(duration_s=10.0, power_w=50.0, irrigation_ml_min=17.0),)},
    # very-high-power short-duration, temperature-controlled: QDOT MICRO in QMODE+, 90 W for 4 s (Tilz et al., Int J
    # Cardiol Heart Vasc 2021;35:100847; Salló et al., Front Cardiovasc Med 2022, doi:10.3389/fcvm.2022.935705); the
    # 60 °C target, 65 °C cut-off and 8 mL/min as reported for QDOT-FAST (Reddy et al., JACC Clin Electrophysiol
    # 2019;5:778), not checked against that text here (docs/protocols.md)
    "vhpsd": {
        "segments": (ProtocolSegment(duration_s=4.0, mode="temperature", power_w=90.0, target_temperature_c=60.0,
                              irrigation_ml_min=8.0),),
        "cutoff_temperature_c": 65.0,
    },
}

#: the keys that define the RF delivery, one way each: a preset, the one-segment shorthand, or segments
PROTOCOL_SHORTHAND = ("power_w", "rf_duration_s")


class ProtocolConfig(Section):
    """Ablation protocol: RF in segments (constant power or temperature-controlled), then
    relaxation (paper §2.6; docs/protocols.md).

    The RF is given one of three ways: ``preset`` (PROTOCOL_PRESETS), the one-segment shorthand
    ``power_w`` / ``rf_duration_s`` (constant power at flow.irrigation_rf_ml_min; the default, the
    paper's 30 W / 30 s), or ``segments``. With a preset or segments, ``rf_duration_s`` is derived
    (the sum of the segment durations) and ``power_w`` is the first segment's power (or power
    limit); giving them too is an error."""

    preset: Literal["none", "paper", "hpsd", "vhpsd"] = option(
        "none", "a protocol preset (docs/protocols.md) that sets the segments (and cut-offs not given); none: "
        "power_w / rf_duration_s or segments", source="docs/protocols.md",
    )
    power_w: float = quantity(
        30.0, "W", "paper §2.6", "RF power of the one-segment shorthand (with segments: the first segment's power)", gt=0
    )
    rf_duration_s: float = quantity(
        30.0, "s", "paper §2.6", "duration of RF delivery (with segments: their sum, derived)", gt=0
    )
    segments: tuple[ProtocolSegment, ...] = Field(
        (), description="the RF segments in order (empty: the shorthand's one segment)", strict=False,  # a TOML array is a list
        json_schema_extra={"unit": "1", "source": "docs/protocols.md"},
    )
    generator_cutoffs: bool = option(
        True, "the generator's cut-offs end the RF (off: for comparisons, e.g. still blood, where no irrigated "
        "catheter runs and the thermistor reads the unirrigated electrode)", source="docs/protocols.md",
    )
    cutoff_impedance_rise_ohm: float = quantity(
        10.0, "Ohm", "choose (a sudden rise of ~10 Ω over the start is the clinical sign of coagulum or an imminent "
        "steam pop, on which RF is stopped, docs/protocols.md; the model's impedance falls while tissue heats: "
        "−1.4 Ω over 30 W / 30 s at coarse)",
        "RF stops when the impedance exceeds the initial impedance by more than this", gt=0,
    )
    cutoff_temperature_c: float = quantity(
        50.0, "degC", "choose (an irrigated tip in power mode reads near the saline; above 50 °C the irrigation does "
        "not cool it; the paper's protocol reads at most 34.3 °C at coarse, docs/protocols.md; vhpsd: 65 °C)",
        "RF stops when the thermistor temperature exceeds this", gt=37,
    )
    relaxation_s: float = quantity(
        900.0, "s", "choose (paper: 'long'; the lesion stops growing: within 2 % of the 1800 s one, docs/validation.md sensitivity)",
        "thermal relaxation after RF off", ge=0,
    )
    time_step_rf_s: float = quantity(
        1.0, "s", "choose (docs/validation.md, time_step_convergence: grid-convergence index of D and W ≤ 1.2 %, of V 3.1 %)",
        "longest time step while RF is on (each segment in equal steps)", gt=0
    )
    time_step_relaxation_s: float = quantity(
        4.0, "s", "choose (scaled with time_step_rf_s in the same study)",
        "time step during the standby irrigation, and the first step after it", gt=0
    )
    relaxation_step_growth: float = quantity(
        1.2, "1", "choose (scaled steps in the same study)",
        "mean factor by which each relaxation step after the standby irrigation exceeds the one before "
        "(in stretches of round(ln 2 / ln growth) equal steps, each twice the one before)", ge=1, le=2
    )
    time_step_relaxation_max_s: float = quantity(
        60.0, "s", "choose (docs/model.md, the relaxation's steps: 20 → 60 s moves the calibration case's V by "
        "+0.03 %, against 20 s's own +0.06 % from a 10 s / growth 1.1 reference; scaled with time_step_rf_s in the same study)",
        "longest relaxation step", gt=0
    )
    checkpoint_interval_s: float = quantity(
        10.0, "s", "choose", "simulated time between restart checkpoints (0: none)", ge=0
    )

    @model_validator(mode="before")
    @classmethod
    def _one_rf_definition(cls, data: Any) -> Any:
        """Expand a preset into its segments and cut-offs; refuse two definitions of the RF."""
        if not isinstance(data, dict):
            return data
        shorthand = [key for key in PROTOCOL_SHORTHAND if key in data]
        preset = data.get("preset", "none")
        if preset != "none" and (shorthand or "segments" in data):
            given = ", ".join(shorthand + (["segments"] if "segments" in data else []))
            raise ValueError(f"protocol.preset = '{preset}' sets the segments: give no {given} with it")
        if "segments" in data and not data["segments"]:
            raise ValueError("protocol.segments is empty: give at least one [[protocol.segments]] (or the shorthand power_w / rf_duration_s)")
        if "segments" in data and shorthand:
            raise ValueError(
                f"protocol: give either segments or the shorthand power_w / rf_duration_s, not both (got {', '.join(shorthand)})"
            )
        if isinstance(preset, str) and preset in PROTOCOL_PRESETS:
            data = {**PROTOCOL_PRESETS[preset], **data}
        return data

    @model_validator(mode="after")
    def _derived(self) -> "ProtocolConfig":
        for index, segment in enumerate(self.segments):
            if self.generator_cutoffs and segment.mode == "temperature" and segment.target_temperature_c >= self.cutoff_temperature_c:
                raise ValueError(
                    f"protocol.segments[{index}].target_temperature_c = {segment.target_temperature_c:g} °C must lie below "
                    f"protocol.cutoff_temperature_c = {self.cutoff_temperature_c:g} °C (the cut-off would end the RF at the target)"
                )
        if not self.segments:
            return self
        # the derived values of a segmented protocol (the model is frozen: set once, here)
        object.__setattr__(self, "rf_duration_s", sum(segment.duration_s for segment in self.segments))
        object.__setattr__(self, "power_w", self.segments[0].power_w)
        return self

    @model_serializer(mode="wrap")
    def _input_form(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        """The protocol as it is written (config.json, ``rfasim config``): the preset, or the
        segments, or the shorthand, whichever defines it, so that it reads back unchanged."""
        data = handler(self)
        if self.preset != "none":
            drop = {"segments", *PROTOCOL_SHORTHAND}
        elif self.segments:
            drop = {"preset", *PROTOCOL_SHORTHAND}
        else:
            drop = {"preset", "segments"}
        return {key: value for key, value in data.items() if key not in drop}

    def rf_segments(self) -> tuple[ProtocolSegment, ...]:
        """The RF segments: the given ones, or the shorthand's one constant-power segment."""
        return self.segments or (ProtocolSegment(duration_s=self.rf_duration_s, power_w=self.power_w),)


class ArrheniusParameters(Section):
    """Three-state model with a temperature-dependent forward activation energy (model.md §5)."""

    a1_low: float = quantity(8.87e70, "1/ms", "3rd (public MFEM code; per-ms checked by plausibility)", "A₁ for T ≤ switch", gt=0)
    e1_low: float = quantity(467.6, "kJ/mol", "3rd", "ΔE₁ for T ≤ switch", gt=0)
    a1_high: float = quantity(3.56e19, "1/ms", "3rd", "A₁ above the switch", gt=0)
    e1_high: float = quantity(144.7, "kJ/mol", "3rd", "ΔE₁ above the switch", gt=0)
    switch_temperature_c: float = quantity(55.0, "degC", "3rd", "switch between the two A₁/ΔE₁ pairs")
    a2: float = quantity(5.35e8, "1/ms", "3rd", "A₂ (vulnerable → alive)", gt=0)
    e2: float = quantity(85.9, "kJ/mol", "3rd", "ΔE₂", gt=0)
    a3: float = quantity(1.6e12, "1/ms", "3rd", "A₃ (vulnerable → dead)", gt=0)
    e3: float = quantity(105.1, "kJ/mol", "3rd", "ΔE₃", gt=0)
    gas_constant: float = quantity(8.314462618, "J/(mol*K)", "CODATA 2018", "R", gt=0)


class ONeillParameters(Section):
    """O'Neill et al. 2011 (Ann Biomed Eng 39:570), hepatocyte values (model.md §5)."""

    kf_bar: float = quantity(3.33e-3, "1/s", "lit (O'Neill 2011)", "k̄_f", gt=0)
    kb: float = quantity(7.77e-3, "1/s", "lit (O'Neill 2011)", "k_b", gt=0)
    t_k: float = quantity(40.5, "degC", "lit (O'Neill 2011)", "T_k", gt=0)


#: the cell-death calibration profiles: the literature parameters as published, and those with the
#: one scalar fitted on the paper's calibration case (model.md §7, docs/calibration.md)
CELL_DEATH_PROFILES = ("literature", "paper-10g0")


class CellDeathConfig(Section):
    """Cell-death model, its calibration profile and its integration."""

    model: Literal["arrhenius_variable", "oneill"] = option(
        "arrhenius_variable", "parameter family (default: the cardiac-labelled one; docs/model.md, docs/calibration.md)"
    )
    calibration: Literal["literature", "paper-10g0"] = option(
        "paper-10g0",
        "profile: 'literature' (the parameter set as published) or 'paper-10g0' (arrhenius_variable with its "
        "forward rate shifted by calibrated_forward_offset_c, fitted on the paper's 10 g / 0° lesion; docs/calibration.md)",
        source="model.md §7",
    )
    calibrated_forward_offset_c: float = quantity(
        4.24, "K", "calibrated (rfasim calibrate --cell-death: 10 g / 0°, medium with its wall layers; docs/calibration.md)",
        "temperature offset of the alive → vulnerable rate k₁ in the paper-10g0 profile: k₁(T + offset)", ge=-20, le=20,
    )
    calibration_target_depth_mm: float = quantity(4.86, "mm", "paper Table 2 (10 g / 0°)", "published lesion depth of the calibration case", gt=0)
    calibration_target_width_mm: float = quantity(7.26, "mm", "paper Table 2 (10 g / 0°)", "published lesion width of the calibration case", gt=0)
    calibration_target_volume_mm3: float = quantity(130.6, "mm^3", "paper Table 2 (10 g / 0°)", "published lesion volume of the calibration case", gt=0)
    arrhenius: ArrheniusParameters = Field(default_factory=ArrheniusParameters)
    oneill: ONeillParameters = Field(default_factory=ONeillParameters)
    max_substep_s: float = quantity(0.05, "s", "choose (matches solve_ivp to 1e-4, tests)", "largest ODE substep", gt=0)
    max_rate_step: float = quantity(
        0.01, "1", "choose (every state within 1e-4 of max_substep_s substeps at every node, tests; BENCHMARKS.md)",
        "largest rate × substep of a node: a node that barely reacts takes fewer substeps than max_substep_s "
        "(rfasim.physics.celldeath.node_substeps; 0: max_substep_s everywhere)", ge=0,
    )

    @model_validator(mode="after")
    def _profile_fits_model(self) -> "CellDeathConfig":
        if not self.admits(self.calibration):
            raise ValueError(
                f"cell_death.calibration = 'paper-10g0' is fitted for model 'arrhenius_variable'; "
                f"use cell_death.calibration = 'literature' with model '{self.model}'"
            )
        return self

    def admits(self, profile: str) -> bool:
        """Whether ``model`` has a value for the calibration ``profile`` (paper-10g0 is fitted for
        arrhenius_variable only)."""
        return profile != "paper-10g0" or self.model == "arrhenius_variable"

    @property
    def forward_offset_c(self) -> float:
        """The offset of k₁ that the profile applies [K]: the calibrated one, or 0 for 'literature'."""
        return self.calibrated_forward_offset_c if self.calibration == "paper-10g0" else 0.0

    def calibration_targets(self) -> dict[str, float]:
        """The published D [mm], W [mm] and V [mm³] of the calibration case, keyed as LesionMetrics.to_mm."""
        return {"depth_mm": self.calibration_target_depth_mm, "width_mm": self.calibration_target_width_mm,
                "volume_mm3": self.calibration_target_volume_mm3}

    def profile(self, name: str) -> "CellDeathConfig":
        """This configuration with the calibration profile ``name``."""
        return self.model_copy(update={"calibration": name})


class LesionConfig(Section):
    """Which tissue counts as lesion."""

    criterion: Literal["dead", "not_alive"] = option(
        "dead", "lesion where the dead fraction D (or 1 − A for not_alive) reaches the threshold"
    )
    threshold: float = quantity(0.5, "1", "choose (model.md §5; 0.3–0.7 studied, docs/calibration.md)", "threshold on the chosen state", gt=0, lt=1)
    isotherm_c: float = quantity(50.0, "degC", "lit (classic 50 °C isotherm)", "isotherm lesion for comparison")


class MeshConfig(Section):
    """Mesh resolution (presets in rfasim.geometry.meshing.RESOLUTIONS)."""

    resolution: Literal["coarse", "medium", "fine"] = option(
        "medium", "mesh preset (default chosen in docs/resolution.md: ~1.2 min per run; D, W within 1 %, V within 2.5 % of fine)"
    )
    size_factor: float = quantity(
        1.0, "1", "choose (1: the preset itself)",
        "factor on every mesh size of the preset (electrode, lesion zone, far field, contact patch), for convergence studies",
        gt=0.2, le=4.0,
    )
    element_order: int = option(1, "polynomial order of the potential and temperature elements")
    geometry_order: int = option(2, "order of the curved-element geometry approximation")
    wall_layer_count: int = option(
        4, "element layers inserted at the walls the blood washes (tissue surface, electrode, shaft, pore outlets) "
        "within mesh.wall_layer_radius_mm of the tip, rfasim.geometry.layers (0: none); 4 resolve the thermal "
        "boundary layer of the heated flat plate and sphere (docs/validation.md), none fails them by 0.15-5x",
        source="docs/validation.md",
    )
    wall_layer_first_mm: float = quantity(
        0.02, "mm", "docs/validation.md (heated flat plate)",
        "thickness of the first wall layer at size_factor 1 (scaled by mesh.size_factor)", gt=0, le=0.2,
    )
    wall_layer_growth: float = quantity(
        1.5, "1", "docs/validation.md (heated flat plate)", "thickness ratio of consecutive wall layers", ge=1.0, le=3.0,
    )

    wall_layer_radius_mm: float = quantity(
        6.0, "mm", "choose: the calibration case's published width is 7.26 mm (radius 3.6 mm); the heated tissue "
        "surface lies within ~5 mm of the tip",
        "the wall layers have their full thickness within this distance of the tip sphere's centre and taper to "
        "none at 1.5 times it", gt=0, le=20.0,
    )

    wall_refinement_levels: int = option(
        0, "levels of local bisection of the blood elements at the walls the blood washes near the tip (electrode, "
        "shaft, pores and tissue surface within mesh.wall_refinement_radius_mm of the tip, rfasim.geometry.meshing"
        ".refine_walls): each level halves "
        "the element size in a band half as thick as the level before. At the medium electrode size the heated "
        "sphere's Nusselt number in Stokes flow without shock capturing is 4.8× its reference with none, 2.5× with 1, "
        "1.4× with 2 (docs/validation.md); expensive: netgen's conformity closure also bisects part of the far field",
        source="docs/validation.md",
    )
    wall_refinement_band_mm: float = quantity(
        0.6, "mm", "docs/validation.md (heated sphere)",
        "the blood elements with a vertex within this distance of a washed wall are bisected at the first wall "
        "refinement level (half of it at the second, …); scaled by mesh.size_factor", gt=0, le=5.0,
    )
    wall_refinement_radius_mm: float = quantity(
        4.5, "mm", "choose: the calibration case's published width is 7.26 mm (radius 3.6 mm); a 3.5 mm electrode lying "
        "flat reaches ~4 mm from the tip centre",
        "the wall refinement acts on the washed walls within this distance of the tip sphere's centre", gt=0, le=20.0,
    )

    @model_validator(mode="after")
    def _orders(self) -> "MeshConfig":
        if not 1 <= self.element_order <= 3 or not 1 <= self.geometry_order <= 3:
            raise ValueError("mesh.element_order and mesh.geometry_order must be 1, 2 or 3")
        if not 0 <= self.wall_layer_count <= 12:
            raise ValueError("mesh.wall_layer_count must be between 0 and 12")
        if not 0 <= self.wall_refinement_levels <= 3:
            raise ValueError("mesh.wall_refinement_levels must be between 0 and 3")
        return self


class SafetyConfig(Section):
    """Safety indicators reported for every run: when, where and how much of the tissue or blood
    first exceeds each threshold (model.md §8)."""

    tissue_critical_c: float = quantity(
        90.0, "degC", "model.md §8 (Petras et al. 2021/2022): critical when tissue T > 90 °C",
        "tissue temperature reported as critical", gt=37.0, le=150.0,
    )
    steam_pop_c: float = quantity(
        100.0, "degC", "model.md §8 (Petras et al. 2021/2022): steam pop risk when tissue T > 97–100 °C",
        "tissue temperature of steam-pop risk", gt=37.0, le=150.0,
    )
    blood_char_c: float = quantity(
        80.0, "degC", "model.md §8 (Petras et al. 2021/2022): charring / thrombus risk when blood T > 80 °C",
        "blood temperature of char and thrombus risk", gt=37.0, le=150.0,
    )


class OutputConfig(Section):
    """What a run writes beyond the summary: the ParaView time series fields.pvd (docs/protocols.md,
    "Playing a protocol back")."""

    field_interval_s: float = quantity(
        5.0, "s", "choose (7 frames over the paper's 30 s of RF, 15 in all, ~185 MB at medium: a frame of T and D is "
        "~12 MB there)",
        "simulated time between the frames of the ParaView time series fields.pvd (T and the dead fraction) while RF "
        "is on: a frame at the first step end at least this long after the previous one, and always at t = 0, at RF "
        "off and at the end (0: no time series)", ge=0,
    )
    field_interval_growth: float = quantity(
        2.0, "1", "choose (the tissue cools ever more slowly: 9 frames over the default 900 s of relaxation)",
        "after RF off, each interval between frames is this factor times the one before, from field_interval_s "
        "(1: every field_interval_s throughout)", ge=1, le=10,
    )


class Scenario(Section):
    """A complete simulation scenario."""

    domain: DomainConfig = Field(default_factory=DomainConfig)
    catheter: CatheterConfig = Field(default_factory=CatheterConfig)
    placement: PlacementConfig = Field(default_factory=PlacementConfig)
    materials: MaterialsConfig = Field(default_factory=MaterialsConfig)
    electrical: ElectricalConfig = Field(default_factory=ElectricalConfig)
    thermal: ThermalConfig = Field(default_factory=ThermalConfig)
    flow: FlowConfig = Field(default_factory=FlowConfig)
    mechanics: MechanicsConfig = Field(default_factory=MechanicsConfig)
    contact: ContactConfig = Field(default_factory=ContactConfig)
    protocol: ProtocolConfig = Field(default_factory=ProtocolConfig)
    cell_death: CellDeathConfig = Field(default_factory=CellDeathConfig)
    lesion: LesionConfig = Field(default_factory=LesionConfig)
    safety: SafetyConfig = Field(default_factory=SafetyConfig)
    mesh: MeshConfig = Field(default_factory=MeshConfig)
    output: OutputConfig = Field(default_factory=OutputConfig)

    @model_validator(mode="after")
    def _indentation_fits(self) -> "Scenario":
        if self.placement.indentation_mm >= self.domain.tissue_thickness_mm:
            raise ValueError("placement.indentation_mm must be smaller than the tissue thickness")
        return self

    @model_validator(mode="after")
    def _layers_with_a_flow_solver_that_converges_on_them(self) -> "Scenario":
        f = self.flow
        if self.mesh.wall_layer_count and f.model == "navier_stokes" and f.linear_solver == "block" \
                and f.viscous_stabilisation_length == "volume":
            raise ValueError(
                "mesh.wall_layer_count > 0 with flow.viscous_stabilisation_length = \"volume\" needs flow.linear_solver = "
                "\"factorization\" or \"auto\": the block preconditioner's FGMRes does not converge on the thin layer "
                "elements then (docs/flow.md)"
            )
        return self

    @model_validator(mode="after")
    def _targets_above_body_temperature(self) -> "Scenario":
        body = self.thermal.body_temperature_c
        for index, segment in enumerate(self.protocol.segments):
            if segment.mode == "temperature" and segment.target_temperature_c <= body:
                raise ValueError(
                    f"protocol.segments[{index}].target_temperature_c = {segment.target_temperature_c:g} °C must exceed "
                    f"the body temperature ({body:g} °C)"
                )
        return self
