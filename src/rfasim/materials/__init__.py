"""Thermal and electrical material laws, one file per law, composed per subdomain.

Every law accepts a temperature in °C that is either a float/ndarray or an NGSolve
CoefficientFunction, and returns the same kind, so the same code is used in the solvers and
checked against hand-computed numbers in the tests.
"""

from __future__ import annotations

from typing import Protocol

from rfasim.config.schema import Scenario
from rfasim.geometry import names
from rfasim.materials.blood import Blood
from rfasim.materials.constant import Constant
from rfasim.materials.tissue import Tissue


class ThermalElectricalLaw(Protocol):
    """Volumetric heat capacity ρc [J/(m³K)], thermal conductivity k [W/(mK)], electrical
    conductivity σ [S/m], as functions of temperature [°C]."""

    #: ρc and k do not depend on temperature (the heat solver assembles their matrices once)
    constant_thermal_properties: bool

    def heat_capacity(self, temperature): ...

    def thermal_conductivity(self, temperature): ...

    def electrical_conductivity(self, temperature): ...


def laws_by_subdomain(scenario: Scenario) -> dict[str, ThermalElectricalLaw]:
    """The law of every subdomain; the irrigation saline is treated as blood (model.md §3), and so
    is the layer below the wall when it is blood (``domain.backing``)."""
    m = scenario.materials
    body = scenario.thermal.body_temperature_c
    blood = Blood(m.blood, body)
    return {
        names.BLOOD: blood,
        names.IRRIGATION: blood,
        names.TISSUE: Tissue(m.tissue, body),
        names.BOARD: blood if scenario.domain.backing == "blood" else Constant(m.board),
        names.ELECTRODE: Constant(m.electrode),
        names.THERMISTOR: Constant(m.thermistor),
        names.SHAFT: Constant(m.shaft),
    }
