"""Per-step cost of the electro-thermal loop with and without reusing the factorization.

    .venv/bin/python benchmarks/solver_reuse.py [resolution]

Runs a 5 s RF + 4 s relaxation protocol twice on the same mesh: once refactorizing every solve
(max_iterations = 0 disables the Krylov path), once with the default reuse.
"""

from __future__ import annotations

import sys
import time

import ngsolve as ng

from rfasim.config import build_scenario
from rfasim.geometry.meshing import generate_mesh
from rfasim.physics.electrothermal import ElectroThermal


def per_step(mesh, scenario, max_iterations: int) -> float:
    problem = ElectroThermal(mesh, scenario)
    problem.potential.linear.max_iterations = max_iterations
    problem.heat.linear.max_iterations = max_iterations
    start = time.perf_counter()
    result = problem.run()
    return (time.perf_counter() - start) / len(result.timeseries)


def main(resolution: str) -> None:
    scenario = build_scenario(overrides={"mesh": {"resolution": resolution}, "protocol": {"rf_duration_s": 5.0, "relaxation_s": 4.0}})
    ng.SetNumThreads(2)
    with ng.TaskManager():
        mesh = generate_mesh(scenario).mesh
        print(f"{resolution}: refactorize every solve {per_step(mesh, scenario, 0):.2f} s/step, "
              f"reuse as CG preconditioner {per_step(mesh, scenario, 25):.2f} s/step")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "medium")
