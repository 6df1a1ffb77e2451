"""Quasi-static electrical potential under the constant-power constraint (paper eq. (1), §2.3).

    div(σ(T) ∇Φ) = 0                      in Ω
    Φ = V on the electrode top,  Φ = 0 on the board bottom,
    −σ∇Φ·n = Φ/R                          on Γout (top and side of the blood, side of the tissue),
    σ∇Φ·n = 0                             elsewhere (board sides, shaft exit),
    ∫Ω σ|∇Φ|² dx + R ∫Γout (σ∇Φ·n)² ds = P.

With σ frozen the problem is linear in V, so Φ = V·Φ₁ with Φ₁ the solution for V = 1 and
V = sqrt(P / P₁), P₁ = ∫σ|∇Φ₁|² + ∫Γout Φ₁²/R (the Robin condition turns the boundary term into
Φ²/R). The current I is read from the discrete residual at the driven dofs, so V·I is an
independent check of the power balance; the system resistance is R_sys = V/I = V²/P.

Where a change of R_sys comes from (the lead-field theorem, Geselowitz 1971): with Φ⁰, I⁰ the
potential and current at a reference conductivity σ⁰ and Φ, I at σ, the same boundaries and R,

    R_sys − R_sys⁰ = −∫Ω (σ − σ⁰) ∇Φ⁰·∇Φ dx / (I⁰ I),

so the integral over each subdomain is its part of the change
(:meth:`PotentialSolver.impedance_change_by_material`). It holds for the Galerkin solutions as
well: for the unit-voltage solutions u⁰, u, the difference u − u⁰ vanishes on the Dirichlet
boundaries, so a_σ(u, u − u⁰) = a_σ⁰(u⁰, u − u⁰) = 0, G = a_σ(u, u) = I/V, and G − G⁰ =
a_σ(u, u⁰) − a_σ⁰(u⁰, u) = ∫(σ − σ⁰)∇u·∇u⁰ (R's boundary term cancels). The integrals are taken
with the form's own quadrature, so the parts add up to the change of the discrete R_sys to the
solver's tolerance.

With blood below the wall instead of the board (``domain.backing = "blood"``), that blood's side
and bottom join Γout and nothing is grounded: current leaves through every outer boundary of
blood and tissue towards the dispersive patch. The rest of the body stays the same resistor, so
R is scaled by the ratio of the two Γout areas: a uniform Φ on Γout then sees the same total
external resistance R/|Γout| as with the board (without the scaling, the added area alone would
take the 20 mm slab's R_sys from 121 to 98 Ω; docs/model.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import ngsolve as ng
import numpy as np

from rfasim.config.schema import Scenario
from rfasim.geometry import names
from rfasim.physics.fem import STEP_KRYLOV_TOLERANCE, ReusedFactorization, curved_quadrature_bonus, free_mask
from rfasim.physics.pointwise import CoefficientStiffness, ElementPoints, FieldLaw, as_coefficient, supports_pointwise


#: σ [S/m]: a CoefficientFunction, or a law of a P1 field that the pointwise reassembly
#: evaluates with numpy (rfasim.physics.pointwise.FieldLaw)
Conductivity = ng.CoefficientFunction | FieldLaw


@dataclass
class PotentialState:
    """Potential scaled to the set power, with the circuit quantities (SI)."""

    potential: ng.GridFunction
    voltage: float
    current: float
    #: ∫_Ω_m σ|∇Φ|² of every subdomain m [W]; None where the caller integrates it
    #: (PotentialSolver.solve_at_power's ``integrate_power``)
    power_by_material: dict[str, float] | None
    power_external: float  # R ∫Γout (σ∇Φ·n)² = ∫Γout Φ²/R
    target_power: float

    @property
    def power_volume(self) -> float:
        """∫ σ|∇Φ|² over the domain [W]."""
        if self.power_by_material is None:
            raise ValueError("the Joule power of this potential was not integrated (solve_at_power's integrate_power)")
        return float(sum(self.power_by_material.values()))

    @property
    def impedance(self) -> float:
        return self.voltage / self.current

    @property
    def power_error(self) -> float:
        """Relative deviation from P of the delivered power, measured two ways: the integrals
        ∫σ|∇Φ|² + ∫Γout Φ²/R (high-order quadrature) and V·I with I from the discrete flux."""
        integrated = self.power_volume + self.power_external
        return max(abs(integrated - self.target_power), abs(self.voltage * self.current - self.target_power)) / self.target_power


@dataclass(frozen=True)
class ImpedanceReference:
    """The circuit at a reference conductivity σ⁰ (the start of the ablation), against which
    :meth:`PotentialSolver.impedance_change_by_material` splits a change of R_sys."""

    #: σ⁰, a coefficient that no longer changes [S/m] (evaluated as σ is, so that σ = σ⁰ gives 0)
    conductivity: Conductivity
    #: Φ⁰ and I⁰ at σ⁰, at any power (the change scales with Φ⁰/I⁰) [V], [A]
    state: PotentialState


class PotentialSolver:
    """Discretisation of div(σ∇Φ) = f with Dirichlet, Robin and natural boundaries."""

    def __init__(self, mesh: ng.Mesh, order: int, driven: str, ground: str | None, robin: str, external_resistance: float):
        self.mesh = mesh
        self.space = ng.H1(mesh, order=order, dirichlet=driven if ground is None else f"{driven}|{ground}")
        self.driven = mesh.Boundaries(driven)
        self.ground = None if ground is None else mesh.Boundaries(ground)
        self.robin = mesh.Boundaries(robin)
        self.external_resistance = external_resistance
        self._driven_name = driven
        self.linear = ReusedFactorization(self.space.FreeDofs(), symmetric=True, tolerance=STEP_KRYLOV_TOLERANCE)
        self._last_unit: ng.BaseVector | None = None  # the last V = 1 solution (solve_at_power)
        self._unit_boundary: ng.GridFunction | None = None  # its boundary values
        self._form: ng.BilinearForm | None = None  # the form of the last σ (see _matrix)
        self._form_sigma: Conductivity | None = None
        self._reassembly: CoefficientStiffness | None = None  # its pointwise reassembly, from the second on
        # exact for the polynomial part of σ|∇Φ|² on curved elements up to the usual mapping error
        self._quadrature_order = 2 * order + 2
        # NGSolve's for ∫σ∇u·∇v: p + p, less one per side seen through its gradient, + the bonus
        self._form_quadrature_order = 2 * (order - 1) + curved_quadrature_bonus(mesh)
        # a boundary current is the reaction tested with a function that is 1 on that boundary: the
        # sum of the P1 hat functions there, i.e. the vertex dofs only (H1 numbers them first; the
        # hierarchical edge and face functions of order ≥ 2 are not part of the constant)
        self._driven_dofs = self._vertex_dofs(self.driven)
        self._ground_dofs = np.empty(0, dtype=int) if self.ground is None else self._vertex_dofs(self.ground)

    def _vertex_dofs(self, region: ng.Region) -> np.ndarray:
        dofs = np.flatnonzero(free_mask(self.space.GetDofs(region)))
        return dofs[dofs < self.mesh.nv]

    def _matrix(self, sigma: Conductivity) -> ng.BaseMatrix:
        """The matrix of ∫σ∇u·∇v + ∫Γout u v/R with σ's current values. The form is built once per
        σ object: a caller whose σ reads a field that changes between solves passes the same
        coefficient each time. From its second assembly on, σ on a P1 tetrahedral mesh is reassembled from its values
        at the quadrature points (:class:`~rfasim.physics.pointwise.CoefficientStiffness`, the
        same matrix to round-off; its setup costs a few assemblies, which a σ solved once, as in
        a calibration, does not pay)."""
        if self._form_sigma is not sigma:
            self._form, self._form_sigma, self._reassembly = self._form_of(sigma), sigma, None
            return self._form.Assemble().mat
        if self._reassembly is None and supports_pointwise(self.space):
            self._reassembly = CoefficientStiffness(self.space, sigma, curved_quadrature_bonus(self.mesh),
                                                    [self._robin_term()], symmetric=True)
        return self._form.Assemble().mat if self._reassembly is None else self._reassembly.assemble()

    def _robin_term(self) -> tuple[ng.CoefficientFunction, ng.DifferentialSymbol]:
        u, v = self.space.TnT()
        return 1 / self.external_resistance * u * v, ng.ds(definedon=self.robin, bonus_intorder=curved_quadrature_bonus(self.mesh))

    def _form_of(self, sigma: Conductivity) -> ng.BilinearForm:
        u, v = self.space.TnT()
        form = ng.BilinearForm(self.space, symmetric=True)
        form += (as_coefficient(sigma) * ng.grad(u) * ng.grad(v)).Compile() * ng.dx(bonus_intorder=curved_quadrature_bonus(self.mesh))
        robin, measure = self._robin_term()
        form += robin * measure
        return form

    def solve(
        self,
        sigma: Conductivity,
        dirichlet: ng.CoefficientFunction | ng.GridFunction,
        source: ng.CoefficientFunction | None = None,
        robin_data: ng.CoefficientFunction | None = None,
        initial: ng.BaseVector | None = None,
    ) -> tuple[ng.GridFunction, ng.BaseMatrix]:
        """Solve ∫σ∇Φ·∇v + ∫Γout Φv/R = ∫f v − ∫Γout g v with Φ = ``dirichlet`` on the Dirichlet
        boundaries (a CoefficientFunction, set there; or a field of this space already holding
        those values, copied); ``initial``: a guess of Φ (its free dofs) for the Krylov solver."""
        matrix = self._matrix(sigma)
        solution = ng.GridFunction(self.space)
        if isinstance(dirichlet, ng.GridFunction):
            solution.vec.data = dirichlet.vec
        else:
            solution.Set(dirichlet, ng.BND)
        rhs = solution.vec.CreateVector()
        rhs[:] = 0
        if source is not None or robin_data is not None:
            v = self.space.TestFunction()
            linear = ng.LinearForm(self.space)
            if source is not None:
                linear += source * v * ng.dx
            if robin_data is not None:
                linear += -robin_data * v * ng.ds(definedon=self.robin)
            rhs.data = linear.Assemble().vec
        rhs.data -= matrix * solution.vec
        solution.vec.data += self.linear.solve(matrix, rhs, initial=initial)
        return solution, matrix

    def solve_at_power(self, sigma: Conductivity, power: float, integrate_power: bool = True) -> PotentialState:
        """Φ with V chosen so that the discrete energy Φᵀ A Φ (= ∫σ|∇Φ|² + ∫Γout Φ²/R) equals
        ``power``. ``integrate_power``: also integrate each subdomain's ∫σ|∇Φ|² (else
        ``power_by_material`` is None, for a caller that integrates q = σ|∇Φ|² itself, such as
        the heat step's right-hand side)."""
        if self._unit_boundary is None:  # V = 1 on the electrode, 0 on the ground: set once
            self._unit_boundary = ng.GridFunction(self.space)
            self._unit_boundary.Set(self.mesh.BoundaryCF({self._driven_name: 1.0}, default=0.0), ng.BND)
        unit, matrix = self.solve(sigma, self._unit_boundary, initial=self._last_unit)  # σ changes little between steps
        self._last_unit = unit.vec.CreateVector()
        self._last_unit.data = unit.vec
        flux = unit.vec.CreateVector()
        flux.data = matrix * unit.vec
        energy = ng.InnerProduct(unit.vec, flux)
        if not np.isfinite(energy) or energy <= 0:
            raise FloatingPointError("potential solve produced a non-finite or non-positive power")
        scale = float(np.sqrt(power / energy))
        current = float(np.sum(flux.FV().NumPy()[self._driven_dofs])) * scale
        unit.vec.data *= scale
        order = self._quadrature_order
        return PotentialState(
            potential=unit,
            voltage=scale,
            current=current,
            power_by_material=dict(zip(self.mesh.GetMaterials(), ng.Integrate(
                (as_coefficient(sigma) * ng.grad(unit) ** 2).Compile(), self.mesh, order=order, region_wise=True))) if integrate_power else None,
            power_external=ng.Integrate(
                unit**2 / self.external_resistance, self.mesh, ng.BND, definedon=self.robin, order=order
            ),
            target_power=power,
        )

    def impedance_change_by_material(self, reference: ImpedanceReference, sigma: Conductivity,
                                     state: PotentialState) -> dict[str, float]:
        """Each subdomain's part [Ω] of the change of R_sys from ``reference`` to the solution
        ``state`` at ``sigma``: −∫_m (σ − σ⁰)∇Φ⁰·∇Φ dx / (I⁰ I) (module doc), at the quadrature of
        the form's ∫σ∇u·∇v: from the values of σ − σ⁰ at its points once they are mapped
        (:class:`~rfasim.physics.pointwise.CoefficientStiffness`), else integrated."""
        before = reference.state
        materials = self.mesh.GetMaterials()
        if self._reassembly is None:
            integrand = ((as_coefficient(sigma) - as_coefficient(reference.conductivity)) * ng.grad(before.potential) * ng.grad(state.potential)).Compile()
            parts = ng.Integrate(integrand, self.mesh, order=self._form_quadrature_order, region_wise=True)
        else:
            points = self._reassembly.points
            change = points.values(sigma) - points.values(reference.conductivity)
            vertices = self.mesh.nv
            per_element = self._reassembly.element_forms(change, before.potential.vec.FV().NumPy()[:vertices],
                                                         state.potential.vec.FV().NumPy()[:vertices])
            parts = np.bincount(points.materials, weights=per_element, minlength=len(materials))
        scale = -1.0 / (before.current * state.current)
        return {material: scale * float(part) for material, part in zip(materials, parts)}

    def ground_current(self, sigma: Conductivity, potential: ng.GridFunction) -> float:
        """Current [A] into the ground boundary: minus the discrete reaction −Σ_{i ∈ ground} (AΦ)_i
        (0 without a ground)."""
        flux = potential.vec.CreateVector()
        flux.data = self._matrix(sigma) * potential.vec
        return -float(np.sum(flux.FV().NumPy()[self._ground_dofs]))


def scenario_potential(mesh: ng.Mesh, scenario: Scenario, external_resistance: float | None = None) -> PotentialSolver:
    """The potential problem of the scenario's domain (module doc), with the Robin resistance
    ``external_resistance`` [Ω·m²] (None: the scenario's)."""
    robin, ground = names.ROBIN_BOUNDARIES, names.BOARD_BOTTOM
    if external_resistance is None:
        external_resistance = scenario.electrical.si("external_resistance_ohm_m2")
    if scenario.domain.backing == "blood":
        paper_area = _area(mesh, robin)
        robin, ground = (*robin, names.BOARD_LATERAL, names.BOARD_BOTTOM), None
        external_resistance *= _area(mesh, robin) / paper_area
    return PotentialSolver(mesh, scenario.mesh.element_order, driven=names.ELECTRODE_TOP, ground=ground,
                           robin="|".join(robin), external_resistance=external_resistance)


def _area(mesh: ng.Mesh, boundaries: tuple[str, ...]) -> float:
    return ng.Integrate(1.0, mesh, ng.BND, definedon=mesh.Boundaries("|".join(boundaries)))


class JouleHeating:
    """q = σ|∇Φ|² [W/m³] for σ a law of a P1 field and a P1 potential Φ: its CoefficientFunction
    (:attr:`cf`), and its values at quadrature points with numpy (a PointCoefficient: σ from
    the field's vertex values, ∇Φ from Φ's)."""

    def __init__(self, sigma: FieldLaw, potential: ng.GridFunction):
        self.sigma, self.potential = sigma, potential
        self.cf = sigma.cf * ng.grad(potential) ** 2

    def at(self, points: ElementPoints) -> np.ndarray:
        return self.sigma.at(points) * points.gradient_squares(self.potential.vec.FV().NumPy())


def joule_heating(sigma: Conductivity, potential: ng.GridFunction) -> JouleHeating | ng.CoefficientFunction:
    """Heat source q = σ|∇Φ|² [W/m³]: a JouleHeating where σ is a FieldLaw and Φ is P1, else the
    CoefficientFunction."""
    if isinstance(sigma, FieldLaw) and potential.space.globalorder == 1:
        return JouleHeating(sigma, potential)
    return as_coefficient(sigma) * ng.grad(potential) ** 2
