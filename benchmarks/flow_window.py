"""The time-mean flow's averaging window and the lesion, beside the mesh's own noise (issue 16).

    python benchmarks/flow_window.py --out results/flow-window --windows 1 2 --cases 10/0 19.99/60 20.01/60
    python benchmarks/flow_window.py --out results/flow-window --windows 0 4 8 --cases 20.01/60

Every case (FORCE/ANGLE, g and degrees) is run with fixed [flow] windows from the uniform start:
the defaults' ``steps``, ``average_steps``, ``phase_steps``, ``phase_average_steps`` multiplied by
each of ``--windows``, the time step unchanged, no development steps and no settling rule (window
1 averages the first phase over 40–80 ms, window 2 over 80–160 ms); window 0 is the scenario's
own [flow] (development steps, then the window that moves on until it is settled).
A force moved by 0.01 g changes the indentation by ~0.03 % and V, by the study's force effect
(~7 mm³ per g at 60°), by ~0.03 %, but gives netgen another mesh of the preset, so two such cases at one window
show the spread between meshes, and one case across windows shows what the window alone does.

The cases run as dask tasks (:func:`rfasim.study.run_case`, one thread each) into OUT/cases/<key>/,
like a study's, and a rerun reuses finished ones; OUT/flow_window.json keeps every invocation's
runs with the source fingerprint they were computed with. Prints a Markdown table and writes
OUT/flow_window.json and OUT/flow_window_temperature.png: the differences of the temperature at
RF off on the xz-plane between two meshes and between consecutive windows.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from rfasim.atomic import write_text
from rfasim.config import build_scenario
from rfasim.provenance import source_fingerprint
from rfasim.study import case_folder, dask_client, run_case, study_from_data
from rfasim.study.case import PLANE_FILE

WINDOW_FIELDS = ("steps", "average_steps", "phase_steps", "phase_average_steps")
#: two forces at most this far apart (relative) are two meshes of one case, not two cases
MESH_PAIR_FORCE_STEP = 0.01


def parse_case(text: str) -> tuple[float, float]:
    force, angle = text.split("/")
    return float(force), float(angle)


def flow_table(window: int) -> dict[str, int | float]:
    """The [flow] table of fixed windows, every default window length multiplied by ``window``
    (0: none, the scenario's defaults)."""
    if window == 0:
        return {}
    flow = build_scenario().flow
    lengths = {name: window * getattr(flow, name) for name in WINDOW_FIELDS}
    return lengths | {"development_steps": 0, "settle_tolerance": 0.0, "max_steps": lengths["steps"],
                      "phase_max_steps": lengths["phase_steps"]}


def case_of(force: float, angle: float, window: int, resolution: str | None):
    """The study case for one force, angle and window (the same JSON, so the same key, as a study file would give)."""
    table = flow_table(window)
    data = {"study": {"forces_g": [force], "angles_deg": [angle]}} | ({"base": {"flow": table}} if table else {})
    return study_from_data(data, resolution).cases[0]


def window_label(window: int) -> str:
    return "settled" if window == 0 else f"×{window}"


def identity(run: dict) -> tuple[float, float, int]:
    return run["force_g"], run["angle_deg"], run["window"]


def temperature_panels(runs: list[dict], out: Path) -> Path | None:
    """Differences of T at RF off on the xz-plane: two meshes of one case (forces within
    MESH_PAIR_FORCE_STEP) at the smallest window, and every case between consecutive windows
    (None: no two runs to compare)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rfasim.atomic import atomic_write
    from rfasim.report.figures import draw_catheter

    def plane(run):
        with np.load(case_folder(out, run["key"]) / PLANE_FILE) as data:
            return {name: data[name] for name in data.files}

    pairs = []
    smallest = min((run["window"] for run in runs), default=1)
    for angle in sorted({run["angle_deg"] for run in runs}):
        meshes = sorted((r for r in runs if r["angle_deg"] == angle and r["window"] == smallest), key=lambda r: r["force_g"])
        pairs += [(a, b, f"{b['force_g']:g} g − {a['force_g']:g} g (two meshes), {angle:g}°, window {window_label(smallest)}")
                  for a, b in zip(meshes, meshes[1:]) if b["force_g"] - a["force_g"] <= MESH_PAIR_FORCE_STEP * a["force_g"]]
    for force, angle in sorted({(r["force_g"], r["angle_deg"]) for r in runs}):
        same = sorted((r for r in runs if (r["force_g"], r["angle_deg"]) == (force, angle)), key=lambda r: r["window"])
        pairs += [(a, b, f"window {window_label(b['window'])} − {window_label(a['window'])}, {force:g} g / {angle:g}°") for a, b in zip(same, same[1:])]
    if not pairs:
        return None
    columns = min(3, len(pairs))
    rows = -(-len(pairs) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(5.2 * columns, 4.2 * rows), squeeze=False)
    for ax, (a, b, title) in zip(axes.flat, pairs):
        first, second = plane(a), plane(b)
        difference = second["temperature_c"] - first["temperature_c"]
        limit = float(np.nanpercentile(np.abs(difference), 99.5)) or 1.0
        image = ax.pcolormesh(first["x_mm"], first["z_mm"], difference, cmap="RdBu_r", vmin=-limit, vmax=limit, shading="auto")
        fig.colorbar(image, ax=ax, label="ΔT at RF off [K]")
        draw_catheter(ax, first)
        for sampled, style in ((first, "-"), (second, "--")):
            ax.contour(sampled["x_mm"], sampled["z_mm"], sampled["lesion_field"], levels=[float(sampled["lesion_threshold"])],
                       colors="g", linewidths=0.8, linestyles=style)
        ax.set_title(title, fontsize=8)
    for ax in list(axes.flat)[len(pairs):]:
        ax.set_axis_off()
    fig.tight_layout()
    path = out / "flow_window_temperature.png"
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=100, format="png"))
    plt.close(fig)
    return path


def markdown(runs: list[dict]) -> str:
    lines = ["| case | mesh elements | flow window | D [mm] | W [mm] | V [mm³] | 50 °C V [mm³] | V against ×1 | flow stage [s] |",
             "|---|---|---|---|---|---|---|---|---|"]
    for run in sorted(runs, key=identity):
        s = run["summary"]
        base = next((r for r in runs if identity(r) == (run["force_g"], run["angle_deg"], 1)), None)
        change = f"{100 * (s['volume_mm3'] / base['summary']['volume_mm3'] - 1):+.1f} %" if base and base is not run else "—"
        flow = next(stage["wall_time_s"] for stage in s["stages"] if stage["stage"] == "flow")
        lines.append(f"| {run['force_g']:g} g / {run['angle_deg']:g}° | {s['mesh_elements']} | {window_label(run['window'])} | {s['depth_mm']:.3f} | "
                     f"{s['width_mm']:.3f} | {s['volume_mm3']:.1f} | {s['isotherm50_volume_mm3']:.1f} | {change} | {flow:.0f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--windows", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--cases", type=parse_case, nargs="+", default=[(10.0, 0.0), (19.99, 60.0), (20.01, 60.0)])
    parser.add_argument("--resolution", default=None)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    out = args.out.absolute()
    wanted = [(force, angle, window, case_of(force, angle, window, args.resolution))
              for window in args.windows for force, angle in args.cases]
    with dask_client(args.workers) as client:
        futures = [client.submit(run_case, case.scenario_json, str(case_folder(out, case.key)), 1, key=f"flow-window-{case.key}", pure=False)
                   for *_, case in wanted]
        results = client.gather(futures)
    runs = []
    for (force, angle, window, case), result in zip(wanted, results):
        if result["status"] != "ok":
            raise SystemExit(f"{force:g} g / {angle:g}°, window {window_label(window)}: {result['error']}")
        runs.append({"force_g": force, "angle_deg": angle, "window": window, "key": case.key, "source": source_fingerprint(), "summary": result["summary"]})
    record = out / "flow_window.json"  # the runs of earlier invocations (other windows or cases, or older code) stay
    if record.is_file():
        runs = list(({identity(r): r for r in json.loads(record.read_text())} | {identity(r): r for r in runs}).values())
    write_text(record, json.dumps(runs, indent=2))
    print(markdown(runs))
    figure = temperature_panels(runs, out)
    if figure is not None:
        print(f"figure: {figure}")


if __name__ == "__main__":
    main()
