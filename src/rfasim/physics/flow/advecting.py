"""The one RT0 field that advects heat, switched between irrigation phases."""

from __future__ import annotations


import ngsolve as ng

from rfasim.physics.flow.settings import FLUID, FlowField
from rfasim.physics.flow.irrigation import inlet_speed_space


class AdvectingVelocity:
    """One RT0 field for the heat solver whose values are switched between irrigation phases:
    pass :attr:`field` as ``velocity`` to HeatSolver once, then :meth:`assign` a FlowField
    (or None for still blood) whenever the phase changes."""

    def __init__(self, mesh: ng.Mesh):
        self.field = ng.GridFunction(ng.HDiv(mesh, order=0, RT=True, definedon=FLUID), "velocity")
        #: the normal speed of the saline entering the channel (for the heat solver's inflow condition)
        self.inlet_speed = ng.GridFunction(inlet_speed_space(mesh), "inlet_speed")

    def assign(self, flow: FlowField | None) -> None:
        if flow is None:
            self.field.vec[:] = 0.0
            self.inlet_speed.vec[:] = 0.0
        else:
            self.field.vec.data = flow.velocity.vec
            self.inlet_speed.vec.data = flow.inlet_speed.vec
