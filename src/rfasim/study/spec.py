"""The study file (``[study]`` grid and ``[base]`` scenario), its cases and their keys."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, Optional

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from rfasim.config import ConfigError, Scenario, build_scenario, scenario_to_json
from rfasim.config.loader import first_error_line, merge_tables, read_toml, scenario_defaults
from rfasim.provenance import source_fingerprint

#: hex digits of the sha256 used as the case folder name
KEY_LENGTH = 16


class StudyGrid(BaseModel):
    """The ``[study]`` table: the grid of contact forces and tilt angles."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)

    forces_g: list[Annotated[float, Field(ge=0)]] = Field(
        default=[10.0, 20.0], min_length=1, description="contact forces [g] (paper §2.6: 10 and 20 g)"
    )
    angles_deg: list[Annotated[float, Field(ge=0, le=90)]] = Field(
        default=[0.0, 30.0, 45.0, 60.0], min_length=1, description="tilts from the vertical [deg] (paper §2.6)"
    )
    tilt_direction: Optional[Literal["downstream", "upstream"]] = Field(
        default=None, description="direction of every tilt (default: [base.placement] or downstream)"
    )

    @model_validator(mode="after")
    def _distinct(self) -> "StudyGrid":
        for name in ("forces_g", "angles_deg"):
            values = getattr(self, name)
            repeated = sorted({v for v in values if values.count(v) > 1})
            if repeated:
                raise ValueError(f"study.{name}: repeated value {repeated[0]:g}")
        return self


class StudyFile(BaseModel):
    """A study file: ``[study]`` (the grid) and ``[base]`` (the scenario every case starts from)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    study: StudyGrid = Field(default_factory=StudyGrid)
    base: dict[str, Any] = Field(default_factory=dict)

#: placement keys the grid sets on every case, so [base] may not set them
GRID_KEYS = {"contact_force_g": "study.forces_g", "angle_deg": "study.angles_deg"}


@dataclass(frozen=True)
class Case:
    """One point of the grid with its resolved scenario."""

    force_g: float
    angle_deg: float
    scenario: Scenario
    scenario_json: str
    key: str

    @property
    def label(self) -> str:
        return f"{self.force_g:g} g, {self.angle_deg:g}°"


@dataclass(frozen=True)
class Study:
    grid: StudyGrid
    cases: list[Case]
    resolution: str
    tilt_direction: str


def case_key(scenario: Scenario, source: str | None = None) -> str:
    """The case folder name: the first hex digits of the sha256 of the resolved config JSON and
    of the source that computes it (``source``, default :func:`rfasim.provenance.source_fingerprint`),
    so that a rerun after a change of the code recomputes every case instead of reusing them."""
    text = scenario_to_json(scenario) + "\n" + (source_fingerprint() if source is None else source)
    return hashlib.sha256(text.encode()).hexdigest()[:KEY_LENGTH]


def study_from_data(data: dict[str, Any], resolution: str | None = None) -> Study:
    """Validate a study (as read from TOML); raises ConfigError with a one-line message."""
    try:
        parsed = StudyFile.model_validate(data)
    except ValidationError as error:
        raise ConfigError(first_error_line(error)) from None
    grid = parsed.study
    # a study's cases keep no ParaView time series unless its base asks (~185 MB a case at medium)
    base = merge_tables({"output": {"field_interval_s": 0.0}}, parsed.base)
    placement = base.get("placement", {})
    if isinstance(placement, dict):
        for key, owner in GRID_KEYS.items():
            if key in placement:
                raise ConfigError(f"base.placement.{key} is set per case by {owner}; remove it from [base]")
        if grid.tilt_direction is not None and "tilt_direction" in placement:
            raise ConfigError("tilt_direction is set both in [study] and in [base.placement]; keep one")
    overrides: dict[str, Any] = {"mesh": {"resolution": resolution}} if resolution else {}
    if grid.tilt_direction is not None:
        overrides["placement"] = {"tilt_direction": grid.tilt_direction}
    try:  # the base alone, so that its errors name their key under base.
        base_scenario = Scenario.model_validate(merge_tables(merge_tables(scenario_defaults(base, overrides), base), overrides))
    except ValidationError as error:
        raise ConfigError(first_error_line(error, "base")) from None
    cases = []
    for force in grid.forces_g:
        for angle in grid.angles_deg:
            case_overrides = merge_tables(overrides, {"placement": {"contact_force_g": float(force), "angle_deg": float(angle)}})
            try:
                scenario = build_scenario(base, case_overrides)
            except ConfigError as error:
                raise ConfigError(f"case {force:g} g, {angle:g}°: {error}") from None
            cases.append(Case(float(force), float(angle), scenario, scenario_to_json(scenario), case_key(scenario)))
    keys = [case.key for case in cases]
    if len(set(keys)) != len(keys):  # pragma: no cover - distinct grid values give distinct configs
        raise ConfigError("two cases of the study resolve to the same configuration")
    return Study(grid, cases, base_scenario.mesh.resolution, base_scenario.placement.tilt_direction)


def load_study(path: Path | None, resolution: str | None = None) -> Study:
    """Read a study TOML (None: the paper's study with the default scenario)."""
    return study_from_data(read_toml(path, "study"), resolution)
