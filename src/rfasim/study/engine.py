"""The study on dask.distributed: the client (LocalCluster or a scheduler address), the
submission of the pending cases, progress events, the rows of the results and the outputs."""

from __future__ import annotations

import json
import logging
import shutil
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from rfasim.atomic import write_text
from rfasim.study.spec import Case, Study
from rfasim.study.case import PROGRESS_TOPIC, case_folder, is_complete, run_case
from rfasim.study.tables import results_csv, table2_markdown
from rfasim.study.figures import load_planes, fig1_panel, fig3_panel

#: how long to try to reach a scheduler given by --scheduler
SCHEDULER_TIMEOUT = "20s"


class StudyProgress:
    """Callbacks of :func:`run_study` (no-ops here; the CLI draws rich progress bars)."""

    def start(self, study: Study, cached: set[str]) -> None: ...

    def case_event(self, key: str, message: dict) -> None: ...

    def case_done(self, case: Case, row: dict) -> None: ...


@dataclass
class StudyOutcome:
    rows: list[dict]
    computed: list[str] = field(default_factory=list)  # keys simulated in this run
    reused: list[str] = field(default_factory=list)  # keys found complete on disk
    failed: list[str] = field(default_factory=list)


@contextmanager
def dask_client(workers: int = 2, scheduler: str | None = None) -> Iterator[Any]:
    """A client of an existing scheduler (address or scheduler JSON file), else of a LocalCluster
    with ``workers`` worker processes of one thread each."""
    from distributed import Client, LocalCluster

    if scheduler:
        kwargs = {"scheduler_file": scheduler} if Path(scheduler).is_file() else {"address": scheduler}
        try:
            client = Client(timeout=SCHEDULER_TIMEOUT, **kwargs)
        except OSError as error:
            raise ConnectionError(f"cannot connect to the dask scheduler {scheduler}: {error}") from None
        with client:
            yield client
        return
    with LocalCluster(
        n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=logging.ERROR
    ) as cluster, Client(cluster) as client:
        yield client


def _row(case: Case, result: dict) -> dict:
    row: dict[str, Any] = {"force_g": case.force_g, "angle_deg": case.angle_deg,
                           "tilt_direction": case.scenario.placement.tilt_direction, "key": case.key,
                           "status": result["status"]}
    if result["status"] == "ok":
        summary = dict(result["summary"])
        summary["signed_angle_deg"] = summary.pop("angle_deg", None)
        by_profile = summary.get("lesion_by_cell_death_profile", {})
        configured = summary.get("cell_death_calibration")  # its lesion is the row's own depth_mm, …
        flat = {f"{key}_{profile}": value for profile, lesion in by_profile.items() if profile != configured
                for key, value in lesion.items()}
        row |= {"computed": result.get("computed", False)} | summary | flat
    else:
        row |= {"error": result.get("error", "unknown error")}
    return row


def _compute(client, study: Study, out: Path, pending: list[Case], threads: int, progress: StudyProgress) -> dict[str, dict]:
    from distributed import as_completed

    def on_event(event) -> None:
        _, message = event
        progress.case_event(message.get("key", ""), message)

    client.subscribe_topic(PROGRESS_TOPIC, on_event)
    futures = {
        client.submit(run_case, case.scenario_json, str(case_folder(out, case.key)), threads, key=f"rfasim-case-{case.key}", pure=False): case
        for case in pending
    }
    results: dict[str, dict] = {}
    try:
        for future in as_completed(futures):
            case = futures[future]
            try:
                result = future.result()
            except Exception as error:  # noqa: BLE001 - e.g. KilledWorker after repeated worker deaths
                result = {"status": "failed", "error": f"{type(error).__name__}: {error}"}
            future.release()
            results[case.key] = result
            progress.case_done(case, _row(case, result))
    finally:
        client.unsubscribe_topic(PROGRESS_TOPIC)
        for future in futures:
            future.release()
    return results


def _clean_leftovers(out: Path) -> None:
    """Hidden staging folders of tasks whose worker was killed mid-write."""
    cases = Path(out) / "cases"
    if cases.is_dir():
        for leftover in cases.glob(".*.partial-*"):
            shutil.rmtree(leftover, ignore_errors=True)


def run_study(study: Study, out: Path, client=None, *, workers: int = 2, scheduler: str | None = None,
              threads: int = 1, progress: StudyProgress | None = None) -> StudyOutcome:
    """Run every case not yet complete under ``out`` and write the study outputs.

    ``client``: a dask client to use; None starts one with :func:`dask_client` (only if some case
    needs computing)."""
    out = Path(out).absolute()
    progress = progress or StudyProgress()
    done = {case.key for case in study.cases if is_complete(case_folder(out, case.key), case.scenario_json)}
    pending = [case for case in study.cases if case.key not in done]
    progress.start(study, done)
    results: dict[str, dict] = {}
    for case in study.cases:
        if case.key in done:
            summary = json.loads((case_folder(out, case.key) / "summary.json").read_text())
            results[case.key] = {"status": "ok", "computed": False, "summary": summary}
            progress.case_done(case, _row(case, results[case.key]))
    if pending:
        if client is None:
            with dask_client(workers, scheduler) as own:
                results |= _compute(own, study, out, pending, threads, progress)
        else:
            results |= _compute(client, study, out, pending, threads, progress)
    rows = [_row(case, results[case.key]) for case in study.cases]
    out.mkdir(parents=True, exist_ok=True)
    _clean_leftovers(out)
    write_outputs(study, rows, out)
    return StudyOutcome(
        rows,
        computed=[r["key"] for r in rows if r.get("computed")],
        reused=[r["key"] for r in rows if r["status"] == "ok" and not r.get("computed")],
        failed=[r["key"] for r in rows if r["status"] == "failed"],
    )


def write_outputs(study: Study, rows: list[dict], out: Path) -> None:
    """results.json, results.csv, table2.md and the two panels, each written atomically."""
    meta = {"forces_g": study.grid.forces_g, "angles_deg": study.grid.angles_deg,
            "tilt_direction": study.tilt_direction, "resolution": study.resolution}
    write_text(out / "results.json", json.dumps({"study": meta, "rows": rows}, indent=2, allow_nan=True))
    write_text(out / "results.csv", results_csv(rows))
    write_text(out / "table2.md", table2_markdown(study, rows))
    planes = load_planes(out, rows)
    fig1_panel(study, rows, planes, out / "fig1_electric_field.png")
    fig3_panel(study, rows, planes, out / "fig3_temperature_lesion.png")
