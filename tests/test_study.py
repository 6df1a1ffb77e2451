"""`rfasim study` on dask.distributed: a tiny coarse study run through `--scheduler` on a
LocalCluster whose worker process is killed at a time step of a case, a genuinely failing case,
reruns that reuse every finished case (and one on the CLI's own two-worker cluster after a source
change), and bad study files (exit 2, one line, nothing written).

The study shares one base: a coarse mesh, 2 s of RF and 1 s of relaxation, a domain of radius
10.5 mm and a 12 mm long electrode. Upright (0°, 30°) that electrode fits; lying flat (90°) it
reaches through the lateral boundary, so meshing fails ("electrode unexpectedly touches the outer
boundary"): a real failing input, no test hook.
"""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import threading
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from rfasim.study import case_folder, case_key, dask_client, is_complete, load_study, run_case, study_from_data
from rfasim.study.case import CASE_FILES, PLANE_FILE, PROGRESS_TOPIC
from rfasim.study.cli import EXIT_CASES_FAILED

from rfasim.cli import app

#: whole coarse simulations or solver runs: skipped by the quick development subset (README)
pytestmark = pytest.mark.slow

runner = CliRunner()

BASE = """
[base.protocol]
rf_duration_s = 2.0
generator_cutoffs = false  # still blood: the thermistor reads the unirrigated electrode
relaxation_s = 1.0
time_step_rf_s = 1.0
time_step_relaxation_s = 1.0
[base.mesh]
resolution = "coarse"
[base.domain]
radius_mm = 10.5
[base.catheter]
electrode_length_mm = 12.0
[base.placement]
method = "prescribed"
[base.flow]
model = "still"
"""


def study_file(folder: Path, angles: str, name: str = "study.toml") -> Path:
    path = folder / name
    path.write_text(f"[study]\nforces_g = [10]\nangles_deg = {angles}\n{BASE}", encoding="utf-8")
    return path


def snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    """Every file under ``folder`` with its inode and mtime."""
    return {str(p.relative_to(folder)): (p.stat().st_ino, p.stat().st_mtime_ns) for p in folder.rglob("*") if p.is_file()}


class StepKiller(threading.Thread):
    """SIGKILLs the worker running a case at a time step of that case, once another case is complete.

    The running cases report every electro-thermal step on PROGRESS_TOPIC; the first report of a
    step before the last one (so the case still has work left) that arrives while some case
    folder is complete picks the victim. On a single worker the cases run one after the other,
    so that is the second case's first step: the kill is decided by the study's own progress,
    not by a timer."""

    def __init__(self, client, out: Path, study) -> None:
        super().__init__(daemon=True)
        self.client, self.out, self.study = client, out, study
        self.ok_keys = {c.key for c in study.cases if c.angle_deg < 90}
        self.pids = client.run(os.getpid)  # worker address -> process id
        self.finished_before_kill: dict[str, dict] = {}
        self.victim: str | None = None
        self.killed: tuple[str, list] | None = None
        self.error: BaseException | None = None
        self._due = threading.Event()
        client.subscribe_topic(PROGRESS_TOPIC, self._on_progress)

    def _on_progress(self, event) -> None:
        _, message = event
        if self.victim is not None or message.get("phase") != "electro-thermal" or message["t"] >= message["t_end"]:
            return
        complete = [c for c in self.study.cases if is_complete(case_folder(self.out, c.key), c.scenario_json)]
        if complete:
            self.finished_before_kill = {c.key: snapshot(case_folder(self.out, c.key)) for c in complete}
            self.victim = message["key"]
            self._due.set()

    def run(self) -> None:
        try:
            if not self._due.wait(timeout=300):
                raise TimeoutError("no case reported a step while another case was complete")
            task = f"rfasim-case-{self.victim}"
            running = [address for address, keys in self.client.processing().items() if task in keys]
            if not running:
                raise RuntimeError(f"{task} reported a step but no worker is processing it")
            os.kill(self.pids[running[0]], signal.SIGKILL)
            self.killed = (running[0], [task])
        except BaseException as error:  # noqa: BLE001 - reported by the test
            self.error = error


@pytest.fixture(scope="module")
def killed_study(tmp_path_factory):
    """Three cases (0°, 30°, 90°) with `rfasim study --scheduler` on a one-worker LocalCluster;
    the worker is killed during the second case."""
    from distributed import Client, LocalCluster

    folder = tmp_path_factory.mktemp("study")
    path = study_file(folder, "[0, 30, 90]")
    out = folder / "out"
    study = load_study(path)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        killer = StepKiller(client, out, study)
        killer.start()
        result = runner.invoke(app, ["study", str(path), "--scheduler", cluster.scheduler_address, "--out", str(out)])
        killer.join(timeout=5)
    return {"folder": folder, "out": out, "study": study, "result": result, "killer": killer}


def rows_by_angle(out: Path) -> dict[float, dict]:
    return {row["angle_deg"]: row for row in json.loads((out / "results.json").read_text())["rows"]}


def test_study_completes_and_writes_every_output(killed_study):
    out, result = killed_study["out"], killed_study["result"]
    assert result.exit_code == EXIT_CASES_FAILED, result.output  # the 90° case fails by design
    rows = rows_by_angle(out)
    assert set(rows) == {0.0, 30.0, 90.0}
    for angle in (0.0, 30.0):
        row = rows[angle]
        assert row["status"] == "ok" and row["force_g"] == 10.0
        assert {"depth_mm", "width_mm", "volume_mm3", "max_tissue_temperature_c", "initial_impedance_ohm"} <= set(row)
        assert row["signed_angle_deg"] == angle and row["resolution"] == "coarse"
        case = case_folder(out, row["key"])
        assert {"summary.json", "config.json", "timeseries.csv", "rf_off.vtu", "final.vtu", PLANE_FILE} <= {p.name for p in case.iterdir()}
        assert json.loads((case / "summary.json").read_text())["depth_mm"] == row["depth_mm"]
        with np.load(case / PLANE_FILE) as plane:
            assert {"x_mm", "z_mm", "region", "temperature_c", "electric_field_v_per_m", "lesion_field"} <= set(plane.files)
            assert plane["temperature_c"].shape == plane["x_mm"].shape and np.nanmax(plane["temperature_c"]) > 37.5
            surface = plane["surface_lesion_field"]  # top view of the damage on the undeformed surface
            assert surface.shape == plane["surface_x_mm"].shape and np.isfinite(surface).mean() > 0.9
            assert 0.0 <= np.nanmin(surface) and np.nanmax(surface) <= 1.0
            assert "streamline_starts_mm" not in plane.files  # still blood: no saline streamlines
    csv_rows = list(csv.DictReader((out / "results.csv").open()))
    assert [float(r["angle_deg"]) for r in csv_rows] == [0.0, 30.0, 90.0]
    assert [r["status"] for r in csv_rows] == ["ok", "ok", "failed"]
    table = (out / "table2.md").read_text()
    assert "| Angle | D | W | V |" in table and "(4.86)" in table and "(7.26)" in table and "(130.6)" in table
    assert "| 90° | failed | failed | failed |" in table
    # a D, W, V panel per cell-death profile: the configured one first, the other replayed
    assert table.index("Cell-death profile `paper-10g0` (the configured one):") < table.index("Cell-death profile `literature`:")
    assert float(csv_rows[0]["volume_mm3_literature"]) == rows[0.0]["lesion_by_cell_death_profile"]["literature"]["volume_mm3"]
    assert "volume_mm3_paper-10g0" not in csv_rows[0]  # the configured profile's lesion is the row's own volume_mm3
    share = 100 * rows[0.0]["tissue_share_of_rf_energy"]
    assert 0 < share < 100 and f"| 0° | {share:.1f} (" in table  # where the RF energy goes, per case
    for png in ("fig1_electric_field.png", "fig3_temperature_lesion.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in out.rglob(".*")]  # no staging or temporary file is left
    # normally "2 computed, 0 reused": a case whose worker died before the client fetched its
    # result is rerun by dask, finds its folder complete and counts as reused
    counts = re.search(r"(\d+) computed, (\d+) reused, 1 failed", result.stdout)
    assert counts and int(counts[1]) + int(counts[2]) == 2, result.stdout
    assert result.stderr.count("rfasim: case ") == 3  # one progress line per case in a log


def test_failing_case_is_reported_and_the_others_finish(killed_study):
    rows = rows_by_angle(killed_study["out"])
    failed = rows[90.0]
    assert failed["status"] == "failed"
    assert "electrode unexpectedly touches the outer boundary" in failed["error"]
    assert not case_folder(killed_study["out"], failed["key"]).exists()
    assert rows[0.0]["status"] == rows[30.0]["status"] == "ok"
    assert "touches the outer boundary" in killed_study["result"].stderr


def test_killed_worker_loses_and_recomputes_no_finished_case(killed_study):
    killer, out = killed_study["killer"], killed_study["out"]
    assert killer.error is None, killer.error
    assert killer.killed is not None, "no worker was killed while a task ran"
    assert killer.killed[1] and all(key.startswith("rfasim-case-") for key in killer.killed[1])
    assert killer.finished_before_kill
    print(f"killed {killer.killed[0]} running {killer.killed[1]}; finished before: {sorted(killer.finished_before_kill)}")
    for key, files in killer.finished_before_kill.items():
        assert snapshot(case_folder(out, key)) == files  # same inodes and mtimes: not rewritten
    rows = {row["key"]: row for row in rows_by_angle(out).values()}
    for task in killer.killed[1]:  # the case whose worker died was rescheduled and finished as it would have
        key = task.removeprefix("rfasim-case-")
        assert rows[key]["status"] == ("ok" if key in killer.ok_keys else "failed")
    ok = [row for row in rows.values() if row["status"] == "ok"]
    assert len(ok) == 2 and all(is_complete(case_folder(out, r["key"]), case_folder(out, r["key"]).joinpath("config.json").read_text()) for r in ok)


def test_a_rescheduled_task_of_a_finished_case_returns_it_without_simulating(killed_study, monkeypatch):
    """What dask does when a worker dies holding a finished case's result: it runs the task again.
    The task finds the folder complete and returns the stored summary."""
    out, study = killed_study["out"], killed_study["study"]
    case = study.cases[0]

    def no_simulation(*args, **kwargs):
        raise AssertionError("a complete case was simulated again")

    monkeypatch.setattr("rfasim.pipeline.run_scenario", no_simulation)
    before = snapshot(case_folder(out, case.key))
    result = run_case(case.scenario_json, str(case_folder(out, case.key)))
    assert result["status"] == "ok" and result["computed"] is False
    assert result["summary"] == json.loads((case_folder(out, case.key) / "summary.json").read_text())
    assert snapshot(case_folder(out, case.key)) == before


def test_rerun_recomputes_nothing(killed_study, monkeypatch):
    """The same cases (grid without the failing one) again: no cluster, no simulation, no file touched."""
    folder, out = killed_study["folder"], killed_study["out"]
    path = study_file(folder, "[30, 0]", "rerun.toml")
    cases_before = snapshot(out / "cases")

    def no_cluster(*args, **kwargs):
        raise AssertionError("a cluster was started although every case is cached")

    monkeypatch.setattr("rfasim.study.engine.dask_client", no_cluster)
    result = runner.invoke(app, ["study", str(path), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "0 computed, 2 reused, 0 failed" in result.stdout
    assert snapshot(out / "cases") == cases_before
    assert [r["angle_deg"] for r in json.loads((out / "results.json").read_text())["rows"]] == [30.0, 0.0]
    assert all(r["computed"] is False for r in json.loads((out / "results.json").read_text())["rows"])


def test_rerun_after_a_source_change_recomputes_every_case(killed_study, monkeypatch):
    """The case key includes the source fingerprint: other code, other keys, every case again."""
    folder, out = killed_study["folder"], killed_study["out"]
    path = study_file(folder, "[30, 0]", "rerun.toml")
    before = {c.key for c in load_study(path).cases}
    monkeypatch.setattr("rfasim.study.spec.source_fingerprint", lambda: "the solver changed")
    changed = load_study(path)
    assert before.isdisjoint(c.key for c in changed.cases)
    result = runner.invoke(app, ["study", str(path), "--workers", "2", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "2 computed, 0 reused, 0 failed" in result.stdout
    assert all(is_complete(case_folder(out, c.key), c.scenario_json) for c in changed.cases)


def test_case_key_is_the_resolved_config(killed_study):
    study = killed_study["study"]
    assert [c.key for c in study.cases] == [case_key(c.scenario) for c in study.cases]
    assert len({c.key for c in study.cases}) == 3
    same = study_from_data({"study": {"forces_g": [10.0], "angles_deg": [30]}, "base": {
        "protocol": {"rf_duration_s": 2, "generator_cutoffs": False, "relaxation_s": 1, "time_step_rf_s": 1, "time_step_relaxation_s": 1},
        "mesh": {"resolution": "medium"}, "domain": {"radius_mm": 10.5}, "catheter": {"electrode_length_mm": 12},
        "placement": {"method": "prescribed"}, "flow": {"model": "still"}}},
        resolution="coarse")
    assert same.cases[0].key == study.cases[1].key  # the key depends on the config, not on how it was written


def test_local_cluster_has_single_threaded_worker_processes():
    with dask_client(workers=2) as client:
        info = client.scheduler_info()["workers"]
        assert len(info) == 2 and all(w["nthreads"] == 1 for w in info.values())
        assert len(set(client.run(os.getpid).values()) | {os.getpid()}) == 3


def test_paper_study_is_the_default():
    study = load_study(None)
    assert [(c.force_g, c.angle_deg) for c in study.cases] == [(f, a) for f in (10.0, 20.0) for a in (0.0, 30.0, 45.0, 60.0)]
    s = study.cases[0].scenario
    assert (s.protocol.power_w, s.protocol.rf_duration_s) == (30.0, 30.0) and s.protocol.relaxation_s > 0


# --------------------------------------------------------------------------- bad input

BAD_STUDIES = {
    "unknown key": ("[study]\nforces = [10]\n", "unknown key 'study.forces'"),
    "unknown section": ("[studdy]\nforces_g = [10]\n", "unknown key 'studdy'"),
    "empty forces": ("[study]\nforces_g = []\n", "study.forces_g: List should have at least 1 item"),
    "empty angles": ("[study]\nangles_deg = []\n", "study.angles_deg: List should have at least 1 item"),
    "negative force": ("[study]\nforces_g = [10, -5]\n", "study.forces_g.1: Input should be greater than or equal to 0"),
    "angle 95": ("[study]\nangles_deg = [0, 95]\n", "study.angles_deg.1: Input should be less than or equal to 90"),
    "angle -1": ("[study]\nangles_deg = [-1]\n", "study.angles_deg.0: Input should be greater than or equal to 0"),
    "string force": ('[study]\nforces_g = ["10"]\n', "study.forces_g.0: Input should be a valid number"),
    "scalar grid": ("[study]\nangles_deg = 30\n", "study.angles_deg: Input should be a valid list"),
    "repeated angle": ("[study]\nangles_deg = [30, 30]\n", "study.angles_deg: repeated value 30"),
    "bad tilt": ('[study]\ntilt_direction = "sideways"\n', "study.tilt_direction: "),
    "bad base key": ("[base.protocol]\npowr_w = 30\n", "unknown key 'base.protocol.powr_w'"),
    "bad base value": ("[base.protocol]\npower_w = -30\n", "base.protocol.power_w: Input should be greater than 0"),
    "grid key in base": ("[base.placement]\nangle_deg = 30\n", "base.placement.angle_deg is set per case by study.angles_deg"),
    "invalid toml": ("[study\nforces_g = [10]\n", "invalid TOML"),
}


@pytest.mark.parametrize("case", list(BAD_STUDIES))
def test_bad_study_file_exits_2_with_one_line(tmp_path, case, monkeypatch):
    text, expected = BAD_STUDIES[case]
    path = tmp_path / "study.toml"
    path.write_text(text, encoding="utf-8")
    before = set(tmp_path.rglob("*"))

    def no_cluster(*args, **kwargs):
        raise AssertionError("a cluster was started for a bad study file")

    monkeypatch.setattr("rfasim.study.engine.dask_client", no_cluster)  # refused before any case is run
    result = runner.invoke(app, ["study", str(path), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("rfasim: error: "), result.stderr
    assert expected in lines[0]
    assert result.stdout == ""
    assert set(tmp_path.rglob("*")) == before


def test_missing_study_file_and_bad_out(tmp_path):
    result = runner.invoke(app, ["study", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2 and result.stderr.strip() == f"rfasim: error: study file not found: {tmp_path / 'nope.toml'}"
    blocker = tmp_path / "file.txt"
    blocker.write_text("")
    result = runner.invoke(app, ["study", "--out", str(blocker / "out")])
    assert result.exit_code == 2 and result.stderr.strip().startswith("rfasim: error: cannot create output folder")
    assert {p.name for p in tmp_path.iterdir()} == {"file.txt"}


def test_bad_resolution_and_workers_exit_2(tmp_path):
    for args in (["--resolution", "ultra"], ["--workers", "0"]):
        result = runner.invoke(app, ["study", *args, "--out", str(tmp_path / "out")])
        assert result.exit_code == 2, result.output
    assert not (tmp_path / "out").exists()


def test_case_files_are_what_completeness_checks():
    assert set(CASE_FILES) == {"summary.json", "config.json", PLANE_FILE}


def test_unreachable_scheduler_is_one_line(tmp_path, monkeypatch):

    path = study_file(tmp_path, "[0]")
    monkeypatch.setattr("rfasim.study.engine.SCHEDULER_TIMEOUT", "1s")
    result = runner.invoke(app, ["study", str(path), "--scheduler", "tcp://127.0.0.1:9", "--out", str(tmp_path / "out")])
    assert result.exit_code == 2, result.output
    assert result.stderr.strip().splitlines()[-1].startswith("rfasim: error: cannot connect to the dask scheduler tcp://127.0.0.1:9")
    assert not (tmp_path / "out").exists()


def test_fig3_draws_streamlines_and_the_surface_damage(tmp_path):
    """The panel's flow and top-view branches, on synthetic samples: blood above z = 0 moving in
    +x, a tissue lesion below, a round surface lesion of radius 2 mm."""
    from types import SimpleNamespace

    from rfasim.geometry import names
    from rfasim.study import fig3_panel

    x, z = np.meshgrid(np.linspace(-5, 5, 101), np.linspace(-5, 3, 81))
    sx, sy = np.meshgrid(np.linspace(-4, 4, 41), np.linspace(-4, 4, 41))
    blood, tissue = (float(names.SUBDOMAINS.index(n)) for n in (names.BLOOD, names.TISSUE))
    plane = {
        "x_mm": x, "z_mm": z, "region": np.where(z > 0, blood, tissue),
        "temperature_c": 37 + 40 * np.exp(-(x**2 + z**2) / 4), "lesion_field": np.exp(-(x**2 + z**2) / 4),
        "velocity_x": np.where(z > 0, 0.5, 0.0), "velocity_z": np.zeros_like(x),
        "streamline_starts_mm": np.array([[-4.0, 1.0]]), "lesion_threshold": np.array(0.5),
        "surface_x_mm": sx, "surface_y_mm": sy, "surface_lesion_field": np.exp(-(sx**2 + sy**2) / 5.77),
    }
    study = SimpleNamespace(grid=SimpleNamespace(forces_g=[10.0, 20.0], angles_deg=[0.0]))
    path = tmp_path / "fig3.png"
    fig3_panel(study, [], {(10.0, 0.0): plane}, path)  # 20 g has no result: a blank pair of panels
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_study_cases_keep_no_time_series_unless_the_base_asks():
    data = {"study": {"forces_g": [10.0], "angles_deg": [0]}, "base": {}}
    assert study_from_data(data).cases[0].scenario.output.field_interval_s == 0.0  # ~185 MB a case at medium
    data["base"] = {"output": {"field_interval_s": 4.0}}
    assert study_from_data(data).cases[0].scenario.output.field_interval_s == 4.0
