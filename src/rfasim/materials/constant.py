"""Temperature-independent material (board, electrode, thermistor, shaft)."""

from __future__ import annotations

from dataclasses import dataclass

from rfasim.config.schema import ConstantMaterial


@dataclass(frozen=True)
class Constant:
    """ρc = ρ·c, k and σ constant."""

    params: ConstantMaterial
    constant_thermal_properties = True

    def heat_capacity(self, temperature):
        return self.params.density * self.params.specific_heat + 0 * temperature

    def thermal_conductivity(self, temperature):
        return self.params.thermal_conductivity + 0 * temperature

    def electrical_conductivity(self, temperature):
        return self.params.electrical_conductivity + 0 * temperature
