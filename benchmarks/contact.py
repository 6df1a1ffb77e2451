"""Wall time, CPU time and peak memory of the force-controlled contact stage, per case.

Each case runs in a fresh process (so the peak RSS is that case's), at the default
``ContactSettings`` unless overridden, and prints one markdown row (the table of docs/contact.md)
with the load average of the machine before and after (the development machine is shared: CPU
time is the steadier number). Usage:

    .venv/bin/python benchmarks/contact.py --force 10 --angle 0
    .venv/bin/python benchmarks/contact.py --force 10 20 --angle 0 30 45 60
    .venv/bin/python benchmarks/contact.py --force 10 --angle 0 --set contact_h_mm=0.35 --kappa-factor 2
    .venv/bin/python benchmarks/contact.py --force 10 --angle 0 --vtk out/contact  # + .vtu and .png
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

from fresh_process import CaseFailed, append_json_line, run_in_fresh_process

HEADER = (
    "| F [g] | angle | settings | ndof | force error [%] | δ [mm] | area [mm²] | penetration/δ [%] | "
    "Newton its | wall [s] | CPU [s] | peak RSS [MiB] | load avg (before/after) |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|"
)


def _value(text: str):
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return None if text == "None" else text


def run_case(force: float, angle: float, overrides: dict, kappa_factor: float, threads: int, vtk: str | None) -> dict:
    """One force-controlled solve in this process (called in the child)."""
    import ngsolve as ng

    from rfasim.config.loader import build_scenario
    from rfasim.physics.contact import ContactSettings, solve_contact

    ng.SetNumThreads(threads)
    config = {"placement": {"contact_force_g": force, "angle_deg": angle}}
    if kappa_factor != 1.0:
        config["mechanics"] = {"bulk_modulus_kpa": 500.0 * kappa_factor}
    scenario = build_scenario(config)
    settings = ContactSettings(**overrides)
    load_before = os.getloadavg()
    cpu0, wall0 = time.process_time(), time.perf_counter()
    with ng.TaskManager():
        solver, result = solve_contact(scenario, settings)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    load_after = os.getloadavg()
    row = {
        "force_target_g": force,
        "angle_deg": angle,
        "kappa_kpa": scenario.mechanics.bulk_modulus_kpa,
        "overrides": overrides,
        **result.summary(),
        "force_error_pct": 100 * (result.force_g - force) / force,
        "penetration_pct": 100 * result.penetration_ratio,
        "push_mm": result.push_distance * 1e3,
        "wall_s": wall,
        "cpu_s": cpu,
        "mesh_s": solver.mesh_time_s,
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "load_before": load_before,
        "load_after": load_after,
    }
    if vtk:
        from rfasim.report.contact_output import contact_figure, write_contact_vtk

        base = Path(f"{vtk}_{force:g}g_{angle:g}deg")
        row["vtk"] = str(write_contact_vtk(result, base))
        row["png"] = str(contact_figure(result, base.with_suffix(".png")))
    return row


def markdown(row: dict) -> str:
    settings = ", ".join(f"{k}={v}" for k, v in row["overrides"].items()) or "default"
    if row["kappa_kpa"] != 500.0:
        settings += f", κ={row['kappa_kpa']:g} kPa"
    lb, la = row["load_before"], row["load_after"]
    return (
        f"| {row['force_target_g']:g} | {row['angle_deg']:g}° | {settings} | {row['ndof']} | {row['force_error_pct']:+.3f} | "
        f"{row['indentation_mm']:.3f} | {row['contact_area_mm2']:.2f} | {row['penetration_pct']:.2f} | "
        f"{row['newton_iterations']} | {row['wall_s']:.1f} | {row['cpu_s']:.1f} | {row['peak_rss_mib']:.0f} | "
        f"{lb[0]:.1f} / {la[0]:.1f} |"
    )


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--force", type=float, nargs="+", default=[10.0], help="target contact force(s) [g]")
    parser.add_argument("--angle", type=float, nargs="+", default=[0.0], help="catheter angle(s) [deg]")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="a ContactSettings override")
    parser.add_argument("--kappa-factor", type=float, default=1.0, help="bulk modulus κ = factor × 500 kPa")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--vtk", default=None, help="also write <VTK>_<F>g_<angle>deg.vtu/.png")
    parser.add_argument("--json", default=None, help="append each case's numbers to this JSON-lines file")
    parser.add_argument("--single", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    overrides = {key: _value(value) for key, value in (item.split("=", 1) for item in args.set)}
    if args.single:
        print(json.dumps(run_case(args.force[0], args.angle[0], overrides, args.kappa_factor, args.threads, args.vtk)))
        return
    print(HEADER, flush=True)
    for force in args.force:
        for angle in args.angle:
            command = [sys.executable, __file__, "--single", "--force", str(force), "--angle", str(angle),
                       "--kappa-factor", str(args.kappa_factor), "--threads", str(args.threads)]
            command += [f"--set={item}" for item in args.set]
            if args.vtk:
                command += ["--vtk", args.vtk]
            try:
                row = run_in_fresh_process(command)
            except CaseFailed as error:
                print(f"| {force:g} | {angle:g}° | FAILED: {error} |", flush=True)
                continue
            print(markdown(row), flush=True)
            append_json_line(args.json, row)


if __name__ == "__main__":
    main(sys.argv[1:])
