"""Transient bioheat equation (paper eq. (1)), implicit Euler with lagged coefficients.

    ρc(T) (∂T/∂t + w·∇T) − div(k(T)∇T) = q      in Ω,
    T = T_D on the Dirichlet boundaries (body temperature outside),
    k∇T·n = 0 elsewhere (shaft exit),
    and on an inflow face Γ_in (the channel inlet, an interface inside the mesh) the enthalpy of
    the entering fluid weakly (Danckwerts): the term ∫_{Γ_in} β (T − T_in) v ds with
    β = ρc_in |w·n| [W/(m²K)]. With div w = 0 the advective term then takes in exactly
    ρc_in |w·n| T_in through Γ_in; where and while nothing flows in (β = 0) the face is an
    ordinary interface and exchanges no heat through the condition.

One step from Tⁿ to Tⁿ⁺¹ with ρc, k evaluated at Tⁿ:
    ∫ ρc(Tⁿ) (Tⁿ⁺¹ − Tⁿ)/Δt v + ρc(Tⁿ)(w·∇Tⁿ⁺¹) v + k(Tⁿ)∇Tⁿ⁺¹·∇v dx
      + Σ_K ∫_K τ R(Tⁿ⁺¹) (w·∇v) dx = ∫ q v dx,
with the SUPG term (streamline-upwind Petrov–Galerkin, Brooks & Hughes 1982) on the strong
residual R(T) = ρc((T − Tⁿ)/Δt + w·∇T) − k ΔT − q (the ΔT part only for order ≥ 2; ∇k·∇T is
neglected). The weight τ = τ_a / √(1 + (2τ_a/Δt)²), τ_a = h/(2|w|) · max(0, 1 − 1/Pe), with
the cell Péclet number Pe = ρc|w|h/(2k): zero where diffusion resolves the layers (Pe ≤ 1, so
the Galerkin scheme and its convergence rates are untouched there), h/(2|w|) in the
advection-dominated limit, and at most ~Δt/2 for short time steps.
SUPG alone is not monotone: at the saline inlet it leaves a ~1.4 °C undershoot below 28 °C on the
coarse mesh, so a lagged crosswind/shock-capturing diffusion β·ξ(Pe)·h·ρc|w·∇Tⁿ|/|∇Tⁿ| is added
(β = ``shock_capturing``, 0.5; ξ the same Péclet switch, so it is off where Pe ≤ 1). Its length
h is the isotropic |det J|^{1/d}, or (``shock_capturing_length = "gradient"``)
h_∇ = 2 / Σ_a |r·∇λ_a|, the element's extent along r = ∇Tⁿ/|∇Tⁿ| (λ_a the barycentric
coordinates; Tezduyar's h_RGN, Tezduyar & Senga 2006): in thin wall layers ∇T is normal to the
wall, and the isotropic h there is several times the layer thickness (docs/validation.md,
heated flat plate). Its strength is ρc|w·∇Tⁿ| (``shock_capturing_form = "advective"``), which
does not vanish for a smooth field (an O(h) diffusion: the advection-dominated manufactured
solution converges at order ~½, docs/validation.md), or the strong residual |Rⁿ| of the lagged
field's own step (``"residual"``, after Codina 1993), capped by ρc|w·∇Tⁿ|, which vanishes for
resolved fields. It is lagged
(Tⁿ), so each step stays linear; it is blind to a front that Tⁿ does not show yet (start the
irrigation subdomain at the saline temperature).
"""

from __future__ import annotations

from typing import Callable

import ngsolve as ng
import numpy as np

from rfasim.geometry.meshing import vertex_positions
from rfasim.physics.fem import STEP_KRYLOV_TOLERANCE, ReusedFactorization, curved_quadrature_bonus, entry_positions
from rfasim.physics.pointwise import (Coefficient, ElementPoints, FieldLaw, PiecewiseLaw, PointwiseMatrix, as_coefficient,
                                      element_mask, supports_pointwise)

#: a property as a function of the temperature field; a PiecewiseLaw is also evaluated with
#: numpy at the pointwise terms' points (rfasim.physics.pointwise)
PropertyLaw = Callable[[ng.CoefficientFunction], ng.CoefficientFunction]


def _speed_and_peclet_switch(velocity: ng.CoefficientFunction, rho_c, conductivity):
    """|w| and ξ(Pe) = max(0, 1 − 1/Pe) with the cell Péclet number Pe = ρc|w|h/(2k)."""
    h = ng.specialcf.mesh_size
    speed = ng.sqrt(ng.InnerProduct(velocity, velocity) + 1e-30)
    peclet = rho_c * speed * h / (2 * conductivity)
    return speed, ng.IfPos(peclet - 1, 1 - 1 / (peclet + 1e-30), 0.0)


def supg_weight(velocity: ng.CoefficientFunction, rho_c, conductivity, dt: float) -> ng.CoefficientFunction:
    """τ of the SUPG term [s] (see the module docstring); zero where the velocity vanishes."""
    speed, switch = _speed_and_peclet_switch(velocity, rho_c, conductivity)
    advective = ng.specialcf.mesh_size / (2 * speed) * switch
    return advective / ng.sqrt(1 + (2 * advective / dt) ** 2)


class GradientDirectionLength:
    """h_∇ = 2 / Σ_a |r·∇λ_a| of every straight-sided simplex along r = ∇T/|∇T| of a P1 field
    (the isotropic |det J|^{1/d} where ∇T = 0), as a piecewise-constant field."""

    def __init__(self, mesh: ng.Mesh):
        ngmesh, dim = mesh.ngmesh, mesh.dim
        elements = (ngmesh.Elements3D() if dim == 3 else ngmesh.Elements2D()).NumPy()["nodes"][:, : dim + 1]
        self.simplices = elements.astype(np.int64) - 1
        corners = vertex_positions(mesh)[self.simplices][..., :dim]
        edges = corners[:, 1:] - corners[:, :1]  # rows x_i − x_0; column i of the inverse is ∇λ_i
        inverse = np.linalg.inv(edges)
        self.gradients = np.concatenate([-inverse.sum(axis=2, keepdims=True), inverse], axis=2)  # (ne, d, d+1)
        self.isotropic = np.abs(np.linalg.det(edges)) ** (1 / dim)
        self.field = ng.GridFunction(ng.L2(mesh, order=0))
        if self.field.space.ndof != len(self.simplices):
            raise RuntimeError("the mesh has non-simplicial elements")

    def update(self, temperature: ng.GridFunction) -> None:
        vertex_values = temperature.vec.FV().NumPy()[: temperature.space.mesh.nv]
        gradient = np.einsum("eka,ea->ek", self.gradients, vertex_values[self.simplices])
        norm = np.linalg.norm(gradient, axis=1)
        flat = norm <= 1e-12 * max(float(norm.max(initial=0.0)), 1e-300)
        direction = gradient / np.where(flat, 1.0, norm)[:, None]
        extent = 2.0 / np.maximum(np.abs(np.einsum("ek,eka->ea", direction, self.gradients)).sum(axis=1), 1e-300)
        self.field.vec.FV().NumPy()[:] = np.where(flat, self.isotropic, extent)


class HeatSolver:
    """One implicit time step of the bioheat equation on a fixed mesh.

    The bilinear form is built once: its coefficients read the lagged field Tⁿ (copied into
    :attr:`lagged` each step) and 1/Δt (a Parameter). With a velocity, τ and the
    shock-capturing diffusion are element-wise constants (their element means, set from Tⁿ at
    each step): the per-point SUPG weight cost ~half of every assembly, and SUPG's τ is an
    element quantity anyway (it carries h). Where the properties are constant, the matrix is
    assembled in parts, each only when what it depends on changes (:meth:`_assemble_matrix`);
    whoever changes the velocity's values calls :meth:`velocity_changed`."""

    def __init__(
        self,
        mesh: ng.Mesh,
        order: int,
        dirichlet: str,
        heat_capacity: PropertyLaw,
        conductivity: PropertyLaw,
        velocity: ng.CoefficientFunction | None = None,
        stabilised: bool = True,
        shock_capturing: float = 0.5,
        shock_capturing_length: str = "isotropic",
        shock_capturing_form: str = "advective",
        shock_capturing_region: str | None = None,
        advected_region: str | None = None,
        inflow: tuple[str, ng.CoefficientFunction, float] | None = None,
        constant_regions: tuple[str, ...] = (),
        pointwise: bool = True,
    ):
        self.mesh = mesh
        #: the subdomains where the velocity can be non-zero (None: all); the advective and
        #: stabilisation terms are integrated there only
        self.advected_region = advected_region
        self._advected_subdomains = None if advected_region is None else mesh.Materials(advected_region)
        #: (boundary, β = ρc_in|w·n| [W/(m²K)], T_in [°C]) of the weak inflow condition, or None
        self.inflow = inflow
        self.space = ng.H1(mesh, order=order, dirichlet=dirichlet)
        self.heat_capacity = heat_capacity
        self.conductivity = conductivity
        self.velocity = velocity
        self.stabilised = stabilised  # SUPG on the advection (only used with a velocity)
        #: β of the lagged crosswind/shock-capturing diffusion β·h·ρc|w·∇Tⁿ|/|∇Tⁿ| (0: off)
        self.shock_capturing = shock_capturing
        if shock_capturing_length not in ("isotropic", "gradient") or shock_capturing_form not in ("advective", "residual"):
            raise ValueError(f"unknown shock capturing length {shock_capturing_length!r} or form {shock_capturing_form!r}")
        #: its length: "isotropic" (|det J|^{1/d}) or "gradient" (h_∇, see GradientDirectionLength)
        self.shock_capturing_length = shock_capturing_length
        #: its strength: "advective" ρc|w·∇Tⁿ|, or "residual" |Rⁿ| (see _crosswind_diffusion)
        self.shock_capturing_form = shock_capturing_form
        #: the subdomains (a material pattern) where it acts (None: wherever heat is advected); it
        #: is evaluated and integrated there only
        self.shock_capturing_region = advected_region if shock_capturing_region is None else shock_capturing_region
        crosswind_subdomains = None if self.shock_capturing_region is None else mesh.Materials(self.shock_capturing_region)
        self._crosswind_subdomains = crosswind_subdomains
        self._residual_form = (velocity is not None and stabilised and shock_capturing > 0
                               and shock_capturing_form == "residual")
        if self._residual_form:
            self._before = ng.GridFunction(self.space, "temperature before the lagged one")
            self._inverse_previous_dt = ng.Parameter(0.0)
            self._lagged_source = ng.GridFunction(ng.L2(mesh, order=0))  # the q the lagged field was solved with
        # The lagged shock capturing moves the advected matrix enough that an old factorization
        # preconditions GMRes poorly (~25 iterations at medium): refactorizing every step was
        # 2.5x faster there, rent-or-buy within 10 % of that and safe where factors are dear.
        self.linear = ReusedFactorization(self.space.FreeDofs(), symmetric=velocity is None, tolerance=STEP_KRYLOV_TOLERANCE,
                                          rent_or_buy=velocity is not None)
        self.lagged = ng.GridFunction(self.space, "lagged temperature")
        self._inverse_dt = ng.Parameter(1.0)
        bonus = self._dx_bonus = curved_quadrature_bonus(mesh)
        self._dx = ng.dx(bonus_intorder=bonus)
        crosswind = self._advects_stabilised and shock_capturing > 0 and (
            crosswind_subdomains is None or any(crosswind_subdomains.Mask()))
        self._gradient_length = GradientDirectionLength(mesh) if crosswind and shock_capturing_length == "gradient" else None
        self._rho_c = heat_capacity(self.lagged)
        self._k = conductivity(self.lagged)
        materials = mesh.GetMaterials()
        #: subdomains whose ρc and k do not depend on temperature: their mass and conductivity
        #: matrices are assembled once, and each step only the rest (see _assemble_matrix)
        self.constant_regions = tuple(name for name in constant_regions if name in materials)
        advected = materials if advected_region is None else [
            name for name, inside in zip(materials, self._advected_subdomains.Mask()) if inside]
        #: where the advected subdomains all have constant ρc and k, τ and the advective and SUPG
        #: terms depend only on the velocity and Δt: they are refreshed when one of them changes
        #: (:meth:`velocity_changed`), and only the crosswind diffusion each step
        self._per_phase = velocity is not None and bool(self.constant_regions) and all(
            name in self.constant_regions for name in advected)
        self._step_coefficients: list[tuple[ng.GridFunction, ng.CoefficientFunction]] = []
        self._phase_coefficients: list[tuple[ng.GridFunction, ng.CoefficientFunction]] = []
        self._tau = self._element_constant(self._supg_weight(), self._per_phase, advected_region) \
            if self._advects_stabilised else ng.CF(0.0)
        self._crosswind = self._element_constant(self._crosswind_diffusion(), False, self.shock_capturing_region) \
            if crosswind else None
        advective = [self._galerkin_advection_term(), self._supg_streamline_term(), self._supg_mass_term(per_step=True),
                     self._crosswind_term(), self._inflow_term()]
        self.form = self._bilinear_form(self._diffusion_terms(), *advective)
        variable = [name for name in materials if name not in self.constant_regions]
        diffusion = [self._diffusion_terms(mesh.Materials("|".join(variable)))] if variable else []
        #: the parts of the matrix after the constant regions' M_c and K_c (see _assemble_matrix):
        #: one assembled each step; with per-phase parts, one when the velocity changes and two
        #: when it or Δt changes (None: no such part)
        self._step_form = self._velocity_form = self._supg_form = self._supg_mass_form = None
        if self._per_phase:
            self._step_form = self._bilinear_form(*diffusion, self._crosswind_term())
            self._velocity_form = self._bilinear_form(self._galerkin_advection_term(), self._inflow_term())
            if self._advects_stabilised:
                self._supg_form = self._bilinear_form(self._supg_streamline_term())
                self._supg_mass_form = self._bilinear_form(self._supg_mass_term(per_step=False))
        elif self.constant_regions:
            self._step_form = self._bilinear_form(*diffusion, *advective)
        self._constant_parts: tuple[np.ndarray, np.ndarray] | None = None  # M_c, K_c in form.mat's entries
        self._positions: dict[int, np.ndarray] = {}  # where each part form's entries are in form.mat
        #: the per-phase parts in form.mat's entries: the velocity's (None: to be refreshed) and
        #: SUPG's streamline and mass parts (S, without 1/Δt)
        self._velocity_part: np.ndarray | None = None
        self._supg_parts: tuple[np.ndarray, np.ndarray] | None = None
        self._phase_dt: float | None = None  # the Δt they were assembled for (None: to be refreshed)
        #: where the constant regions' mass is assembled once: the matrix R with R Tⁿ = the
        #: right-hand side's Tⁿ terms there (see _right_hand_side), refreshed with the phase
        self._lagged_operator: ng.BaseMatrix | None = None
        self._variable_region = mesh.Materials("|".join(variable)) if variable else None
        self._constant_mass_weights: np.ndarray | None = None  # M_cᵀ1 (see stored_heat)
        #: the right-hand side's volume terms and the matrix's per-step part from the coefficients'
        #: values at the quadrature points (``pointwise`` and a P1 space on tetrahedra;
        #: :meth:`_pointwise_loads`, :meth:`_step_part`), else assembled symbolically
        self._pointwise = pointwise and supports_pointwise(self.space)
        self._point_sets: dict[str, ElementPoints] = {}
        self._streamline_weights: np.ndarray | None = None  # the velocity's w·∇φ there (None: to be computed)
        self._tau_values: np.ndarray | None = None  # τ at the "advected" points (None: to be evaluated)
        self._inflow_load: np.ndarray | None = None  # ∫_in β T_in v ds (pointwise right-hand sides; None: to be assembled)
        self._constant_boundary: tuple[float, ng.GridFunction] | None = None  # see _boundary_field
        #: the last step's source q (0: none), and its values at the "everywhere" points when
        #: evaluated there (see source_power_by_material)
        self._source: Coefficient | float = 0.0
        self._source_values: np.ndarray | None = None
        self._step_matrix: PointwiseMatrix | None = None  # A_s from the quadrature points (see _step_part)
        self._pointwise_mass: ng.CoefficientFunction | FieldLaw | None = None  # see _variable_mass

    @property
    def _advects_stabilised(self) -> bool:
        return self.velocity is not None and self.stabilised

    def _element_constant(self, coefficient: ng.CoefficientFunction, per_phase: bool, region: str | None) -> ng.GridFunction:
        """A piecewise-constant field on ``region`` (a material pattern; None: everywhere) holding
        the element means of ``coefficient``, refreshed each step, or (``per_phase``) when the
        velocity or Δt has changed."""
        field = ng.GridFunction(ng.L2(self.mesh, order=0, **({} if region is None else {"definedon": region})))
        (self._phase_coefficients if per_phase else self._step_coefficients).append((field, coefficient.Compile()))
        return field

    def velocity_changed(self) -> None:
        """Tell the solver that the values behind ``velocity`` (or the inflow's β) have changed:
        its per-phase parts are refreshed at the next step."""
        self._phase_dt = None
        self._velocity_part = None
        self._streamline_weights = None
        self._inflow_load = None

    def _supg_weight(self) -> ng.CoefficientFunction:
        return supg_weight(self.velocity, self._rho_c, self._k, 1 / self._inverse_dt)

    def _crosswind_diffusion(self) -> ng.CoefficientFunction:
        """β ξ(Pe) h S / |∇Tⁿ| [W/(mK)], S = ρc|w·∇Tⁿ| or the residual |Rⁿ| (module doc)."""
        w, gradient = self.velocity, ng.grad(self.lagged)
        norm = ng.sqrt(gradient * gradient + 1e-12)
        _, switch = _speed_and_peclet_switch(w, self._rho_c, self._k)
        strength = self._rho_c * ng.sqrt((w * gradient) ** 2 + 1e-30)
        if self._residual_form:
            # the strong residual of the lagged field's own equation, ρc((Tⁿ − Tⁿ⁻¹)/Δt + w·∇Tⁿ) − qⁿ
            # (P1: no diffusion term): O(h) for a resolved field, so the added diffusion is O(h²)
            # there (consistent); capped by the advective strength, which it equals at
            # unresolved fronts, so that it stays bounded where ∇Tⁿ → 0 under a heat source
            time_rate = (self.lagged - self._before) * self._inverse_previous_dt
            residual = ng.sqrt((self._rho_c * (time_rate + w * gradient) - self._lagged_source) ** 2 + 1e-30)
            strength = ng.IfPos(residual - strength, strength, residual)
        h = ng.specialcf.mesh_size if self._gradient_length is None else self._gradient_length.field
        return self.shock_capturing * switch * h * strength / norm

    def _diffusion_terms(self, region: ng.Region | None = None) -> tuple[ng.CoefficientFunction, ng.DifferentialSymbol]:
        """Mass and conductivity, ρc/Δt u v + k ∇u·∇v, on ``region`` (None: everywhere)."""
        u, v = self.space.TnT()
        dx = self._dx if region is None else ng.dx(bonus_intorder=self._dx_bonus, definedon=region)
        return self._rho_c * self._inverse_dt * u * v + self._k * ng.grad(u) * ng.grad(v), dx

    def _advected_measure(self, extra_order: int, subdomains: ng.Region | None = None) -> ng.DifferentialSymbol:
        """dx on ``subdomains`` (default: the advected ones), ``extra_order`` above the bonus order. NGSolve integrates
        a term at the sum of the trial and test orders less one for each side seen only through
        its gradient: each advective term gets back what that takes, so that it is integrated at
        the order of a term that holds u and v themselves, 2p + bonus (as they were, summed in one
        integrand, until 2026-12-20), except where noted."""
        return ng.dx(bonus_intorder=self._dx_bonus + extra_order,
                     definedon=self._advected_subdomains if subdomains is None else subdomains)

    def _galerkin_advection_term(self) -> tuple[ng.CoefficientFunction, ng.DifferentialSymbol] | None:
        """ρc (w·∇u) v; None without a velocity."""
        if self.velocity is None:
            return None
        u, v = self.space.TnT()
        return self._rho_c * (self.velocity * ng.grad(u)) * v, self._advected_measure(1)

    def _supg_streamline_term(self) -> tuple[ng.CoefficientFunction, ng.DifferentialSymbol] | None:
        """SUPG's τ (ρc w·∇u − k Δu)(w·∇v) (Δu for order ≥ 2 only); None without stabilisation."""
        if not self._advects_stabilised:
            return None
        u, v = self.space.TnT()
        w = self.velocity
        residual = self._rho_c * (w * ng.grad(u))
        if self.space.globalorder > 1:
            hesse = u.Operator("hesse")
            residual = residual - self._k * sum(hesse[i, i] for i in range(self.mesh.dim))
        return self._tau * residual * (w * ng.grad(v)), self._advected_measure(2)

    def _crosswind_term(self) -> tuple[ng.CoefficientFunction, ng.DifferentialSymbol] | None:
        """The crosswind diffusion β ξ h S/|∇Tⁿ| ∇u·∇v; None where it is off."""
        if self._crosswind is None:
            return None
        u, v = self.space.TnT()
        return self._crosswind * ng.grad(u) * ng.grad(v), self._advected_measure(2, self._crosswind_subdomains)

    def _supg_mass_term(self, per_step: bool) -> tuple[ng.CoefficientFunction, ng.DifferentialSymbol] | None:
        """τ ρc u (w·∇v), times 1/Δt if ``per_step``: SUPG's time-derivative part, whose Tⁿ half is
        on the right-hand side. At the quadrature order of that right-hand side's linear form
        (2p − 1 + bonus), so that the two cancel to round-off where Tⁿ⁺¹ = Tⁿ. None without
        stabilisation."""
        if not self._advects_stabilised:
            return None
        u, v = self.space.TnT()
        mass = self._tau * self._rho_c * u * (self.velocity * ng.grad(v))
        return (mass * self._inverse_dt if per_step else mass), self._advected_measure(0)

    def _inflow_term(self) -> tuple[ng.CoefficientFunction, ng.DifferentialSymbol] | None:
        """β u v on the inflow face; None without an inflow condition."""
        if self.inflow is None:
            return None
        u, v = self.space.TnT()
        boundary, beta, _ = self.inflow
        return beta * u * v, ng.ds(definedon=self.mesh.Boundaries(boundary))

    def _bilinear_form(self, *terms) -> ng.BilinearForm:
        """The bilinear form of the given (integrand, measure) terms (None: skipped)."""
        form = ng.BilinearForm(self.space, symmetric=self.velocity is None)
        for term in terms:
            if term is not None:
                integrand, measure = term
                form += integrand.Compile() * measure
        return form

    def _assemble_matrix(self) -> None:
        """A = (1/Δt)(M_c + S) + K_c + A_w + A_τ + A_s into ``form.mat``. M_c = ∫ρc u v and
        K_c = ∫k ∇u·∇v over the constant regions are assembled once, on the first step, which
        assembles the whole form (and so fixes the pattern). Where the advected subdomains are
        constant (per-phase parts), A_w, the Galerkin advection and the inflow condition, is
        assembled when the velocity changes, and SUPG's streamline part A_τ and mass part S when
        it or Δt (through τ) changes (:meth:`_refresh_phase_parts`); A_s, the rest
        (mass and conductivity elsewhere, the crosswind diffusion, and the advective terms where
        they are not per-phase), each step. The sum is the matrix of the whole form to round-off."""
        if self._step_form is None or self._constant_parts is None:
            self.form.Assemble()
            if self._step_form is not None:
                self._constant_parts = self._constant_matrices()
            return
        mass, conductivity = self._constant_parts
        values = self.form.mat.AsVector().FV().NumPy()
        values[:] = conductivity + self._inverse_dt.Get() * mass
        if self._per_phase:
            self._refresh_phase_parts()
            values += self._velocity_part
            if self._supg_parts is not None:
                streamline, supg_mass = self._supg_parts
                values += streamline + self._inverse_dt.Get() * supg_mass
        values += self._step_part()

    def _step_part(self) -> np.ndarray:
        """A_s in ``form.mat``'s entries (see _assemble_matrix). With per-phase parts on a P1
        tetrahedral mesh it is the variable regions' ∫ ρc/Δt u v + k ∇u·∇v and the crosswind
        diffusion's ∫ c ∇u·∇v from their coefficients at the quadrature points
        (rfasim.physics.pointwise), else ``_step_form`` assembled."""
        if not (self._pointwise and self._per_phase):
            return self._in_whole_pattern(self._step_form)
        if self._step_matrix is None:
            terms = []
            if self._variable_region is not None:
                points = self._points("variable")
                terms += [("mass", self._variable_mass(), points),
                          ("stiffness", self._lagged_law(self.conductivity), points)]
            if self._crosswind is not None:
                terms.append(("stiffness", self._crosswind, self._points("crosswind")))
            self._step_matrix = PointwiseMatrix(self.form.mat, terms)
        return self._step_matrix.values()

    def _variable_mass(self) -> ng.CoefficientFunction | FieldLaw:
        """ρc(Tⁿ)/Δt of the pointwise terms (one coefficient for the matrix and the load)."""
        if self._pointwise_mass is None:
            self._pointwise_mass = self._lagged_law(self.heat_capacity, self._inverse_dt)
        return self._pointwise_mass

    def _lagged_law(self, law: PropertyLaw, scale: ng.Parameter | None = None) -> ng.CoefficientFunction | FieldLaw:
        """scale · law(Tⁿ) for a pointwise term: a FieldLaw (numpy at the points) where ``law`` is a
        PiecewiseLaw, else its CoefficientFunction."""
        if isinstance(law, PiecewiseLaw):
            return FieldLaw(law, self.lagged, 1.0 if scale is None else scale)
        return law(self.lagged) if scale is None else scale * law(self.lagged)

    def _refresh_phase_parts(self) -> None:
        """Assemble A_w if the velocity changed, A_τ and S if it or Δt did (see _assemble_matrix;
        :meth:`velocity_changed` and :meth:`step` drop the stale ones)."""
        if self._velocity_part is None:
            self._velocity_part = self._in_whole_pattern(self._velocity_form)
        if self._supg_form is not None and self._supg_parts is None:
            self._supg_parts = (self._in_whole_pattern(self._supg_form), self._in_whole_pattern(self._supg_mass_form))

    def _in_whole_pattern(self, form: ng.BilinearForm) -> np.ndarray:
        """``form`` assembled, as values of ``form.mat``'s stored entries (zero where it has none)."""
        form.Assemble()
        if id(form) not in self._positions:
            self._positions[id(form)] = entry_positions(self.form.mat, *form.mat.COO()[:2])
        values = np.zeros(len(self.form.mat.AsVector()))
        values[self._positions[id(form)]] = form.mat.AsVector().FV().NumPy()
        return values

    def _constant_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """M_c and K_c as values of ``form.mat``'s stored entries.

        Both come from the whole form's own integrand with s in place of 1/Δt, assembled at s = 0
        (K_c) and s = 1 (M_c + K_c): assembled apart, the conduction term would get a lower
        quadrature order than in the whole form, which differs on curved elements."""
        u, v = self.space.TnT()
        region = ng.dx(bonus_intorder=self._dx_bonus, definedon=self.mesh.Materials("|".join(self.constant_regions)))
        scale = ng.Parameter(0.0)
        form = ng.BilinearForm(self.space, symmetric=self.velocity is None)
        form += (self._rho_c * scale * u * v + self._k * ng.grad(u) * ng.grad(v)).Compile() * region
        parts = []
        for value in (0.0, 1.0):
            scale.Set(value)
            parts.append(self._in_whole_pattern(form))
        del self._positions[id(form)]
        conductivity, mass = parts[0], parts[1] - parts[0]
        return mass, conductivity

    def _right_hand_side(self, source: Coefficient | float, phase_stale: bool) -> ng.BaseVector:
        """f_i = ∫ (ρc(Tⁿ) Tⁿ/Δt + q) v_i dx + ∫_adv τ (ρc Tⁿ/Δt + q)(w·∇v_i) dx + ∫_in β T_in v_i ds.

        Where M_c is assembled once (constant regions), its Tⁿ part there is (1/Δt) M_c Tⁿ, and
        with per-phase parts the SUPG one (1/Δt) S Tⁿ, S = ∫_adv τ ρc u (w·∇v): R = (M_c + S)/Δt
        is refreshed with the phase, and each step integrates only the rest (the variable
        regions' mass, the source where there is one, the inflow); on a P1 tetrahedral mesh from
        the integrands' values at the quadrature points (:meth:`_pointwise_loads`), else as a
        linear form."""
        v = self.space.TestFunction()
        heated = not (isinstance(source, (int, float)) and source == 0)
        self._source, self._source_values = source, None
        lagged = self._rho_c * self._inverse_dt * self.lagged
        split = self._constant_parts is not None
        pointwise = split and self._pointwise
        if not pointwise:
            source = as_coefficient(source)  # the linear form's
        supg_heat = lagged + as_coefficient(source) if self._supg_mass_form is None else source if heated else None
        if not self._advects_stabilised:
            supg_heat = None
        linear = ng.LinearForm(self.space)
        if not split:
            linear += ((lagged + source) * v).Compile() * self._dx
        elif not pointwise:
            if self._variable_region is not None:
                linear += (lagged * v).Compile() * ng.dx(bonus_intorder=self._dx_bonus, definedon=self._variable_region)
            if heated:
                linear += (source * v).Compile() * self._dx
        if supg_heat is not None and not pointwise:
            linear += (self._tau * supg_heat * (self.velocity * ng.grad(v))).Compile() * self._advected_measure(0)
        if self.inflow is not None and not pointwise:
            linear += self._inflow_load_term()
        linear.Assemble()
        if not split:
            return linear.vec
        if self._lagged_operator is None or phase_stale:
            values = self._constant_parts[0].copy()
            if self._supg_mass_form is not None:
                self._refresh_phase_parts()
                values += self._supg_parts[1]
            self._lagged_operator = self.form.mat.CreateMatrix()
            self._lagged_operator.AsVector().FV().NumPy()[:] = values * self._inverse_dt.Get()
        rhs = linear.vec.CreateVector()
        rhs.data = linear.vec + self._lagged_operator * self.lagged.vec
        if pointwise:
            rhs.FV().NumPy()[:] += self._pointwise_loads(source if heated else None, supg_heat)
            if self.inflow is not None:
                if self._inflow_load is None:  # assembled again after a change of β (velocity_changed)
                    self._inflow_load = ng.LinearForm(self._inflow_load_term()).Assemble().vec.FV().NumPy().copy()
                rhs.FV().NumPy()[:] += self._inflow_load
        return rhs

    def _inflow_load_term(self) -> ng.comp.SumOfIntegrals:
        """∫_in β T_in v ds."""
        boundary, beta, inflow_temperature = self.inflow
        return beta * inflow_temperature * self.space.TestFunction() * ng.ds(definedon=self.mesh.Boundaries(boundary))

    def _points(self, where: str) -> ElementPoints:
        """The quadrature points of the pointwise terms (mapped on first use), at their orders in
        the symbolic forms: ``where`` = "variable" (the variable regions' mass and conductivity,
        2p + bonus), "crosswind" (the crosswind diffusion: 2p − 2 + bonus + 2), "everywhere" (the
        source, 2p + bonus), "advected" (SUPG's source, seen through ∇v: one order less)."""
        if where not in self._point_sets:
            region = {"variable": self._variable_region, "everywhere": None, "advected": self._advected_subdomains,
                      "crosswind": self._crosswind_subdomains}[where]
            order = 2 * self.space.globalorder + self._dx_bonus - (where == "advected")
            self._point_sets[where] = ElementPoints(self.mesh, order, element_mask(self.mesh, region))
        return self._point_sets[where]

    def _pointwise_loads(self, source: Coefficient | float | None, supg_heat: Coefficient | float | None) -> np.ndarray:
        """∫_var (ρc Tⁿ/Δt) v_i dx + ∫ q v_i dx + ∫_adv τ h (w·∇v_i) dx (h = ``supg_heat``; None
        terms left out) from the integrands' values at the quadrature points
        (rfasim.physics.pointwise), at the orders of the linear form's terms: 2p + bonus, and one
        less for the term that sees v through its gradient (:meth:`_points`); the velocity's part
        w·∇φ is recomputed after each change of the velocity. Where h = q and the two orders
        have one rule (3 and 4 on the tetrahedron), τq is taken from q's values at the source's
        points and τ's, evaluated once per τ."""
        loads = np.zeros(self.space.ndof)
        if self._variable_region is not None:  # ρc(Tⁿ)/Δt · Tⁿ, Tⁿ at the points from its (P1) vertex values
            points = self._points("variable")
            loads += points.load(points.values(self._variable_mass()) * points.interpolate(self.lagged.vec.FV().NumPy()))
        if source is not None:
            everywhere = self._points("everywhere")
            self._source_values = everywhere.values(source)
            loads += everywhere.load(self._source_values)
        if supg_heat is not None:
            points = self._points("advected")
            if self._streamline_weights is None:
                self._streamline_weights = points.streamline_weights(self.velocity)
            if supg_heat is source and points.same_rule(self._points("everywhere")):  # τq from q's values there
                if self._tau_values is None:
                    self._tau_values = points.values(self._tau)
                values = self._tau_values * self._source_values[points.elements]
            else:
                values = points.values(self._tau * as_coefficient(supg_heat))
            loads += points.streamline_load(self._streamline_weights, values)
        return loads

    def source_power_by_material(self) -> dict[str, float]:
        """∫_m q dx [W] of every subdomain m for the last step's source q (what its right-hand side
        received), at that side's quadrature order 2p + bonus: from q's values at the points
        where :meth:`_pointwise_loads` evaluated it, else integrated."""
        materials = self.mesh.GetMaterials()
        if isinstance(self._source, (int, float)) and self._source == 0:
            return dict.fromkeys(materials, 0.0)
        if self._source_values is None:
            parts = ng.Integrate(ng.CF(as_coefficient(self._source)), self.mesh, order=2 * self.space.globalorder + self._dx_bonus,
                                 region_wise=True)
        else:
            points = self._points("everywhere")
            parts = np.bincount(points.materials, weights=points.element_integrals(self._source_values), minlength=len(materials))
        return {material: float(part) for material, part in zip(materials, parts)}

    def stored_heat(self, previous: ng.GridFunction, following: ng.GridFunction, dt: float, order: int) -> float:
        """∫ ρc(Tⁿ) (Tⁿ⁺¹ − Tⁿ)/Δt dx [W] (``previous`` = Tⁿ, ``following`` = Tⁿ⁺¹), at quadrature
        ``order``. Over the constant regions, once M_c is assembled, it is 1ᵀM_c (Tⁿ⁺¹ − Tⁿ)/Δt:
        ρc(Tⁿ⁺¹ − Tⁿ) det J is a polynomial of degree p + 3(g − 1) on an element of geometry order g,
        which both M_c's rule and ``order`` ≥ 2p + 2(g − 1) integrate exactly for p, g ≤ 2. Over the
        others, where ``order`` is that of their pointwise terms, it is summed at their points."""
        change = (following - previous) / dt
        if self._constant_parts is None:
            return float(ng.Integrate(self.heat_capacity(previous) * change, self.mesh, order=order))
        if self._constant_mass_weights is None:  # m_c = M_cᵀ1, M_c's column sums
            _, columns, _ = self.form.mat.CSR()
            self._constant_mass_weights = np.bincount(np.asarray(columns), weights=self._constant_parts[0],
                                                      minlength=self.space.ndof)
        stored = float(self._constant_mass_weights @ (following.vec.FV().NumPy() - previous.vec.FV().NumPy())) / dt
        if self._variable_region is None:
            return stored
        points = self._points("variable") if self._pointwise else None
        if points is not None and points.order == order and isinstance(self.heat_capacity, PiecewiseLaw):  # at its points
            difference = points.interpolate(following.vec.FV().NumPy() - previous.vec.FV().NumPy())
            return stored + float(points.element_integrals(FieldLaw(self.heat_capacity, previous).at(points) * difference).sum()) / dt
        return stored + float(ng.Integrate(self.heat_capacity(previous) * change, self.mesh, order=order,
                                           definedon=self._variable_region))

    def inflow_heat(self, temperature: ng.CoefficientFunction | float) -> float:
        """Heat the inflow condition adds at ``temperature`` (a field or a value) [W]:
        ∫_{Γ_in} β (T_in − T) ds; 0 without an inflow condition."""
        if self.inflow is None:
            return 0.0
        boundary, beta, inflow_temperature = self.inflow
        return float(ng.Integrate(beta * (inflow_temperature - temperature), self.mesh, ng.BND,
                                  definedon=self.mesh.Boundaries(boundary)))

    def reaction(self, temperature: ng.GridFunction) -> np.ndarray:
        """A T − f of the last step's system at every dof [W]: ≈ 0 at the free dofs, minus the
        heat conducted out through the held ones (the consistent boundary flux)."""
        residual = temperature.vec.CreateVector()
        residual.data = self.form.mat * temperature.vec - self._rhs
        return residual.FV().NumPy().copy()

    def _boundary_field(self, values: ng.CoefficientFunction | float) -> ng.GridFunction:
        """A field with ``values`` set on the boundaries (a number's field is kept for the next call)."""
        constant = isinstance(values, (int, float))
        if constant and self._constant_boundary is not None and self._constant_boundary[0] == values:
            return self._constant_boundary[1]
        field = ng.GridFunction(self.space)
        field.Set(ng.CF(values) if constant else values, ng.BND)
        if constant:
            self._constant_boundary = (values, field)
        return field

    def new_field(self, value: float) -> ng.GridFunction:
        field = ng.GridFunction(self.space, "temperature")
        field.Set(value)
        return field

    def step(
        self,
        previous: ng.GridFunction,
        dt: float,
        source: Coefficient | float,
        boundary_values: ng.CoefficientFunction | float,
    ) -> ng.GridFunction:
        """Tⁿ⁺¹ from Tⁿ = ``previous`` with the heat source ``source`` [W/m³] (a PointCoefficient is
        evaluated with numpy at the right-hand side's points); ``boundary_values`` gives T_D on the
        Dirichlet boundaries [°C] (a number: set on the boundaries once, for every step with it)."""
        self.lagged.vec.data = previous.vec
        self._inverse_dt.Set(1 / dt)
        if self._gradient_length is not None:
            self._gradient_length.update(self.lagged)
        phase_stale = self._phase_dt != dt
        if phase_stale:
            self._supg_parts = None
        for field, coefficient in (self._phase_coefficients if phase_stale else []) + self._step_coefficients:
            field.Set(coefficient)
            if field is self._tau:
                self._tau_values = None
        self._assemble_matrix()
        self._rhs = self._right_hand_side(source, phase_stale)  # kept for reaction()
        self._phase_dt = dt

        following = ng.GridFunction(self.space, "temperature")
        following.vec.data = self._boundary_field(boundary_values).vec
        rhs = self._rhs.CreateVector()
        rhs.data = self._rhs - self.form.mat * following.vec
        # Tⁿ as the Krylov solver's first guess: it need only correct the step's change
        following.vec.data += self.linear.solve(self.form.mat, rhs, initial=previous.vec)
        if not np.all(np.isfinite(following.vec.FV().NumPy())):
            raise FloatingPointError("bioheat step produced non-finite temperatures")
        if self._residual_form:  # the next step's residual is that of this step's equation
            self._before.vec.data = previous.vec
            self._inverse_previous_dt.Set(1 / dt)
            self._lagged_source.Set(as_coefficient(source))
        return following
