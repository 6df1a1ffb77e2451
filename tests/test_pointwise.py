"""rfasim.physics.pointwise: P1 matrices and load vectors from the coefficients' values at the
quadrature points equal NGSolve's symbolic assembly of the same forms, on curved and on straight
tetrahedra (CoefficientStiffness: after the field that its coefficient reads has changed)."""

from __future__ import annotations

import ngsolve as ng
import numpy as np
import pytest
from netgen.occ import Box, OCCGeometry, Pnt, Sphere, Z

from rfasim.physics.fem import curved_quadrature_bonus
from rfasim.physics.pointwise import CoefficientStiffness, ElementPoints, PointwiseMatrix


def _mesh(curve_order: int) -> ng.Mesh:
    body = Box(Pnt(0, 0, 0), Pnt(1, 1, 1)) - Sphere(Pnt(0.5, 0.5, 1), 0.35)
    body.faces.Max(Z).name = "top"
    mesh = ng.Mesh(OCCGeometry(body).GenerateMesh(maxh=0.25))
    if curve_order > 1:
        mesh.Curve(curve_order)
    return mesh


def _symbolic(space, coefficient, bonus, robin):
    u, v = space.TnT()
    form = ng.BilinearForm(space, symmetric=True)
    form += (coefficient * ng.grad(u) * ng.grad(v)) * ng.dx(bonus_intorder=bonus)
    form += robin[0] * robin[1]
    return form.Assemble().mat.AsVector().FV().NumPy().copy()


@pytest.mark.parametrize("curve_order", [1, 2])
def test_the_pointwise_matrix_is_the_symbolic_one_after_the_field_changes(curve_order):
    mesh = _mesh(curve_order)
    space = ng.H1(mesh, order=1, dirichlet="top")
    temperature = ng.GridFunction(space)
    temperature.Set(37 + 20 * ng.x * ng.y)
    coefficient = 0.5 * (1 + 0.02 * (temperature - 37)) + 0.1 * ng.exp(0.01 * temperature)
    u, v = space.TnT()
    bonus = curved_quadrature_bonus(mesh)
    robin = (2.5 * u * v, ng.ds(definedon=mesh.Boundaries("top"), bonus_intorder=bonus))
    stiffness = CoefficientStiffness(space, coefficient, bonus, [robin], symmetric=True)
    curved = sum(element.curved for element in mesh.ngmesh.Elements3D())
    assert (curved > 0) == (curve_order > 1)
    for field in (37 + 60 * ng.z * ng.z, 40 + 30 * ng.sin(3 * ng.x)):
        temperature.Set(field)
        expected = _symbolic(space, coefficient, bonus, robin)
        values = stiffness.assemble().AsVector().FV().NumPy()
        assert np.abs(values - expected).max() <= 1e-13 * np.abs(expected).max()


def test_it_refuses_a_second_order_space():
    mesh = _mesh(1)
    with pytest.raises(ValueError, match="P1"):
        CoefficientStiffness(ng.H1(mesh, order=2), ng.CF(1.0), 0, [], symmetric=True)


def test_mass_and_loads_from_the_points_are_the_symbolic_ones():
    """∫ c u v, ∫ g v (order 2p + bonus) and ∫ h (w·∇v) (one order less) on the curved mesh."""
    mesh = _mesh(2)
    space = ng.H1(mesh, order=1)
    u, v = space.TnT()
    bonus = curved_quadrature_bonus(mesh)
    coefficient = 2.0 + ng.x * ng.y + ng.exp(ng.z)
    wind = ng.CF((1.0 + ng.z, -0.5 * ng.x, 0.3))
    order = 2 + bonus
    points = ElementPoints(mesh, order)
    expected = ng.BilinearForm(space)
    expected += coefficient * u * v * ng.dx(bonus_intorder=bonus)
    expected.Assemble()
    values = PointwiseMatrix(expected.mat, [("mass", coefficient, points)]).values()
    reference = expected.mat.AsVector().FV().NumPy()
    assert np.abs(values - reference).max() <= 1e-13 * np.abs(reference).max()
    load = ng.LinearForm(coefficient * v * ng.dx(bonus_intorder=bonus)).Assemble().vec.FV().NumPy()
    assert np.abs(points.load(points.values(coefficient)) - load).max() <= 1e-13 * np.abs(load).max()
    streamline = ng.LinearForm(coefficient * (wind * ng.grad(v)) * ng.dx(bonus_intorder=bonus)).Assemble().vec.FV().NumPy()
    lower = ElementPoints(mesh, order - 1)
    computed = lower.streamline_load(lower.streamline_weights(wind), lower.values(coefficient))
    assert np.abs(computed - streamline).max() <= 1e-13 * np.abs(streamline).max()


def test_an_unknown_term_kind_is_refused():
    mesh = _mesh(1)
    space = ng.H1(mesh, order=1)
    form = ng.BilinearForm(space)
    form += space.TrialFunction() * space.TestFunction() * ng.dx
    with pytest.raises(ValueError, match="unknown term kind"):
        PointwiseMatrix(form.Assemble().mat, [("advection", ng.CF(1.0), ElementPoints(mesh, 2))])


def test_element_forms_and_integrals_sum_to_the_symbolic_forms_per_subdomain():
    """PointwiseMatrix.element_forms (stiffness and mass) summed over a subdomain's elements is
    leftᵀ A right of the symbolic form there, ElementPoints.element_integrals summed is the
    integral at the rule's order, on the curved mesh; the rules of orders 3 and 4 on the
    tetrahedron are one (what HeatSolver reuses), those of 1 and 2 are not."""
    mesh = _mesh(2)
    space = ng.H1(mesh, order=1)
    u, v = space.TnT()
    bonus = curved_quadrature_bonus(mesh)
    coefficient = 2.0 + ng.x * ng.y + ng.exp(ng.z)
    left, right = ng.GridFunction(space), ng.GridFunction(space)
    left.Set(ng.sin(2 * ng.x) + ng.z)
    right.Set(ng.x * ng.y - ng.z**2)
    stiffness_points, mass_points = ElementPoints(mesh, bonus), ElementPoints(mesh, 2 + bonus)
    forms = {"stiffness": coefficient * ng.grad(u) * ng.grad(v) * ng.dx(bonus_intorder=bonus),
             "mass": coefficient * u * v * ng.dx(bonus_intorder=bonus)}
    whole = ng.BilinearForm(space)
    whole += forms["stiffness"]
    whole += forms["mass"]
    whole.Assemble()
    matrix = PointwiseMatrix(whole.mat, [("stiffness", coefficient, stiffness_points), ("mass", coefficient, mass_points)])
    for term, (kind, points) in enumerate((("stiffness", stiffness_points), ("mass", mass_points))):
        form = ng.BilinearForm(space)
        form += forms[kind]
        product = left.vec.CreateVector()
        product.data = form.Assemble().mat * right.vec
        expected = ng.InnerProduct(left.vec, product)
        per_element = matrix.element_forms(term, points.values(coefficient), left.vec.FV().NumPy(), right.vec.FV().NumPy())
        assert per_element.sum() == pytest.approx(expected, rel=1e-12)
    inside = mesh.Materials(mesh.GetMaterials()[0])
    assert mass_points.element_integrals(mass_points.values(coefficient))[mass_points.materials == 0].sum() == pytest.approx(
        ng.Integrate(coefficient, mesh, order=2 + bonus, definedon=inside), rel=1e-12)
    assert ElementPoints(mesh, 3).same_rule(ElementPoints(mesh, 4))
    assert not ElementPoints(mesh, 1).same_rule(ElementPoints(mesh, 2))


@pytest.mark.parametrize("curve_order", [1, 2])
def test_numpy_values_at_the_points_are_ngsolves(curve_order):
    """A FieldLaw (a PiecewiseLaw of a P1 field, times a Parameter) and the Joule heating
    σ(T)|∇Φ|² of P1 fields, evaluated with numpy at the points (on curved elements ∇Φ at each
    point), equal NGSolve's evaluation of their CoefficientFunctions to round-off."""
    from rfasim.materials._math import exp
    from rfasim.physics.electrical import JouleHeating, joule_heating
    from rfasim.physics.pointwise import FieldLaw, PiecewiseLaw

    mesh = _mesh(curve_order)
    space = ng.H1(mesh, order=1)
    temperature, potential = ng.GridFunction(space), ng.GridFunction(space)
    temperature.Set(37 + 50 * ng.x * ng.z)
    potential.Set(ng.sin(2 * ng.x) * ng.exp(ng.y) + ng.z)
    law = PiecewiseLaw(mesh, {mesh.GetMaterials()[0]: lambda t: 0.5 * (1 + 0.015 * (t - 37)) + 0.1 * exp(0.01 * t)})
    scale = ng.Parameter(3.0)
    points = ElementPoints(mesh, 2 + curved_quadrature_bonus(mesh))
    coefficient = FieldLaw(law, temperature, scale)
    heating = joule_heating(FieldLaw(law, temperature), potential)
    assert isinstance(heating, JouleHeating)
    for field in (coefficient, heating):
        expected = points.values(field.cf)
        assert np.abs(points.values(field) - expected).max() <= 1e-13 * np.abs(expected).max()
    assert np.all(points.values(coefficient) == 3.0 * points.values(FieldLaw(law, temperature)))
    with pytest.raises(ValueError, match="P1"):
        FieldLaw(law, ng.GridFunction(ng.H1(mesh, order=2)))
