"""summary.json and timeseries.csv contents."""

from __future__ import annotations

import csv
import io
import math

import numpy as np

from rfasim.geometry import names
from rfasim.geometry.meshing import vertex_positions
from rfasim.geometry.tissue import region_tets
from rfasim.lesion import superlevel_volume
from rfasim.physics.electrothermal import safety_limits, segment_irrigation_ml_min
from rfasim.physics.flow import FlowField
from rfasim.pipeline import RunResult
from rfasim.units import SI_FACTOR, mm


def summary(run: RunResult) -> dict:
    """The run's headline numbers (lengths in mm, temperatures in °C)."""
    et = run.electrothermal
    rows = et.timeseries
    damage = run.lesion.damage.to_mm()
    isotherm = {f"isotherm{run.scenario.lesion.isotherm_c:g}_{key}": value for key, value in run.lesion.isotherm.to_mm().items()}
    placement = run.scenario.placement
    return {
        **damage,
        **isotherm,
        "max_tissue_temperature_c": max(r["max_tissue_temperature_c"] for r in rows),
        "max_blood_temperature_c": max(r["max_blood_temperature_c"] for r in rows),
        "max_tissue_surface_temperature_c": max(r["max_tissue_surface_temperature_c"] for r in rows),
        "thermistor_max_c": max(r["thermistor_c"] for r in rows),
        "initial_impedance_ohm": et.initial_impedance,
        **protocol_summary(run),
        **impedance_summary(rows, et.initial_impedance, et.rf_end_s),
        **impedance_split(rows, et.rf_end_s),
        "max_power_error": et.max_power_error,
        **transmurality(damage["depth_mm"], run.scenario.domain.tissue_thickness_mm),
        "wall_backing": run.scenario.domain.backing,
        "first_exceedance_s": et.first_exceedance_s,
        "safety": safety_summary(run),
        **ledger_summary(rows, et.rf_end_s),
        "lesion_criterion": f"{run.scenario.lesion.criterion} >= {run.scenario.lesion.threshold:g}",
        "cell_death_model": run.scenario.cell_death.model,
        "cell_death_calibration": run.scenario.cell_death.calibration,
        "cell_death_forward_offset_k": run.scenario.cell_death.forward_offset_c,
        "lesion_by_cell_death_profile": {name: metrics.to_mm() for name, metrics in run.lesion.by_profile.items()},
        **placement_summary(run),
        "angle_deg": placement.signed_angle_deg,
        **flow_summary(run),
        "resolution": run.scenario.mesh.resolution,
        "mesh_elements": run.mesh.ne,
        "mesh_vertices": run.mesh.nv,
        "dofs": run.solver.heat.space.ndof,
        "stages": run.stages.rows,
        "wall_time_s": run.wall_time_s,
    }


def protocol_summary(run: RunResult) -> dict:
    """The RF as delivered: the preset (or none), each segment with its irrigation rate, when the
    RF ended, and the generator cut-off that ended it (None: the segments ran to their end)."""
    p, et = run.scenario.protocol, run.electrothermal
    segments = []
    for segment in p.rf_segments():
        entry = {"duration_s": segment.duration_s, "mode": segment.mode, "power_w": segment.power_w,
                 "irrigation_ml_min": segment_irrigation_ml_min(run.scenario, segment)}
        if segment.mode == "temperature":
            entry |= {"target_temperature_c": segment.target_temperature_c,
                      "proportional_gain_w_per_k": segment.proportional_gain_w_per_k,
                      "integral_gain_w_per_k_s": segment.integral_gain_w_per_k_s}
        segments.append(entry)
    return {"protocol_preset": p.preset, "protocol_segments": segments, "rf_end_s": et.rf_end_s,
            "generator_cutoff": et.cutoff}


def protocol_line(data: dict) -> str:
    """One line: the segments, and how the RF ended (at its end, or by which cut-off)."""
    parts = []
    for segment in data["protocol_segments"]:
        if segment["mode"] == "temperature":
            what = f"temperature-controlled at {segment['target_temperature_c']:g} °C, at most {segment['power_w']:g} W"
        else:
            what = f"{segment['power_w']:g} W"
        parts.append(f"{segment['duration_s']:g} s {what}, {segment['irrigation_ml_min']:g} mL/min")
    preset = "" if data["protocol_preset"] == "none" else f" (preset {data['protocol_preset']})"
    cutoff = data["generator_cutoff"]
    if cutoff is None:
        end = f"RF off at {data['rf_end_s']:g} s"
    else:
        end = (f"RF cut off by the generator at {cutoff['time_s']:g} s: {cutoff['reason']} {cutoff['value']:.1f} "
               f"above the limit {cutoff['limit']:g} ({cutoff['unit']})")
    return f"protocol{preset}: " + "; ".join(parts) + f"; {end}"


def placement_summary(run: RunResult) -> dict:
    """How the catheter sits: the contact stage's numbers, or the prescribed indentation."""
    placement = run.scenario.placement
    if run.contact is None:
        return {"placement": "prescribed indentation (tissue cut by the catheter, not deformed)",
                "indentation_mm": mm(run.indentation), "contact_force_g_requested": placement.contact_force_g}
    c, settings = run.contact, run.scenario.contact
    return {
        "placement": f"contact mechanics (push along {settings.push_direction}, force component {settings.force_component})",
        "indentation_mm": c.indentation_mm,
        "contact_area_mm2": c.contact_area_mm2,
        "contact_force_g": c.force_g,
        "contact_force_g_requested": placement.contact_force_g,
        "max_penetration_um": c.max_penetration * 1e6,
        "newton_iterations": c.newton_iterations,
        "presolve_newton_iterations": c.presolve_newton_iterations,
        "deformed_mesh": run.deformed.diagnostics(),
    }


def ledger_summary(rows: list[dict[str, float]], rf_duration_s: float) -> dict:
    """The energy ledger (rfasim.physics.ledger) integrated over the RF phase and the whole
    protocol [J], the tissue's share of the RF energy (of the generator's, and of what is
    dissipated inside the domain), and the largest relative imbalance of a step."""
    times = [0.0] + [row["time_s"] for row in rows]
    terms = [key for key in rows[0] if key.startswith(("power_", "heat_")) and key.endswith("_w") and key != "power_w"]

    def energies(until: float) -> dict[str, float]:
        return {key.removesuffix("_w") + "_j": sum(row[key] * (t1 - t0) for row, t0, t1 in zip(rows, times, times[1:]) if t1 <= until + 1e-9)
                for key in ["power_w", *terms]}

    rf = energies(rf_duration_s)
    inside = rf["heat_source_j"]
    return {
        "tissue_share_of_rf_energy": rf["power_tissue_j"] / rf["power_j"] if rf["power_j"] > 0 else math.nan,
        "tissue_share_of_rf_energy_in_domain": rf["power_tissue_j"] / inside if inside > 0 else math.nan,
        "max_ledger_imbalance": max(row["ledger_imbalance"] for row in rows),
        "energy_ledger": {"rf_phase": rf, "whole_protocol": energies(math.inf)},
    }


#: a lesion whose depth is within this of the wall thickness reaches the far surface [mm] (the
#: depth is exact for the P1 field, so this only absorbs round-off)
TRANSMURAL_TOLERANCE_MM = 1e-6

#: the early impedance reading [s] (issue 17: the drop from the start at 5 s and at the end of RF;
#: a drop of about 5–15 Ω during an irrigated application is the clinical sign of tissue heating)
EARLY_IMPEDANCE_S = 5.0


def impedance_at(rows: list[dict[str, float]], initial: float, time_s: float) -> float:
    """The impedance [Ω] at ``time_s``, linear between the steps (t = 0: ``initial``)."""
    times = [0.0] + [row["time_s"] for row in rows]
    values = [initial] + [row["impedance_ohm"] for row in rows]
    return float(np.interp(time_s, times, values))


def impedance_summary(rows: list[dict[str, float]], initial: float, rf_duration_s: float) -> dict:
    """What the generator shows: the impedance at EARLY_IMPEDANCE_S and at the end of RF, and
    its drop from the start (positive: it fell); the early values are None when the RF is shorter."""
    rf_rows = [row for row in rows if row["time_s"] <= rf_duration_s + 1e-9]
    end = impedance_at(rf_rows, initial, rf_duration_s)
    early = impedance_at(rf_rows, initial, EARLY_IMPEDANCE_S) if rf_duration_s >= EARLY_IMPEDANCE_S else None
    return {
        "impedance_early_ohm": early,
        "impedance_drop_early_ohm": None if early is None else initial - early,
        "impedance_rf_end_ohm": end,
        "impedance_drop_rf_ohm": initial - end,
    }


def impedance_split(rows: list[dict[str, float]], rf_duration_s: float) -> dict:
    """Where the impedance comes from: at the first step with current, each region's P_region/I²
    and the outside's (they add up to R_sys); at the last, each region's part of the drop from the
    first (the lead-field theorem, rfasim.physics.electrical; positive: it fell). NaN without
    current."""
    regions = [key.removeprefix("impedance_change_").removesuffix("_ohm") for key in rows[0] if key.startswith("impedance_change_")]
    driven = [row for row in rows if row["time_s"] <= rf_duration_s + 1e-9 and row["current_a"] > 0]
    start, drop = dict.fromkeys([*regions, "external"], math.nan), dict.fromkeys(regions, math.nan)
    if driven:
        first, last = driven[0], driven[-1]
        start = {region: first[f"power_{region}_w"] / first["current_a"] ** 2 for region in start}
        drop = {region: -last[f"impedance_change_{region}_ohm"] for region in drop}
    return {"impedance_by_region_ohm": start, "impedance_drop_by_region_ohm": drop}


def transmurality(depth_mm: float, thickness_mm: float) -> dict:
    """Does the lesion reach the far surface of the wall, and with what margin of live tissue
    below it [mm] (the wall thickness minus the depth, both from the undeformed surface; 0 when
    transmural)."""
    margin = thickness_mm - depth_mm
    transmural = margin <= TRANSMURAL_TOLERANCE_MM
    return {"wall_thickness_mm": thickness_mm, "transmural": transmural, "transmural_margin_mm": 0.0 if transmural else margin}


def safety_summary(run: RunResult) -> dict:
    """Each safety indicator (``[safety]``, model.md §8): its threshold, when and where (the hottest
    vertex of its region [mm], in the deformed configuration) it was first exceeded, and the
    volume that exceeded it at some time [mm³] (the superlevel set of the peak temperature: the
    tissue's in the undeformed configuration, as the lesion; the blood's where it is)."""
    et, solver = run.electrothermal, run.solver
    tissue = solver.tissue
    outside = run.scenario.thermal.body_temperature_c  # a finite filler: only the region's own tets are measured
    peak_tissue = np.full(len(tissue.reference_points), outside)
    peak_tissue[tissue.vertices] = et.peak_tissue_temperature
    points = vertex_positions(run.mesh)
    peak_blood = np.full(len(points), outside)
    peak_blood[solver.blood_vertices] = et.peak_blood_temperature
    blood_tets = region_tets(run.mesh, *names.blood_regions(run.scenario.domain.backing))
    report = {}
    for key, (region, threshold) in safety_limits(run.scenario).items():
        volume = (superlevel_volume(tissue.reference_points, tissue.tets, peak_tissue, threshold) if region == names.TISSUE
                  else superlevel_volume(points, blood_tets, peak_blood, threshold))
        report[key] = {"region": region, "threshold_c": threshold, "first_time_s": et.first_exceedance_s[key],
                       "location_mm": et.first_exceedance_location_mm[key], "volume_mm3": volume / SI_FACTOR["mm^3"]}
    return report


def safety_line(safety: dict) -> str:
    """One line: each indicator never reached, or when, where and how much."""
    parts = []
    for key, event in safety.items():
        name = f"{key.replace('_', ' ')} ({event['region']} > {event['threshold_c']:g} °C)"
        if event["first_time_s"] is None:
            parts.append(f"{name} never")
        else:
            x, y, z = event["location_mm"]
            parts.append(f"{name} from t = {event['first_time_s']:.1f} s at ({x:.1f}, {y:.1f}, {z:.1f}) mm, "
                         f"{event['volume_mm3']:.2f} mm³")
    return "safety: " + "; ".join(parts)


def flow_summary(run: RunResult) -> dict:
    """Irrigation flux measured through the pores (RF phase), Re, and each phase's diagnostics."""
    if not run.flow:
        return {"blood_flow": "still blood (flow.model = still)"}
    first = next(iter(run.flow.values()))
    keep = ("irrigation_flux_ml_min", "mass_imbalance", "projection_fallback_to_mixed", "projection_repairs", "converged",
            "probe_window_change", "steps", "development_steps", "development_halvings", "settled", "wall_time_s")
    return {
        "blood_flow": "Navier–Stokes, one field per irrigation phase",
        "irrigation_flux_ml_min": first.diagnostics["irrigation_flux_ml_min"],
        "flow_reynolds_catheter": first.diagnostics["flow_reynolds_catheter"],
        "flow_phases": {f"{rate:g}_ml_min": {k: field.diagnostics[k] for k in keep if k in field.diagnostics}
                        for rate, field in run.flow.items()},
    }


#: the lesion metrics of timeseries.csv's every row (as lesion_<metric>)
GROWTH_COLUMNS = ("depth_mm", "width_mm", "volume_mm3")


def timeseries_rows(run: RunResult) -> list[dict[str, float]]:
    """The electro-thermal loop's rows with the lesion (configured profile) after each step."""
    return [row | {f"lesion_{key}": value for key, value in lesion.to_mm().items() if key in GROWTH_COLUMNS}
            for row, lesion in zip(run.electrothermal.timeseries, run.lesion.growth, strict=True)]


def _csv_text(rows: list[dict]) -> str:
    """``rows`` as CSV with a header of the first row's keys; NaN written as an empty field."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]))
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()})
    return buffer.getvalue()


def timeseries_csv(run: RunResult) -> str:
    return _csv_text(timeseries_rows(run))


def flow_probes_csv(fields: dict[float, FlowField]) -> str | None:
    """The flow probes of every irrigation phase (rate [mL/min] → field), one row per transient
    step (None: no probes), time from the phase's start state in ms."""
    rows = []
    for rate, field in fields.items():
        series = dict(field.probes)
        times = series.pop("time_s", [])
        rows += [{"irrigation_ml_min": rate, "time_ms": 1e3 * t} | {name: values[k] for name, values in series.items()}
                 for k, t in enumerate(times)]
    return _csv_text(rows) if rows else None


def human_summary(data: dict) -> str:
    placement = f"indentation {data['indentation_mm']:.3f} mm"
    if "contact_area_mm2" in data:
        placement += f", contact area {data['contact_area_mm2']:.2f} mm² at {data['contact_force_g']:.2f} g"
    flow = data["blood_flow"]
    if "irrigation_flux_ml_min" in data:
        flow += f" (pore flux {data['irrigation_flux_ml_min']:.2f} mL/min during RF, Re {data['flow_reynolds_catheter']:.0f})"
    others = "".join(
        f"cell-death profile {name}: D = {lesion['depth_mm']:.2f} mm, W = {lesion['width_mm']:.2f} mm, V = {lesion['volume_mm3']:.1f} mm³\n"
        for name, lesion in data["lesion_by_cell_death_profile"].items() if name != data["cell_death_calibration"]
    )
    wall = f"{data['wall_thickness_mm']:g} mm wall over {data['wall_backing']}: " + (
        "the lesion is transmural" if data["transmural"] else f"not transmural, {data['transmural_margin_mm']:.2f} mm of it below the lesion")
    early = "" if data["impedance_drop_early_ohm"] is None else \
        f"; {data['impedance_drop_early_ohm']:.1f} Ω after {EARLY_IMPEDANCE_S:g} s"
    return (
        f"{protocol_line(data)}\n"
        f"{placement}; {flow}\n"
        f"lesion ({data['lesion_criterion']}, cell-death profile {data['cell_death_calibration']}): depth D = {data['depth_mm']:.2f} mm, "
        f"width W = {data['width_mm']:.2f} mm, volume V = {data['volume_mm3']:.1f} mm³, surface width {data['surface_width_mm']:.2f} mm\n"
        f"{others}"
        f"{wall}\n"
        f"50 °C isotherm: D = {data['isotherm50_depth_mm']:.2f} mm, W = {data['isotherm50_width_mm']:.2f} mm, "
        f"V = {data['isotherm50_volume_mm3']:.1f} mm³\n"
        f"max tissue {data['max_tissue_temperature_c']:.1f} °C (surface {data['max_tissue_surface_temperature_c']:.1f} °C), max blood {data['max_blood_temperature_c']:.1f} °C, "
        f"thermistor max {data['thermistor_max_c']:.1f} °C, max power error {data['max_power_error']:.1e}, "
        f"wall time {data['wall_time_s']:.0f} s\n"
        f"impedance {data['initial_impedance_ohm']:.1f} Ω at the start, {data['impedance_rf_end_ohm']:.1f} Ω at the end of RF "
        f"(drop {data['impedance_drop_rf_ohm']:.1f} Ω{early})\n"
        f"{safety_line(data['safety'])}\n"
        f"RF energy: {100 * data['tissue_share_of_rf_energy']:.1f} % into the tissue "
        f"({100 * data['tissue_share_of_rf_energy_in_domain']:.1f} % of what the domain dissipates); "
        f"energy ledger balanced to {data['max_ledger_imbalance']:.1e} at every step"
    )
