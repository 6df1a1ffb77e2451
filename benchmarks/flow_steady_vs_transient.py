"""Issue 4, item 3: lesion and electrode–tissue temperature with a steady flow per irrigation
phase (Picard, 15 iterations: not converged at Re ≈ 570) versus the transient mean.

    python benchmarks/flow_steady_vs_transient.py --resolution coarse

The catheter is at the prescribed indentation (0.7 mm, 0°) so that only the flow differs.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import ngsolve as ng
import numpy as np

from rfasim.config.loader import build_scenario
from rfasim.geometry import names
from rfasim.geometry.meshing import generate_mesh
from rfasim.physics.electrothermal import ElectroThermal
from rfasim.physics.flow import FlowSolverSettings, solve_flow
from rfasim.pipeline import flow_settings, irrigation_phases, measure


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--resolution", default="coarse")
    args = parser.parse_args()
    scenario = build_scenario({"mesh": {"resolution": args.resolution}, "placement": {"method": "prescribed"}})
    ng.SetNumThreads(2)
    with ng.TaskManager():
        meshed = generate_mesh(scenario)
        mesh = meshed.mesh
        interface = sorted({v.nr for el in mesh.Elements(ng.BND) if el.mat == names.ELECTRODE_TISSUE for v in el.vertices})
        rows = {}
        for mode in ("steady", "transient_mean"):
            start = time.perf_counter()
            flows, previous = {}, None
            for rate in irrigation_phases(scenario):
                settings = flow_settings(scenario, later_phase=previous is not None)
                if mode == "steady":
                    settings = replace(FlowSolverSettings(), mode="steady")
                previous = solve_flow(mesh, scenario, meshed, rate, settings, initial=previous)
                flows[rate] = previous
            flow_s = time.perf_counter() - start
            solver = ElectroThermal(mesh, scenario, flows)
            result = solver.run()
            lesion = measure(scenario, solver.tissue, result)
            tissue_index = {v: i for i, v in enumerate(solver.tissue.vertices)}
            peak = result.peak_tissue_temperature[[tissue_index[v] for v in interface]]
            rows[mode] = {
                **{f"damage_{k}": v for k, v in lesion.damage.to_mm().items()},
                **{f"isotherm_{k}": v for k, v in lesion.isotherm.to_mm().items()},
                "max_interface_temperature_c": float(np.max(peak)),
                "max_tissue_temperature_c": max(r["max_tissue_temperature_c"] for r in result.timeseries),
                "max_blood_temperature_c": max(r["max_blood_temperature_c"] for r in result.timeseries),
                "flow_wall_s": flow_s,
                "final_change_17": flows[17.0].diagnostics.get("final_change", float("nan")),
            }
            print(mode, json.dumps(rows[mode]), flush=True)
    for key in rows["steady"]:
        a, b = rows["steady"][key], rows["transient_mean"][key]
        print(f"{key:36s} steady {a:10.4f}  transient mean {b:10.4f}  difference {100 * (a - b) / b if b else float('nan'):+6.1f} %")


if __name__ == "__main__":
    main()
