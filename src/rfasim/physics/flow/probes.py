"""Probes of the flow where it cools the lesion: the mean velocity over a few regions near the
tip, recorded at every transient step, so that a run shows how far its averaging window is from
the developed flow's mean (docs/flow.md, "The averaging window and the lesion at tilt").

Each probe is a linear functional of the P1 velocity, ū_c(R) = ∫_R u_c dx / |R|, assembled once
as a weight vector, so that a step costs one small dense–vector product."""

from __future__ import annotations

import math

import ngsolve as ng
import numpy as np

from rfasim.geometry import names
from rfasim.geometry.tissue import boundary_vertices
from rfasim.physics.flow.settings import FLUID

COMPONENTS = ("ux", "uy", "uz")


def probe_regions(mesh: ng.Mesh, tip, ball_radius: float, layer_thickness: float) -> dict[str, ng.CoefficientFunction]:
    """Indicators of the probe regions [lengths in m]: ``tip``, the ball of ``ball_radius``
    around the tip centre; ``upstream`` and ``downstream``, the fluid within ``layer_thickness``
    above the undeformed tissue surface (the highest tissue_top vertex) and within
    ``ball_radius`` of the tip's vertical, on the inflow side (x below the tip's) and after it."""
    surface = float(mesh.ngmesh.Coordinates()[boundary_vertices(mesh, names.TISSUE_TOP), 2].max())
    rel = ng.CF((ng.x, ng.y, ng.z)) - ng.CF(tuple(tip))
    horizontal = rel[0] * rel[0] + rel[1] * rel[1]
    ball = ng.IfPos(ball_radius**2 - rel * rel, 1.0, 0.0)
    layer = ng.IfPos(ng.z - surface, ng.IfPos(surface + layer_thickness - ng.z, 1.0, 0.0), 0.0)
    near = layer * ng.IfPos(ball_radius**2 - horizontal, 1.0, 0.0)
    return {"tip": ball, "upstream": near * ng.IfPos(-rel[0], 1.0, 0.0), "downstream": near * ng.IfPos(rel[0], 1.0, 0.0)}


class FlowProbes:
    """Mean velocity components over regions (:func:`probe_regions`), recorded per step."""

    def __init__(self, velocity_space: ng.FESpace, regions: dict[str, ng.CoefficientFunction]):
        mesh = velocity_space.mesh
        v = velocity_space.TestFunction()
        fluid = mesh.Materials(FLUID)
        self.names: list[str] = []
        rows = []
        units = []  # the unit velocity along each component, on the fluid
        for c in range(len(COMPONENTS)):
            unit = ng.GridFunction(velocity_space)
            unit.Set(ng.CF(tuple(float(k == c) for k in range(3))), definedon=fluid)
            units.append(unit.vec.FV().NumPy().copy())
        for region, indicator in regions.items():
            for c, component in enumerate(COMPONENTS):
                form = ng.LinearForm(velocity_space)
                form += indicator * v[c] * ng.dx(definedon=fluid)
                form.Assemble()
                row = form.vec.FV().NumPy().copy()
                volume = row @ units[c]  # |R| by the same quadrature, so that a constant is its own mean
                if volume <= 0:
                    raise ValueError(f"flow probe region {region!r} holds no fluid")
                rows.append(row / volume)
                self.names.append(f"{region}_{component}")
        self.weights = np.array(rows)
        self.reset()

    def reset(self) -> None:
        """Forget what was recorded (a new irrigation phase)."""
        self.times: list[float] = []
        self.values: list[np.ndarray] = []

    def record(self, time: float, velocity: ng.GridFunction) -> None:
        """Append the probes of ``velocity`` (a P1 velocity of the space) at ``time`` [s]."""
        self.times.append(time)
        self.values.append(self.weights @ velocity.vec.FV().NumPy())

    def largest(self) -> tuple[str, float]:
        """(name, value) of the latest record's probe of largest magnitude."""
        latest = self.values[-1]
        k = int(np.argmax(np.abs(latest)))
        return self.names[k], float(latest[k])

    def series(self) -> dict[str, list[float]]:
        """``time_s`` and one list per probe [m/s], in recording order."""
        values = np.array(self.values).reshape(len(self.times), len(self.names))
        return {"time_s": list(self.times)} | {name: values[:, k].tolist() for k, name in enumerate(self.names)}

    def window_change(self, average_steps: int, speed: float) -> float:
        """max over the probes of |mean of the window's first half − mean of its second half|,
        relative to ``speed``: how far the last ``average_steps`` records are from a settled mean
        (NaN with fewer than two)."""
        if average_steps < 2 or len(self.values) < average_steps:
            return math.nan
        window = np.array(self.values[-average_steps:])
        half = average_steps // 2
        return float(np.max(np.abs(window[:half].mean(axis=0) - window[half:].mean(axis=0)))) / speed
