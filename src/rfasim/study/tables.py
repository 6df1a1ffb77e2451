"""The study's tables: results.csv and the Table 2 markdown."""

from __future__ import annotations

import csv
import io
import math
from typing import Any

from rfasim.config.schema import CellDeathConfig, ElectricalConfig
from rfasim.study.spec import Study

#: the one published Table 2 entry (paper: 10 g, 0°); the rest are withheld for blind validation
_ELECTRICAL = ElectricalConfig()
PUBLISHED = {(_ELECTRICAL.calibration_contact_force_g, _ELECTRICAL.calibration_angle_deg): CellDeathConfig().calibration_targets()}


def _scalar(value: Any) -> bool:
    return value is None or isinstance(value, (str, int, float, bool))


def results_csv(rows: list[dict]) -> str:
    """One line per case; the scalar fields only (the stage timings stay in results.json)."""
    columns: list[str] = []
    for row in rows:
        columns += [k for k, v in row.items() if _scalar(v) and k not in columns]
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, extrasaction="ignore")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if v is None or (isinstance(v, float) and math.isnan(v)) else v) for k, v in row.items() if _scalar(v)})
    return buffer.getvalue()


def table2_markdown(study: Study, rows: list[dict]) -> str:
    """Table 2 of the paper: rows angles, columns D, W, V per force; the published value beside ours."""
    by_case = {(r["force_g"], r["angle_deg"]): r for r in rows}
    forces, angles = study.grid.forces_g, study.grid.angles_deg
    ok = [r for r in rows if r["status"] == "ok"]
    configured = next((r.get("cell_death_calibration") for r in ok), None)
    profiles = [configured] + sorted({p for r in ok for p in r.get("lesion_by_cell_death_profile", {})} - {configured})
    lines = [
        "# Table 2: lesion depth D [mm], width W [mm] and volume V [mm³]",
        "",
        f"rfasim, {study.resolution} mesh, tilt {study.tilt_direction}; "
        "published values (Table 2 of the paper) in parentheses where the paper gives them.",
    ]
    for profile in profiles:
        title = "" if profile is None else f"Cell-death profile `{profile}`" + (" (the configured one)" if profile == configured else "") + ":"
        lines += ["", title, ""] if title else [""]
        lines += _lesion_panel(by_case, forces, angles, "" if profile == configured else f"_{profile}")
    lines += ["", "Where the RF energy goes and the tissue surface: the tissue's share of the generator's RF energy "
              "(of what the domain dissipates) [%], the surface lesion's width [mm] and the hottest tissue surface [°C].", ""]
    lines += ["| Angle | " + " | ".join(f"{f:g} g: tissue share | surface W | surface T max" for f in forces) + " |",
              "|---|" + "---|" * (3 * len(forces))]
    for angle in angles:
        cells = []
        for force in forces:
            row = by_case.get((force, angle), {"status": "missing"})
            if row["status"] != "ok" or "tissue_share_of_rf_energy" not in row:
                cells += [row["status"] if row["status"] != "ok" else "n/a"] * 3
                continue
            cells += [f"{100 * row['tissue_share_of_rf_energy']:.1f} ({100 * row['tissue_share_of_rf_energy_in_domain']:.1f})",
                      f"{row['surface_width_mm']:.2f}", f"{row['max_tissue_surface_temperature_c']:.1f}"]
        lines.append(f"| {angle:g}° | " + " | ".join(cells) + " |")
    notes = sorted({r[k] for r in rows if r["status"] == "ok" for k in ("placement", "blood_flow") if k in r})
    lines += ["", "D from the undeformed tissue surface; lesion by the three-state cell-death model "
              f"({next((r['lesion_criterion'] for r in rows if r['status'] == 'ok'), 'n/a')})."]
    lines += [f"Note: {note}." for note in notes]
    failed = [r for r in rows if r["status"] == "failed"]
    lines += [f"Failed: {r['force_g']:g} g, {r['angle_deg']:g}°: {r['error']}" for r in failed]
    return "\n".join(lines) + "\n"


def _lesion_panel(by_case: dict, forces: tuple[float, ...], angles: tuple[float, ...], suffix: str) -> list[str]:
    """Markdown rows of D, W, V per force and angle, read from each row's ``<quantity><suffix>``."""
    quantities = (("depth_mm", "{:.2f}"), ("width_mm", "{:.2f}"), ("volume_mm3", "{:.1f}"))
    lines = ["| Force | " + " | ".join(f"{f:g} g | | " for f in forces) + "|",
             "| Angle | " + " | ".join("D | W | V" for _ in forces) + " |",
             "|---|" + "---|" * (3 * len(forces))]
    for angle in angles:
        cells = []
        for force in forces:
            row = by_case.get((force, angle), {"status": "missing"})
            published = PUBLISHED.get((force, angle), {})
            for key, fmt in quantities:
                if row["status"] != "ok" or key + suffix not in row:
                    cells.append(row["status"] if row["status"] != "ok" else "n/a")
                    continue
                cell = fmt.format(row[key + suffix])
                if key in published:
                    cell += f" ({fmt.format(published[key])})"
                cells.append(cell)
        lines.append(f"| {angle:g}° | " + " | ".join(cells) + " |")
    return lines
