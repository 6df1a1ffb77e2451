"""verification/sensitivity.py: which stages a choice reruns, the tornado chart and the table
(from hand-made variants), and the spans the validate item checks."""

from __future__ import annotations

import pytest

from rfasim.config import build_scenario
from rfasim.verification import sensitivity
from rfasim.verification.sensitivity import CHOICES, Variant

#: whole coarse simulations or solver runs: skipped by the quick development subset (README)
pytestmark = pytest.mark.slow


def test_every_choice_is_a_config_field_and_leaves_its_default_out():
    scenario = build_scenario()
    for choice in CHOICES:
        default = sensitivity.default_value(scenario, choice)
        assert default not in choice.alternatives, choice.label
        for value in choice.alternatives:
            moved = build_scenario(overrides=choice.override(value))
            assert sensitivity.default_value(moved, choice) == value


@pytest.mark.parametrize("field, stage", [
    ("electrode_length_mm", "configuration"), ("bulk_modulus_kpa", "configuration"), ("dynamic_viscosity", "configuration"),
    ("model", "transient"), ("relaxation_s", "transient"), ("threshold", "lesion"), ("criterion", "lesion"),
])
def test_a_choice_reruns_only_the_stages_it_feeds(field, stage):
    assert next(c for c in CHOICES if c.field == field).stage == stage


def _variants():
    base = Variant("default", None, 4.0, 8.0, 100.0, 1.4)
    moved = [
        Variant(CHOICES[0].label, 4.0, 3.0, 8.0, 120.0, 1.5),
        Variant(CHOICES[1].label, 0.3, 4.2, 7.6, 100.0, 1.4),
        Variant(CHOICES[1].label, 0.5, 3.8, 8.4, 90.0, 1.4),
    ]
    return base, moved


def test_relative_changes_and_spans_by_hand():
    base, moved = _variants()
    assert moved[0].relative_change(base) == pytest.approx({"depth_mm": -0.25, "width_mm": 0.0, "volume_mm3": 0.2})
    spans = sensitivity.spans(base, moved)
    assert spans[CHOICES[1].label] == pytest.approx({"depth_mm": 0.05, "width_mm": 0.05, "volume_mm3": 0.1})


def test_tornado_chart_and_table_are_written(tmp_path):
    base, moved = _variants()
    scenario = build_scenario()
    choices = CHOICES[:2]
    sensitivity.tornado_chart(tmp_path / "tornado.png", scenario, base, moved, choices)
    assert (tmp_path / "tornado.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    sensitivity.write_table(tmp_path / "table.md", scenario, base, moved, choices)
    rows = [line for line in (tmp_path / "table.md").read_text().splitlines() if line.startswith("| ") and "%" in line]
    assert len(rows) == 3
    assert "-25.0 %" in rows[0] and "+20.0 %" in rows[0]
    assert not list(tmp_path.glob(".*tmp"))
