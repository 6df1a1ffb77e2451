"""Command-line interface: ``rfasim run``, ``config``, ``calibrate``, ``study``, ``validate``."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path
from typing import Any, Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from rfasim.config import ConfigError, load_scenario, scenario_to_json, scenario_to_toml
from rfasim.cli_support import EXIT_SOLVER_FAILURE, Resolution, fail
from rfasim.config.schema import Scenario
from rfasim.physics.checkpoint import CheckpointStore
from rfasim.study import study_command
from rfasim.threads import FALLBACK_THREADS, THREADS_ENV
from rfasim.verification.report import validate_command

app = typer.Typer(add_completion=False, no_args_is_help=True, help="rfasim: cardiac RF ablation simulator.")
console = Console(stderr=True)

def overrides_from_flags(
    force: float | None, angle: float | None, power: float | None, duration: float | None,
    resolution: Resolution | None, tilt_direction: str | None = None, protocol: str | None = None,
) -> dict[str, Any]:
    """CLI flags (user units) as a nested override of the scenario."""
    flags = {
        ("protocol", "preset"): protocol,
        ("placement", "contact_force_g"): force,
        ("placement", "angle_deg"): angle,
        ("placement", "tilt_direction"): tilt_direction,
        ("protocol", "power_w"): power,
        ("protocol", "rf_duration_s"): duration,
        ("mesh", "resolution"): resolution.value if resolution else None,
    }
    nested: dict[str, dict[str, Any]] = {}
    for (section, key), value in flags.items():
        if value is not None:
            nested.setdefault(section, {})[key] = value
    return nested


def resolve(scenario_file: Path | None, overrides: dict[str, Any]) -> Scenario:
    try:
        return load_scenario(scenario_file, overrides)
    except ConfigError as error:
        fail(str(error))


ScenarioArg = typer.Argument(None, help="scenario TOML file (default: the built-in scenario)", show_default=False)
ResolutionOpt = typer.Option(None, "--resolution", help="mesh preset")


@app.command()
def run(
    scenario_file: Optional[Path] = ScenarioArg,
    force: Optional[float] = typer.Option(None, "--force", help="contact force [g]"),
    angle: Optional[float] = typer.Option(None, "--angle", help="tilt from the vertical [deg], 0–90"),
    tilt_direction: Optional[str] = typer.Option(None, "--tilt-direction", help="downstream (+x) or upstream (−x)"),
    power: Optional[float] = typer.Option(None, "--power", help="RF power [W]"),
    duration: Optional[float] = typer.Option(None, "--duration", help="RF duration [s]"),
    protocol: Optional[str] = typer.Option(
        None, "--protocol", help="protocol preset: paper (30 W / 30 s), hpsd (50 W / 10 s), vhpsd (90 W / 4 s, "
        "temperature-controlled); docs/protocols.md",
    ),
    resolution: Optional[Resolution] = ResolutionOpt,
    out: Path = typer.Option(Path("results/run"), "--out", help="output folder (replaced atomically)"),
    resume: Optional[Path] = typer.Option(
        None, "--resume", help="continue the killed run whose output folder was DIR, from its last checkpoint"
    ),
    threads: int = typer.Option(FALLBACK_THREADS, "--threads", min=1, envvar=THREADS_ENV, help="NGSolve TaskManager threads"),
) -> None:
    """Simulate one ablation and write summary, config, time series, VTK and figures to OUT."""
    from rfasim.report.writer import OutputError, check_writable, checkpoint_folder

    flags = overrides_from_flags(force, angle, power, duration, resolution, tilt_direction, protocol)
    if resume is not None:
        if scenario_file is not None or flags:
            fail("--resume takes the scenario from the checkpoint: give no scenario file or physics flags")
        out, restart = resume, checkpoint_folder(resume)
        if not (restart / CheckpointStore.FILE).exists():
            fail(f"no checkpoint to resume for {resume} (looked in {restart})")
        scenario = resolve(None, json.loads((restart / "config.json").read_text()))
    else:
        scenario = resolve(scenario_file, flags)
        restart = checkpoint_folder(out)
    try:
        check_writable(out)
    except OutputError as error:
        fail(str(error))
    if resume is None:
        shutil.rmtree(restart, ignore_errors=True)
        try:
            restart.mkdir(parents=True)
            (restart / "config.json").write_text(scenario_to_json(scenario))
        except OSError as error:
            shutil.rmtree(restart, ignore_errors=True)
            fail(f"cannot write the checkpoint folder {restart}: {error.strerror or error}")
    from rfasim.pipeline import STAGE_FAILURES, failure_line, run_scenario
    from rfasim.report.summary import human_summary
    from rfasim.report.writer import write_run

    with Progress(
        TextColumn("[progress.description]{task.description}"), BarColumn(), TextColumn("{task.completed:.1f}/{task.total:.0f} s simulated"),
        TimeElapsedColumn(), TimeRemainingColumn(), console=console, transient=False,
    ) as progress:
        task = progress.add_task("starting", total=scenario.protocol.rf_duration_s + scenario.protocol.relaxation_s)

        def on_stage(name: str) -> None:
            progress.update(task, description=name)
            if not console.is_terminal:
                print(f"rfasim: stage {name}", file=sys.stderr, flush=True)

        reported = [0.0]

        def on_step(t: float, t_end: float) -> None:
            progress.update(task, completed=t, total=t_end, description="electro-thermal")
            if not console.is_terminal and t >= reported[0] + 0.1 * t_end - 1e-9:
                reported[0] = t  # a log file gets a plain line every 10 % of simulated time
                print(f"rfasim: simulated {t:.1f}/{t_end:.0f} s", file=sys.stderr, flush=True)

        try:
            result = run_scenario(scenario, on_step, threads=threads, checkpoint_folder=restart, resume=resume is not None,
                                  on_stage=on_stage)
        except STAGE_FAILURES as error:
            shutil.rmtree(restart, ignore_errors=True)
            fail(failure_line(error, "no lesion reported"), EXIT_SOLVER_FAILURE)
    data = write_run(result, out)
    shutil.rmtree(restart, ignore_errors=True)
    print(human_summary(data))
    print(f"outputs in {out}")


@app.command()
def config(scenario_file: Optional[Path] = ScenarioArg) -> None:
    """Print the full (default or resolved) scenario as TOML with units and sources."""
    print(scenario_to_toml(resolve(scenario_file, {})), end="")


@app.command()
def calibrate(
    scenario_file: Optional[Path] = ScenarioArg,
    resolution: Optional[Resolution] = ResolutionOpt,
    threads: int = typer.Option(FALLBACK_THREADS, "--threads", min=1, envvar=THREADS_ENV, help="NGSolve TaskManager threads"),
    cell_death: bool = typer.Option(
        False, "--cell-death", help="fit the paper-10g0 profile's k₁ offset on the calibration case's lesion instead "
        "(runs that whole case once and replays it: ~25 min at medium)",
    ),
) -> None:
    """Find the Robin resistance R that gives R_sys = target at body temperature in the scenario's
    calibration case (its placement moved to electrical.calibration_contact_force_g and
    calibration_angle_deg; the contact-deformed tissue with placement.method = mechanics); with
    --cell-death, the one cell-death scalar instead (docs/calibration.md)."""
    import ngsolve as ng

    from rfasim.physics.calibration import calibrate_on_mesh, calibration_scenario
    from rfasim.pipeline import StageLog, configure

    scenario = calibration_scenario(resolve(scenario_file, overrides_from_flags(None, None, None, None, resolution)))
    if cell_death:
        _calibrate_cell_death(scenario, threads)
        return
    ng.SetNumThreads(threads)
    with ng.TaskManager():
        mesh = configure(scenario, StageLog(), flow=False).meshed.mesh
        resistance, achieved = calibrate_on_mesh(mesh, scenario)
    print(f"external_resistance_ohm_m2 = {resistance:.6g}  # R_sys = {achieved:.3f} Ω at {scenario.mesh.resolution} resolution")


def _calibrate_cell_death(scenario: Scenario, threads: int) -> None:
    """Run the calibration case once and fit the k₁ offset by replays of its temperature history."""
    from rfasim.physics.calibration import fit_forward_offset
    from rfasim.pipeline import STAGE_FAILURES, failure_line, run_scenario

    def log(message: str) -> None:
        print(f"rfasim: {message}", file=sys.stderr, flush=True)

    try:
        result = run_scenario(scenario, threads=threads, on_stage=lambda name: log(f"stage {name}"))
    except STAGE_FAILURES as error:
        fail(failure_line(error, "nothing calibrated"), EXIT_SOLVER_FAILURE)

    def surface(lesion: dict[str, float]) -> str:
        return f"surface lesion {lesion['surface_width_mm']:.2f} × {lesion['surface_length_mm']:.2f} mm"

    def on_trial(offset: float, lesion: dict[str, float]) -> None:
        log(f"offset {offset:+.3f} K: D {lesion['depth_mm']:.3f} mm, W {lesion['width_mm']:.3f} mm, V {lesion['volume_mm3']:.2f} mm³, "
            f"{surface(lesion)}")

    literature = result.lesion.by_profile["literature"].to_mm()
    fit = fit_forward_offset(scenario, result.solver.tissue, result.electrothermal, literature, on_trial=on_trial)
    for label, lesion in (("literature", fit.literature), ("paper-10g0", fit.calibrated)):
        errors = fit.relative_errors(lesion)
        print(f"# {label}: " + ", ".join(f"{key} {lesion[key]:.3f} ({100 * errors[key]:+.1f} %)" for key in fit.targets)
              + f", {surface(lesion)}")
    print(f"calibrated_forward_offset_c = {fit.offset_k:.2f}  # [cell_death], {scenario.mesh.resolution} resolution")


app.command("study")(study_command)
app.command("validate")(validate_command)

if __name__ == "__main__":
    app()
