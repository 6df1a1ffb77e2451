"""Restart files: a run killed with SIGKILL mid-heating and resumed gives the same lesion."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rfasim.physics.checkpoint import CheckpointStore, LoopState
from rfasim.config.schema import CELL_DEATH_PROFILES
from rfasim.report.writer import checkpoint_folder
from tests.conftest import vtu_arrays

#: whole coarse simulations or solver runs: skipped by the quick development subset (README)
pytestmark = pytest.mark.slow

RFASIM = str(Path(sys.executable).with_name("rfasim"))
SCENARIO = """
[protocol]
rf_duration_s = 8.0
generator_cutoffs = false  # still blood: the thermistor reads the unirrigated electrode
relaxation_s = 2.0
time_step_rf_s = 1.0
time_step_relaxation_s = 1.0
checkpoint_interval_s = 1.0
[output]
field_interval_s = 2.0
[mesh]
resolution = "coarse"
[placement]
method = "prescribed"
[flow]
model = "still"
"""
LESION_KEYS = ("depth_mm", "width_mm", "volume_mm3", "surface_width_mm", "isotherm50_depth_mm", "isotherm50_width_mm", "isotherm50_volume_mm3", "max_tissue_temperature_c", "thermistor_max_c")


def test_store_round_trip_and_mesh_check(tmp_path):
    state = LoopState(
        steps_done=3, temperature=np.arange(5.0), cell_state=np.ones((2, 3)) / 3,
        tissue_temperature_history=[np.array([37.0, 37.0]), np.array([40.0, 39.0])],
        timeseries=[{"time_s": 1.5, "power_w": 30.0}], first_exceedance_s={"x": None}, max_power_error=1e-7, initial_impedance=121.0,
        field_times=[0.0, 1.5], field_temperatures=[np.full(5, 37.0), np.arange(5.0)], field_dead_fractions=[np.zeros(2), np.ones(2)],
    )
    store = CheckpointStore(tmp_path, interval=1.0, fingerprint=[5.0, 2.0, 1.0, 3.0])
    assert store.due(1.0) and not store.due(0.5)
    store.save(state, 1.5)
    assert not store.due(2.0) and store.due(2.5)
    loaded = CheckpointStore(tmp_path, 1.0, [5.0, 2.0, 1.0, 3.0]).load()
    assert loaded.steps_done == 3 and loaded.timeseries == state.timeseries and loaded.rf_off_time is None
    np.testing.assert_array_equal(loaded.cell_state, state.cell_state)
    np.testing.assert_array_equal(np.array(loaded.tissue_temperature_history), np.array(state.tissue_temperature_history))
    loaded.tissue_temperature_history.append(np.array([41.0, 40.0]))  # the loop appends to it after a resume
    assert loaded.field_times == [0.0, 1.5] and isinstance(loaded.field_temperatures, list)  # the loop appends to it too
    np.testing.assert_array_equal(loaded.field_temperatures[1], np.arange(5.0))
    np.testing.assert_array_equal(np.array(loaded.field_dead_fractions), np.array(state.field_dead_fractions))
    empty = LoopState(steps_done=1, temperature=np.zeros(2), cell_state=np.ones((1, 3)))  # output.field_interval_s = 0
    store.save(empty, 2.5)
    assert CheckpointStore(tmp_path, 1.0, [5.0, 2.0, 1.0, 3.0]).load().field_temperatures == []
    with pytest.raises(ValueError, match="mesh differs"):
        CheckpointStore(tmp_path, 1.0, [5.0, 2.0, 1.0, 3.5]).load()


def test_a_checkpoint_of_other_source_code_is_refused(tmp_path, monkeypatch):
    state = LoopState(steps_done=1, temperature=np.zeros(2), cell_state=np.ones((1, 3)))
    CheckpointStore(tmp_path, 1.0, [1.0]).save(state, 1.0)
    monkeypatch.setattr("rfasim.physics.checkpoint.source_fingerprint", lambda: "the solver changed")
    with pytest.raises(ValueError, match="another version of the rfasim source"):
        CheckpointStore(tmp_path, 1.0, [1.0]).load()


#: the killed run dies by SIGKILL right after its first checkpoint at or after this simulated time
KILL_AT_S = 3.0
#: ``rfasim run`` whose checkpoint store kills the process once it has saved at KILL_AT_S: the
#: kill comes from the time loop itself, at a known step, instead of after a wall-clock wait
DIE_AFTER_CHECKPOINT = """
import os, signal, sys
from rfasim.cli import app
from rfasim.physics.checkpoint import CheckpointStore
save = CheckpointStore.save
def save_then_die(self, state, t):
    save(self, state, t)
    if t >= {kill_at_s} - 1e-9:
        os.kill(os.getpid(), signal.SIGKILL)
CheckpointStore.save = save_then_die
sys.argv = ["rfasim", "run", *sys.argv[1:]]
app()
"""


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([RFASIM, "run", *args], capture_output=True, text=True, timeout=600)


def test_killed_run_resumes_to_the_same_lesion(tmp_path):
    scenario = tmp_path / "short.toml"
    scenario.write_text(SCENARIO)
    reference = run(str(scenario), "--out", str(tmp_path / "whole"))
    assert reference.returncode == 0, reference.stderr
    assert not checkpoint_folder(tmp_path / "whole").exists()  # cleaned up after success

    out = tmp_path / "killed"
    restart = checkpoint_folder(out) / CheckpointStore.FILE
    killed = subprocess.run([sys.executable, "-c", DIE_AFTER_CHECKPOINT.format(kill_at_s=KILL_AT_S), str(scenario), "--out", str(out)],
                            capture_output=True, text=True, timeout=600)
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert not out.exists()
    with np.load(restart) as data:
        saved_time = json.loads(str(data["meta"]))["timeseries"][-1]["time_s"]
    assert saved_time == pytest.approx(KILL_AT_S)  # killed while heating, right after that checkpoint

    resumed = run("--resume", str(out))
    assert resumed.returncode == 0, resumed.stderr
    whole = json.loads((tmp_path / "whole" / "summary.json").read_text())
    again = json.loads((out / "summary.json").read_text())
    for key in LESION_KEYS:
        assert again[key] == pytest.approx(whole[key], rel=1e-6, abs=1e-9), key
    # the other profile is replayed from the temperature history, which the checkpoint must carry whole
    assert set(again["lesion_by_cell_death_profile"]) == set(whole["lesion_by_cell_death_profile"]) == set(CELL_DEATH_PROFILES)
    for profile, lesion in whole["lesion_by_cell_death_profile"].items():
        assert again["lesion_by_cell_death_profile"][profile] == pytest.approx(lesion, rel=1e-6, abs=1e-9), profile
    rows_whole = (tmp_path / "whole" / "timeseries.csv").read_text().splitlines()
    rows_again = (out / "timeseries.csv").read_text().splitlines()
    assert len(rows_again) == len(rows_whole)
    # the ParaView time series is whole: the frames before the kill came back from the checkpoint
    pvd = (out / "fields.pvd").read_text()
    assert pvd == (tmp_path / "whole" / "fields.pvd").read_text()
    assert pvd.count("<DataSet ") == 6  # t = 0, every 2 s of RF (RF off at 8 s among them), the end at 10 s
    # the resumed run starts with a fresh factorisation where the whole one iterates: its fields
    # differ within the Krylov tolerance (fem.STEP_KRYLOV_TOLERANCE), ~4e-6 in a dead fraction
    for index in range(6):
        frame = vtu_arrays(out / "fields" / f"step_{index:04d}.vtu")
        reference = vtu_arrays(tmp_path / "whole" / "fields" / f"step_{index:04d}.vtu")
        for name in ("temperature_c", "dead_fraction"):
            np.testing.assert_allclose(frame[name], reference[name], rtol=3e-5, atol=1e-9, err_msg=f"{name}, frame {index}")


def test_resume_without_checkpoint_is_bad_input(tmp_path):
    result = run("--resume", str(tmp_path / "nothing"))
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0 and "no checkpoint" in result.stderr
