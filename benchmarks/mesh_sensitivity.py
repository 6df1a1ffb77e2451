"""Which of the preset's mesh sizes moves the lesion: the default case with one size scaled at a time (issue 16).

    python benchmarks/mesh_sensitivity.py --out results/mesh-sensitivity --factor 0.8 \\
        --sizes none contact_h_mm zone_h_mm electrode_h_mm walls

Each ``--sizes`` entry is a run of the default scenario (10 g / 0°, its resolution preset) with
one size (or several joined by commas, ``electrode_h_mm,zone_h_mm``) multiplied by ``--factor``: a field of :class:`rfasim.geometry.meshing.Resolution`
(``electrode_h_mm``, ``zone_h_mm``, ``max_h_mm``, ``contact_h_mm``), ``walls`` (the wall layers'
first thickness ``mesh.wall_layer_first_mm`` and ``mesh.wall_refinement_band_mm``, the two sizes
that ``mesh.size_factor`` scales besides the preset's), or ``none`` (the preset itself, the
baseline). ``mesh.size_factor = FACTOR`` scales all of them at once. R and the cell-death scalar
stay as configured (no recalibration). Runs are one after another in this process, with
``--threads`` threads; OUT/<size>.json holds each run's summary.json, and a Markdown table of D, W,
V, the 50 °C isotherm's V, the contact area, the hottest tissue surface and the wall time
against the baseline is printed (the baseline: the ``none`` run of this invocation, else of OUT).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import fields, replace
from pathlib import Path

from rfasim.atomic import write_text
from rfasim.config import build_scenario
from rfasim.config.schema import Scenario
from rfasim.geometry import meshing
from rfasim.pipeline import run_scenario
from rfasim.report.summary import summary

WALLS = "walls"
BASELINE = "none"
COLUMNS = ("depth_mm", "width_mm", "volume_mm3", "isotherm50_volume_mm3", "contact_area_mm2",
           "max_tissue_surface_temperature_c", "wall_time_s")


def scaled(size: str, factor: float) -> tuple[Scenario, meshing.Resolution]:
    """The default scenario and its resolution preset with ``size`` scaled by ``factor``
    (several sizes: joined by commas)."""
    scenario = build_scenario()
    preset = meshing.RESOLUTIONS[scenario.mesh.resolution]
    for name in size.split(","):
        if name == WALLS:
            m = scenario.mesh
            scenario = build_scenario(overrides={"mesh": {"wall_layer_first_mm": m.wall_layer_first_mm * factor,
                                                          "wall_refinement_band_mm": m.wall_refinement_band_mm * factor}})
        elif name in meshing.SCALED_SIZES:
            preset = replace(preset, **{name: getattr(preset, name) * factor})
        elif name != BASELINE:
            known = ", ".join((BASELINE, *meshing.SCALED_SIZES, WALLS))
            raise ValueError(f"unknown size {name!r} (one of {known}, or several joined by commas)")
    return scenario, preset


def run(size: str, factor: float, threads: int) -> dict:
    scenario, preset = scaled(size, factor)
    original = meshing.RESOLUTIONS[scenario.mesh.resolution]
    meshing.RESOLUTIONS[scenario.mesh.resolution] = preset
    try:
        start = time.perf_counter()
        result = run_scenario(scenario, threads=threads)
        data = summary(result) | {"wall_time_s": time.perf_counter() - start}
    finally:
        meshing.RESOLUTIONS[scenario.mesh.resolution] = original
    data["mesh_sensitivity"] = {"size": size, "factor": factor,
                                "resolution": {f.name: getattr(preset, f.name) for f in fields(preset)},
                                "wall_layer_first_mm": scenario.mesh.wall_layer_first_mm,
                                "wall_refinement_band_mm": scenario.mesh.wall_refinement_band_mm}
    return data


def table(runs: dict[str, dict], baseline: dict | None) -> str:
    lines = ["| size | " + " | ".join(COLUMNS) + " |", "|---" * (len(COLUMNS) + 1) + "|"]
    for size, data in runs.items():
        cells = []
        for key in COLUMNS:
            value = data[key]
            change = "" if baseline is None or key == "wall_time_s" or size == BASELINE else \
                f" ({100 * (value / baseline[key] - 1):+.1f} %)"
            cells.append(f"{value:.4g}{change}")
        lines.append(f"| {size} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--factor", type=float, default=0.8)
    parser.add_argument("--sizes", nargs="+", default=[BASELINE, *meshing.SCALED_SIZES, WALLS])
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    for size in args.sizes:  # every name checked before the first run
        try:
            scaled(size, args.factor)
        except ValueError as error:
            parser.error(str(error))
    args.out.mkdir(parents=True, exist_ok=True)
    runs = {}
    for size in args.sizes:
        runs[size] = run(size, args.factor, args.threads)
        write_text(args.out / f"{size}.json", json.dumps(runs[size], indent=1, default=str))
        print(f"{size}: D {runs[size]['depth_mm']:.3f} mm, W {runs[size]['width_mm']:.3f} mm, "
              f"V {runs[size]['volume_mm3']:.2f} mm³ ({runs[size]['wall_time_s']:.0f} s)", flush=True)
    baseline_file = args.out / f"{BASELINE}.json"
    baseline = runs.get(BASELINE) or (json.loads(baseline_file.read_text()) if baseline_file.exists() else None)
    print(table(runs, baseline))


if __name__ == "__main__":
    main()
