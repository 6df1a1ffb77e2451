"""The layered cylinder (paper §2.1) and its assembly with the catheter into one glued shape.

Frame: z = 0 is the undeformed tissue surface; blood above, tissue and board below.
"""

from __future__ import annotations

import math

from netgen.occ import Cylinder, Glue, Pnt, TopoDS_Shape, Z

from rfasim.config.schema import DomainConfig, Scenario
from rfasim.geometry import names
from rfasim.geometry.catheter import CatheterParts, build_catheter


def layers(domain: DomainConfig, surface_z: float = 0.0) -> tuple[TopoDS_Shape, TopoDS_Shape, TopoDS_Shape]:
    """Blood, tissue and board cylinders; the blood–tissue plane at ``surface_z`` [m] (0 unless
    the mesh is to be moved onto a deformed surface afterwards, see geometry.deformed)."""
    radius = domain.si("radius_mm")
    blood_h, tissue_h, board_h = (domain.si(k) for k in ("blood_height_mm", "tissue_thickness_mm", "board_thickness_mm"))
    blood = Cylinder(Pnt(0, 0, surface_z), Z, radius, blood_h - surface_z)
    tissue = Cylinder(Pnt(0, 0, -tissue_h), Z, radius, tissue_h + surface_z)
    board = Cylinder(Pnt(0, 0, -tissue_h - board_h), Z, radius, board_h)
    return blood, tissue, board


#: faces smaller than this come from near-tangent cuts (e.g. the tissue plane grazing a pore)
SLIVER_AREA = 1e-9  # m² (1e-3 mm²; the smallest intended face, a pore outlet piece, is ~5e-8 m²)
#: indentation nudges tried, in order, to move away from a near-tangent configuration
NUDGES_UM = (0.0, 2.0, -2.0, 5.0, -5.0, 10.0, -10.0)


def assemble(scenario: Scenario, surface_z: float = 0.0) -> tuple[TopoDS_Shape, CatheterParts, float]:
    """All subdomains glued into one conforming shape, each solid carrying its material name;
    returns (shape, catheter, applied indentation [m]).

    The parts are glued, never fused: a boolean union of electrode and shaft would merge their
    faces under one name. Boundary names are assigned on the mesh (see meshing.name_boundaries).
    Where the tissue plane would just graze a pore (a sliver face that netgen cannot mesh), the
    indentation is nudged by a few micrometres; the applied value is returned and reported.
    The indentation is the depth of the catheter's lowest point below z = 0, wherever the
    blood–tissue plane (``surface_z``) is.
    """
    placement = scenario.placement
    for nudge in NUDGES_UM:
        indentation = placement.indentation_mm + nudge * 1e-3
        shape, catheter = _glue(scenario, placement.model_copy(update={"indentation_mm": indentation}), surface_z)
        if min(face.mass for face in shape.faces) > SLIVER_AREA:
            return shape, catheter, indentation * 1e-3
    raise RuntimeError("catheter placement produces degenerate (sliver) faces for every nudge tried")


def _glue(scenario: Scenario, placement, surface_z: float) -> tuple[TopoDS_Shape, CatheterParts]:
    blood, tissue, board = layers(scenario.domain, surface_z)
    d = scenario.domain
    shaft_length = 2 * math.hypot(d.si("radius_mm"), d.si("blood_height_mm"))  # always leaves the domain
    catheter = build_catheter(scenario.catheter, placement, shaft_length)
    inside = blood + tissue
    solids = {
        names.BLOOD: blood - catheter.outer,
        names.TISSUE: tissue - catheter.outer,
        names.BOARD: board,
        names.ELECTRODE: catheter.electrode,
        names.IRRIGATION: catheter.irrigation,
        names.THERMISTOR: catheter.thermistor,
        names.SHAFT: catheter.shaft * inside,
    }
    for material, solid in solids.items():
        solid.mat(material)
    return Glue(list(solids.values())), catheter
