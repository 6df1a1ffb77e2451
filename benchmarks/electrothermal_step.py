"""Where an electro-thermal step's time goes: the coarse 0° still-blood case (prescribed
indentation), 6 s of RF at 1 s steps and 4 s of relaxation at 2 s steps, one NGSolve thread.

Times the heat step, the potential solve, the energy ledger and the cell-death update of every
step (wrapping the solver's own methods) and prints one markdown row. Usage:

    .venv/bin/python benchmarks/electrothermal_step.py [--repeat N]
"""

from __future__ import annotations

import argparse
import collections
import time

import ngsolve as ng

import rfasim.physics.electrothermal as electrothermal
from rfasim.geometry.meshing import generate_mesh
from rfasim.verification.checks import coarse_scenario

PROTOCOL = {"rf_duration_s": 6.0, "relaxation_s": 4.0, "time_step_rf_s": 1.0, "time_step_relaxation_s": 2.0}


def timed(totals: collections.Counter, name: str, function):
    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        result = function(*args, **kwargs)
        totals[name] += time.perf_counter() - start
        return result
    return wrapper


def measure(mesh: ng.Mesh) -> dict[str, float]:
    totals: collections.Counter = collections.Counter()
    solver = electrothermal.ElectroThermal(mesh, coarse_scenario(protocol=PROTOCOL))
    solver.heat.step = timed(totals, "heat", solver.heat.step)
    solver.potential.solve_at_power = timed(totals, "potential", solver.potential.solve_at_power)
    solver.ledger.step = timed(totals, "ledger", solver.ledger.step)
    step_state = electrothermal.step_state
    electrothermal.step_state = timed(totals, "cell death", step_state)
    try:
        start = time.perf_counter()
        result = solver.run()
        totals["run"] = time.perf_counter() - start
    finally:
        electrothermal.step_state = step_state
    totals["steps"] = len(result.timeseries)
    return dict(totals)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=2)
    args = parser.parse_args()
    ng.SetNumThreads(1)
    mesh = generate_mesh(coarse_scenario(protocol=PROTOCOL)).mesh
    print("| run | steps | run [s] | heat [s] | potential [s] | ledger [s] | cell death [s] |")
    print("|---|---|---|---|---|---|---|")
    for index in range(args.repeat):
        t = measure(mesh)
        print(f"| {index + 1} | {t['steps']} | {t['run']:.2f} | {t['heat']:.2f} | {t['potential']:.2f} | {t['ledger']:.2f} | {t['cell death']:.2f} |")


if __name__ == "__main__":
    main()
