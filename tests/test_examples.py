"""The worked examples (examples/*.py, Jupytext percent scripts) run top to bottom in their quick
mode (RFASIM_EXAMPLE_QUICK=1: coarse mesh, still blood, short protocols) and print what they
promise."""

from __future__ import annotations

import runpy
from pathlib import Path

import pytest

#: whole coarse simulations: skipped by the quick development subset (README)
pytestmark = pytest.mark.slow

EXAMPLES = Path(__file__).parent.parent / "examples"


@pytest.fixture
def quick(tmp_path, monkeypatch):
    """Quick mode, in an empty working folder (the examples save their figure there)."""
    monkeypatch.setenv("RFASIM_EXAMPLE_QUICK", "1")
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_protocol_comparison(quick, capsys):
    names = runpy.run_path(str(EXAMPLES / "protocol_comparison.py"), run_name="__main__")
    table = names["table"]
    assert [row["preset"] for row in table] == ["paper", "hpsd", "vhpsd"]
    assert all(row["V_mm3"] > 0 and row["D_mm"] > 0 for row in table)
    printed = capsys.readouterr().out
    assert all(f"\n{preset} " in printed for preset in ("paper", "hpsd", "vhpsd"))
    assert (quick / names["FIGURE"]).stat().st_size > 0


def test_wall_thickness(quick, capsys):
    names = runpy.run_path(str(EXAMPLES / "wall_thickness.py"), run_name="__main__")
    results = names["results"]
    assert set(results) == {(1.5, "board"), (1.5, "blood"), (20.0, "board")}
    for backing in ("board", "blood"):  # the thinnest accepted wall: the lesion reaches through, its depth the wall
        thin = results[1.5, backing]
        assert thin["transmural"] is True and thin["transmural_margin_mm"] == 0
        assert thin["depth_mm"] == pytest.approx(1.5) and thin["wall_thickness_mm"] == 1.5
    assert results[20.0, "board"]["transmural"] is False and results[20.0, "board"]["transmural_margin_mm"] > 10
    # blood below a thin wall conducts: a lower impedance than the insulating board's
    assert results[1.5, "blood"]["initial_impedance_ohm"] < results[1.5, "board"]["initial_impedance_ohm"]
    assert "True" in capsys.readouterr().out
    assert (quick / names["FIGURE"]).stat().st_size > 0


def test_temperature_control(quick, capsys):
    """Still blood, target 60 °C, limit 15 W, steps of 0.25 s (the example): at 15 W the
    thermistor rises ~10 K/s, so the limit binds at first; once within 1 °C of the target the
    loop keeps it there, and the power never exceeds the limit (the gains' justification,
    docs/protocols.md)."""
    names = runpy.run_path(str(EXAMPLES / "temperature_control.py"), run_name="__main__")
    rows, target, limit = names["rows"], names["TARGET_C"], names["LIMIT_W"]
    powers = [row["power_w"] for row in rows]
    assert max(powers) <= limit * (1 + 1e-3)
    assert powers[0] == pytest.approx(limit, rel=1e-3) and powers[1] == pytest.approx(limit, rel=1e-3)  # the limit binds
    risen = next(i for i, row in enumerate(rows) if row["thermistor_c"] >= target - 1.0)
    assert rows[risen]["time_s"] < 3.0  # the rise, then 2 s or more of control
    assert all(abs(row["thermistor_c"] - target) <= 1.0 for row in rows[risen:])
    assert min(powers[risen:]) < 0.5 * limit  # the loop, not the limit, sets the power now
    assert all(row["thermistor_target_c"] == target and row["segment"] == 0.0 for row in rows)
    assert "thermistor" in capsys.readouterr().out
    assert (quick / names["FIGURE"]).stat().st_size > 0


def test_impedance_drop(quick, capsys):
    """The split adds up to the drop; each bound grows with its temperature, the blood at the
    saline's temperature raises R_sys, and tissue and blood at their hottest bound the run's drop
    (Rayleigh's monotonicity law)."""
    names = runpy.run_path(str(EXAMPLES / "impedance_drop.py"), run_name="__main__")
    metrics, bounds = names["metrics"], names["bounds"]
    parts = metrics["impedance_drop_by_region_ohm"].values()
    assert sum(parts) == pytest.approx(metrics["impedance_drop_rf_ohm"], abs=1e-3 * max(abs(p) for p in parts))
    assert sum(metrics["impedance_by_region_ohm"].values()) == pytest.approx(metrics["initial_impedance_ohm"], rel=1e-3)
    assert 0 < bounds[("tissue", 60.0)] < bounds[("tissue", 80.0)] < bounds[("tissue", 100.0)]
    assert bounds[("blood", 28.0)] < 0 < bounds[("blood", 47.0)]
    assert names["whole_run_bound"] >= metrics["impedance_drop_rf_ohm"] > 0
    assert "R_sys falls by" in capsys.readouterr().out
