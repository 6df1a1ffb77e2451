"""How the first irrigation phase's flow develops near the tip, from one long trajectory (issue 16).

    python benchmarks/flow_probes.py --out results/flow-probes --case 20.01/60 --steps 640

Runs the contact and deformed-mesh stages of one case (FORCE/ANGLE, g and degrees; the same
scenario, so the same mesh, as benchmarks/flow_window.py's case) and then only the first flow phase
(the RF irrigation rate) for ``--steps`` steps of the default Δt, with the flow probes
(:mod:`rfasim.physics.flow.probes`: the mean velocity in the 5 mm ball around the tip and in the 1 mm
fluid layer above the tissue upstream and downstream of it) at every step. Writes
OUT/flow_probes_<force>g_<angle>deg_<outflow>.csv (as a run's flow_probes.csv) and .png: the probes against time, and the mean of each
window [T/2, T] that the flow_window factors ×1, ×2, ×4, … average over (T = 80 ms × factor).
Prints those window means as a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import ngsolve as ng
import numpy as np

from flow_window import case_of, parse_case
from rfasim.atomic import atomic_write, write_text
from rfasim.config import build_scenario
from rfasim.pipeline import StageLog, configure
from rfasim.report.summary import flow_probes_csv


def window_means(series: dict[str, list[float]], first_window_s: float) -> list[tuple[int, dict[str, float]]]:
    """(factor, probe → mean over [T/2, T]) for T = first_window_s × 1, 2, 4, … within the series."""
    times = np.array(series["time_s"])
    rows = []
    factor = 1
    while factor * first_window_s <= times[-1] * (1 + 1e-9):
        end = factor * first_window_s
        inside = (times > end / 2 * (1 + 1e-9)) & (times <= end * (1 + 1e-9))
        rows.append((factor, {name: float(np.mean(np.array(values)[inside])) for name, values in series.items() if name != "time_s"}))
        factor *= 2
    return rows


def figure(series: dict[str, list[float]], means, first_window_s: float, title: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    regions = sorted({name.rsplit("_", 1)[0] for name in series if name != "time_s"})
    fig, axes = plt.subplots(len(regions), 1, figsize=(8, 2.6 * len(regions)), sharex=True, squeeze=False)
    t_ms = 1e3 * np.array(series["time_s"])
    for ax, region in zip(axes[:, 0], regions):
        for component, colour in (("ux", "C0"), ("uy", "C1"), ("uz", "C2")):
            name = f"{region}_{component}"
            ax.plot(t_ms, series[name], colour, lw=0.8, label=component)
            for factor, mean in means:
                end = 1e3 * factor * first_window_s
                ax.plot([end / 2, end], [mean[name]] * 2, colour, lw=2.2, alpha=0.6)
        ax.set_ylabel(f"{region}: mean u [m/s]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8, ncol=3)
    axes[0, 0].set_title(title, fontsize=9)
    axes[-1, 0].set_xlabel("time from the uniform start [ms] (thick: the mean over each window [T/2, T])")
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=100, format="png"))
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--case", type=parse_case, default=(20.01, 60.0))
    parser.add_argument("--steps", type=int, default=640)
    parser.add_argument("--resolution", default=None)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--outflow", default=None, help="[flow] outflow (default: the scenario's)")
    args = parser.parse_args()
    force, angle = args.case
    defaults = build_scenario().flow
    case = case_of(force, angle, 1, args.resolution)
    data = json.loads(case.scenario_json)
    data["flow"] = data.get("flow", {}) | {"steps": args.steps, "average_steps": args.steps // 2, "max_steps": args.steps,
                                          "development_steps": 0, "settle_tolerance": 0.0} | ({"outflow": args.outflow} if args.outflow else {})
    scenario = build_scenario(data)
    ng.SetNumThreads(args.threads)
    started = time.perf_counter()
    with ng.TaskManager():
        configuration = configure(scenario, StageLog(), rates=[scenario.flow.irrigation_rf_ml_min])
    field = next(iter(configuration.flow.values()))
    first_window_s = defaults.steps * defaults.time_step_s
    means = window_means(field.probes, first_window_s)
    stem = f"flow_probes_{force:g}g_{angle:g}deg_{scenario.flow.outflow}"
    args.out.mkdir(parents=True, exist_ok=True)
    write_text(args.out / f"{stem}.csv", flow_probes_csv(configuration.flow))
    names = [name for name in field.probes if name != "time_s"]
    title = (f"{force:g} g / {angle:g}°, {scenario.flow.irrigation_rf_ml_min:g} mL/min, Δt = {1e3 * scenario.flow.time_step_s:g} ms, "
             f"{field.diagnostics['velocity_dofs']:.0f} dofs")
    figure(field.probes, means, first_window_s, title, args.out / f"{stem}.png")
    print(f"{stem}: {time.perf_counter() - started:.0f} s, flow {field.diagnostics['wall_time_s']:.0f} s")
    print("| window | averaged over [ms] | " + " | ".join(names) + " |")
    print("|---|---|" + "---|" * len(names))
    for factor, mean in means:
        end = 1e3 * factor * first_window_s
        print(f"| ×{factor} | {end / 2:g}–{end:g} | " + " | ".join(f"{mean[name]:.4f}" for name in names) + " |")


if __name__ == "__main__":
    main()
