"""The one H(div) field that advects heat, switched between irrigation phases."""

from __future__ import annotations


import ngsolve as ng

from rfasim.physics.flow.settings import FlowField
from rfasim.physics.flow.irrigation import inlet_speed_space


class AdvectingVelocity:
    """One field of the flow stage's H(div) space (``space``, that of every FlowField's
    velocity) for the heat solver, whose values are switched between irrigation phases: pass
    :attr:`field` as ``velocity`` to HeatSolver once, then :meth:`assign` a FlowField (or None
    for still blood) whenever the phase changes."""

    def __init__(self, mesh: ng.Mesh, space: ng.FESpace):
        self.field = ng.GridFunction(space, "velocity")
        #: the normal speed of the saline entering the channel (for the heat solver's inflow condition)
        self.inlet_speed = ng.GridFunction(inlet_speed_space(mesh), "inlet_speed")

    def assign(self, flow: FlowField | None) -> None:
        if flow is None:
            self.field.vec[:] = 0.0
            self.inlet_speed.vec[:] = 0.0
        else:
            self.field.vec.data = flow.velocity.vec
            self.inlet_speed.vec.data = flow.inlet_speed.vec
