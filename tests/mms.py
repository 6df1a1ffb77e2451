"""Helpers for manufactured-solution convergence studies on the unit cube."""

from __future__ import annotations

import math

import ngsolve as ng
import numpy as np
from netgen.occ import unit_cube

FACES = "left|right|front|back|bottom|top"


def cube_mesh(h: float) -> ng.Mesh:
    return ng.Mesh(unit_cube.GenerateMesh(maxh=h))


def gradient(u: ng.CoefficientFunction) -> ng.CoefficientFunction:
    return ng.CF((u.Diff(ng.x), u.Diff(ng.y), u.Diff(ng.z)))


def divergence(w: ng.CoefficientFunction) -> ng.CoefficientFunction:
    return w[0].Diff(ng.x) + w[1].Diff(ng.y) + w[2].Diff(ng.z)


def errors(mesh: ng.Mesh, uh: ng.GridFunction, exact: ng.CoefficientFunction, order: int) -> tuple[float, float]:
    """(L2 error, H1-seminorm error)."""
    q = 2 * order + 4
    l2 = math.sqrt(ng.Integrate((uh - exact) ** 2, mesh, order=q))
    h1 = math.sqrt(ng.Integrate((ng.grad(uh) - gradient(exact)) ** 2, mesh, order=q))
    return l2, h1


def rates(sizes: list[int], errs: list[float]) -> np.ndarray:
    """Observed orders with h ~ ndof^(-1/3)."""
    h = np.asarray(sizes, dtype=float) ** (-1 / 3)
    e = np.asarray(errs)
    return np.log(e[1:] / e[:-1]) / np.log(h[1:] / h[:-1])
