"""P1 forms on a tetrahedral mesh assembled from their coefficients' values at the quadrature
points, for the forms that are reassembled every time step with coefficients that read lagged
fields (the potential's σ(Tⁿ); the bioheat matrix's tissue and crosswind parts and its
right-hand side).

With NGSolve's quadrature rule (ξ_q, w_q) of the reference tetrahedron at the order its
assembly gives a term, and the element maps with Jacobians J_eq at the points,

    ∫ c ∇u·∇v dx  →  A_ij = Σ_e Σ_q c(x_eq) w_q |det J_eq| ∇φ_i(x_eq)·∇φ_j(x_eq),
    ∫ c u v dx    →  A_ij = Σ_e Σ_q c(x_eq) w_q |det J_eq| λ_i(ξ_q) λ_j(ξ_q),
    ∫ g v dx      →  f_i  = Σ_e Σ_q g(x_eq) w_q |det J_eq| λ_i(ξ_q),
    ∫ h (w·∇v) dx →  f_i  = Σ_e Σ_q h(x_eq) w_q |det J_eq| w(x_eq)·∇φ_i(x_eq),

with the P1 shape functions λ_a (fixed values at ξ_q) and their gradients ∇φ_a = J⁻ᵀ∇̂λ_a. The
geometry (J_eq, the weights, ∇φ_a·∇φ_b, and a velocity's w·∇φ) is fixed while the mesh and the
velocity are, so it is computed once; each reassembly is one bulk evaluation of the coefficient
at all mapped points (NGSolve evaluates a CoefficientFunction at an array of points at once)
and a sum per element. The symbolic assembly recomputes every curved element's Jacobian at
every point each time, and a fifth of the medium mesh is curved (the geometry's curved faces
and the wall layers): those elements cost most of it (BENCHMARKS.md). The results equal the
symbolic forms' to round-off (tests/test_pointwise.py, tests/test_bioheat.py).

NGSolve evaluates a coefficient that reads a GridFunction at a fixed cost per element (~0.3 µs),
whatever the number of points. Where the coefficient is a material law of a P1 field
(:class:`PiecewiseLaw`, :class:`FieldLaw`), or the Joule heating of such a law and a P1
potential (rfasim.physics.electrical.JouleHeating), it is evaluated instead with numpy: the field
at the points from its vertex values, T(x_eq) = Σ_a T_a λ_a(ξ_q), the law on those values (the
laws take arrays, rfasim.materials._math), ∇Φ per element on straight elements and per point
on curved ones (a :class:`PointCoefficient`).
"""

from __future__ import annotations

from typing import Any, Callable, Literal, Protocol

import ngsolve as ng
import numpy as np
from netgen.meshing import ElementType

from rfasim.physics.fem import entry_positions

#: the gradients of NGSolve's P1 shape functions on its reference tetrahedron (vertices
#: (1,0,0), (0,1,0), (0,0,1), (0,0,0)): λ_0 = ξ, λ_1 = η, λ_2 = ζ, λ_3 = 1 − ξ − η − ζ
REFERENCE_GRADIENTS = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, -1.0, -1.0]])


class PointCoefficient(Protocol):
    """A coefficient that is evaluated at the quadrature points with numpy (:meth:`at`), beside its
    CoefficientFunction (:attr:`cf`) for the symbolic forms; :meth:`ElementPoints.values` uses
    ``at``. Its values are those of ``cf`` to round-off."""

    cf: ng.CoefficientFunction

    def at(self, points: ElementPoints) -> np.ndarray:
        """The values at every point, shape (elements, points)."""
        ...


Coefficient = ng.CoefficientFunction | PointCoefficient


class PiecewiseLaw:
    """A property that is a law of temperature in each subdomain, c = law_m(T) in subdomain m
    (0 where none is given). Called with a temperature CoefficientFunction it is NGSolve's
    MaterialCF of the laws; :meth:`at` evaluates it with numpy at the quadrature points (the laws
    take arrays as well, rfasim.materials._math)."""

    def __init__(self, mesh: ng.Mesh, laws: dict[str, Callable[[Any], Any]]):
        self.mesh = mesh
        self.laws = laws
        self._by_index = [laws.get(name) for name in mesh.GetMaterials()]

    def __call__(self, temperature: ng.CoefficientFunction) -> ng.CoefficientFunction:
        return self.mesh.MaterialCF({name: law(temperature) for name, law in self.laws.items()})

    def at(self, points: ElementPoints, temperatures: np.ndarray) -> np.ndarray:
        """The law of each element's subdomain applied to ``temperatures`` (elements, points)."""
        values = np.zeros(temperatures.shape)
        for law, rows in zip(self._by_index, points.subdomain_rows()):
            if law is not None and len(rows):
                values[rows] = law(temperatures[rows])
        return values


class FieldLaw:
    """c(x) = s · law(T(x)) for a :class:`PiecewiseLaw`, a P1 field T and a scale s (a number or
    a Parameter, read when evaluated): :attr:`cf` is the CoefficientFunction, and
    :meth:`ElementPoints.values` evaluates it at the points from T's vertex values with numpy,
    without NGSolve's per-element evaluation of the field (BENCHMARKS.md)."""

    def __init__(self, law: PiecewiseLaw, field: ng.GridFunction, scale: ng.Parameter | float = 1.0):
        if field.space.globalorder != 1:
            raise ValueError("FieldLaw needs a P1 field")
        self.law, self.field, self.scale = law, field, scale
        self.cf = law(field) if isinstance(scale, (int, float)) and scale == 1.0 else scale * law(field)

    def at(self, points: ElementPoints) -> np.ndarray:
        scale = self.scale.Get() if isinstance(self.scale, ng.Parameter) else self.scale
        return scale * self.law.at(points, points.interpolate(self.field.vec.FV().NumPy()))


def as_coefficient(coefficient: Coefficient | float) -> ng.CoefficientFunction | float:
    """The CoefficientFunction of a coefficient given either way (a number stays one)."""
    return coefficient if isinstance(coefficient, (ng.CoefficientFunction, int, float)) else coefficient.cf


def supports_pointwise(space: ng.FESpace) -> bool:
    """Whether ``space`` is P1 on a 3D mesh of tetrahedra (what this module assembles)."""
    mesh = space.mesh
    return space.globalorder == 1 and mesh.dim == 3 and bool(
        np.all(mesh.ngmesh.Elements3D().NumPy()["type"] == int(ElementType.TET)))


def element_materials(mesh: ng.Mesh) -> np.ndarray:
    """The subdomain of every volume element, as its position in ``mesh.GetMaterials()``."""
    return mesh.ngmesh.Elements3D().NumPy()["index"].astype(np.int64) - 1


def element_mask(mesh: ng.Mesh, region: ng.Region | None) -> np.ndarray:
    """Which volume elements lie in ``region`` (None: all), as a boolean mask."""
    if region is None:
        return np.ones(mesh.ne, dtype=bool)
    return np.array(list(region.Mask()), dtype=bool)[element_materials(mesh)]


class ElementPoints:
    """NGSolve's quadrature rule of ``order`` mapped into the elements of ``mask`` (None: all) of
    a tetrahedral mesh, with the P1 geometry there (module doc)."""

    def __init__(self, mesh: ng.Mesh, order: int, mask: np.ndarray | None = None):
        rule = ng.IntegrationRule(ng.TET, order)
        count = len(rule.weights)
        self.order = order
        chosen = np.ones(mesh.ne, dtype=bool) if mask is None else mask
        self.ndof = mesh.nv
        #: the chosen elements' numbers, and their subdomains (element_materials)
        self.elements = np.flatnonzero(chosen)
        self.materials = element_materials(mesh)[self.elements]
        self._subdomain_count = len(mesh.GetMaterials())
        self._subdomain_rows: list[np.ndarray] | None = None
        self.points = mesh.MapToAllElements(rule, ng.VOL).reshape(mesh.ne, count)[chosen].ravel()
        #: the P1 dofs (the vertices) of each chosen element, in its local order
        self.dofs = mesh.ngmesh.Elements3D().NumPy()["nodes"][chosen, :4].astype(np.int64) - 1
        #: w_q |det J_eq|, shape (elements, points)
        self.scale = np.abs(np.linalg.det(self._jacobians())) * np.asarray(rule.weights)
        reference = np.array([tuple(point) for point in rule.points])
        #: the rule's points ξ_q on the reference tetrahedron, shape (points, 3)
        self.reference_points = reference
        #: λ_a(ξ_q), shape (points, 4)
        self.shape_values = np.column_stack([reference, 1 - reference.sum(axis=1)])
        #: ∇φ_a of the straight elements (at their first point), the curved ones, and theirs at every point
        self._field_gradients: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def _jacobians(self) -> np.ndarray:
        return np.asarray(ng.specialcf.JacobianMatrix(3)(self.points)).reshape(len(self.dofs), -1, 3, 3)

    def gradients(self) -> np.ndarray:
        """∇φ_a at every point, shape (elements, points, 4, 3)."""
        return np.einsum("eqji,aj->eqai", np.linalg.inv(self._jacobians()), REFERENCE_GRADIENTS)

    def values(self, coefficient: Coefficient | float) -> np.ndarray:
        """The scalar ``coefficient`` at every point, shape (elements, points)."""
        if isinstance(coefficient, (int, float)):
            coefficient = ng.CF(coefficient)
        if not isinstance(coefficient, ng.CoefficientFunction):
            return coefficient.at(self)
        return np.asarray(coefficient(self.points)).reshape(self.scale.shape)

    def subdomain_rows(self) -> list[np.ndarray]:
        """The rows (chosen elements) of each subdomain, in ``mesh.GetMaterials()``'s order."""
        if self._subdomain_rows is None:
            order = np.argsort(self.materials, kind="stable")
            bounds = np.searchsorted(self.materials[order], np.arange(self._subdomain_count + 1))
            self._subdomain_rows = [order[start:end] for start, end in zip(bounds[:-1], bounds[1:])]
        return self._subdomain_rows

    def interpolate(self, vertex_values: np.ndarray) -> np.ndarray:
        """A P1 field with these vertex values (H1's first dofs) at every point, (elements, points)."""
        return vertex_values[self.dofs] @ self.shape_values.T

    def gradient_squares(self, vertex_values: np.ndarray) -> np.ndarray:
        """|∇u|² of a P1 field u with these vertex values at every point, (elements, points): on a
        straight element ∇u is one vector, on a curved one it is taken at each point."""
        if self._field_gradients is None:
            jacobians = self._jacobians()
            varying = np.abs(jacobians - jacobians[:, :1]).max(axis=(1, 2, 3)) > 1e-13 * np.abs(jacobians).max(axis=(1, 2, 3))
            curved = np.flatnonzero(varying)
            self._field_gradients = (  # the curved ones as (a, elements, points, 3), for the sum over a below
                np.einsum("eji,aj->eai", np.linalg.inv(jacobians[:, 0]), REFERENCE_GRADIENTS), curved,
                np.ascontiguousarray(np.einsum("eqji,aj->aeqi", np.linalg.inv(jacobians[curved]), REFERENCE_GRADIENTS)))
        straight, curved, curved_gradients = self._field_gradients
        local = vertex_values[self.dofs]
        squares = np.repeat((np.einsum("ea,eai->ei", local, straight) ** 2).sum(axis=1)[:, None], self.scale.shape[1], axis=1)
        curved_local = local[curved]
        gradients = sum(curved_local[:, a, None, None] * curved_gradients[a] for a in range(4))
        squares[curved] = (gradients**2).sum(axis=2)
        return squares

    def same_rule(self, other: ElementPoints) -> bool:
        """Whether ``other`` maps the same reference points (its values at an element are this one's there)."""
        return self.reference_points.shape == other.reference_points.shape and bool(
            np.allclose(self.reference_points, other.reference_points, rtol=0, atol=1e-14))

    def element_integrals(self, values: np.ndarray) -> np.ndarray:
        """Σ_q g w|det J| on each chosen element for g = ``values`` (elements, points)."""
        return np.einsum("eq,eq->e", self.scale, values)

    def positions(self, matrix: ng.SparseMatrixd) -> np.ndarray:
        """Where each element's 4 × 4 entries [test, trial] are among ``matrix``'s stored values, (elements, 16)."""
        rows, columns = np.broadcast_arrays(self.dofs[:, :, None], self.dofs[:, None, :])
        return entry_positions(matrix, rows.ravel(), columns.ravel()).reshape(len(self.dofs), 16)

    def load(self, values: np.ndarray) -> np.ndarray:
        """f_i = Σ g w|det J| λ_i for g = ``values`` (elements, points)."""
        local = (self.scale * values) @ self.shape_values
        return np.bincount(self.dofs.ravel(), weights=local.ravel(), minlength=self.ndof)

    def streamline_weights(self, velocity: ng.CoefficientFunction) -> np.ndarray:
        """w|det J| w(x_eq)·∇φ_a(x_eq), shape (elements, points, 4), for :meth:`streamline_load`."""
        wind = np.asarray(velocity(self.points)).reshape(*self.scale.shape, 3)
        return self.scale[:, :, None] * np.einsum("eqk,eqak->eqa", wind, self.gradients())

    def streamline_load(self, weights: np.ndarray, values: np.ndarray) -> np.ndarray:
        """f_i = Σ h w|det J| (w·∇φ_i) for h = ``values``, with ``weights`` from :meth:`streamline_weights`."""
        local = np.einsum("eqa,eq->ea", weights, values)
        return np.bincount(self.dofs.ravel(), weights=local.ravel(), minlength=self.ndof)


class PointwiseMatrix:
    """The stored values of ``matrix`` (its pattern must hold every element's entries) for a sum of
    terms ∫ c ∇u·∇v ("stiffness") or ∫ c u v ("mass") over the elements of their points (module
    doc), each term a (kind, coefficient, points) triple; the coefficients are read at each
    :meth:`values`."""

    def __init__(self, matrix: ng.SparseMatrixd,
                 terms: list[tuple[Literal["stiffness", "mass"], Coefficient, ElementPoints]]):
        self.size = len(matrix.AsVector())
        self._terms = []
        for kind, coefficient, points in terms:
            if kind == "stiffness":
                gradients = points.gradients()
                weights = points.scale[:, :, None, None] * np.einsum("eqak,eqbk->eqab", gradients, gradients)
            elif kind == "mass":
                weights = np.einsum("eq,qa,qb->eqab", points.scale, points.shape_values, points.shape_values)
            else:
                raise ValueError(f"unknown term kind {kind!r}")
            compiled = coefficient.Compile() if isinstance(coefficient, ng.CoefficientFunction) else coefficient
            self._terms.append((compiled, points, weights.reshape(*points.scale.shape, 16), points.positions(matrix).ravel()))

    def values(self) -> np.ndarray:
        """Σ over the terms of Σ_q c(x_eq) (the term's weights)_eq, added into the stored entries."""
        total = np.zeros(self.size)
        for coefficient, points, weights, positions in self._terms:
            local = _element_matrices(points.values(coefficient), weights)
            total += np.bincount(positions, weights=local.ravel(), minlength=self.size)
        return total

    def element_forms(self, term: int, values: np.ndarray, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """The ``term``'s bilinear form with the coefficient ``values`` (elements, points) at its
        points, between the P1 fields ``left`` and ``right`` (vertex values), on each of its
        elements: Σ_q c_eq w|det J| ∇left·∇right (stiffness) or left·right (mass)."""
        _, points, weights, _ = self._terms[term]
        local = _element_matrices(values, weights)
        pairs = left[points.dofs][:, :, None] * right[points.dofs][:, None, :]
        return np.einsum("ek,ek->e", local, pairs.reshape(len(points.dofs), 16))


def _element_matrices(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Σ_q c_eq W_eqk: (elements, points) and (elements, points, 16) to (elements, 16) (a batched
    product: twice as fast as the einsum at 4 points per element)."""
    return (values[:, None, :] @ weights)[:, 0, :]


class CoefficientStiffness:
    """The matrix of ∫ c ∇u·∇v dx(bonus) + ``rest`` on a P1 ``space`` over a tetrahedral mesh,
    reassembled for the current values of ``coefficient`` (a CoefficientFunction reading fields
    that change between calls) into :attr:`matrix` (module doc). ``rest``: further terms whose
    coefficients do not change, as (integrand, measure) pairs (the Robin condition), assembled
    once."""

    def __init__(self, space: ng.FESpace, coefficient: Coefficient, bonus_order: int,
                 rest: list[tuple[ng.CoefficientFunction, ng.DifferentialSymbol]], symmetric: bool):
        if not supports_pointwise(space):
            raise ValueError("CoefficientStiffness needs a P1 space on a tetrahedral 3D mesh")
        u, v = space.TnT()
        whole = ng.BilinearForm(space, symmetric=symmetric)
        whole += (as_coefficient(coefficient) * ng.grad(u) * ng.grad(v)).Compile() * ng.dx(bonus_intorder=bonus_order)
        fixed = ng.BilinearForm(space, symmetric=symmetric)
        for term, measure in rest:
            whole += term * measure
            fixed += term * measure
        #: the matrix (the whole form's pattern and, until the first assemble(), its values)
        self.matrix = whole.Assemble().mat
        self._fixed = np.zeros(len(self.matrix.AsVector()))
        if rest:
            fixed.Assemble()
            self._fixed[entry_positions(self.matrix, *fixed.mat.COO()[:2])] = fixed.mat.AsVector().FV().NumPy()
        # NGSolve's order for c ∇u·∇v with P1: 1 + 1, less one per side seen through its gradient, + bonus
        #: the points of the stiffness term
        self.points = ElementPoints(space.mesh, bonus_order)
        self._volume = PointwiseMatrix(self.matrix, [("stiffness", coefficient, self.points)])

    def element_forms(self, values: np.ndarray, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """Σ_q c_eq w|det J| ∇left·∇right on each element for c = ``values`` at :attr:`points`
        (the matrix's own quadrature) and the P1 fields ``left``, ``right`` (vertex values)."""
        return self._volume.element_forms(0, values, left, right)

    def assemble(self) -> ng.BaseMatrix:
        """:attr:`matrix` with the coefficient's current values."""
        self.matrix.AsVector().FV().NumPy()[:] = self._volume.values() + self._fixed
        return self.matrix
