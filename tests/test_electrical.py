"""Potential solver: manufactured-solution convergence, power balance, current conservation."""

from __future__ import annotations


import ngsolve as ng
import pytest

from rfasim.geometry import names
from rfasim.physics.electrothermal import ElectroThermal
from rfasim.verification.checks import MMS_SIZES, power_balance_checks
from rfasim.verification.mms import convergence, potential_error
from tests.conftest import SHORT_PROTOCOL, scenario


@pytest.mark.parametrize("order, sizes", [(1, MMS_SIZES[1]), (2, MMS_SIZES[2])])
def test_potential_converges_at_the_optimal_rate(order, sizes):
    study = convergence(potential_error, sizes, order)
    assert study.l2_rates[-1] > order + 1 - 0.25, study.l2_rates
    assert study.h1_rates[-1] > order - 0.2, study.h1_rates


@pytest.fixture(scope="module")
def coarse_problem(coarse_mesh):
    s = scenario(protocol=SHORT_PROTOCOL)
    return ElectroThermal(coarse_mesh, s), s


def test_current_is_conserved_and_the_power_splits_into_joule_and_external_parts(coarse_problem):
    """Kirchhoff (electrode current = ground + Robin current, practically all through Γout since
    the board insulates), P = ∫σ|∇φ|² + ∫φ²/R, R_sys = V²/P: the verification report's rows."""
    problem, s = coarse_problem
    checks = power_balance_checks(problem, s)
    assert [c.quantity for c in checks if not c.passed] == []
    assert {c.quantity for c in checks} >= {"Joule + external power", "(ground + Robin current) / electrode current"}


def test_power_is_met_at_every_step(coarse_problem):
    problem, s = coarse_problem
    result = problem.run()
    assert result.max_power_error < 1e-3
    rf = [row for row in result.timeseries if row["time_s"] <= s.protocol.rf_duration_s + 1e-9]
    for row in rf:
        assert row["power_w"] == pytest.approx(s.protocol.power_w, rel=1e-3)
        assert row["impedance_ohm"] == pytest.approx(row["voltage_v"] ** 2 / row["power_w"], rel=1e-6)
    # impedance drops as the tissue and blood heat up (σ grows with T)
    assert rf[-1]["impedance_ohm"] < rf[0]["impedance_ohm"]


def test_calibration_hits_the_target_system_resistance(coarse_problem):
    from rfasim.physics.calibration import calibrate_external_resistance, system_resistance

    problem, s = coarse_problem
    sigma = problem.conductivity(problem.heat.new_field(s.thermal.body_temperature_c))
    resistance, achieved = calibrate_external_resistance(problem.mesh, s, sigma, rtol=1e-8)
    assert achieved == pytest.approx(s.electrical.target_system_resistance_ohm, rel=1e-4)
    # R_sys grows with R (what makes the root unique)
    assert system_resistance(problem.mesh, s, sigma, 2 * resistance) > achieved
    # the committed default (calibrated on the medium mesh) is within the coarse-to-medium spread
    assert resistance == pytest.approx(s.electrical.external_resistance_ohm_m2, rel=0.05)


def test_electrode_is_an_equipotential(coarse_problem):
    problem, s = coarse_problem
    sigma = problem.conductivity(problem.heat.new_field(s.thermal.body_temperature_c))
    state = problem.potential.solve_at_power(sigma, s.protocol.power_w)
    mesh = problem.mesh
    on_surface = ng.Integrate(state.potential, mesh, ng.BND, definedon=mesh.Boundaries(names.ELECTRODE_BLOOD))
    area = ng.Integrate(1, mesh, ng.BND, definedon=mesh.Boundaries(names.ELECTRODE_BLOOD))
    assert on_surface / area == pytest.approx(state.voltage, rel=1e-4)


def test_with_calibrated_resistance_puts_the_calibrated_r_into_the_scenario(coarse_problem):
    from rfasim.physics.calibration import system_resistance, with_calibrated_resistance

    problem, s = coarse_problem
    calibrated = with_calibrated_resistance(s, problem.mesh)
    sigma = problem.conductivity(problem.heat.new_field(s.thermal.body_temperature_c))
    achieved = system_resistance(problem.mesh, calibrated, sigma, calibrated.electrical.external_resistance_ohm_m2)
    assert achieved == pytest.approx(s.electrical.target_system_resistance_ohm, rel=1e-5)
    assert calibrated.model_dump(exclude={"electrical"}) == s.model_dump(exclude={"electrical"})


def test_the_calibration_case_is_the_scenario_moved_to_the_calibration_placement():
    from rfasim.physics.calibration import calibration_scenario

    s = scenario(placement={"contact_force_g": 20.0, "angle_deg": 60.0, "tilt_direction": "upstream"})
    calibration = calibration_scenario(s)
    assert (calibration.placement.contact_force_g, calibration.placement.angle_deg) == (10.0, 0.0)
    assert calibration.placement.tilt_direction == "upstream"
    assert calibration.model_dump(exclude={"placement"}) == s.model_dump(exclude={"placement"})
    # the default scenario is its own calibration case
    default = scenario()
    assert calibration_scenario(default) == default


def test_a_tilted_scenario_gets_the_r_of_its_calibration_case(coarse_problem, mesh_at):
    """R is tuned at 10 g / 0° and kept for every scenario (paper §2.4): a 60° scenario's R is
    the 0° mesh's, not the one that would give R_sys = 121 Ω on its own mesh."""
    from rfasim.physics.calibration import calibrate_on_mesh, with_calibrated_resistance

    problem, s = coarse_problem
    tilted = scenario(protocol=SHORT_PROTOCOL, placement={"angle_deg": 60.0})
    tilted_mesh = mesh_at(60.0, "downstream")
    calibrated = with_calibrated_resistance(tilted, tilted_mesh)
    own, _ = calibrate_on_mesh(tilted_mesh, tilted)
    expected, _ = calibrate_on_mesh(problem.mesh, s)
    assert calibrated.electrical.external_resistance_ohm_m2 == pytest.approx(expected, rel=1e-5)
    assert abs(own / expected - 1) > 1e-3
    assert calibrated.placement == tilted.placement


@pytest.fixture(scope="module")
def hot_run(coarse_mesh):
    """60 W in still blood for 3 s: the blood passes 80 °C and the tissue 90 and 100 °C."""
    s = scenario(protocol=SHORT_PROTOCOL | {"power_w": 60.0})
    with ng.TaskManager():
        solver = ElectroThermal(coarse_mesh, s)
        return s, solver, solver.run()


@pytest.mark.slow
def test_each_safety_threshold_is_reported_at_its_first_step_where_its_region_is_hottest(hot_run):
    s, solver, result = hot_run
    columns = {"tissue_critical": ("max_tissue_temperature_c", s.safety.tissue_critical_c),
               "steam_pop": ("max_tissue_temperature_c", s.safety.steam_pop_c),
               "blood_char": ("max_blood_temperature_c", s.safety.blood_char_c)}
    for key, (column, threshold) in columns.items():
        first = next(row["time_s"] for row in result.timeseries if row[column] > threshold)
        assert result.first_exceedance_s[key] == first, key
    # the tissue lies below the blood–tissue plane z = 0, the blood above it
    assert result.first_exceedance_location_mm["steam_pop"][2] <= 1e-9
    assert result.first_exceedance_location_mm["blood_char"][2] >= -1e-9
    assert result.peak_blood_temperature.max() == pytest.approx(max(r["max_blood_temperature_c"] for r in result.timeseries))


@pytest.mark.slow
def test_the_safety_volumes_shrink_with_the_threshold_and_vanish_above_the_peak(hot_run):
    from types import SimpleNamespace

    from rfasim.report.summary import safety_summary
    s, solver, result = hot_run

    def volumes(**thresholds):
        scenario_ = s.model_copy(update={"safety": s.safety.model_copy(update=thresholds)})
        run = SimpleNamespace(electrothermal=result, solver=solver, mesh=solver.mesh, scenario=scenario_)
        return {key: event["volume_mm3"] for key, event in safety_summary(run).items()}

    default = volumes()
    assert default["tissue_critical"] > default["steam_pop"] > 0 and default["blood_char"] > 0
    peak = max(r["max_tissue_temperature_c"] for r in result.timeseries)
    assert volumes(tissue_critical_c=min(peak + 1.0, 150.0))["tissue_critical"] == 0.0


def test_the_impedance_change_splits_by_region_as_for_resistors_in_series():
    """The lead-field theorem (rfasim.physics.electrical): a column of two conductors in series
    between the driven top and a Robin bottom (R_sys = L₁/(σ₁A) + L₂/(σ₂A) + R/A, exact for P1)
    with σ₂ raised by half: the change L₂/A (1/σ₂' − 1/σ₂) is all the lower conductor's, and the
    measured R_sys changes by it."""
    from netgen.occ import X, Y, Z, Box, Glue, OCCGeometry, Pnt

    from rfasim.physics.electrical import ImpedanceReference, PotentialSolver

    side, upper_length, lower_length = 2e-3, 1e-3, 3e-3
    upper = Box(Pnt(0, 0, lower_length), Pnt(side, side, lower_length + upper_length)).mat("upper")
    lower = Box(Pnt(0, 0, 0), Pnt(side, side, lower_length)).mat("lower")
    upper.faces.Max(Z).name, lower.faces.Min(Z).name = "top", "bottom"
    for box in (upper, lower):
        for face in (box.faces.Min(X), box.faces.Max(X), box.faces.Min(Y), box.faces.Max(Y)):
            face.name = "side"
    mesh = ng.Mesh(OCCGeometry(Glue([upper, lower])).GenerateMesh(maxh=0.8e-3))
    area, resistance = side**2, 2e-4  # [m²], [Ω·m²]
    solver = PotentialSolver(mesh, 1, driven="top", ground=None, robin="bottom", external_resistance=resistance)
    sigma_upper, sigma_lower, raised = 0.6, 0.4, 0.6

    def conductivity(lower_value):
        return mesh.MaterialCF({"upper": sigma_upper, "lower": lower_value})

    def series(lower_value):
        return upper_length / (sigma_upper * area) + lower_length / (lower_value * area) + resistance / area

    before_sigma, after_sigma = conductivity(sigma_lower), conductivity(raised)
    reference = ImpedanceReference(before_sigma, solver.solve_at_power(before_sigma, 2.0))
    after = solver.solve_at_power(after_sigma, 30.0)
    assert reference.state.impedance == pytest.approx(series(sigma_lower), rel=1e-8)
    assert after.impedance == pytest.approx(series(raised), rel=1e-8)
    parts = solver.impedance_change_by_material(reference, after_sigma, after)
    expected = lower_length / area * (1 / raised - 1 / sigma_lower)
    assert parts["lower"] == pytest.approx(expected, rel=1e-8)
    assert parts["upper"] == 0.0


@pytest.mark.parametrize("pointwise", [False, True])
def test_the_impedance_parts_add_up_to_the_discrete_change_on_a_curved_mesh(pointwise):
    """The lead-field split at the form's own quadrature: with σ varying inside the elements of
    a curved mesh (a warmed sphere in a box), its parts add up to the change of the computed
    R_sys to the solver's tolerance, both integrated (the first assembly of a σ) and from the
    values at the stiffness's points (from its second, CoefficientStiffness)."""
    from netgen.occ import Z, Box, Glue, OCCGeometry, Pnt, Sphere

    from rfasim.physics.electrical import ImpedanceReference, PotentialSolver

    ball = Sphere(Pnt(0.5e-3, 0.5e-3, 0.5e-3), 0.3e-3).mat("ball")
    box = (Box(Pnt(0, 0, 0), Pnt(1e-3, 1e-3, 1e-3)) - ball).mat("box")
    box.faces.Max(Z).name, box.faces.Min(Z).name = "top", "bottom"
    mesh = ng.Mesh(OCCGeometry(Glue([box, ball])).GenerateMesh(maxh=0.25e-3))
    mesh.Curve(2)
    solver = PotentialSolver(mesh, 1, driven="top", ground=None, robin="bottom", external_resistance=2e-4)
    temperature = ng.GridFunction(ng.H1(mesh, order=1))
    sigma = mesh.MaterialCF({"box": 0.4, "ball": 0.6}) * (1 + 0.02 * (temperature - 37))
    frozen = ng.GridFunction(temperature.space)
    frozen.Set(37.0)
    reference = ImpedanceReference(mesh.MaterialCF({"box": 0.4, "ball": 0.6}) * (1 + 0.02 * (frozen - 37)),
                                   solver.solve_at_power(mesh.MaterialCF({"box": 0.4, "ball": 0.6}), 1.0))
    distance = ((ng.x - 0.5e-3) ** 2 + (ng.y - 0.5e-3) ** 2 + ng.z**2) ** 0.5
    solved = []  # (temperature gradient [K/m], state)
    for gradient in (4e4, 3e4) if pointwise else (4e4,):
        temperature.Set(37 + gradient * distance)
        solved.append((gradient, solver.solve_at_power(sigma, 30.0)))
    assert (solver._reassembly is not None) == pointwise
    # the last state, then the first again with its field restored
    for gradient, state in reversed(solved):
        temperature.Set(37 + gradient * distance)
        parts = solver.impedance_change_by_material(reference, sigma, state)
        change = state.impedance - reference.state.impedance
        assert abs(change) > 0.05 * reference.state.impedance
        assert sum(parts.values()) == pytest.approx(change, rel=1e-7)
        assert parts["box"] < parts["ball"] < 0  # σ rose everywhere, and most in the larger, hotter box
