"""Calibration of the external resistance R (paper §2.4) and of the one cell-death scalar
(model.md §7, :func:`fit_forward_offset`).

R_sys is the system resistance seen by the generator at the start of ablation (uniform body
temperature): R_sys = V/I = V²/P with V the electrode potential and I the electrode current.
For frozen σ it does not depend on P. R_sys grows monotonically with R, so R is found by a
bracketing root search on log R until R_sys equals the target (121 Ω in the calibration case).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import ngsolve as ng
from scipy.optimize import brentq, minimize_scalar

from rfasim.config.schema import Scenario
from rfasim.physics.electrical import scenario_potential


def system_resistance(mesh: ng.Mesh, scenario: Scenario, sigma: ng.CoefficientFunction, external_resistance: float) -> float:
    """R_sys [Ω] for the Robin resistance ``external_resistance`` [Ω·m²]."""
    return scenario_potential(mesh, scenario, external_resistance).solve_at_power(sigma, scenario.protocol.power_w).impedance


def calibrate_external_resistance(
    mesh: ng.Mesh, scenario: Scenario, sigma: ng.CoefficientFunction, bracket: tuple[float, float] = (1e-4, 1e2),
    rtol: float = 1e-6,
) -> tuple[float, float]:
    """R [Ω·m²] such that R_sys equals ``electrical.target_system_resistance_ohm``; returns (R, R_sys)."""
    target = scenario.electrical.target_system_resistance_ohm

    def mismatch(log_r: float) -> float:
        return system_resistance(mesh, scenario, sigma, math.exp(log_r)) - target

    low, high = (math.log(b) for b in bracket)
    if mismatch(low) > 0 or mismatch(high) < 0:
        raise ValueError(f"R_sys = {target} Ω is not reachable with R in {bracket} Ω·m²")
    log_r = brentq(mismatch, low, high, rtol=rtol)
    resistance = math.exp(log_r)
    return resistance, system_resistance(mesh, scenario, sigma, resistance)


def calibrate_on_mesh(mesh: ng.Mesh, scenario: Scenario) -> tuple[float, float]:
    """(R [Ω·m²], R_sys [Ω]) of :func:`calibrate_external_resistance` at body temperature on ``mesh``."""
    from rfasim.physics.electrothermal import ElectroThermal

    problem = ElectroThermal(mesh, scenario)
    sigma = problem.conductivity(problem.heat.new_field(scenario.thermal.body_temperature_c))
    return calibrate_external_resistance(mesh, scenario, sigma)


def calibration_scenario(scenario: Scenario) -> Scenario:
    """``scenario`` placed as its calibration case (``electrical.calibration_contact_force_g`` at
    ``electrical.calibration_angle_deg``): R is tuned there and kept for every scenario (paper §2.4)."""
    electrical = scenario.electrical
    placement = scenario.placement.model_copy(
        update={"contact_force_g": electrical.calibration_contact_force_g, "angle_deg": electrical.calibration_angle_deg}
    )
    return scenario.model_copy(update={"placement": placement})


def with_calibrated_resistance(scenario: Scenario, mesh: ng.Mesh) -> Scenario:
    """``scenario`` with R recalibrated (:func:`calibrate_on_mesh`) on its calibration case
    (:func:`calibration_scenario`): on ``mesh``, the scenario's own mesh, when the scenario is that
    case; otherwise on the calibration case's mesh, built here (contact and deformed mesh, no flow)."""
    from rfasim.pipeline import StageLog, configure

    calibration = calibration_scenario(scenario)
    if calibration != scenario:
        mesh = configure(calibration, StageLog(), flow=False).meshed.mesh
    resistance, _ = calibrate_on_mesh(mesh, calibration)
    electrical = scenario.electrical.model_copy(update={"external_resistance_ohm_m2": resistance})
    return scenario.model_copy(update={"electrical": electrical})


@dataclass(frozen=True)
class ForwardOffsetFit:
    """The calibrated k₁ offset [K] and the calibration case's lesion with it and without it (mm, mm³)."""

    offset_k: float
    calibrated: dict[str, float]
    literature: dict[str, float]
    targets: dict[str, float]

    def relative_errors(self, lesion: dict[str, float]) -> dict[str, float]:
        return {key: lesion[key] / target - 1.0 for key, target in self.targets.items()}


def fit_forward_offset(scenario: Scenario, tissue, result, literature: dict[str, float],
                       bounds: tuple[float, float] = (-10.0, 20.0), tolerance_k: float = 0.01,
                       on_trial: Callable[[float, dict[str, float]], None] | None = None) -> ForwardOffsetFit:
    """The one cell-death scalar of the ``paper-10g0`` profile (model.md §7): the offset of k₁ that
    minimises Σ (m/m* − 1)² over the calibration case's D, W and V against the published m*
    (``cell_death.calibration_target_*``), each trial a replay of ``result``'s temperature history
    (the cell death does not feed back into T), bounded Brent search to ``tolerance_k``.
    ``literature``: the run's lesion by the literature profile (mm, mm³; the zero offset), reported
    beside the fit."""
    from rfasim.pipeline import damage_metrics, replayed_state

    targets = scenario.cell_death.calibration_targets()
    base = scenario.cell_death.profile("paper-10g0")

    def lesion_with(offset: float) -> dict[str, float]:
        trial = scenario.model_copy(update={"cell_death": base.model_copy(update={"calibrated_forward_offset_c": offset})})
        lesion = damage_metrics(trial, tissue, replayed_state(trial, result, "paper-10g0")).to_mm()
        if on_trial is not None:
            on_trial(offset, lesion)
        return lesion

    def misfit(offset: float) -> float:
        lesion = lesion_with(offset)
        return sum((lesion[key] / target - 1.0) ** 2 for key, target in targets.items())

    best = minimize_scalar(misfit, bounds=bounds, method="bounded", options={"xatol": tolerance_k})
    offset = round(float(best.x), 2)
    return ForwardOffsetFit(offset, lesion_with(offset), literature, targets)
