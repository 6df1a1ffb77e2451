"""Richardson estimates of the discretisation studies, checked on closed-form sequences."""

import math

import pytest

from rfasim.config import build_scenario
from rfasim.physics.electrothermal import protocol_steps
from rfasim.verification.checks import Check
from rfasim.verification.discretisation import grid_convergence_index, richardson, with_time_steps


def test_richardson_recovers_order_and_error_of_a_quadratic_sequence():
    # q(h) = 2 + 3h² at h = 1, 1/2, 1/4: order 2, error at h = 1/2 is 3/4
    estimate = richardson(5.0, 2.75, 2.1875, ratio=2.0)
    assert estimate.order == pytest.approx(2.0, rel=1e-12)
    assert estimate.middle_error == pytest.approx(0.75, rel=1e-12)
    assert estimate.extrapolated == pytest.approx(2.0, rel=1e-12)
    assert estimate.middle_relative_error == pytest.approx(0.75 / 2.0, rel=1e-12)


def test_richardson_first_order_with_ratio_three():
    # q(h) = 1 − h at h = 9, 3, 1: order 1, error at h = 3 is 3
    estimate = richardson(-8.0, -2.0, 0.0, ratio=3.0)
    assert estimate.order == pytest.approx(1.0, rel=1e-12)
    assert estimate.extrapolated == pytest.approx(1.0, rel=1e-12)
    assert estimate.middle_error == pytest.approx(3.0, rel=1e-12)


@pytest.mark.parametrize("levels", [(1.0, 1.2, 1.1), (1.0, 1.1, 1.3), (1.0, 1.1, 1.1)])
def test_richardson_without_convergence_has_no_order_and_falls_back_to_the_finest_level(levels):
    # oscillating, diverging, stalled
    estimate = richardson(*levels, ratio=2.0)
    assert math.isnan(estimate.order)
    assert estimate.extrapolated == levels[2]
    assert estimate.middle_error == pytest.approx(abs(levels[1] - levels[2]), rel=1e-12)


def test_gci_of_a_quadratic_sequence_by_hand():
    # q(h) = 2 + 3h² at h = 1, 1/2, 1/4 (formal order 2): error estimate at h = 1/2 is 0.75,
    # GCI = 1.25 · 0.75 / 2.75
    convergence = grid_convergence_index(5.0, 2.75, 2.1875, ratio=2.0, formal_order=2.0)
    assert convergence.gci == pytest.approx(1.25 * 0.75 / 2.75, rel=1e-12)
    assert convergence.reason == ""


@pytest.mark.parametrize(("levels", "formal", "reason"), [
    ((1.0, 1.2, 1.1), 1.0, "not monotonically convergent"),  # oscillating
    ((1.0, 1.1, 1.3), 1.0, "not monotonically convergent"),  # diverging
    ((1.0, 1.1, 1.1), 1.0, "not monotonically convergent"),  # stalled
    ((1.0, 1.0 + 1 / 32, 1.0 + 1 / 32 + 1 / 1024), 1.0, "observed order 5.00 outside [0.5, 2]"),  # far above first order
    ((1.0, 1.1, 1.19), 2.0, "outside [1, 4]"),  # order 0.15: far below second order
])
def test_gci_refuses_a_triple_it_cannot_trust(levels, formal, reason):
    """Such triples passed before: the extrapolation fell back to the finest level, or took an
    observed order of 5 at face value (the triple's last step is 0.1 %)."""
    convergence = grid_convergence_index(*levels, ratio=2.0, formal_order=formal)
    assert math.isnan(convergence.gci)
    assert reason in convergence.reason
    assert not Check("s", "q", convergence.gci, 0.0, 0.02, "at most").passed


def test_gci_check_passes_within_and_fails_beyond_the_tolerance():
    # q(h) = 1 + 0.01 h at h = 4, 2, 1: error at h = 2 is 0.02 → GCI = 1.25 · 0.02 / 1.02 = 2.45 %
    convergence = grid_convergence_index(1.04, 1.02, 1.01, ratio=2.0, formal_order=1.0)
    assert convergence.gci == pytest.approx(1.25 * 0.02 / 1.02, rel=1e-9)
    assert not Check("s", "q", convergence.gci, 0.0, 0.02, "at most").passed
    assert Check("s", "q", convergence.gci, 0.0, 0.025, "at most").passed


def test_time_step_scaling_keeps_the_protocol_durations_and_halves_the_steps():
    scenario = build_scenario()
    finer = with_time_steps(scenario, 0.5)
    assert finer.protocol.time_step_rf_s == scenario.protocol.time_step_rf_s / 2
    assert finer.protocol.time_step_relaxation_s == scenario.protocol.time_step_relaxation_s / 2
    assert finer.protocol.time_step_relaxation_max_s == scenario.protocol.time_step_relaxation_max_s / 2
    assert finer.protocol.relaxation_step_growth == pytest.approx(scenario.protocol.relaxation_step_growth**0.5)
    # the graded tail's last remainder may join its neighbour, so halving is ±2 steps from doubling
    assert abs(len(protocol_steps(finer)) - 2 * len(protocol_steps(scenario))) <= 2
    assert protocol_steps(finer)[-1].t_end == pytest.approx(protocol_steps(scenario)[-1].t_end)
    assert finer.model_dump(exclude={"protocol"}) == scenario.model_dump(exclude={"protocol"})


def test_time_step_levels_reuse_the_configuration_without_changing_the_result():
    """The factor-1 level (stages before the transient shared with the other level) equals a
    plain run of the same scenario (to the Krylov tolerance: threads sum in any order)."""
    from rfasim.pipeline import run_scenario
    from rfasim.verification.discretisation import time_step_levels
    from tests.conftest import scenario

    s = scenario(protocol={"rf_duration_s": 8.0, "relaxation_s": 2.0, "time_step_rf_s": 1.0, "time_step_relaxation_s": 1.0})
    coarse, default = time_step_levels(s, (2.0, 1.0))
    assert (coarse.factor, default.factor) == (2.0, 1.0) and coarse.elements == default.elements
    plain = run_scenario(s).lesion.damage.to_mm()
    assert (default.depth_mm, default.width_mm, default.volume_mm3) == pytest.approx(
        (plain["depth_mm"], plain["width_mm"], plain["volume_mm3"]), rel=1e-6)
    assert coarse.volume_mm3 != default.volume_mm3
    assert default.flow_steps == 0 and default.flow_settled != default.flow_settled  # still blood: no flow phase (NaN)


def test_protocol_steps_by_hand():
    """RF 3 s at ≤ 1 s; standby 2 s at ≤ 1.5 s (two equal steps of 1 s, the irrigation switch
    on a boundary); then 10 s graded from 1.5 s by 2 up to 4 s: 1.5, 3, 4, and 1.5 s left, which
    is not shorter than half of 4 s? it is (1.5 < 2): it joins the 4 s step (5.5 s)."""
    s = build_scenario(overrides={
        "protocol": {"rf_duration_s": 3.0, "relaxation_s": 12.0, "time_step_rf_s": 1.0, "time_step_relaxation_s": 1.5,
                     "relaxation_step_growth": 2.0, "time_step_relaxation_max_s": 4.0},
        "flow": {"standby_duration_s": 2.0},
    })
    steps = protocol_steps(s)
    assert [step.dt for step in steps] == pytest.approx([1, 1, 1, 1, 1, 1.5, 3, 5.5])
    assert [step.power for step in steps] == [30.0] * 3 + [0.0] * 5
    assert steps[-1].t_end == pytest.approx(15.0)
    assert steps[4].t_end == pytest.approx(5.0)  # end of the standby irrigation


def test_growth_one_gives_equal_relaxation_steps():
    s = build_scenario(overrides={"protocol": {"relaxation_s": 62.0, "relaxation_step_growth": 1.0}})
    tail = [step.dt for step in protocol_steps(s) if step.t_end > s.protocol.rf_duration_s + s.flow.standby_duration_s]
    assert tail == pytest.approx([s.protocol.time_step_relaxation_s] * len(tail))
    assert sum(tail) == pytest.approx(62.0 - s.flow.standby_duration_s)
