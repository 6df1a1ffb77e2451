"""Wall time and peak memory of the flow stage (`rfasim.physics.flow.solve_flow`).

Each (resolution, mode) runs in a fresh process: the mesh is generated first (not timed), the
peak-RSS counter is reset (Linux `clear_refs`), then one flow solve at the RF irrigation rate
is timed. Prints one markdown row per run, with the load average before and after (the
development machine is shared; timings are only comparable at similar load). Usage:

    .venv/bin/python benchmarks/flow.py --resolution medium --mode transient_mean
    .venv/bin/python benchmarks/flow.py --resolution coarse medium --mode steady transient_mean
    .venv/bin/python benchmarks/flow.py --resolution coarse --mode transient_mean --steps 60 --average-steps 30
    .venv/bin/python benchmarks/flow.py --resolution medium --stage

``--stage`` times the pipeline's whole flow stage instead (`rfasim.pipeline.solve_flow_phases`:
every irrigation phase of the default protocol with the scenario's [flow] settings); the row then
shows the sums over the phases and the pore flux of the first.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from datetime import datetime
from pathlib import Path

from fresh_process import CaseFailed, append_json_line, run_in_fresh_process


def _rss_mib(field: str) -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    return float("nan")


def run_one(args: argparse.Namespace) -> dict:
    import ngsolve as ng

    from rfasim.config import build_scenario
    from rfasim.geometry.meshing import generate_mesh
    from rfasim.physics.flow import FlowSolverSettings, solve_flow
    from rfasim.pipeline import flow_settings, solve_flow_phases

    ng.SetNumThreads(args.threads)
    resolution = args.resolution[0]
    scenario = build_scenario(overrides={"mesh": {"resolution": resolution}})
    with ng.TaskManager():
        meshed = generate_mesh(scenario)
    overrides = {"mode": args.mode[0]}
    for name in ("time_step_s", "steps", "average_steps", "max_iterations"):
        value = getattr(args, name)
        if value is not None:
            overrides[name] = value
    settings = dataclasses.replace(FlowSolverSettings(), **overrides)
    rss_before = _rss_mib("VmRSS")
    try:  # reset the peak-RSS counter (VmHWM) to the current RSS: the peak of the flow stage alone
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass
    load_before = os.getloadavg()
    start, cpu = time.perf_counter(), time.process_time()
    with ng.TaskManager():
        if args.stage:
            phases = solve_flow_phases(scenario, meshed)
        else:
            phases = {args.rate: solve_flow(meshed.mesh, scenario, meshed, args.rate, settings=settings)}
    wall = time.perf_counter() - start
    d = dict(next(iter(phases.values())).diagnostics)
    if args.stage:
        settings = flow_settings(scenario, later_phase=False)
        for key in ("momentum_assembly_s", "momentum_linear_solve_s", "projection_wall_s", "wall_time_s",
                    "factorizations", "krylov_iterations"):
            d[key] = sum(flow.diagnostics[key] for flow in phases.values())
        d["phases"] = {str(rate): flow.diagnostics for rate, flow in phases.items()}
        d["wall_time_s"] = wall  # the whole stage, with its set-up
    return {
        "date": datetime.now().strftime("%Y-%m-%d %H:%M"), "resolution": resolution,
        "mode": "whole stage: " + ", ".join(f"{rate:g}" for rate in phases) + " mL/min" if args.stage else settings.mode,
        "settings": dataclasses.asdict(settings), "elements": meshed.mesh.ne, "wall_s": wall,
        "cpu_s": time.process_time() - cpu, "load_before": load_before, "load_after": os.getloadavg(),
        "rss_before_mib": rss_before, "peak_rss_mib": _rss_mib("VmHWM"), **d,
    }


def row(r: dict) -> str:
    s = r["settings"]
    if r["mode"].startswith("whole stage"):
        phases = list(r["phases"].values())
        what = r["mode"] + " (" + " + ".join(f"{int(p['steps'])}" for p in phases) + " steps)"
        mean = f"{phases[0]['mean_window_change_tip']:.1e}"
    elif r["mode"] == "steady":
        what = f"steady, {int(r['iterations'])} Picard its"
        mean = ""
    else:
        what = f"mean, Δt {s['time_step_s'] * 1e3:g} ms × {s['steps']} (last {s['average_steps']})"
        mean = f"{r['mean_window_change_tip']:.1e}"
    load = "/".join(f"{x:.1f}" for x in r["load_before"][:1] + r["load_after"][:1])
    return (
        f"| {r['date']} | {r['resolution']} | {what} | {int(r['velocity_dofs'])} | "
        f"{r['momentum_assembly_s']:.1f} | {r['momentum_linear_solve_s']:.1f} "
        f"({int(r['factorizations'])} LU, {int(r['krylov_iterations'])} GMRes) | {r['projection_wall_s']:.1f} | "
        f"**{r['wall_time_s']:.1f}** | {r['cpu_s']:.0f} | {r['peak_rss_mib'] / 1024:.2f} | "
        f"{r['irrigation_flux_ml_min']:.4f} | {r['mass_imbalance']:.0e} | {mean} | {load} |"
    )


HEADER = (
    "| date | mesh | mode | momentum dofs | assembly [s] | linear solves [s] | projection [s] | flow total [s] | "
    "CPU [s] | peak RSS [GB] | pore flux [mL/min] | imbalance | mean change near tip | load before/after |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--resolution", nargs="+", default=["medium"], choices=["coarse", "medium", "fine"])
    parser.add_argument("--mode", nargs="+", default=["transient_mean"], choices=["steady", "transient_mean"])
    parser.add_argument("--rate", type=float, default=17.0, help="irrigation rate [mL/min]")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--time-step-s", dest="time_step_s", type=float)
    parser.add_argument("--steps", type=int)
    parser.add_argument("--average-steps", dest="average_steps", type=int)
    parser.add_argument("--max-iterations", dest="max_iterations", type=int, help="steady: Picard iterations")
    parser.add_argument("--stage", action="store_true", help="time the whole flow stage (every irrigation phase)")
    parser.add_argument("--save", help="append each run's diagnostics as a JSON line to this file")
    parser.add_argument("--json", action="store_true", help="(internal) run one case, print JSON")
    args = parser.parse_args()
    if args.json:
        print(json.dumps(run_one(args)))
        return
    print(f"{platform.processor() or platform.machine()} · Python {platform.python_version()} · {args.threads} threads\n")
    print(HEADER, flush=True)
    passthrough = [a for a in sys.argv[1:] if a not in args.resolution and a not in args.mode
                   and a not in ("--resolution", "--mode")]
    if args.save:  # the children do not save
        i = passthrough.index("--save")
        del passthrough[i:i + 2]
    for resolution in args.resolution:
        for mode in args.mode:
            try:
                result = run_in_fresh_process([sys.executable, __file__, "--json", "--resolution", resolution, "--mode", mode, *passthrough])
            except CaseFailed as error:
                sys.exit(f"{resolution}/{mode} failed: {error}")
            print(row(result), flush=True)
            append_json_line(args.save, result)


if __name__ == "__main__":
    main()
