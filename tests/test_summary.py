"""rfasim.report.summary: what the generator shows, checked against hand-computed numbers."""

from __future__ import annotations

import math

import pytest

from rfasim.report.summary import impedance_at, impedance_split, impedance_summary, transmurality


def rows(times, impedances):
    return [{"time_s": t, "impedance_ohm": z} for t, z in zip(times, impedances)]


def test_the_impedance_between_steps_is_linear_and_starts_at_the_initial_value():
    steps = rows([2.0, 4.0, 6.0], [98.0, 95.0, 94.0])
    assert impedance_at(steps, 100.0, 0.0) == 100.0
    assert impedance_at(steps, 100.0, 1.0) == pytest.approx(99.0)  # halfway from 100 to 98
    assert impedance_at(steps, 100.0, 5.0) == pytest.approx(94.5)  # halfway from 95 to 94


def test_the_drops_are_read_at_5_s_and_at_the_end_of_rf_not_in_the_relaxation():
    # RF for 6 s, then relaxation rows with no impedance (no current)
    steps = rows([2.0, 4.0, 6.0, 8.0], [98.0, 95.0, 94.0, math.nan])
    summary = impedance_summary(steps, 100.0, 6.0)
    assert summary["impedance_early_ohm"] == pytest.approx(94.5)
    assert summary["impedance_drop_early_ohm"] == pytest.approx(5.5)
    assert summary["impedance_rf_end_ohm"] == pytest.approx(94.0)
    assert summary["impedance_drop_rf_ohm"] == pytest.approx(6.0)


def test_rf_shorter_than_5_s_has_no_early_reading():
    summary = impedance_summary(rows([1.0, 2.0, 3.0], [99.0, 98.5, 98.0]), 100.0, 3.0)
    assert summary["impedance_early_ohm"] is None and summary["impedance_drop_early_ohm"] is None
    assert summary["impedance_drop_rf_ohm"] == pytest.approx(2.0)


def test_the_impedance_is_split_at_the_first_step_with_current_and_its_drop_at_the_last():
    """P_region/I² at the first RF step with current (a controlled step may have none), the drop's
    parts with their signs turned at the last RF step, not in the relaxation."""
    def step(time, current, tissue_w, blood_w, external_w, tissue_change, blood_change):
        return {"time_s": time, "current_a": current, "power_tissue_w": tissue_w, "power_blood_w": blood_w,
                "power_external_w": external_w, "impedance_change_tissue_ohm": tissue_change,
                "impedance_change_blood_ohm": blood_change}

    steps = [step(1.0, 0.0, 0.0, 0.0, 0.0, math.nan, math.nan), step(2.0, 0.5, 2.5, 10.0, 12.5, 0.0, 0.0),
             step(3.0, 0.5, 2.4, 10.0, 12.5, -1.5, 0.25), step(4.0, 0.0, 0.0, 0.0, 0.0, math.nan, math.nan)]
    split = impedance_split(steps, 3.0)
    assert split["impedance_by_region_ohm"] == {"tissue": 10.0, "blood": 40.0, "external": 50.0}
    assert split["impedance_drop_by_region_ohm"] == {"tissue": 1.5, "blood": -0.25}
    no_current = impedance_split(steps[:1], 1.0)
    assert all(math.isnan(v) for v in [*no_current["impedance_by_region_ohm"].values(), *no_current["impedance_drop_by_region_ohm"].values()])


def test_a_lesion_as_deep_as_the_wall_is_transmural_and_a_shallower_one_keeps_its_margin():
    assert transmurality(3.0, 3.0) == {"wall_thickness_mm": 3.0, "transmural": True, "transmural_margin_mm": 0.0}
    assert transmurality(4.8, 20.0) == {"wall_thickness_mm": 20.0, "transmural": False, "transmural_margin_mm": pytest.approx(15.2)}
    assert transmurality(2.99, 3.0)["transmural"] is False
