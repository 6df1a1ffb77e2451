"""Blood (paper Table 1, §2.4)."""

from __future__ import annotations

from dataclasses import dataclass

from rfasim.config.schema import BloodMaterial


@dataclass(frozen=True)
class Blood:
    """ρc and k constant; σ_b(T) = σ0 (1 + α (T − T_b))."""

    params: BloodMaterial
    body_temperature_c: float
    constant_thermal_properties = True

    def heat_capacity(self, temperature):
        return self.params.density * self.params.specific_heat + 0 * temperature

    def thermal_conductivity(self, temperature):
        return self.params.thermal_conductivity + 0 * temperature

    def electrical_conductivity(self, temperature):
        p = self.params
        return p.conductivity_at_body_temperature * (
            1 + p.conductivity_temperature_coefficient * (temperature - self.body_temperature_c)
        )
