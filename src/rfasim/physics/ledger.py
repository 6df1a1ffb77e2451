"""The energy ledger of a time step: where the RF power goes, and where the heat goes.

Power, from the potential Φ of the step (paper eq. (1), σ at Tⁿ):

    P = Σ_regions ∫_region σ|∇Φ|² dx + ∫_Γout Φ²/R ds     (tissue, blood, saline, the rest; outside)

Heat, from the implicit-Euler bioheat step Tⁿ → Tⁿ⁺¹ tested with v = 1 (the SUPG and crosswind
terms carry ∇v and vanish):

    ∫ q dx = stored + saline + Σ_Γ out through Γ,
    stored  = ∫ ρc(Tⁿ) (Tⁿ⁺¹ − Tⁿ)/Δt dx,
    saline  = ∫_Γin ρc|w·n| (T_b − T_in) ds = ρc Q (T_b − T_in)   (the saline's cold against body temperature),
    out through Γ = −Σ_{i ∈ Γ} (A Tⁿ⁺¹ − f)_i   (the discrete reaction at Γ's held dofs: conduction,
                                                 and on the chamber's wall what the blood carries out).

The step itself advects with the volume term ∫_fluid ρc w·∇T dx and the weak inflow term, whose
sum over v = 1 is the saline term above only when the velocity is divergence-free, its fluxes
through the inlet faces are those of the inflow condition and the chamber's inflow and outflow
balance with the saline's (rfasim.physics.flow); and the reactions are those of the solved
system only to the solver's tolerance. So the imbalance |∫q − Σ terms| / max |term| measures how
well the discrete step conserves energy; it is not an identity of the bookkeeping.
"""

from __future__ import annotations

import ngsolve as ng
import numpy as np

from rfasim.geometry import names
from rfasim.physics.bioheat import HeatSolver
from rfasim.physics.electrical import PotentialState
from rfasim.physics.fem import free_mask


def power_regions(backing: str) -> dict[str, tuple[str, ...]]:
    """Where the power is dissipated: the regions of the ledger and the subdomains they sum (the
    layer below the wall counts as blood when it is blood, ``domain.backing``)."""
    blood = names.blood_regions(backing)
    return {
        "tissue": (names.TISSUE,),
        "blood": blood,
        "saline": (names.IRRIGATION,),
        "catheter_and_board": tuple(r for r in (names.ELECTRODE, names.THERMISTOR, names.SHAFT, names.BOARD) if r not in blood),
    }


class EnergyLedger:
    """Evaluates the ledger of each step of ``heat`` (module docstring) on its mesh."""

    def __init__(self, heat: HeatSolver, held_boundaries: tuple[str, ...], body_temperature_c: float,
                 regions: dict[str, tuple[str, ...]]):
        self.heat = heat
        self.regions = regions
        mesh = heat.mesh
        self.body_temperature = body_temperature_c
        self._order = 2 * heat.space.globalorder + 2
        # each held dof belongs to the first boundary that holds it (a dof on an edge between two)
        taken = np.zeros(heat.space.ndof, dtype=bool)
        self._held_dofs: dict[str, np.ndarray] = {}
        for boundary in held_boundaries:
            dofs = free_mask(heat.space.GetDofs(mesh.Boundaries(boundary))) & ~taken
            taken |= dofs
            self._held_dofs[boundary] = np.flatnonzero(dofs)

    def by_region(self, per_material: dict[str, float]) -> dict[str, float]:
        """Per-subdomain values summed into the ledger's regions."""
        return {region: float(sum(per_material.get(part, 0.0) for part in parts)) for region, parts in self.regions.items()}

    def step(self, previous: ng.GridFunction, following: ng.GridFunction, dt: float,
             potential: PotentialState | None) -> dict[str, float]:
        """The ledger of the step that took ``previous`` to ``following`` with the Joule heat of
        the potential solution ``potential`` (None without RF; its ``power_by_material`` is the
        heat source, its ``power_external`` the power outside) [W], and the relative imbalance.
        Call right after :meth:`HeatSolver.step` (it reads the step's system)."""
        heat, order = self.heat, self._order
        row = {f"power_{region}_w": 0.0 for region in (*self.regions, "external")}
        if potential is not None:
            row |= {f"power_{region}_w": value for region, value in self.by_region(potential.power_by_material).items()}
            row["power_external_w"] = potential.power_external
        heat_terms = {
            "heat_source_w": sum(row[f"power_{region}_w"] for region in self.regions),
            "heat_stored_w": heat.stored_heat(previous, following, dt, order),
            "heat_saline_w": -heat.inflow_heat(self.body_temperature),
        }
        reaction = heat.reaction(following)
        for boundary, dofs in self._held_dofs.items():
            heat_terms[f"heat_out_{boundary}_w"] = -float(np.sum(reaction[dofs]))
        sinks = [value for key, value in heat_terms.items() if key != "heat_source_w"]
        scale = max(abs(heat_terms["heat_source_w"]), *(abs(value) for value in sinks), 1e-300)
        heat_terms["ledger_imbalance"] = abs(heat_terms["heat_source_w"] - sum(sinks)) / scale
        return row | heat_terms
