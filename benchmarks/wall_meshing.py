"""Thin walls: does the contact mechanics and the mesh of the deformed configuration go through
at every wall thickness and tilt, at a resolution? (issue 17: meshing robust down to 1.5 mm)

For each thickness × angle (force 10 g with the default force component) it runs the stages
before the flow (`rfasim.pipeline.configure(..., flow=False)`) and prints a markdown row:
success or the one-line error, elements, the tissue's indentation and the stage times. Usage:

    .venv/bin/python benchmarks/wall_meshing.py [--resolution medium] [--threads 1]
"""

from __future__ import annotations

import argparse
import platform
import time
from datetime import date

import ngsolve as ng
import numpy as np

from rfasim.config import build_scenario
from rfasim.pipeline import STAGE_FAILURES, StageLog, configure

THICKNESSES_MM = (1.5, 2.0, 3.0, 5.0)
ANGLES_DEG = (0.0, 45.0, 90.0)


def row(thickness: float, angle: float, resolution: str) -> str:
    scenario = build_scenario(overrides={"mesh": {"resolution": resolution}, "domain": {"tissue_thickness_mm": thickness},
                                         "placement": {"angle_deg": angle, "contact_force_g": 10.0}})
    log = StageLog()
    start = time.perf_counter()
    try:
        configuration = configure(scenario, log, flow=False)
    except (*STAGE_FAILURES, RuntimeError, ValueError) as error:
        message = str(error).splitlines()[0][:120]
        return f"| {thickness:g} | {angle:g} | **failed**: {message} | | | {time.perf_counter() - start:.0f} |"
    mesh = configuration.meshed.mesh
    reference = np.asarray(configuration.reference_points)
    indentation = float(np.max(reference[:, 2] - np.asarray(mesh.ngmesh.Coordinates())[:, 2])) * 1e3
    times = ", ".join(f"{entry['stage']} {entry['wall_time_s']:.0f} s" for entry in log.rows)
    return f"| {thickness:g} | {angle:g} | ok | {mesh.ne} | {indentation:.3f} | {time.perf_counter() - start:.0f} ({times}) |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", default="medium")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    ng.SetNumThreads(args.threads)
    print(f"{args.resolution}, {args.threads} thread(s), {platform.node()}, {date.today()}")
    print("| wall [mm] | tilt [deg] | contact + deformed mesh | elements | max downward displacement [mm] | wall time [s] |")
    print("|---|---|---|---|---|---|")
    with ng.TaskManager():
        for thickness in THICKNESSES_MM:
            for angle in ANGLES_DEG:
                print(row(thickness, angle, args.resolution), flush=True)


if __name__ == "__main__":
    main()
