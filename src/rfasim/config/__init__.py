"""Scenario configuration: typed sections with units and sources, TOML in and out."""

from rfasim.config.loader import ConfigError, build_scenario, load_scenario, scenario_to_json, scenario_to_toml
from rfasim.config.schema import Scenario

__all__ = ["ConfigError", "Scenario", "build_scenario", "load_scenario", "scenario_to_json", "scenario_to_toml"]
