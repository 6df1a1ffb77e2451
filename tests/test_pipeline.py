"""Whole-pipeline runs on the coarse mesh with a short protocol: tilt range, mirror symmetry,
divergence handling."""

from __future__ import annotations

import math

import ngsolve as ng
import numpy as np
import pytest

from rfasim.lesion import lesion_points
from rfasim.physics import electrothermal
from rfasim.physics.electrothermal import ElectroThermal, SolverDivergence
from rfasim.config.schema import CELL_DEATH_PROFILES
from rfasim.pipeline import measure, replayed_state, run_scenario
from tests.conftest import scenario

#: whole coarse simulations or solver runs: skipped by the quick development subset (README)
pytestmark = pytest.mark.slow

TILT_PROTOCOL = {"rf_duration_s": 6.0, "relaxation_s": 4.0, "time_step_rf_s": 1.0, "time_step_relaxation_s": 2.0}


def run_at(mesh, angle: float, direction: str = "downstream"):
    s = scenario(placement={"angle_deg": angle, "tilt_direction": direction}, protocol=TILT_PROTOCOL)
    solver = ElectroThermal(mesh, s)
    result = solver.run()
    return s, solver, result, measure(s, solver.tissue, result)


@pytest.fixture(scope="module")
def runs(mesh_at):
    cases = [(0.0, "downstream"), (30.0, "downstream"), (30.0, "upstream"), (60.0, "downstream"), (90.0, "downstream")]
    return {case: run_at(mesh_at(*case), *case) for case in cases}


@pytest.mark.parametrize("angle", [0.0, 30.0, 60.0, 90.0])
def test_run_completes_at_every_tilt(runs, angle):
    s, _, result, lesion = runs[(angle, "downstream")]
    assert result.max_power_error < 1e-3
    undefined_off_rf = {"impedance_ohm", "segment", "thermistor_target_c"}  # NaN where no RF segment runs
    assert all(math.isfinite(v) for row in result.timeseries for k, v in row.items()
               if k not in undefined_off_rf and not k.startswith("impedance_change_"))
    assert lesion.isotherm.volume > 0 and lesion.isotherm.depth > 0
    assert lesion.damage.volume <= lesion.isotherm.volume
    assert 60 < result.initial_impedance < 250


def test_every_calibration_profile_is_measured_and_the_configured_one_replays_the_loop(runs):
    s, solver, result, lesion = runs[(60.0, "downstream")]
    assert set(lesion.by_profile) == set(CELL_DEATH_PROFILES)
    assert lesion.by_profile[s.cell_death.calibration] == lesion.damage
    assert result.tissue_temperature_history.shape == (len(result.timeseries) + 1, len(solver.tissue.vertices))
    np.testing.assert_array_equal(replayed_state(s, result, s.cell_death.calibration), result.final.state)
    literature, calibrated = (lesion.by_profile[name] for name in ("literature", "paper-10g0"))
    sign = math.copysign(1.0, s.cell_death.calibrated_forward_offset_c)  # a hotter-acting k1 kills more
    assert sign * (calibrated.volume - literature.volume) >= 0.0


def x_extent(s, solver, result):
    tissue = solver.tissue
    values = np.zeros(len(tissue.reference_points))
    values[tissue.vertices] = result.peak_tissue_temperature
    points = lesion_points(tissue.reference_points, tissue.tets, values, s.lesion.isotherm_c)
    return points[:, 0].min(), points[:, 0].max()


def test_opposite_tilts_give_mirror_image_lesions(runs):
    plus, minus = runs[(30.0, "downstream")], runs[(30.0, "upstream")]
    for kind in ("damage", "isotherm"):
        a, b = getattr(plus[3], kind), getattr(minus[3], kind)
        # in mm and mm³, so that the floor for a vanishing metric (surface width) is 0.01 of the
        # unit: in SI (abs 1e-5) any two volumes of ~1e-8 m³ would pass
        for metric, to_user in (("depth", 1e3), ("width", 1e3), ("volume", 1e9), ("surface_width", 1e3), ("surface_length", 1e3)):
            assert to_user * getattr(a, metric) == pytest.approx(to_user * getattr(b, metric), rel=0.05, abs=0.01), (kind, metric)
        assert a.volume > 0
    low_plus, high_plus = x_extent(*plus[:3])
    low_minus, high_minus = x_extent(*minus[:3])
    assert low_plus == pytest.approx(-high_minus, rel=0.05)
    assert high_plus == pytest.approx(-low_minus, rel=0.05)


def test_tilted_lesion_is_skewed_away_from_the_shaft(runs):
    """With the shaft leaning to +x, the electrode's body lies on the +x side and heats it more."""
    low, high = x_extent(*runs[(60.0, "downstream")][:3])
    assert high > -low
    low0, high0 = x_extent(*runs[(0.0, "downstream")][:3])
    assert high0 == pytest.approx(-low0, rel=0.05)


def test_divergence_stops_the_run(monkeypatch):
    """A non-finite heat source must raise, not produce a lesion."""
    monkeypatch.setattr(electrothermal, "joule_heating", lambda sigma, phi: ng.CF(math.nan))
    s = scenario(protocol=TILT_PROTOCOL)
    with pytest.raises(SolverDivergence, match="non-finite"):
        run_scenario(s)


def test_a_flow_solver_that_misses_its_tolerance_stops_the_run(monkeypatch):
    """The block-preconditioned momentum solver's failure becomes a stage failure (one line at
    the CLI, exit 3), not a traceback."""
    from types import SimpleNamespace

    from rfasim.pipeline import solve_flow_phases
    from rfasim.physics.flow import IrrigationFlow, MomentumSolveError

    def fails(self, *args, **kwargs):
        raise MomentumSolveError("momentum step: block-preconditioned FGMRes reached a relative residual of 2e-01")

    monkeypatch.setattr(IrrigationFlow, "__init__", lambda self, *args, **kwargs: None)
    monkeypatch.setattr(IrrigationFlow, "solve", fails)
    with pytest.raises(SolverDivergence, match="flow at 17 mL/min: momentum step"):
        solve_flow_phases(scenario(flow={"model": "navier_stokes"}), SimpleNamespace(mesh=None))


def test_the_cell_death_fit_recovers_a_known_offset(runs):
    # targets made by replaying the 0° run with k₁ offset by 8 K: the fit (`rfasim calibrate
    # --cell-death`) must find 8 K again, and report the run's literature lesion beside it
    from rfasim.pipeline import damage_metrics
    from rfasim.physics.calibration import fit_forward_offset

    s, solver, result, lesion = runs[(0.0, "downstream")]
    known = s.cell_death.model_copy(update={"calibration": "paper-10g0", "calibrated_forward_offset_c": 8.0})
    made = damage_metrics(s.model_copy(update={"cell_death": known}), solver.tissue,
                          replayed_state(s.model_copy(update={"cell_death": known}), result, "paper-10g0")).to_mm()
    assert made["volume_mm3"] > 0
    targets = {f"calibration_target_{key}": value for key, value in made.items() if key in ("depth_mm", "width_mm", "volume_mm3")}
    fitted_scenario = s.model_copy(update={"cell_death": known.model_copy(update=targets)})
    literature = lesion.by_profile["literature"].to_mm()
    fit = fit_forward_offset(fitted_scenario, solver.tissue, result, literature)
    assert fit.offset_k == pytest.approx(8.0, abs=0.05)
    assert fit.literature == literature
    assert all(abs(error) < 1e-3 for error in fit.relative_errors(fit.calibrated).values())
