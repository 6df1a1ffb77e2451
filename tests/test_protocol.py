"""Protocols (issue 17 item 1): segments, presets, the PI temperature control and the
generator cut-offs. Expectations are worked by hand from the inputs."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import pytest

from conftest import scenario
from rfasim.config import ConfigError, build_scenario, scenario_to_json, scenario_to_toml
from rfasim.config.schema import ProtocolSegment
from rfasim.physics.electrothermal import controlled_power, cutoff_event, protocol_steps
from rfasim.pipeline import irrigation_phases, run_scenario
from rfasim.report.summary import human_summary, summary
from rfasim.units import SI_FACTOR

DOCS = Path(__file__).resolve().parents[1] / "docs" / "protocols.md"

#: 2 s at 40 W and 1 s temperature-controlled (limit 50 W, 5 mL/min), RF steps ≤ 0.75 s; 2 s of
#: relaxation, all of it standby irrigation at 2 mL/min in 1 s steps
TWO_SEGMENTS = {
    "segments": [{"duration_s": 2.0, "power_w": 40.0},
                 {"duration_s": 1.0, "mode": "temperature", "power_w": 50.0, "target_temperature_c": 45.0, "irrigation_ml_min": 5.0}],
    "relaxation_s": 2.0, "time_step_rf_s": 0.75, "time_step_relaxation_s": 1.0,
}


def test_protocol_steps_of_two_segments_by_hand():
    """2 s / 0.75 s → 3 steps of 2/3 s; 1 s / 0.75 s → 2 steps of 0.5 s, the first starting on the
    boundary at 2 s; then the standby irrigation in 2 steps of 1 s."""
    s = build_scenario(overrides={"protocol": TWO_SEGMENTS, "flow": {"standby_duration_s": 30.0}})
    steps = protocol_steps(s)
    assert [step.t_end for step in steps] == pytest.approx([2 / 3, 4 / 3, 2.0, 2.5, 3.0, 4.0, 5.0])
    assert [step.power for step in steps] == [40.0, 40.0, 40.0, 50.0, 50.0, 0.0, 0.0]
    assert [step.irrigation_ml_min for step in steps] == [17.0, 17.0, 17.0, 5.0, 5.0, 2.0, 2.0]
    assert [step.segment for step in steps] == [0, 0, 0, 1, 1, None, None]
    assert s.protocol.rf_duration_s == 3.0 and s.protocol.power_w == 40.0  # derived
    assert irrigation_phases(s) == [17.0, 5.0, 2.0]


def test_a_cutoff_moves_the_relaxation():
    """RF cut off at the end of the 3rd step (2 s): the 2 s of relaxation follow from there."""
    s = build_scenario(overrides={"protocol": TWO_SEGMENTS})
    steps = protocol_steps(s, rf_end=2.0)
    assert [step.t_end for step in steps] == pytest.approx([2 / 3, 4 / 3, 2.0, 3.0, 4.0])
    assert [step.rf for step in steps] == [True, True, True, False, False]


def test_a_4_s_segment_gets_several_steps():
    s = build_scenario(overrides={"protocol": {"preset": "vhpsd", "time_step_rf_s": 0.5, "relaxation_s": 0.0}})
    assert [step.t_end for step in protocol_steps(s)] == pytest.approx([0.5 * k for k in range(1, 9)])


# --------------------------------------------------------------------------- presets

def _documented_presets() -> dict[str, dict[str, str]]:
    """The preset table of docs/protocols.md (between its PRESETS markers), by preset."""
    text = DOCS.read_text(encoding="utf-8").split("<!-- PRESETS -->")[1].split("<!-- /PRESETS -->")[0]
    rows = [line for line in text.splitlines() if line.startswith("| `")]
    table = {}
    for row in rows:
        cells = [cell.strip() for cell in row.strip("|").split("|")]
        table[cells[0].strip("`")] = dict(zip(("duration_s", "mode", "power_w", "target_c", "irrigation", "cutoff_c"), cells[1:7]))
    return table


@pytest.mark.parametrize(("preset", "duration", "mode", "power", "target", "irrigation", "cutoff"), [
    ("paper", 30.0, "power", 30.0, None, 17.0, 50.0),
    ("hpsd", 10.0, "power", 50.0, None, 17.0, 50.0),
    ("vhpsd", 4.0, "temperature", 90.0, 60.0, 8.0, 65.0),
])
def test_preset_values_are_the_documented_ones(preset, duration, mode, power, target, irrigation, cutoff):
    s = build_scenario(overrides={"protocol": {"preset": preset}})
    (segment,) = s.protocol.rf_segments()
    assert (segment.duration_s, segment.mode, segment.power_w, segment.irrigation_ml_min) == (duration, mode, power, irrigation)
    if target is not None:
        assert segment.target_temperature_c == target
    assert s.protocol.cutoff_temperature_c == cutoff
    assert s.protocol.rf_duration_s == duration
    documented = _documented_presets()[preset]
    assert float(documented["duration_s"]) == duration and documented["mode"] == mode
    assert float(documented["power_w"]) == power and float(documented["irrigation"]) == irrigation
    assert float(documented["cutoff_c"]) == cutoff
    assert documented["target_c"] == ("–" if target is None else f"{target:g}")


def test_preset_reads_back_from_its_outputs_and_a_file_value_overrides_its_cutoff():
    s = build_scenario(overrides={"protocol": {"preset": "vhpsd"}})
    assert build_scenario(tomllib.loads(scenario_to_toml(s))) == s
    assert build_scenario(json.loads(scenario_to_json(s))) == s
    lower = build_scenario({"protocol": {"preset": "vhpsd", "cutoff_temperature_c": 62.0}})
    assert lower.protocol.cutoff_temperature_c == 62.0


def test_segments_read_back_from_the_printed_toml():
    s = build_scenario(overrides={"protocol": TWO_SEGMENTS})
    text = scenario_to_toml(s)
    assert text.splitlines().count("[[protocol.segments]]") == 2 and "\nrf_duration_s" not in text
    assert build_scenario(tomllib.loads(text)) == s


def test_every_segment_field_has_a_unit_and_a_source():
    for name, field in ProtocolSegment.model_fields.items():
        extra = field.json_schema_extra or {}
        assert extra.get("unit") in SI_FACTOR and extra.get("source", "").strip(), name


# --------------------------------------------------------------------------- bad input

BAD = {
    "empty segments": ({"segments": []}, "protocol.segments is empty"),
    "zero duration": ({"segments": [{"duration_s": 0.0}]}, "protocol.segments.0.duration_s: "),
    "negative duration": ({"segments": [{"duration_s": 1.0}, {"duration_s": -2.0}]}, "protocol.segments.1.duration_s: "),
    "negative power": ({"segments": [{"duration_s": 1.0, "power_w": -5.0}]}, "protocol.segments.0.power_w: "),
    "zero power limit": ({"segments": [{"duration_s": 1.0, "mode": "temperature", "power_w": 0.0}]}, "protocol.segments.0.power_w: "),
    "target below body": ({"segments": [{"duration_s": 1.0, "mode": "temperature", "target_temperature_c": 36.0}]},
                          "target_temperature_c = 36 °C must exceed the body temperature"),
    "target above the cut-off": ({"segments": [{"duration_s": 1.0, "mode": "temperature", "target_temperature_c": 55.0}]},
                                 "must lie below protocol.cutoff_temperature_c"),
    "unknown preset": ({"preset": "turbo"}, "protocol.preset: "),
    "both": ({"segments": [{"duration_s": 1.0}], "power_w": 40.0}, "not both"),
    "preset and shorthand": ({"preset": "hpsd", "rf_duration_s": 5.0}, "protocol.preset = 'hpsd' sets the segments"),
    "unknown mode": ({"segments": [{"duration_s": 1.0, "mode": "impedance"}]}, "protocol.segments.0.mode: "),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_protocol_is_one_line(case):
    protocol, expected = BAD[case]
    with pytest.raises(ConfigError) as error:
        build_scenario({"protocol": protocol})
    message = str(error.value)
    assert expected in message and "\n" not in message


def test_segments_in_a_file_and_the_power_flag_are_both():
    with pytest.raises(ConfigError, match="not both"):
        build_scenario({"protocol": {"segments": [{"duration_s": 1.0}]}}, {"protocol": {"power_w": 40.0}})


# --------------------------------------------------------------------------- the controller and the cut-offs

def test_controlled_power_by_hand():
    """Kp 2 W/K, Ki 3 W/(K·s), limit 50 W, target 60 °C, dt 0.5 s."""
    segment = ProtocolSegment(duration_s=1.0, mode="temperature", power_w=50.0, target_temperature_c=60.0,
                              proportional_gain_w_per_k=2.0, integral_gain_w_per_k_s=3.0)
    # 5 K below: 2·5 + (4 + 3·5·0.5) = 10 + 11.5 = 21.5 W, unclipped; the integral becomes 11.5 W
    assert controlled_power(segment, 55.0, 0.5, 4.0) == pytest.approx((21.5, 11.5))
    # 23 K below: 46 + 34.5 + 10 > 50: clipped at the limit, the integral held at 10 W
    assert controlled_power(segment, 37.0, 0.5, 10.0) == pytest.approx((50.0, 10.0))
    # 4 K above with a 5 W integral: −8 + 5 < 0: no power, the integral held at 5 W
    assert controlled_power(segment, 64.0, 0.5, 5.0) == pytest.approx((0.0, 5.0))
    # the first step of a rise: 46 + 34.5 > 50, the limit, with the integral held at 0 (it gave
    # 46 + 0 = 46 W, below the limit: vhpsd delivered 46–50 of its 90 W, 190 J in 4 s)
    assert controlled_power(segment, 37.0, 0.5, 0.0) == pytest.approx((50.0, 0.0))


def test_cutoff_event_by_hand():
    s = build_scenario(overrides={"protocol": {"cutoff_impedance_rise_ohm": 10.0, "cutoff_temperature_c": 50.0}})
    assert cutoff_event(s, 120.0, 129.9, 49.9) is None
    assert cutoff_event(s, 120.0, math.nan, 49.9) is None  # a step without power
    impedance = cutoff_event(s, 120.0, 130.5, 30.0)
    assert impedance["reason"] == "impedance rise" and impedance["value"] == pytest.approx(10.5)
    assert cutoff_event(s, 120.0, 100.0, 50.1)["reason"] == "thermistor temperature"
    off = build_scenario(overrides={"protocol": {"generator_cutoffs": False}})
    assert cutoff_event(off, 120.0, 200.0, 99.0) is None


def test_a_cutoff_ends_the_rf_and_is_reported(coarse_mesh):
    """Still blood at 30 W with a 50 °C thermistor cut-off: the RF stops at the end of the first
    step whose reading exceeds 50 °C, and 1 s of relaxation follows from there."""
    s = scenario(protocol={"power_w": 30.0, "rf_duration_s": 3.0, "relaxation_s": 1.0, "time_step_rf_s": 0.5,
                           "time_step_relaxation_s": 1.0, "generator_cutoffs": True, "cutoff_temperature_c": 50.0})
    run = run_scenario(s, threads=1)
    rows = run.electrothermal.timeseries
    first_hot = next(row["time_s"] for row in rows if row["thermistor_c"] > 50.0)
    assert first_hot < 3.0
    assert [row["time_s"] for row in rows] == pytest.approx([t for t in (0.5, 1.0, 1.5, 2.0, 2.5) if t <= first_hot] + [first_hot + 1.0])
    assert rows[-1]["power_w"] == 0.0
    data = summary(run)
    cutoff = data["generator_cutoff"]
    assert cutoff["reason"] == "thermistor temperature" and cutoff["time_s"] == pytest.approx(first_hot)
    assert cutoff["limit"] == 50.0 and cutoff["value"] > 50.0
    assert data["rf_end_s"] == pytest.approx(first_hot)
    assert f"RF cut off by the generator at {first_hot:g} s: thermistor temperature" in human_summary(data)
