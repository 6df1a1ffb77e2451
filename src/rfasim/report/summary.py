"""summary.json and timeseries.csv contents."""

from __future__ import annotations

import csv
import io
import math

from rfasim.pipeline import RunResult
from rfasim.units import mm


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
        "thermistor_max_c": max(r["thermistor_c"] for r in rows),
        "initial_impedance_ohm": et.initial_impedance,
        "max_power_error": et.max_power_error,
        "first_exceedance_s": et.first_exceedance_s,
        "lesion_criterion": f"{run.scenario.lesion.criterion} >= {run.scenario.lesion.threshold:g}",
        "cell_death_model": run.scenario.cell_death.model,
        "placement": "prescribed indentation (contact mechanics not yet implemented)",
        "indentation_mm": mm(run.indentation),
        "angle_deg": placement.signed_angle_deg,
        "contact_force_g_requested": placement.contact_force_g,
        "blood_flow": "still blood (flow stage not yet implemented)",
        "resolution": run.scenario.mesh.resolution,
        "mesh_elements": run.mesh.ne,
        "mesh_vertices": run.mesh.nv,
        "dofs": run.solver.heat.space.ndof,
        "stages": run.stages.rows,
        "wall_time_s": run.wall_time_s,
    }


def timeseries_csv(run: RunResult) -> str:
    rows = run.electrothermal.timeseries
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]))
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()})
    return buffer.getvalue()


def human_summary(data: dict) -> str:
    return (
        f"lesion ({data['lesion_criterion']}): depth D = {data['depth_mm']:.2f} mm, width W = {data['width_mm']:.2f} mm, "
        f"volume V = {data['volume_mm3']:.1f} mm³, surface width {data['surface_width_mm']:.2f} mm\n"
        f"50 °C isotherm: D = {data['isotherm50_depth_mm']:.2f} mm, W = {data['isotherm50_width_mm']:.2f} mm, "
        f"V = {data['isotherm50_volume_mm3']:.1f} mm³\n"
        f"max tissue {data['max_tissue_temperature_c']:.1f} °C, max blood {data['max_blood_temperature_c']:.1f} °C, "
        f"thermistor max {data['thermistor_max_c']:.1f} °C, initial impedance {data['initial_impedance_ohm']:.1f} Ω, "
        f"max power error {data['max_power_error']:.1e}, wall time {data['wall_time_s']:.0f} s"
    )
