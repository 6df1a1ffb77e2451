"""Wall time and peak memory per pipeline stage at each mesh resolution.

Runs `rfasim run --resolution R` for each preset in a fresh process (so peak memory is per run)
and prints a markdown table for BENCHMARKS.md. Usage:

    .venv/bin/python benchmarks/stages.py [coarse medium fine]
"""

from __future__ import annotations

import json
import platform
import subprocess
import sys
import tempfile
import time
from datetime import date
from pathlib import Path

RFASIM = Path(sys.executable).with_name("rfasim")


def measure(resolution: str) -> dict:
    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder) / "out"
        start = time.perf_counter()
        subprocess.run([str(RFASIM), "run", "--resolution", resolution, "--out", str(out)], check=True, capture_output=True)
        wall = time.perf_counter() - start
        summary = json.loads((out / "summary.json").read_text())
    return {"resolution": resolution, "process_wall_s": wall, **summary}


def table(rows: list[dict]) -> str:
    lines = [
        "| resolution | elements | dofs | stage | wall time [s] | peak RSS after stage [MiB] |",
        "|---|---|---|---|---|---|",
    ]
    for row in rows:
        for stage in row["stages"]:
            lines.append(
                f"| {row['resolution']} | {row['mesh_elements']} | {row['dofs']} | {stage['stage']} | "
                f"{stage['wall_time_s']:.1f} | {stage['peak_memory_mib']:.0f} |"
            )
        lines.append(f"| {row['resolution']} | | | **whole `rfasim run` process** | **{row['process_wall_s']:.1f}** | |")
    return "\n".join(lines)


def main(resolutions: list[str]) -> None:
    rows = [measure(r) for r in resolutions]
    print(f"{date.today()} · {platform.processor() or platform.machine()} · {platform.python_version()}\n")
    print(table(rows))
    print("\n| resolution | D [mm] | W [mm] | V [mm³] | isotherm D | isotherm W | isotherm V | R_sys(0) [Ω] |")
    print("|---|---|---|---|---|---|---|---|")
    for row in rows:
        print(
            f"| {row['resolution']} | {row['depth_mm']:.2f} | {row['width_mm']:.2f} | {row['volume_mm3']:.1f} | "
            f"{row['isotherm50_depth_mm']:.2f} | {row['isotherm50_width_mm']:.2f} | {row['isotherm50_volume_mm3']:.1f} | "
            f"{row['initial_impedance_ohm']:.1f} |"
        )


if __name__ == "__main__":
    main(sys.argv[1:] or ["coarse", "medium", "fine"])
