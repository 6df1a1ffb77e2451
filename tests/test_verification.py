"""``rfasim validate`` (verification/): criteria, the CLI, and that it reproduces the committed
numbers of docs/validation.json (a cheap subset of its items)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rfasim.cli import app
from rfasim.verification import checks
from rfasim.verification.checks import Check

#: whole coarse simulations or solver runs: skipped by the quick development subset (README)
pytestmark = pytest.mark.slow

COMMITTED = Path(__file__).parents[1] / "docs" / "validation.json"
#: the items the test reruns (seconds each); the others are in the committed report only
CHEAP_ITEMS = ("potential_convergence", "energy_balance", "tilted_lesion_reference")

runner = CliRunner()


@pytest.mark.parametrize("measured, criterion, passed", [
    (1.8, "at least", True), (1.74, "at least", False), (2.6, "at least", True),
    (1.9, "within", True), (1.7, "within", False), (2.2, "within relative", True), (2.6, "within relative", False),
    (2.2, "at most", True), (2.3, "at most", False), (-5.0, "at most", True),
    (math.nan, "within", False), (math.nan, "at most", False),
])
def test_check_criteria(measured, criterion, passed):
    # expected 2, tolerance 0.25: at least ≥ 1.75; at most ≤ 2.25; within |m − 2| ≤ 0.25;
    # within relative |m − 2| ≤ 0.5
    assert Check("s", "q", measured, 2.0, 0.25, criterion).passed is passed


def test_validate_reproduces_the_committed_numbers(tmp_path):
    out = tmp_path / "validation"
    result = runner.invoke(app, ["validate", "--out", str(out), *[a for item in CHEAP_ITEMS for a in ("--only", item)]])
    assert result.exit_code == 0, result.output
    rows = json.loads((out / "validation.json").read_text())["checks"]
    committed = [row for row in json.loads(COMMITTED.read_text())["checks"] if row["item"] in CHEAP_ITEMS]
    assert [(r["section"], r["quantity"]) for r in rows] == [(r["section"], r["quantity"]) for r in committed]
    for row, reference in zip(rows, committed):
        # a round-off-level measurement (an imbalance of 4.5e-12) changes with the threads' summation
        # order: its floor is a thousandth of the check's tolerance, not an absolute 1e-12
        assert row["measured"] == pytest.approx(reference["measured"], rel=1e-6, abs=1e-3 * reference["tolerance"]), row["quantity"]
        assert row["expected"] == reference["expected"] and row["passed"]
    text = (out / "validation.md").read_text()
    assert text.count("| pass |") == len(rows)


def test_every_item_is_in_the_committed_report_and_passes_unless_it_is_a_known_open_result():
    rows = json.loads(COMMITTED.read_text())["checks"]
    assert {row["item"] for row in rows} == set(checks.CHECKS)
    assert all(row["passed"] for row in rows if row["item"] not in checks.OPEN_FAILURES)
    for item in checks.OPEN_FAILURES:
        assert not all(row["passed"] for row in rows if row["item"] == item), f"{item} passes now: drop it from OPEN_FAILURES"


def test_an_unknown_item_is_one_line_and_exit_2(tmp_path):
    out = tmp_path / "validation"
    result = runner.invoke(app, ["validate", "--out", str(out), "--only", "hertz"])
    assert result.exit_code == 2
    assert "unknown verification item 'hertz'" in result.output and len(result.output.strip().splitlines()) == 1
    assert not out.exists()


def test_a_failing_check_is_reported_and_exits_3(tmp_path, monkeypatch):
    monkeypatch.setitem(checks.CHECKS, "broken", lambda: [Check("Broken", "value", 1.0, 2.0, 0.1, "within")])
    out = tmp_path / "validation"
    result = runner.invoke(app, ["validate", "--out", str(out), "--only", "broken"])
    assert result.exit_code == 3
    assert "FAILED: Broken: value" in result.output
    assert "**FAIL**" in (out / "validation.md").read_text()


def test_rerunning_one_item_replaces_its_rows_and_keeps_the_others(tmp_path, monkeypatch):
    monkeypatch.setattr(checks, "CHECKS", {
        "first": lambda: [Check("First", "a", 1.0, 1.0, 0.1, "within")],
        "second": lambda: [Check("Second", "b", 2.0, 2.0, 0.1, "within")],
    })
    out = tmp_path / "validation"
    assert runner.invoke(app, ["validate", "--out", str(out)]).exit_code == 0
    monkeypatch.setitem(checks.CHECKS, "first", lambda: [Check("First", "a", 1.05, 1.0, 0.1, "within")])
    assert runner.invoke(app, ["validate", "--out", str(out), "--only", "first"]).exit_code == 0
    report = json.loads((out / "validation.json").read_text())
    assert [(row["item"], row["measured"]) for row in report["checks"]] == [("first", 1.05), ("second", 2.0)]
    assert list(report["wall_time_s"]) == ["first", "second"]
    assert "## `second`" in (out / "validation.md").read_text()


def test_merged_report_takes_the_new_rows_and_timings_and_drops_unknown_items():
    from rfasim.verification.report import merged

    previous = {"checks": [{"item": "a", "v": 1}, {"item": "gone", "v": 0}, {"item": "b", "v": 2}],
                "wall_time_s": {"a": 10.0, "gone": 1.0, "b": 20.0}}
    rows, timings = merged(previous, [{"item": "a", "v": 3}], {"a": 30.0}, ["b", "a"])
    assert rows == [{"item": "b", "v": 2}, {"item": "a", "v": 3}]
    assert timings == {"b": 20.0, "a": 30.0}


@pytest.mark.parametrize("criterion, shown", [("at least", "≥ 2 − 0.25"), ("at most", "≤ 2 + 0.25"), ("within", "2 ± 0.25"),
                                               ("within relative", "2 ± 0.25 rel.")])
def test_the_report_writes_every_criterion(criterion, shown):
    from rfasim.verification.report import markdown

    row = Check("section", "quantity", 1.0, 2.0, 0.25, criterion).row() | {"item": "item"}
    assert f"| quantity | 1 | {shown} |  |  |" in markdown([row], {"item": 1.0}, {"item": "what it solves"})
