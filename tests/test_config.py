"""The scenario configuration: defaults, metadata, TOML round trip, overrides and one-line errors.

Expected numbers are the paper's values (and their hand conversions to SI), never the code's output.
"""

from __future__ import annotations

import copy
import math
import re
import tomllib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import BaseModel, ValidationError

from rfasim.config import ConfigError, Scenario, build_scenario, load_scenario, scenario_to_toml
from rfasim.config.schema import ConstantMaterial, Section
from rfasim.units import SI_FACTOR


def config_error(data=None, overrides=None) -> str:
    """The message of the ConfigError that build_scenario raises; it must be one line."""
    with pytest.raises(ConfigError) as info:
        build_scenario(data, overrides)
    message = str(info.value)
    assert message.strip(), "empty error message"
    assert "\n" not in message and "\r" not in message, f"multi-line message: {message!r}"
    return message


# --------------------------------------------------------------------------- defaults = the paper


def test_defaults_are_the_papers_values():
    s = Scenario()
    # geometry (paper §2.1)
    assert (s.domain.radius_mm, s.domain.blood_height_mm) == (40.0, 40.0)
    assert (s.domain.tissue_thickness_mm, s.domain.board_thickness_mm) == (20.0, 20.0)
    assert s.catheter.diameter_mm == 2.33  # 7 Fr = 7/3 mm
    assert s.catheter.pore_count == 6
    # protocol (paper §2.6)
    assert s.protocol.power_w == 30.0
    assert s.protocol.rf_duration_s == 30.0
    assert s.placement.contact_force_g == 10.0
    assert s.placement.angle_deg == 0.0
    # materials (paper Table 1 and §2.4)
    m = s.materials
    assert m.blood.conductivity_at_body_temperature == 1.2
    assert m.blood.conductivity_temperature_coefficient == 0.011
    assert (m.blood.density, m.blood.specific_heat, m.blood.thermal_conductivity) == (1020.0, 3454.0, 0.3)
    assert m.tissue.conductivity_at_body_temperature == 0.54
    assert m.tissue.conductivity_temperature_coefficient == 0.015
    assert m.tissue.heat_capacity_constant == pytest.approx(3.643e6, rel=1e-12)
    assert m.tissue.heat_capacity_exponential == pytest.approx(3533.0, rel=1e-12)
    assert m.tissue.heat_capacity_rate == 0.06263
    assert m.tissue.thermal_conductivity_constant == 0.5655
    assert m.tissue.thermal_conductivity_exponential == 5.034e-12
    assert m.tissue.thermal_conductivity_rate == 0.263
    assert m.electrode.electrical_conductivity == 4.6e6
    assert (m.electrode.density, m.electrode.specific_heat, m.electrode.thermal_conductivity) == (21500.0, 132.0, 71.0)
    assert m.board.electrical_conductivity == 1e-10
    assert (m.board.density, m.board.specific_heat, m.board.thermal_conductivity) == (1185.0, 1466.0, 0.209)
    assert m.thermistor.thermal_conductivity == 0.038
    assert (m.thermistor.density, m.thermistor.specific_heat) == (32.0, 835.0)
    # electrical and thermal boundary conditions (paper §2.3)
    assert s.electrical.target_system_resistance_ohm == 121.0
    assert (s.electrical.calibration_contact_force_g, s.electrical.calibration_angle_deg) == (10.0, 0.0)
    assert s.thermal.body_temperature_c == 37.0
    assert s.thermal.saline_temperature_c == 28.0
    # flow (paper §2.6)
    assert s.flow.irrigation_rf_ml_min == 17.0
    assert s.flow.irrigation_standby_ml_min == 2.0
    assert s.flow.blood_velocity_m_s == 0.5
    # mechanics (paper §2.4)
    assert s.mechanics.stiffness_kpa == 10.3


def test_default_scenario_equals_empty_build():
    assert build_scenario() == Scenario()
    assert build_scenario({}, {}) == Scenario()
    assert load_scenario(None) == Scenario()


def test_sections_are_frozen():
    s = Scenario()
    with pytest.raises(ValidationError):
        s.protocol.power_w = 50.0  # type: ignore[misc]


# --------------------------------------------------------------------------- units and sources


def _is_section(annotation) -> bool:
    return isinstance(annotation, type) and issubclass(annotation, BaseModel)


def _leaf_fields(model: type[BaseModel], prefix: str = "", parent_source: str = ""):
    """(dotted name, unit, source, parent source) of every non-section field, recursively."""
    for name, field in model.model_fields.items():
        extra = field.json_schema_extra or {}
        dotted = f"{prefix}{name}"
        if _is_section(field.annotation):
            yield from _leaf_fields(field.annotation, dotted + ".", extra.get("source", ""))
        else:
            yield dotted, extra.get("unit"), extra.get("source"), parent_source


LEAVES = list(_leaf_fields(Scenario))


def test_the_walk_finds_every_section():
    sections = {name.split(".")[0] for name, *_ in LEAVES}
    assert sections == set(Scenario.model_fields)
    assert len(LEAVES) > 80


@pytest.mark.parametrize(("name", "unit", "source", "parent_source"), LEAVES, ids=[leaf[0] for leaf in LEAVES])
def test_every_leaf_field_has_a_unit_and_a_source(name, unit, source, parent_source):
    assert isinstance(unit, str) and unit.strip(), f"{name}: no unit"
    assert unit in SI_FACTOR, f"{name}: unit {unit!r} unknown to rfasim.units"
    # ConstantMaterial's own fields have an empty source: the material's field in MaterialsConfig gives it
    effective = source or parent_source
    assert isinstance(effective, str) and effective.strip(), f"{name}: no source"


def test_constant_materials_take_their_source_from_the_parent_field():
    constant_leaves = [leaf for leaf in LEAVES if leaf[0].split(".")[1] in ("board", "electrode", "thermistor", "shaft")]
    assert len(constant_leaves) == 4 * len(ConstantMaterial.model_fields)
    for name, _unit, _source, parent_source in constant_leaves:
        assert parent_source.strip(), name


TOML_VALUE_LINE = re.compile(r"^(?P<key>[A-Za-z_][A-Za-z0-9_]*) = (?P<value>.+?) # (?P<comment>.*)$")
TOML_COMMENT = re.compile(r"^\[(?P<unit>[^\]]+)\] (?P<description>.+?) — source: (?P<source>.*)$")


def _value_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if re.match(r"^[A-Za-z_][A-Za-z0-9_]* = ", line)]


#: the protocol prints the one form that defines its RF (docs/protocols.md): the default's
#: shorthand power_w / rf_duration_s, not its (unset) preset and (empty) segments
NOT_PRINTED_BY_DEFAULT = ("protocol.preset", "protocol.segments")


@pytest.mark.parametrize("scenario", [Scenario(), build_scenario(overrides={"placement": {"angle_deg": 45.0}})])
def test_every_printed_value_carries_unit_and_source(scenario):
    text = scenario_to_toml(scenario)
    lines = _value_lines(text)
    assert len(lines) == len(LEAVES) - len(NOT_PRINTED_BY_DEFAULT)
    for line in lines:
        match = TOML_VALUE_LINE.match(line)
        assert match, f"no comment: {line}"
        comment = TOML_COMMENT.match(match["comment"])
        assert comment, f"comment lacks [unit] … — source: …: {line}"
        assert comment["unit"].strip() and comment["unit"] in SI_FACTOR, line
        assert comment["description"].strip(), line
        assert comment["source"].strip(), f"empty source: {line}"


def test_printed_constant_material_sources():
    text = scenario_to_toml(Scenario())
    board = text.split("[materials.board]")[1].split("[materials.electrode]")[0]
    electrode = text.split("[materials.electrode]")[1].split("[materials.thermistor]")[0]
    assert _value_lines(board) and all("source: paper Table 1 (PMMA)" in line for line in _value_lines(board))
    assert _value_lines(electrode) and all("source: paper Table 1 (Pt–Ir)" in line for line in _value_lines(electrode))


# --------------------------------------------------------------------------- TOML round trip

CUSTOM = {
    "placement": {"angle_deg": 45.0, "tilt_direction": "upstream", "contact_force_g": 20.0},
    "protocol": {"power_w": 20.0, "rf_duration_s": 60.0},
    "materials": {"tissue": {"law_validity_limit_c": 95.0}, "blood": {"conductivity_at_body_temperature": 0.7}},
    "cell_death": {"model": "oneill", "calibration": "literature", "arrhenius": {"e2": 90.0}},
    "lesion": {"criterion": "not_alive"},
    "mesh": {"resolution": "medium", "element_order": 2},
}


@pytest.mark.parametrize("scenario", [Scenario(), build_scenario(CUSTOM)], ids=["defaults", "custom"])
def test_toml_round_trip(scenario):
    text = scenario_to_toml(scenario)
    data = tomllib.loads(text)
    assert build_scenario(data) == scenario


def test_toml_round_trip_through_a_file(tmp_path):
    scenario = build_scenario(CUSTOM)
    path = tmp_path / "scenario.toml"
    path.write_text(scenario_to_toml(scenario), encoding="utf-8")
    loaded = load_scenario(path)
    assert loaded == scenario
    assert loaded.placement.signed_angle_deg == -45.0
    assert loaded.materials.electrode.electrical_conductivity == 4.6e6


def test_extreme_floats_survive_the_round_trip():
    text = scenario_to_toml(Scenario())
    data = tomllib.loads(text)
    assert data["cell_death"]["arrhenius"]["a1_low"] == 8.87e70
    assert data["materials"]["board"]["electrical_conductivity"] == 1e-10
    assert data["materials"]["tissue"]["thermal_conductivity_exponential"] == 5.034e-12


# --------------------------------------------------------------------------- Section.si


def test_si_conversions_by_declared_unit():
    s = build_scenario(overrides={"placement": {"contact_force_g": 20.0, "angle_deg": 30.0}})
    assert s.catheter.si("diameter_mm") == pytest.approx(2.33e-3, rel=1e-12)
    assert s.domain.si("radius_mm") == pytest.approx(0.04, rel=1e-12)
    assert s.placement.si("contact_force_g") == pytest.approx(0.196133, rel=1e-12)  # 20 gf = 0.02 kg · 9.80665
    assert s.placement.si("angle_deg") == pytest.approx(math.pi / 6, rel=1e-12)
    assert s.placement.si("indentation_mm") == pytest.approx(7e-4, rel=1e-12)
    assert s.flow.si("irrigation_rf_ml_min") == pytest.approx(17e-6 / 60, rel=1e-12)
    assert s.flow.si("irrigation_standby_ml_min") == pytest.approx(2e-6 / 60, rel=1e-12)
    assert s.mechanics.si("stiffness_kpa") == pytest.approx(10300.0, rel=1e-12)
    assert s.cell_death.arrhenius.si("a1_low") == pytest.approx(8.87e73, rel=1e-12)
    assert s.cell_death.arrhenius.si("e1_low") == pytest.approx(467600.0, rel=1e-12)
    assert s.protocol.si("power_w") == 30.0
    assert s.thermal.si("saline_temperature_c") == 28.0  # °C stays °C
    assert s.catheter.si("pore_count") == 6.0


def test_si_works_for_every_leaf():
    def walk(section: Section):
        for name, field in type(section).model_fields.items():
            value = getattr(section, name)
            if isinstance(value, Section):
                walk(value)
            elif isinstance(value, (int, float)):
                assert math.isfinite(section.si(name)), name

    walk(Scenario())


# --------------------------------------------------------------------------- overrides


def test_overrides_merge_into_nested_sections_without_dropping_siblings():
    data = {"placement": {"angle_deg": 30.0, "tilt_direction": "upstream"}, "protocol": {"power_w": 25.0}}
    overrides = {"placement": {"angle_deg": 45.0}, "mesh": {"resolution": "fine"}}
    data_before, overrides_before = copy.deepcopy(data), copy.deepcopy(overrides)
    s = build_scenario(data, overrides)
    assert s.placement.angle_deg == 45.0  # override wins
    assert s.placement.tilt_direction == "upstream"  # sibling from data kept
    assert s.placement.contact_force_g == 10.0  # sibling default kept
    assert s.protocol.power_w == 25.0  # section only in data kept
    assert s.protocol.rf_duration_s == 30.0
    assert s.mesh.resolution == "fine"
    assert s.mesh.element_order == 1
    assert (data, overrides) == (data_before, overrides_before)  # inputs are not mutated


def test_overrides_merge_two_levels_deep():
    s = build_scenario(
        {"cell_death": {"arrhenius": {"e2": 90.0}, "model": "oneill", "calibration": "literature"}},
        {"cell_death": {"arrhenius": {"a2": 1e8}}, "materials": {"tissue": {"law_validity_limit_c": 95.0}}},
    )
    a = s.cell_death.arrhenius
    assert (a.e2, a.a2, a.e3, a.a1_low) == (90.0, 1e8, 105.1, 8.87e70)
    assert s.cell_death.model == "oneill"
    assert s.cell_death.oneill.kb == 7.77e-3
    assert s.materials.tissue.law_validity_limit_c == 95.0
    assert s.materials.tissue.conductivity_at_body_temperature == 0.54
    assert s.materials.blood.conductivity_at_body_temperature == 1.2
    assert s.materials.electrode.electrical_conductivity == 4.6e6


@pytest.mark.parametrize(
    ("material", "key", "value", "expected_siblings"),
    [
        ("board", "density", 2000.0, {"specific_heat": 1466.0, "electrical_conductivity": 1e-10, "thermal_conductivity": 0.209}),
        ("electrode", "thermal_conductivity", 50.0, {"density": 21500.0, "specific_heat": 132.0, "electrical_conductivity": 4.6e6}),
    ],
)
def test_partial_constant_material_override_keeps_the_materials_defaults(material, key, value, expected_siblings):
    s = build_scenario(overrides={"materials": {material: {key: value}}})
    params = getattr(s.materials, material)
    assert getattr(params, key) == value
    for sibling, expected in expected_siblings.items():
        assert getattr(params, sibling) == expected, sibling


# --------------------------------------------------------------------------- one-line errors


def test_unknown_top_level_key():
    assert config_error({"powr": 30}) == "unknown key 'powr'"


def test_unknown_nested_key_names_the_dotted_key():
    assert config_error({"protocol": {"powr_w": 30}}) == "unknown key 'protocol.powr_w'"
    assert config_error({"cell_death": {"arrhenius": {"a9": 1.0}}}) == "unknown key 'cell_death.arrhenius.a9'"
    assert config_error({"materials": {"board": {"colour": 1.0}}}) == "unknown key 'materials.board.colour'"


def test_wrong_type_string_for_power():
    message = config_error({"protocol": {"power_w": "thirty"}})
    assert message.startswith("protocol.power_w: ")
    assert "'thirty'" in message


def test_flow_averaging_window_must_fit_its_steps():
    assert config_error({"flow": {"steps": 10, "average_steps": 11}}).startswith("flow.average_steps")
    assert config_error({"flow": {"phase_steps": 4, "phase_average_steps": 0}}).startswith("flow.average_steps")
    assert config_error({"flow": {"steps": 400}}).startswith("flow.max_steps")
    assert config_error({"flow": {"phase_steps": 8, "phase_max_steps": 7}}).startswith("flow.max_steps")
    assert config_error({"flow": {"development_steps": -1}}).startswith("flow.development_steps")
    assert config_error({"flow": {"settle_tolerance": -0.01}}).startswith("flow.settle_tolerance")


def test_wrong_type_for_a_section():
    assert config_error({"protocol": 30}).startswith("protocol: ")


@pytest.mark.parametrize(
    ("section", "key", "value"),
    [
        ("protocol", "power_w", -1.0),
        ("protocol", "power_w", 0.0),
        ("protocol", "rf_duration_s", -3.0),
        ("protocol", "relaxation_s", -1.0),
        ("placement", "contact_force_g", -5.0),
        ("placement", "contact_force_g", 0.0),
        ("placement", "method", "guess"),
        ("flow", "model", "potential"),
        ("flow", "solver", "newton"),
        ("contact", "push_direction", "sideways"),
        ("contact", "force_tolerance", 0.02),
        ("placement", "angle_deg", 91.0),
        ("placement", "angle_deg", -1.0),
        ("placement", "angle_deg", float("nan")),
        ("placement", "tilt_direction", "sideways"),
        ("domain", "backing", "air"),
        ("mesh", "resolution", "ultra"),
        ("lesion", "threshold", 1.0),
        ("materials", "tissue", {"law_validity_limit_c": 120.0}),
    ],
)
def test_out_of_range_values_are_one_line_errors_naming_the_key(section, key, value):
    message = config_error(overrides={section: {key: value}})
    if isinstance(value, dict):
        (inner,) = value
        assert message.startswith(f"{section}.{key}.{inner}: ")
    else:
        assert message.startswith(f"{section}.{key}: ")
        assert repr(value) in message or str(value) in message


def test_bad_mesh_order():
    assert config_error({"mesh": {"element_order": 4}}) == "mesh.element_order and mesh.geometry_order must be 1, 2 or 3"


def test_indentation_deeper_than_the_tissue():
    assert "indentation_mm" in config_error({"placement": {"indentation_mm": 25.0}})


def test_invalid_toml_syntax(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[protocol]\npower_w = = 30\n", encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    message = str(info.value)
    assert "\n" not in message
    assert "invalid TOML" in message and str(path) in message


def test_missing_file(tmp_path):
    path = tmp_path / "nope.toml"
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert str(info.value) == f"scenario file not found: {path}"


def test_toml_file_errors_are_config_errors(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('[placement]\nangle_deg = 95\n[protocol]\npower_w = "abc"\n', encoding="utf-8")
    with pytest.raises(ConfigError, match=r"^placement\.angle_deg: "):
        load_scenario(path)


@pytest.mark.parametrize("kind", ["directory", "not-utf8"])
def test_unreadable_scenario_file_is_a_config_error(tmp_path, kind):
    if kind == "directory":
        path = tmp_path / "folder.toml"
        path.mkdir()
    else:
        path = tmp_path / "latin1.toml"
        path.write_bytes(b"\xff\xfe[protocol]\n")
    with pytest.raises(ConfigError):
        load_scenario(path)


@pytest.mark.parametrize(("section", "key"), [("protocol", "power_w"), ("protocol", "rf_duration_s"), ("thermal", "body_temperature_c")])
def test_non_finite_values_are_rejected(section, key):
    config_error(overrides={section: {key: math.inf}})


@pytest.mark.parametrize("value", ["30", True])
def test_numeric_string_or_bool_for_power_is_a_type_error(value):
    config_error({"protocol": {"power_w": value}})


# --------------------------------------------------------------------------- catheter consistency


@pytest.mark.parametrize(
    ("catheter", "message"),
    [
        # r = 1.165 mm: pore span 1.0 ± 0.2 mm reaches into the hemispherical tip
        ({"pore_height_mm": 1.0}, "catheter pores must lie on the cylindrical part of the electrode"),
        # pore span 3.4 ± 0.2 mm leaves the 3.5 mm electrode
        ({"pore_height_mm": 3.4}, "catheter pores must lie on the cylindrical part of the electrode"),
        # bead 1.0 ± 0.25 mm overlaps the channel bottom at 1.2 mm
        ({"thermistor_height_mm": 1.0}, "catheter thermistor must sit between the tip and the channel"),
        # bead 0.2 ± 0.25 mm pokes through the tip
        ({"thermistor_height_mm": 0.2}, "catheter thermistor must sit between the tip and the channel"),
        ({"channel_bottom_mm": 1.35}, "catheter.channel_bottom_mm must lie below the pores"),
        ({"channel_diameter_mm": 2.33}, "catheter.channel_diameter_mm must be smaller than diameter_mm"),
        ({"electrode_length_mm": 1.0}, "catheter.electrode_length_mm must exceed the tip radius"),
        ({"pore_count": 0}, "catheter.pore_count must be at least 1"),
    ],
)
def test_catheter_consistency(catheter, message):
    assert config_error({"catheter": catheter}) == message


def test_catheter_just_inside_the_limits_is_accepted():
    # pore span 1.4 ± 0.2 = [1.2, 1.6] mm is above r = 1.165 mm; bead 0.9 ± 0.25 mm stays below 1.2 mm
    s = build_scenario({"catheter": {"pore_height_mm": 1.4, "channel_bottom_mm": 1.19, "thermistor_height_mm": 0.9}})
    assert s.catheter.pore_height_mm == 1.4


# --------------------------------------------------------------------------- angles (property-based)


@settings(max_examples=200, deadline=None)
@given(st.floats(min_value=0.0, max_value=90.0, allow_nan=False))
def test_any_angle_in_range_is_accepted(angle):
    s = build_scenario(overrides={"placement": {"angle_deg": angle}})
    assert s.placement.angle_deg == angle
    assert s.placement.signed_angle_deg == angle


@settings(max_examples=200, deadline=None)
@given(
    st.one_of(
        st.floats(max_value=0.0, exclude_max=True, allow_nan=False),
        st.floats(min_value=90.0, exclude_min=True, allow_nan=False),
    )
)
def test_any_angle_out_of_range_is_rejected(angle):
    message = config_error(overrides={"placement": {"angle_deg": angle}})
    assert message.startswith("placement.angle_deg: ")


def test_upstream_tilt_negates_the_signed_angle():
    s = build_scenario(overrides={"placement": {"angle_deg": 30.0, "tilt_direction": "upstream"}})
    assert s.placement.signed_angle_deg == -30.0


# --------------------------------------------------------------------------- cell-death profiles


def test_the_calibrated_profile_is_only_for_the_model_it_was_fitted_for():
    message = config_error(overrides={"cell_death": {"model": "oneill"}})
    assert "cell_death.calibration = 'paper-10g0' is fitted for model 'arrhenius_variable'" in message
    assert "'literature'" in message
    assert build_scenario(overrides={"cell_death": {"model": "oneill", "calibration": "literature"}}).cell_death.model == "oneill"


def test_the_profiles_offset_the_forward_rate_by_the_calibrated_value_or_not_at_all():
    config = build_scenario(overrides={"cell_death": {"calibrated_forward_offset_c": 2.5}}).cell_death
    assert config.calibration == "paper-10g0" and config.forward_offset_c == 2.5
    assert config.profile("literature").forward_offset_c == 0.0
    assert config.calibration_targets() == {"depth_mm": 4.86, "width_mm": 7.26, "volume_mm3": 130.6}  # paper Table 2
    assert "calibrated_forward_offset_c" in config_error(overrides={"cell_death": {"calibrated_forward_offset_c": 25.0}})


def test_wall_layers_take_the_block_solver_unless_the_viscous_length_is_the_volume_one():
    """With τ_M's viscous length the volume one, the block preconditioner does not converge on the
    thin layer elements: "auto" picks the factorisation with layers then, and "block" with layers
    is refused in one line; with the default smallest height "auto" is the block solver."""
    assert build_scenario().flow.linear_solver_for(0) == "block"
    layered = build_scenario(overrides={"mesh": {"wall_layer_count": 4}})
    assert layered.flow.linear_solver_for(layered.mesh.wall_layer_count) == "block"
    volume = build_scenario(overrides={"mesh": {"wall_layer_count": 4}, "flow": {"viscous_stabilisation_length": "volume"}})
    assert volume.flow.linear_solver_for(volume.mesh.wall_layer_count) == "factorization"
    with pytest.raises(ConfigError, match="mesh.wall_layer_count > 0 with flow.viscous_stabilisation_length"):
        build_scenario(overrides={"mesh": {"wall_layer_count": 4},
                                  "flow": {"linear_solver": "block", "viscous_stabilisation_length": "volume"}})
    # "auto" falls back to the factorisation on a step the block solver misses; "block" stops there
    from rfasim.pipeline import flow_settings

    assert flow_settings(layered, later_phase=False).transient_block_fallback
    explicit = build_scenario(overrides={"flow": {"linear_solver": "block"}})
    assert not flow_settings(explicit, later_phase=False).transient_block_fallback


def test_the_outflow_is_the_directional_do_nothing_condition_unless_asked_otherwise():
    from rfasim.pipeline import flow_settings

    assert build_scenario().flow.outflow == "directional_do_nothing"
    assert flow_settings(build_scenario(), later_phase=False).backflow_stabilisation
    plain = build_scenario(overrides={"flow": {"outflow": "do_nothing"}})
    assert not flow_settings(plain, later_phase=True).backflow_stabilisation
    with pytest.raises(ConfigError, match="outflow"):
        build_scenario(overrides={"flow": {"outflow": "open"}})
