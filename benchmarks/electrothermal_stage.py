"""The default case's electro-thermal stage alone, timed for one or more versions of the code.

The stages before it (contact, deformed mesh, flow) run once, with this checkout's code, and
their result (the moved mesh, the flow fields, the reference points) is pickled
to ``--cache``. Each
``--source`` (the ``src`` folder of a checkout, e.g. a ``git worktree`` of another commit; default:
this one) then times the whole protocol's electro-thermal stage from it in a fresh process, the
sources taking turns ``--repeat`` times, so that the machine's drifting speed reaches all of them
alike. Prints one markdown row per run: the stage, its RF part, the heat solver's factorisations
and Krylov iterations, the hottest temperature at RF off, the final field's extremes and the
lesion. Usage:

    .venv/bin/python benchmarks/electrothermal_stage.py --resolution medium \
        --source /tmp/before/src --source src --repeat 2 [--breakdown]

``--breakdown`` also prints the time of each part of the step (PARTS) over the stage and its RF
part (the wrappers add a few ms per step).
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve()


def scenario(resolution: str):
    import rfasim

    return rfasim.load_scenario(None, {"mesh": {"resolution": resolution}})


def save_configuration(resolution: str, cache: Path, threads: int) -> None:
    import ngsolve as ng

    from rfasim.pipeline import StageLog, configure

    ng.SetNumThreads(threads)
    with ng.TaskManager():
        configuration = configure(scenario(resolution), StageLog())
    partial = cache.with_suffix(".partial")
    with partial.open("wb") as file:
        pickle.dump((configuration.meshed.mesh, configuration.flow, configuration.reference_points), file)
    partial.replace(cache)


#: the parts timed by --breakdown: (module, class or None, function), by their own calls
PARTS = [("rfasim.physics.bioheat", "HeatSolver", "_assemble_matrix"), ("rfasim.physics.bioheat", "HeatSolver", "_right_hand_side"),
         ("rfasim.physics.fem", "ReusedFactorization", "solve"), ("rfasim.physics.electrical", "PotentialSolver", "solve_at_power"),
         ("rfasim.physics.ledger", "EnergyLedger", "step"), ("rfasim.physics.electrothermal", None, "step_state")]


def _timed_parts() -> dict[str, float]:
    """Wraps PARTS to add their wall time to the returned dict (a heat solve inside the potential's
    counts under both ``solve`` and ``solve_at_power``)."""
    import functools
    import importlib

    totals: dict[str, float] = {}
    for module_name, owner_name, name in PARTS:
        module = importlib.import_module(module_name)
        owner = module if owner_name is None else getattr(module, owner_name)
        function, label = getattr(owner, name), f"{owner_name or module_name.rsplit('.', 1)[1]}.{name}"

        def wrapper(*args, _function=function, _label=label, **kwargs):
            start = time.perf_counter()
            try:
                return _function(*args, **kwargs)
            finally:
                totals[_label] = totals.get(_label, 0.0) + time.perf_counter() - start

        setattr(owner, name, functools.wraps(function)(wrapper))
    return totals


def time_stage(resolution: str, cache: Path, threads: int, breakdown: bool) -> dict:
    import ngsolve as ng

    from rfasim.physics.electrothermal import ElectroThermal
    from rfasim.pipeline import damage_metrics

    case = scenario(resolution)
    with cache.open("rb") as file:
        mesh, flow, reference_points = pickle.load(file)
    ng.SetNumThreads(threads)
    rf_s = case.protocol.rf_duration_s
    marks: dict[str, float] = {}
    parts = _timed_parts() if breakdown else {}
    rf_parts: dict[str, float] = {}
    with ng.TaskManager():
        solver = ElectroThermal(mesh, case, flow, reference_points)
        start = time.perf_counter()

        def on_step(t: float, _end: float) -> None:
            if t <= rf_s + 1e-9:
                marks["rf"] = time.perf_counter() - start
                rf_parts.update(parts)

        result = solver.run(on_step)
        wall = time.perf_counter() - start
    final = result.final.temperature.vec.FV().NumPy()
    lesion = damage_metrics(case, solver.tissue, result.final.state).to_mm()
    return {"lesion": lesion, "rf_off_max_c": float(result.rf_off.temperature.vec.FV().NumPy().max()),"stage_s": wall, "rf_s": marks["rf"], "steps": len(result.timeseries),
            "factorizations": solver.heat.linear.factorizations, "krylov_iterations": solver.heat.linear.iterations,
            "final_max_c": float(final.max()), "final_mean_c": float(final.mean()), "parts": parts, "rf_parts": rf_parts}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", default="medium")
    parser.add_argument("--source", action="append", type=Path, help="a checkout's src folder (repeatable)")
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--cache", type=Path, help="the pickled configuration (default: /tmp/rfasim-et-RESOLUTION.pkl)")
    parser.add_argument("--breakdown", action="store_true", help="also time the step's parts (PARTS) of each run")
    parser.add_argument("--child", choices=["save", "time"], help=argparse.SUPPRESS)
    args = parser.parse_args()
    cache = args.cache or Path(f"/tmp/rfasim-et-{args.resolution}.pkl")
    if args.child == "save":
        save_configuration(args.resolution, cache, args.threads)
        return
    if args.child == "time":
        print(json.dumps(time_stage(args.resolution, cache, args.threads, args.breakdown)))
        return
    own = HERE.parent.parent / "src"
    common = ["--resolution", args.resolution, "--threads", str(args.threads), "--cache", str(cache)]
    breakdowns = []
    timing = ["--breakdown"] if args.breakdown else []
    if not cache.exists():
        subprocess.run([sys.executable, str(HERE), "--child", "save", *common], check=True,
                       env=os.environ | {"PYTHONPATH": str(own)})
    print("| source | run | electro-thermal stage [s] | its RF part [s] | steps | factorisations | Krylov iterations "
          "| T max at RF off [°C] | final T max / mean [°C] | D / W / V [mm, mm³] |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for run in range(1, args.repeat + 1):
        for source in args.source or [own]:
            done = subprocess.run([sys.executable, str(HERE), "--child", "time", *common, *timing], check=True, capture_output=True,
                                  text=True, env=os.environ | {"PYTHONPATH": str(source.resolve())})
            row = json.loads(done.stdout.strip().splitlines()[-1])
            lesion = row["lesion"]
            print(f"| {source} | {run} | {row['stage_s']:.1f} | {row['rf_s']:.1f} | {row['steps']} | {row['factorizations']} "
                  f"| {row['krylov_iterations']} | {row['rf_off_max_c']:.6f} | {row['final_max_c']:.6f} / {row['final_mean_c']:.9f} "
                  f"| {lesion['depth_mm']:.4f} / {lesion['width_mm']:.4f} / {lesion['volume_mm3']:.3f} |", flush=True)
            if row["parts"]:
                breakdowns.append((source, run, row))
    if breakdowns:
        print("\n| source | run | part | whole stage [s] | RF part [s] |\n|---|---|---|---|---|")
        for source, run, row in breakdowns:
            for part, seconds in sorted(row["parts"].items(), key=lambda item: -item[1]):
                print(f"| {source} | {run} | {part} | {seconds:.1f} | {row['rf_parts'].get(part, 0.0):.1f} |")


if __name__ == "__main__":
    main()
