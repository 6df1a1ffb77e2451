"""`rfasim run` end to end on the coarse mesh with a short protocol: every output is written,
readable and consistent; a diverging solver leaves nothing behind."""

from __future__ import annotations

import csv
import io
import json
import math
import re
import xml.etree.ElementTree as ET

import ngsolve as ng
import numpy as np
import pytest
from typer.testing import CliRunner

from rfasim.cli import app
from rfasim.cli_support import EXIT_SOLVER_FAILURE
from rfasim.config import build_scenario
from rfasim.physics import electrothermal
from tests.conftest import vtu_arrays

#: whole coarse simulations or solver runs: skipped by the quick development subset (README)
pytestmark = pytest.mark.slow

SCENARIO = """
[protocol]
rf_duration_s = 3.0
relaxation_s = 2.0
time_step_rf_s = 1.0
time_step_relaxation_s = 1.0
[output]
field_interval_s = 2.0
[mesh]
resolution = "coarse"
[flow]
steps = 6
average_steps = 3
phase_steps = 3
phase_average_steps = 2
development_steps = 2
max_steps = 6
phase_max_steps = 3
"""
REQUIRED_KEYS = {
    "depth_mm", "width_mm", "volume_mm3", "surface_width_mm", "isotherm50_depth_mm", "isotherm50_width_mm",
    "isotherm50_volume_mm3", "max_tissue_temperature_c", "max_blood_temperature_c", "thermistor_max_c",
    "initial_impedance_ohm", "impedance_rf_end_ohm", "impedance_drop_rf_ohm", "max_power_error",
    "wall_time_s",
}
FILES = {"summary.json", "config.json", "timeseries.csv", "rf_off.vtu", "final.vtu", "fields.pvd", "fields", "flow.vtu", "flow_probes.csv",
         "contact.vtu", "temperature_lesion.png", "electric_field.png", "timeseries.png", "contact_patch.png", "energy_ledger.png"}
#: the default run uses contact mechanics and blood flow; the divergence test needs neither
PRESCRIBED_STILL = (SCENARIO.replace("[flow]\n", '[flow]\nmodel = "still"\n')
                    .replace("[protocol]\n", "[protocol]\ngenerator_cutoffs = false\n") + '[placement]\nmethod = "prescribed"\n')



@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cli")
    scenario_file = folder / "short.toml"
    scenario_file.write_text(SCENARIO)
    out = folder / "out"
    result = CliRunner().invoke(app, ["run", str(scenario_file), "--angle", "30", "--power", "25", "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out, result


def test_every_output_is_written(finished_run):
    out, result = finished_run
    assert {p.name for p in out.iterdir()} == FILES
    assert "depth D =" in result.stdout and "volume V =" in result.stdout
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".out.")]  # no staging left


def test_summary_and_config_are_consistent(finished_run):
    out, _ = finished_run
    summary = json.loads((out / "summary.json").read_text())
    assert REQUIRED_KEYS <= set(summary)
    assert all(math.isfinite(summary[k]) for k in REQUIRED_KEYS)
    assert summary["max_power_error"] < 1e-3
    assert summary["depth_mm"] <= summary["isotherm50_depth_mm"] + 1e-9
    assert summary["transmural"] is False  # a ~1 mm lesion in the 20 mm slab
    assert summary["wall_backing"] == "board"
    assert summary["transmural_margin_mm"] == pytest.approx(20.0 - summary["depth_mm"])
    # 3 s of RF: no 5 s reading; the drop is the start minus the last RF step's impedance
    assert summary["impedance_early_ohm"] is None
    last_rf = [r for r in csv.DictReader(io.StringIO((out / "timeseries.csv").read_text())) if float(r["time_s"]) <= 3.0][-1]
    assert summary["impedance_drop_rf_ohm"] == pytest.approx(summary["initial_impedance_ohm"] - float(last_rf["impedance_ohm"]))
    config = build_scenario(json.loads((out / "config.json").read_text()))
    assert config.placement.angle_deg == 30 and config.protocol.power_w == 25 and config.protocol.rf_duration_s == 3


def test_summary_reports_the_contact_and_flow_stages(finished_run):
    out, _ = finished_run
    summary = json.loads((out / "summary.json").read_text())
    assert summary["contact_force_g"] == pytest.approx(10.0, rel=0.01)
    assert 0.2 < summary["indentation_mm"] < 1.5 and summary["contact_area_mm2"] > 0
    assert summary["max_penetration_um"] <= 0.02 * summary["indentation_mm"] * 1e3
    assert summary["newton_iterations"] > 0
    assert summary["irrigation_flux_ml_min"] == pytest.approx(17.0, rel=0.01)
    assert summary["flow_reynolds_catheter"] == pytest.approx(1020 * 0.5 * 2.33e-3 / 2.1e-3, rel=1e-6)
    assert set(summary["flow_phases"]) == {"17_ml_min", "2_ml_min"}
    assert all(0 <= phase["probe_window_change"] < 1 for phase in summary["flow_phases"].values())


def test_the_flow_probes_have_every_transient_step(finished_run):
    out, _ = finished_run
    rows = list(csv.DictReader((out / "flow_probes.csv").open()))
    # [flow] 2 development steps of 8 ms and steps = 6 of 2 ms at 17 mL/min (max_steps = 6: the window
    # stays), phase_steps = 3 at 2 mL/min from the phase's start
    assert [float(r["irrigation_ml_min"]) for r in rows] == [17] * 8 + [2] * 3
    assert [float(r["time_ms"]) for r in rows] == pytest.approx([8, 16, 18, 20, 22, 24, 26, 28, 2, 4, 6])
    # the blood comes in along +x at 0.5 m/s and slows down at the catheter and the tissue
    assert all(0 < float(r["tip_ux"]) < 0.5 and 0 < float(r["upstream_ux"]) < 0.5 for r in rows)


def test_timeseries_has_every_step(finished_run):
    out, _ = finished_run
    rows = list(csv.DictReader((out / "timeseries.csv").open()))
    assert [float(r["time_s"]) for r in rows] == pytest.approx([1, 2, 3, 4, 5])
    ledger = {f"power_{region}_w" for region in ("tissue", "blood", "saline", "catheter_and_board", "external")}
    ledger |= {"heat_source_w", "heat_stored_w", "heat_saline_w", "ledger_imbalance"}
    ledger |= {f"heat_out_{boundary}_w" for boundary in ("blood_top", "blood_lateral", "tissue_lateral", "board_lateral", "board_bottom")}
    ledger |= {f"impedance_change_{region}_ohm" for region in ("tissue", "blood", "saline", "catheter_and_board")}
    assert set(rows[0]) == {"time_s", "power_w", "voltage_v", "current_a", "impedance_ohm", "thermistor_c", "max_tissue_temperature_c",
                            "max_blood_temperature_c", "max_tissue_surface_temperature_c", "segment", "thermistor_target_c",
                            "lesion_depth_mm", "lesion_width_mm", "lesion_volume_mm3"} | ledger
    # the shorthand's one constant-power segment (index 0, no target), then the relaxation (empty)
    assert [r["segment"] for r in rows] == ["0.0"] * 3 + [""] * 2 and {r["thermistor_target_c"] for r in rows} == {""}
    # the lesion after the last step is the summary's, and it never shrinks
    summary = json.loads((out / "summary.json").read_text())
    assert float(rows[-1]["lesion_volume_mm3"]) == pytest.approx(summary["volume_mm3"], rel=1e-12)
    assert float(rows[-1]["lesion_depth_mm"]) == pytest.approx(summary["depth_mm"], rel=1e-12)
    volumes = [float(r["lesion_volume_mm3"]) for r in rows]
    assert volumes == sorted(volumes)
    for row in rows:
        assert float(row["max_tissue_surface_temperature_c"]) <= float(row["max_tissue_temperature_c"])
    for row in rows[:3]:
        assert float(row["power_w"]) == pytest.approx(25, rel=1e-3)
    assert float(rows[-1]["power_w"]) == 0


def test_vtk_files_carry_the_fields(finished_run):
    out, _ = finished_run
    flow = {f"{q}_irrigation_{rate}_ml_min" for q in ("velocity_m_s", "pressure_pa") for rate in (17, 2)}
    for name, expected in (("rf_off.vtu", {"temperature_c", "potential_v", "electric_field_v_per_m", "dead_fraction", "lesion"}),
                           ("final.vtu", {"temperature_c", "dead_fraction", "lesion"}), ("flow.vtu", flow),
                           ("contact.vtu", {"displacement"})):
        header = (out / name).read_bytes().split(b"<AppendedData")[0].decode()
        assert header.startswith('<?xml version="1.0"?>\n<VTKFile type="UnstructuredGrid"')
        arrays = set(re.findall(r'<DataArray [^>]*Name="([^"]+)"', header))
        assert expected <= arrays, name


def test_field_series_plays_back_the_run(finished_run):
    """fields.pvd lists a frame at t = 0, every output.field_interval_s (2 s) of RF, at RF off
    (3 s) and at the end (5 s: the first relaxation interval, 2 s after RF off, is the end), each
    a readable .vtu of T and the dead fraction; the last is final.vtu's state."""
    out, _ = finished_run
    collection = ET.parse(out / "fields.pvd").getroot()
    assert collection.get("type") == "Collection"
    datasets = collection.findall("Collection/DataSet")
    assert [float(d.get("timestep")) for d in datasets] == [0.0, 2.0, 3.0, 5.0]
    assert [d.get("file") for d in datasets] == [f"fields/step_{i:04d}.vtu" for i in range(4)]
    assert sorted(p.name for p in (out / "fields").iterdir()) == [f"step_{i:04d}.vtu" for i in range(4)]
    frames = [vtu_arrays(out / d.get("file")) for d in datasets]
    final = vtu_arrays(out / "final.vtu")
    for frame in frames:
        assert {"temperature_c", "dead_fraction"} <= set(frame) and frame["temperature_c"].dtype == np.float32
    assert np.all(frames[0]["dead_fraction"] == 0) and frames[0]["temperature_c"].max() == pytest.approx(37.0)
    assert frames[2]["temperature_c"].max() > frames[3]["temperature_c"].max() > 37.0  # RF off, then cooling
    np.testing.assert_array_equal(frames[-1]["temperature_c"], final["temperature_c"].astype(np.float32))
    np.testing.assert_array_equal(frames[-1]["dead_fraction"], final["dead_fraction"].astype(np.float32))
    np.testing.assert_array_equal(frames[-1]["Points"], final["Points"].astype(np.float32))


def test_diverging_solver_exits_nonzero_and_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(electrothermal, "joule_heating", lambda sigma, phi: ng.CF(math.nan))
    scenario_file = tmp_path / "short.toml"
    scenario_file.write_text(PRESCRIBED_STILL)
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["run", str(scenario_file), "--out", str(out)])
    assert result.exit_code == EXIT_SOLVER_FAILURE
    assert "diverged" in result.stderr
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == ["short.toml"]


def test_wall_layers_that_cannot_be_inserted_stop_the_run_in_one_line(tmp_path, monkeypatch):
    """A mesh the wall layers cannot be inserted into (here: no thinning allowed at all) is a
    stage failure: one line that says so, exit 3, nothing written."""
    from rfasim.geometry import layers
    from rfasim.geometry.meshing import MESH_CACHE_ENV

    monkeypatch.setattr(layers, "MAX_THINNING", 0)
    monkeypatch.delenv(MESH_CACHE_ENV, raising=False)  # a cached mesh would have its layers already
    scenario_file = tmp_path / "short.toml"
    scenario_file.write_text(PRESCRIBED_STILL)
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["run", str(scenario_file), "--out", str(out)])
    assert result.exit_code == EXIT_SOLVER_FAILURE
    errors = [line for line in result.stderr.splitlines() if line.startswith("rfasim: error:")]
    assert len(errors) == 1 and errors[0].startswith("rfasim: error: meshing failed, no lesion reported: wall layers:")
    assert "Traceback" not in result.stderr
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == ["short.toml"]


def test_energy_ledger_balances_at_every_step(finished_run):
    """Issue 15: the power splits into the regions and the outside to the power constraint, and
    the heat balances to 1 % at every step, with blood flow, saline and a 30° tilt."""
    out, _ = finished_run
    rows = [{k: float(v) if v else math.nan for k, v in row.items()} for row in csv.DictReader((out / "timeseries.csv").open())]
    for row in rows[:3]:  # RF on
        split = sum(row[f"power_{region}_w"] for region in ("tissue", "blood", "saline", "catheter_and_board", "external"))
        assert split == pytest.approx(25.0, rel=1e-3)
        assert row["heat_source_w"] == pytest.approx(25.0 - row["power_external_w"], rel=1e-3)
        assert 0 < row["power_tissue_w"] < row["heat_source_w"]
        # the saline's cold against body temperature: ρcQ(T_b − T_in) at 17 mL/min
        assert row["heat_saline_w"] == pytest.approx(1020 * 3454 * 17e-6 / 60 * (37 - 28), rel=1e-6)
    assert all(row["ledger_imbalance"] <= 0.01 for row in rows)
    summary = json.loads((out / "summary.json").read_text())
    assert 0 < summary["tissue_share_of_rf_energy"] < summary["tissue_share_of_rf_energy_in_domain"] < 1
    assert summary["max_ledger_imbalance"] == max(row["ledger_imbalance"] for row in rows)
    rf = summary["energy_ledger"]["rf_phase"]
    assert rf["power_j"] == pytest.approx(25.0 * 3.0, rel=1e-3)


def test_the_impedance_drop_is_split_into_its_regions(finished_run):
    """The lead-field theorem (rfasim.physics.electrical): at every RF step the regions' parts
    add up to the change of R_sys from the first step, the heated tissue's is a drop (σ grows
    with T) and the catheter's (constant σ) is nil; summary.json has the split at the end of RF, and
    the start's impedance split into the regions' P/I² and the outside's."""
    out, _ = finished_run
    rows = [{k: float(v) if v else math.nan for k, v in row.items()} for row in csv.DictReader((out / "timeseries.csv").open())]
    summary = json.loads((out / "summary.json").read_text())
    regions = ("tissue", "blood", "saline", "catheter_and_board")
    initial = summary["initial_impedance_ohm"]
    assert all(rows[0][f"impedance_change_{region}_ohm"] == 0 for region in regions)  # σ⁰ itself
    for row in rows[1:3]:
        parts = [row[f"impedance_change_{region}_ohm"] for region in regions]
        largest = max(abs(part) for part in parts)
        assert sum(parts) == pytest.approx(row["impedance_ohm"] - initial, abs=1e-3 * largest)
        assert row["impedance_change_tissue_ohm"] < 0
        assert row["impedance_change_catheter_and_board_ohm"] == pytest.approx(0, abs=1e-9 * largest)
    assert summary["impedance_drop_by_region_ohm"] == {region: -rows[2][f"impedance_change_{region}_ohm"] for region in regions}
    assert sum(summary["impedance_by_region_ohm"].values()) == pytest.approx(initial, rel=1e-3)
