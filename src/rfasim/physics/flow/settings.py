"""Numerical settings of the flow stage and the field it hands on."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import ngsolve as ng

from rfasim.geometry import names


#: walls of the fluid (no slip); the channel inlet is a Dirichlet boundary too
NO_SLIP = (names.TISSUE_TOP, names.ELECTRODE_BLOOD, names.SHAFT_BLOOD, names.BLOOD_TOP, names.IRRIGATION_WALL)
FLUID = "|".join(names.FLUID)


@dataclass(frozen=True)
class FlowSolverSettings:
    """Numerical settings of the flow stage (not physics; candidates for the config)."""

    tolerance: float = 1e-4  # Picard: relative change of the velocity per iteration
    max_iterations: int = 15
    pseudo_time_step_s: float | None = 2e-3  # Picard with pseudo-time (None: plain Picard)
    pseudo_time_growth: float = 1.5  # the pseudo-time step grows by this factor per iteration
    verbose: bool = False
    krylov_tolerance: float = 1e-10
    krylov_max_iterations: int = 0  # 0: direct factorisation of every system (see _linear_solver)
    #: "steady": Picard to a steady state; "transient_mean": implicit-Euler steps from the start
    #: state, returning the time average of the last ``average_steps`` steps (docs/flow.md).
    #: Recommended for the pipeline: "transient_mean" with the defaults below (the default stays
    #: "steady" so that callers passing Picard settings only keep their cost)
    mode: Literal["steady", "transient_mean"] = "steady"
    #: transient_mean (docs/flow.md, "Steady or transient"): Δt = 2 ms, 80 ms in all, the last
    #: 40 ms averaged: 12 % (L2, 5 mm around the tip) from the Δt = 1 ms mean over 60–120 ms
    time_step_s: float = 2e-3
    steps: int = 40  # steps of time_step_s (after any development steps), the window the last of them
    average_steps: int = 20  # the last this many steps are averaged
    #: transient_mean: this many steps of ``development_time_step_s`` before the ``steps``
    development_steps: int = 0
    development_time_step_s: float = 8e-3
    #: transient_mean: move the window on by ``average_steps`` steps until the flow probes'
    #: window change (FlowProbes.window_change, relative to the inflow speed) is at most this,
    #: within ``max_steps`` steps in all (None: the window is fixed)
    settle_tolerance: float | None = None
    max_steps: int | None = None
    #: transient_mean: GMRes preconditioned by the factorisation of an earlier step (refreshed by
    #: a rent-or-buy rule, and when GMRes needs more than this many iterations; 0: factorise
    #: every step). 50: the first step after the jets switch off (0 mL/min) needs ~30 from a zero
    #: guess, far cheaper than a refresh (docs/flow.md, "The whole flow stage")
    transient_krylov_max_iterations: int = 50
    #: also refresh by the rent-or-buy rule (wall-clock Krylov time against the factorisation's);
    #: False: only when GMRes fails, which does not depend on the machine's load
    transient_rent_or_buy: bool = True
    transient_krylov_tolerance: float = 1e-3  # relative to the residual of the step's increment (docs/flow.md)
    #: transient_mean: the steps' linear solver. "factorization": GMRes preconditioned by a reused
    #: sparse factorisation (``factorization``, ``transient_krylov_max_iterations``); "block":
    #: flexible GMRes with a block-triangular preconditioner (Gauss–Seidel on the velocity, AMG on
    #: a Schur complement) rebuilt every step, no factorisation: memory and time about linear in
    #: the dofs (rfasim.physics.flow.block_solver, docs/flow.md); at most
    #: ``transient_block_max_iterations`` iterations per step
    transient_solver: Literal["factorization", "block"] = "factorization"
    transient_block_max_iterations: int = 100
    #: "block": solve a step on which FGMRes misses its tolerance with the sparse factorisation
    #: (``factorization``) of its matrix instead of stopping (flow.linear_solver = "auto")
    transient_block_fallback: bool = False
    #: the element length of τ_M's viscous limit 9(4ν/h²)²: "min_height", min(h, c·h_min) with h_min
    #: the element's smallest height and c = h/h_min of the regular simplex (ngsolve's h there, the
    #: wall-normal thickness in a wall layer); "volume", ngsolve's h = |det J|^(1/d) (several layer
    #: thicknesses in a wall layer; docs/flow.md, "Stabilisation in the wall layers")
    viscous_length: Literal["min_height", "volume"] = "min_height"
    #: the do-nothing outflow with the directional do-nothing term −½ (w·n)⁻ u where a wake flows
    #: back in (TetP1Operator.set_backflow_faces; docs/flow.md, "Backflow at the outflow")
    backflow_stabilisation: bool = True
    projection: Literal["hybrid", "mixed"] = "hybrid"  # the projection's solver (same solution)
    #: the advecting velocity's H(div) space: 0 RT0, 1 BDM1 (rfasim.physics.flow.projection;
    #: flow.advecting_velocity_space)
    projection_order: int = 1
    #: transient_mean: ball around the tip centre of the diagnostic mean_window_change_tip
    #: (the electrode and its near wake)
    diagnostic_ball_radius_mm: float = 5.0
    #: transient_mean: thickness of the fluid layer above the tissue surface whose mean velocity
    #: upstream and downstream of the tip the flow probes record (rfasim.physics.flow.probes)
    diagnostic_layer_mm: float = 1.0
    #: transient_mean: stop as diverged once a probe's mean velocity exceeds this many times the
    #: inflow speed (an inviscid flow round a cylinder peaks at 2×, and the probes are means over
    #: 5 mm regions; the diverging tilted flows of docs/flow.md reach 2–60×)
    divergence_speed_factor: float = 2.0
    #: "vectorised": numpy element matrices on affine tetrahedra (3D, order 1; ~10× faster);
    #: "symbolic": NGSolve forms (any dimension and order, curved elements)
    assembly: Literal["vectorised", "symbolic"] = "vectorised"
    #: sparse direct solver of the momentum systems: "superlu" (SciPy, ordering kept, docs/flow.md)
    #: or "umfpack" (NGSolve)
    factorization: Literal["superlu", "umfpack"] = "superlu"


@dataclass
class FlowField:
    """The velocity that advects heat, and what the flow stage measured."""

    velocity: ng.GridFunction  # RT0 or BDM1, exactly divergence-free; zero outside the fluid
    velocity_h1: ng.GridFunction  # P1 momentum solution (for VTK)
    pressure: ng.GridFunction  # kinematic pressure p/ρ [m²/s²] (times ρ for Pa)
    irrigation_ml_min: float
    inlet_speed: ng.GridFunction  # |w·n| of the saline entering the channel [m/s] (inlet_normal_speed)
    diagnostics: dict[str, float] = field(default_factory=dict)
    #: transient_mean: the flow probes per step (rfasim.physics.flow.probes.FlowProbes.series)
    probes: dict[str, list[float]] = field(default_factory=dict)
