"""Writes a run's output folder atomically: everything goes to a hidden sibling folder that
replaces ``out`` only once complete, so a failed run leaves nothing half-written."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

from rfasim.atomic import current_umask
from rfasim.config import scenario_to_json
from rfasim.pipeline import RunResult
from rfasim.report import figures
from rfasim.report.contact_output import contact_figure, write_contact_vtk
from rfasim.report.fields import flow_fields, plane_flow, snapshot_fields, write_field_series, write_vtk
from rfasim.report.summary import flow_probes_csv, summary, timeseries_csv, timeseries_rows


def checkpoint_folder(out: Path) -> Path:
    """Where a run writing to ``out`` keeps its restart files (beside ``out``, since ``out``
    itself appears only when the run is complete)."""
    out = Path(out).absolute()
    return out.parent / f".{out.name}.checkpoint"


class OutputError(ValueError):
    """The output folder cannot be written."""


def check_writable(out: Path) -> None:
    """Fail early (before any computation) if ``out`` could not be created or replaced."""
    out = Path(out).absolute()
    if out.exists() and not out.is_dir():
        raise OutputError(f"output path exists and is not a folder: {out}")
    ancestor = out.parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputError(f"cannot create output folder {out}: {ancestor} is not a folder")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise OutputError(f"output folder is not writable: {out}")
    if out.exists() and not os.access(out, os.W_OK | os.X_OK):
        raise OutputError(f"output folder is not writable: {out}")
    # permissions do not tell everything (a read-only or virtual file system, or root, for whom
    # os.access says yes): create and remove a probe folder where the first new folder would go
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".rfasim-probe-", dir=ancestor))
    except OSError as error:
        raise OutputError(f"cannot create output folder {out}: {error.strerror or error}") from None


def _write_contents(run: RunResult, folder: Path) -> dict:
    data = summary(run)
    (folder / "summary.json").write_text(json.dumps(data, indent=2))
    (folder / "config.json").write_text(scenario_to_json(run.scenario))
    (folder / "timeseries.csv").write_text(timeseries_csv(run))
    et = run.electrothermal
    rf_off, final = snapshot_fields(run, et.rf_off), snapshot_fields(run, et.final)
    write_vtk(run.mesh, rf_off, folder / "rf_off")
    write_vtk(run.mesh, final, folder / "final")
    write_field_series(run, folder)
    planar = {
        "temperature_c": rf_off["temperature_c"],
        "electric_field_v_per_m": rf_off["electric_field_v_per_m"],
        "lesion_field": final["lesion_field"],
    }
    if run.flow:
        write_vtk(run.mesh, flow_fields(run), folder / "flow")
        probes = flow_probes_csv(run.flow)
        if probes is not None:
            (folder / "flow_probes.csv").write_text(probes)
    velocity, starts = plane_flow(run)
    planar |= velocity
    if run.contact is not None:
        write_contact_vtk(run.contact, folder / "contact")
        contact_figure(run.contact, folder / "contact_patch.png")
    sampled = figures.sample_plane(run.mesh, planar)
    angle = run.scenario.placement.signed_angle_deg
    figures.temperature_figure(
        sampled, run.scenario.lesion.threshold,
        f"T at RF off (t = {et.rf_off.time:.0f} s), final lesion (white), 50 °C isotherm (cyan); tilt {angle:g}°",
        folder / "temperature_lesion.png", streamline_starts_mm=starts,
    )
    figures.field_figure(sampled, f"|E| at RF off; tilt {angle:g}°", folder / "electric_field.png")
    figures.timeseries_figure(timeseries_rows(run), et.initial_impedance, et.rf_end_s, folder / "timeseries.png")
    figures.ledger_figure(et.timeseries, et.rf_end_s, folder / "energy_ledger.png")
    return data


def write_run(run: RunResult, out: Path) -> dict:
    """Write all outputs to ``out`` (replacing it) and return the summary."""
    out = Path(out).absolute()
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.partial-"))
    staging.chmod(0o777 & ~current_umask())  # mkdtemp makes it private; the result is an ordinary folder
    try:
        data = _write_contents(run, staging)
        if out.exists():
            retired = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.old-"))
            os.replace(out, retired / out.name)
            os.replace(staging, out)
            shutil.rmtree(retired)
        else:
            os.replace(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return data
