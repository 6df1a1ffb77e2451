"""Blood flow and saline irrigation: incompressible Navier–Stokes in the fluid subdomains.

Two stages (docs/flow.md):

1. **Momentum**: equal-order P1/P1 velocity–pressure with residual-based stabilisation
   (SUPG for the convection, PSPG for the pressure, LSIC grad-div), linearised by Picard
   (Oseen) iterations with an optional pseudo-time term (``mode="steady"``); or implicit-Euler
   time steps with the convecting velocity lagged by one step, averaged over the last steps
   (``mode="transient_mean"``: heat steps 0.5–2 s, far longer than the ~25 ms vortex-shedding
   period at Re ≈ 566, so heat sees the mean flow). The element matrices are computed with
   numpy (3D, P1); each linear system is solved by a sparse LU (SuperLU), which in the
   transient mode is reused as the GMRes preconditioner of the following steps.

       (u·∇)u − ν Δu + ∇p = 0,  div u = 0     in the fluid,
       u = (U, 0, 0) on the inflow part of the chamber wall (n_x < 0),
       ν ∂u/∂n − p n = 0 on the rest of it (do-nothing, zero pressure),
       u = parabolic profile of the irrigation rate on the channel inlet,
       u = 0 on the tissue, the catheter and the top of the chamber.

2. **Conservative projection**: the P1 velocity is L2-projected onto the exactly
   divergence-free lowest-order Raviart–Thomas fields (RT0, one flux per face) with the
   exact face fluxes on the inflow, the channel inlet (scaled so the discrete flux equals the
   set rate) and zero normal flux on the walls (hybridised: condensed to a face system solved
   by sparse Cholesky). The projected field, or by default (flow.advecting_velocity_space =
   "BDM1") the P1 velocity's BDM1 field plus the least RT0 correction of its divergence, which
   keeps the no-slip walls, is what advects heat. It is pointwise divergence-free, so the pore
   flux equals the irrigation rate and the chamber's inflow equals its outflow to solver
   precision, even where a pore is a single element across (where a P1 velocity cannot carry
   any flux at all).

Pressures are kinematic (p/ρ), velocities in m/s, lengths in m.
"""

from rfasim.physics.flow.settings import FLUID, NO_SLIP, FlowField, FlowSolverSettings
from rfasim.physics.flow.momentum import StabilisedNavierStokes, sparse_factorisation, transient_linear_solver
from rfasim.physics.flow.projection import DivergenceFreeProjection, divergence_free_projection
from rfasim.physics.flow.irrigation import (
    IrrigationFlow, catheter_reynolds, flux_diagnostics, inlet_normal_speed, inlet_speed_space, irrigation_profile,
    relative_l2_difference, solve_flow, tip_ball,
)
from rfasim.physics.flow.benchmark import SCHAEFER_TUREK_2D1, schaefer_turek_2d1
from rfasim.physics.flow.advecting import AdvectingVelocity
from rfasim.physics.flow.block_solver import MomentumSolveError

__all__ = [
    "FLUID", "NO_SLIP", "FlowField", "FlowSolverSettings", "StabilisedNavierStokes", "sparse_factorisation",
    "transient_linear_solver", "DivergenceFreeProjection", "divergence_free_projection", "IrrigationFlow",
    "catheter_reynolds", "flux_diagnostics", "inlet_normal_speed", "inlet_speed_space", "irrigation_profile",
    "relative_l2_difference", "solve_flow", "tip_ball", "SCHAEFER_TUREK_2D1", "schaefer_turek_2d1", "AdvectingVelocity",
    "MomentumSolveError",
]
