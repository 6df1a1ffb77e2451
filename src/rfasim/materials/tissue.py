"""Porcine cardiac tissue (paper §2.4).

ρc(T) = a − b e^{βT},  k(T) = k0 + k1 e^{γT},  σ_t(T) = σ0 (1 + α (T − T_b)),  T in °C.
The exponential fits are evaluated at min(T, T_cap): above 110.8 °C ρc(T) would turn negative.
"""

from __future__ import annotations

from dataclasses import dataclass

from rfasim.config.schema import TissueMaterial
from rfasim.materials._math import capped, exp


@dataclass(frozen=True)
class Tissue:
    params: TissueMaterial
    body_temperature_c: float
    constant_thermal_properties = False

    def _capped(self, temperature):
        return capped(temperature, self.params.law_validity_limit_c)

    def heat_capacity(self, temperature):
        p = self.params
        return p.heat_capacity_constant - p.heat_capacity_exponential * exp(p.heat_capacity_rate * self._capped(temperature))

    def thermal_conductivity(self, temperature):
        p = self.params
        return p.thermal_conductivity_constant + p.thermal_conductivity_exponential * exp(
            p.thermal_conductivity_rate * self._capped(temperature)
        )

    def electrical_conductivity(self, temperature):
        p = self.params
        return p.conductivity_at_body_temperature * (
            1 + p.conductivity_temperature_coefficient * (self._capped(temperature) - self.body_temperature_c)
        )
