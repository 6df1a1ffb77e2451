"""``rfasim study``: the command, with rich progress per case."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any, Optional

import typer

from rfasim.cli_support import Resolution, fail
from rfasim.config import ConfigError
from rfasim.study.spec import Case, Study, load_study
from rfasim.study.engine import StudyProgress, run_study

EXIT_CASES_FAILED = 3


class RichProgress(StudyProgress):
    """An overall bar (fed by as_completed) and one bar per case (fed by the workers' events)."""

    def __init__(self, progress, console) -> None:
        self.progress, self.console = progress, console
        self.tasks: dict[str, Any] = {}
        self.labels: dict[str, str] = {}
        self.totals: dict[str, float] = {}
        self.overall = None
        self.finished = 0

    def start(self, study: Study, cached: set[str]) -> None:
        self.total = len(study.cases)
        self.overall = self.progress.add_task(f"study ({len(cached)} of {self.total} reused)", total=self.total, unit="cases")
        for case in study.cases:
            simulated = case.scenario.protocol.rf_duration_s + case.scenario.protocol.relaxation_s
            self.labels[case.key] = case.label
            self.totals[case.key] = simulated
            self.tasks[case.key] = self.progress.add_task(f"  {case.label}: queued", total=simulated, unit="s")

    def case_event(self, key: str, message: dict) -> None:
        task = self.tasks.get(key)
        if task is None:
            return
        label = self.labels[key]
        if "t" in message:
            self.totals[key] = message["t_end"]
            self.progress.update(task, completed=message["t"], total=message["t_end"], description=f"  {label}: {message['phase']}")
        else:
            self.progress.update(task, description=f"  {label}: {message.get('phase', '')}")

    def case_done(self, case: Case, row: dict) -> None:
        task = self.tasks[case.key]
        self.finished += 1
        state = "failed" if row["status"] == "failed" else ("done" if row.get("computed") else "reused")
        self.progress.update(task, completed=self.totals[case.key], description=f"  {case.label}: {state}")
        self.progress.advance(self.overall)
        detail = f": {row['error']}" if row["status"] == "failed" else (
            f": D {row['depth_mm']:.2f} mm, W {row['width_mm']:.2f} mm, V {row['volume_mm3']:.1f} mm³")
        if not self.console.is_terminal:  # a log file gets one plain line per case
            print(f"rfasim: case {self.finished}/{self.total} {case.label} {state}{detail}", file=sys.stderr, flush=True)
        elif row["status"] == "failed":
            self.console.print(f"[red]{case.label} failed[/]{detail}")


def study_command(
    study_file: Optional[Path] = typer.Argument(None, help="study TOML file (default: the paper's study)", show_default=False),
    resolution: Optional[Resolution] = typer.Option(None, "--resolution", help="mesh preset for every case"),
    workers: int = typer.Option(min(2, os.cpu_count() or 1), "--workers", min=1, help="local dask worker processes (1 thread each)"),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="address (or scheduler JSON file) of a running dask scheduler"),
    out: Path = typer.Option(Path("results/study"), "--out", help="study folder: cases/<key>/, results.*, table2.md, panels"),
    threads: int = typer.Option(1, "--threads", min=1, help="NGSolve threads per case"),
) -> None:
    """Run the force × tilt study (paper Table 2, Figs. 1 and 3) on dask; finished cases are reused."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from rfasim.report.writer import OutputError, check_writable

    try:
        study = load_study(study_file, resolution.value if resolution else None)
        check_writable(out)
    except (ConfigError, OutputError) as error:
        fail(str(error))
    console = Console(stderr=True)
    console.print(f"{len(study.cases)} cases, each through the full pipeline (contact, deformed mesh, flow, electro-thermal)")
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=console, transient=False, disable=not console.is_terminal) as progress:
        try:
            outcome = run_study(study, out, workers=workers, scheduler=scheduler, threads=threads,
                                progress=RichProgress(progress, console))
        except ConnectionError as error:  # no scheduler at --scheduler (raised before anything is written)
            fail(str(error))
    print((Path(out) / "table2.md").read_text(encoding="utf-8"), end="")
    print(f"{len(outcome.computed)} computed, {len(outcome.reused)} reused, {len(outcome.failed)} failed; outputs in {out}")
    if outcome.failed:
        raise typer.Exit(EXIT_CASES_FAILED)
