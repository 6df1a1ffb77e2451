"""One case of a study, as a dask task runs it on a worker: the pipeline, the outputs, the
plane samples for the panels, and a folder that appears complete or not at all."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from rfasim.config import ConfigError, build_scenario, scenario_to_json

#: dask event topic on which running cases report their progress
PROGRESS_TOPIC = "rfasim-study-progress"
#: the file in each case folder with the sampled xz-plane fields
PLANE_FILE = "plane.npz"
#: files that make a case folder complete (write_run writes the first two; the task adds the plane)
CASE_FILES = ("summary.json", "config.json", PLANE_FILE)
#: grid spacing of the stored plane samples [mm] (the report figures use 0.05 mm)
PLANE_STEP_MM = 0.1
#: half-width [mm] of the top view of the surface damage in the Fig. 3 panel
SURFACE_HALF_WIDTH_MM = 6.0


def case_folder(out: Path, key: str) -> Path:
    return Path(out).absolute() / "cases" / key


def is_complete(folder: Path, scenario_json: str) -> bool:
    """A finished case of exactly this config (the folder only ever appears complete)."""
    folder = Path(folder)
    if not all((folder / name).is_file() for name in CASE_FILES):
        return False
    try:
        return json.loads((folder / "config.json").read_text()) == json.loads(scenario_json)
    except (OSError, ValueError):
        return False


def sample_case_plane(run) -> dict[str, np.ndarray]:
    """What the panels draw of one case: |E| and T at RF off, the final lesion quantity and the RF
    phase's in-plane velocity on the xz-plane (lab frame: a moved mesh is sampled at the base
    points its motion carries there), the saline streamline starts, and the top view of the
    surface damage in reference coordinates."""
    from rfasim.report.fields import plane_flow, snapshot_fields, surface_lesion_map
    from rfasim.report.figures import sample_plane

    et = run.electrothermal
    rf_off, final = snapshot_fields(run, et.rf_off), snapshot_fields(run, et.final)
    velocity, starts = plane_flow(run)
    fields = {
        "temperature_c": rf_off["temperature_c"],
        "electric_field_v_per_m": rf_off["electric_field_v_per_m"],
        "lesion_field": final["lesion_field"],
    } | velocity
    sampled = sample_plane(run.mesh, fields, step_mm=PLANE_STEP_MM)
    sampled |= surface_lesion_map(run, SURFACE_HALF_WIDTH_MM, PLANE_STEP_MM)
    arrays = {name: np.asarray(values, dtype=np.float32) for name, values in sampled.items()}
    if starts is not None:
        arrays["streamline_starts_mm"] = np.asarray(starts, dtype=np.float32)
    arrays["lesion_threshold"] = np.array(run.scenario.lesion.threshold)
    arrays["rf_off_time_s"] = np.array(et.rf_off.time)
    return arrays


def _store(run, folder: Path) -> dict:
    """write_run plus the plane samples, then move the complete folder into place."""
    from rfasim.report.writer import write_run

    folder.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}.partial-"))
    try:
        built = staging / folder.name
        data = write_run(run, built)
        np.savez_compressed(built / PLANE_FILE, **sample_case_plane(run))
        if folder.exists():  # an incomplete or stale leftover: complete ones are never recomputed
            os.replace(folder, staging / "replaced")
        os.replace(built, folder)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return data


def _reporter(key: str) -> Callable[..., None]:
    """Send progress events to the client when running inside a dask worker (else do nothing)."""
    try:
        from distributed import get_worker

        worker = get_worker()
    except (ImportError, ValueError):
        return lambda **_: None
    last = [0.0]

    def report(force: bool = False, **message: Any) -> None:
        now = time.monotonic()
        if force or now - last[0] >= 0.5:
            last[0] = now
            worker.log_event(PROGRESS_TOPIC, {"key": key, **message})

    return report


def run_case(scenario_json: str, folder: str, threads: int = 1) -> dict:
    """The dask task: simulate one case into ``folder`` unless it is already complete.

    Returns ``{"status": "ok", "computed": bool, "summary": {...}}`` or ``{"status": "failed",
    "error": "..."}``; never raises for a failing case."""
    path = Path(folder)
    if is_complete(path, scenario_json):  # also after a reschedule: never compute a finished case twice
        return {"status": "ok", "computed": False, "summary": json.loads((path / "summary.json").read_text())}
    from rfasim.pipeline import run_scenario

    report = _reporter(path.name)
    started = time.perf_counter()
    try:
        scenario = build_scenario(json.loads(scenario_json))
        if scenario_to_json(scenario) != scenario_json:
            raise ConfigError("the case config does not round-trip through JSON")
        report(force=True, phase="meshing")

        def on_step(t: float, t_end: float) -> None:
            report(force=t >= t_end, phase="electro-thermal", t=t, t_end=t_end)

        run = run_scenario(scenario, on_step, threads=threads)
        report(force=True, phase="writing")
        data = _store(run, path)
    except Exception as error:  # noqa: BLE001 - a failing case is a result, not a crash of the study
        report(force=True, phase="failed")
        return {"status": "failed", "error": f"{type(error).__name__}: {error}", "wall_time_s": time.perf_counter() - started}
    return {"status": "ok", "computed": True, "summary": data}
