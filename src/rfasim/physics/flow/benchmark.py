"""The Schäfer–Turek 2D-1 cylinder benchmark run with the catheter problem's momentum solver."""

from __future__ import annotations

import time

import ngsolve as ng

from rfasim.physics.flow.settings import FlowSolverSettings
from rfasim.physics.flow.momentum import StabilisedNavierStokes


#: Schäfer & Turek (1996), test case 2D-1 (steady, Re = 20): reference drag and lift coefficients
SCHAEFER_TUREK_2D1 = {"drag": 5.5795, "lift": 0.010618}


def schaefer_turek_2d1(maxh: float = 0.05, cylinder_h: float = 0.01, order: int = 2,
                       settings: FlowSolverSettings = FlowSolverSettings(pseudo_time_step_s=None)) -> dict[str, float]:
    """Flow around a cylinder in a channel (2.2 × 0.41 m, cylinder Ø 0.1 m at (0.2, 0.2)),
    parabolic inflow with U_max = 0.3 m/s, ν = 1e-3 m²/s, do-nothing outflow: c_D, c_L with the
    same momentum solver as the catheter problem."""
    from netgen.occ import OCCGeometry, X, Y, Circle, Rectangle

    channel = Rectangle(2.2, 0.41).Face()
    channel.edges.Min(X).name = "inlet"
    channel.edges.Max(X).name = "outlet"
    channel.edges.Min(Y).name = "wall"
    channel.edges.Max(Y).name = "wall"
    cylinder = Circle((0.2, 0.2), 0.05).Face()
    cylinder.edges.name = "cylinder"
    cylinder.edges.maxh = cylinder_h
    mesh = ng.Mesh(OCCGeometry(channel - cylinder, dim=2).GenerateMesh(maxh=maxh, grading=0.2))
    mesh.Curve(max(order, 2) + 1)
    start = time.perf_counter()
    ns = StabilisedNavierStokes(mesh, 1e-3, "inlet|wall|cylinder", order=order, settings=settings)
    ns.boundary.components[0].Set(ng.CF((4 * 0.3 * ng.y * (0.41 - ng.y) / 0.41**2, 0)), ng.BND,
                                  definedon=mesh.Boundaries("inlet"))
    info = ns.steady()
    force = ns.boundary_force("cylinder")
    scale = 2 / (0.2**2 * 0.1)  # 2/(ρ Ū² D), Ū = 2/3 U_max = 0.2 m/s
    return {"drag": scale * force[0], "lift": scale * force[1], "dofs": float(ns.space.ndof),
            "elements": float(mesh.ne), "wall_s": time.perf_counter() - start, **info}
