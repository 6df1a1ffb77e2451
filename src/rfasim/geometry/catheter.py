"""The catheter: hemispherical-tip electrode with a central irrigation channel, radial pores,
a thermistor bead, and a polymer shaft; tilted in the xz-plane.

Local frame: tip at the origin, axis along +z. The catheter is tilted about the centre of the tip
sphere, which is then placed at height r − δ so that the lowest point of the electrode lies at the
prescribed depth δ below the undeformed tissue surface (z = 0) for any tilt in [0°, 90°].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from netgen.occ import Axis, Box, Cylinder, Pnt, Sphere, TopoDS_Shape, Vec, Y, Z

from rfasim.config.schema import CatheterConfig, PlacementConfig


@dataclass(frozen=True)
class CatheterParts:
    """The catheter's solids in the global frame (SI)."""

    outer: TopoDS_Shape  # electrode envelope + shaft: what blood and tissue are cut by
    electrode: TopoDS_Shape
    irrigation: TopoDS_Shape
    thermistor: TopoDS_Shape
    shaft: TopoDS_Shape
    tip_centre: tuple[float, float, float]
    axis: tuple[float, float, float]


def electrode_envelope(radius: float, length: float) -> TopoDS_Shape:
    """Hemisphere of ``radius`` (tip at the origin) capped by a cylinder up to z = ``length``."""
    hemisphere = Sphere(Pnt(0, 0, radius), radius) * Box(Pnt(-radius, -radius, 0), Pnt(radius, radius, radius))
    return hemisphere + Cylinder(Pnt(0, 0, radius), Z, radius, length - radius)


def build_catheter(catheter: CatheterConfig, placement: PlacementConfig, shaft_length: float) -> CatheterParts:
    """Solids of the catheter placed by ``placement`` (tilt, indentation)."""
    radius = catheter.si("diameter_mm") / 2
    length = catheter.si("electrode_length_mm")
    envelope = electrode_envelope(radius, length)

    channel_bottom = catheter.si("channel_bottom_mm")
    irrigation = Cylinder(Pnt(0, 0, channel_bottom), Z, catheter.si("channel_diameter_mm") / 2, length - channel_bottom)
    pore_height = catheter.si("pore_height_mm")
    for k in range(catheter.pore_count):
        phi = 2 * math.pi * k / catheter.pore_count
        direction = Vec(math.cos(phi), math.sin(phi), 0)
        irrigation = irrigation + Cylinder(Pnt(0, 0, pore_height), direction, catheter.si("pore_diameter_mm") / 2, 2 * radius)
    irrigation = irrigation * envelope
    thermistor = Sphere(Pnt(0, 0, catheter.si("thermistor_height_mm")), catheter.si("thermistor_diameter_mm") / 2)
    electrode = envelope - irrigation - thermistor
    shaft = Cylinder(Pnt(0, 0, length), Z, radius, shaft_length)

    angle = placement.signed_angle_deg
    depth = placement.si("indentation_mm")
    pivot = Axis(Pnt(0, 0, radius), Y)

    def place(shape: TopoDS_Shape) -> TopoDS_Shape:
        return shape.Rotate(pivot, angle).Move(Vec(0, 0, -depth))

    theta = math.radians(angle)
    return CatheterParts(
        outer=place(envelope + shaft),
        electrode=place(electrode),
        irrigation=place(irrigation),
        thermistor=place(thermistor),
        shaft=place(shaft),
        tip_centre=(0.0, 0.0, radius - depth),
        axis=(math.sin(theta), 0.0, math.cos(theta)),
    )


def pore_outlets(catheter: CatheterConfig, tip_centre, axis) -> np.ndarray:
    """Centres (n, 3) [m] of the pore outlets on the electrode surface of a catheter placed with
    ``tip_centre`` and ``axis`` (tilted in the xz-plane, as :func:`build_catheter` places it)."""
    radius = catheter.si("diameter_mm") / 2
    a = np.asarray(axis, dtype=float)
    across = np.array([a[2], 0.0, -a[0]])  # the local x axis after the tilt about y
    phi = 2 * np.pi * np.arange(catheter.pore_count) / catheter.pore_count
    directions = np.cos(phi)[:, None] * across + np.sin(phi)[:, None] * np.array([0.0, 1.0, 0.0])
    return np.asarray(tip_centre) + (catheter.si("pore_height_mm") - radius) * a + radius * directions
