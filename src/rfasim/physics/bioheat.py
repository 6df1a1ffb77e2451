"""Transient bioheat equation (paper eq. (1)), implicit Euler with lagged coefficients.

    ρc(T) (∂T/∂t + w·∇T) − div(k(T)∇T) = q      in Ω,
    T = T_D on the Dirichlet boundaries (body temperature outside, saline at the channel inlet),
    k∇T·n = 0 elsewhere (shaft exit).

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
(β = ``shock_capturing``, 0.5; ξ the same Péclet switch, so it is off where Pe ≤ 1). It is lagged
(Tⁿ), so each step stays linear; it is blind to a front that Tⁿ does not show yet (start the
irrigation subdomain at the saline temperature).
"""

from __future__ import annotations

from typing import Callable

import ngsolve as ng
import numpy as np

from rfasim.physics.fem import ReusedFactorization, curved_quadrature_bonus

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


class HeatSolver:
    """One implicit time step of the bioheat equation on a fixed mesh."""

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
    ):
        self.mesh = mesh
        self.space = ng.H1(mesh, order=order, dirichlet=dirichlet)
        self.heat_capacity = heat_capacity
        self.conductivity = conductivity
        self.velocity = velocity
        self.stabilised = stabilised  # SUPG on the advection (only used with a velocity)
        #: β of the lagged crosswind/shock-capturing diffusion β·h·ρc|w·∇Tⁿ|/|∇Tⁿ| (0: off)
        self.shock_capturing = shock_capturing
        self.linear = ReusedFactorization(self.space.FreeDofs(), symmetric=velocity is None)

    def new_field(self, value: float) -> ng.GridFunction:
        field = ng.GridFunction(self.space, "temperature")
        field.Set(value)
        return field

    def step(
        self,
        previous: ng.GridFunction,
        dt: float,
        source: ng.CoefficientFunction | float,
        boundary_values: ng.CoefficientFunction,
    ) -> ng.GridFunction:
        """Tⁿ⁺¹ from Tⁿ = ``previous``; ``boundary_values`` gives T_D on the Dirichlet boundaries."""
        rho_c = self.heat_capacity(previous)
        k = self.conductivity(previous)
        u, v = self.space.TnT()
        symmetric = self.velocity is None
        form = ng.BilinearForm(self.space, symmetric=symmetric)
        dx = ng.dx(bonus_intorder=curved_quadrature_bonus(self.mesh))
        bilinear = rho_c / dt * u * v + k * ng.grad(u) * ng.grad(v)
        load = (rho_c / dt * previous + source) * v
        if self.velocity is not None:
            w = self.velocity
            bilinear += rho_c * (w * ng.grad(u)) * v
            tau = supg_weight(w, rho_c, k, dt) if self.stabilised else ng.CF(0.0)
            streamline = w * ng.grad(v)
            residual = rho_c * (u / dt + w * ng.grad(u))
            if self.space.globalorder > 1:
                hesse = u.Operator("hesse")
                dim = self.mesh.dim
                residual = residual - k * sum(hesse[i, i] for i in range(dim))
            bilinear += tau * residual * streamline
            if self.stabilised and self.shock_capturing > 0:
                gradient = ng.grad(previous)
                norm = ng.sqrt(gradient * gradient + 1e-12)
                _, switch = _speed_and_peclet_switch(w, rho_c, k)
                h = ng.specialcf.mesh_size
                extra = self.shock_capturing * switch * h * rho_c * ng.sqrt((w * gradient) ** 2 + 1e-30) / norm
                bilinear += extra * ng.grad(u) * ng.grad(v)
            load += tau * (rho_c / dt * previous + source) * streamline
        form += bilinear.Compile() * dx
        linear = ng.LinearForm(self.space)
        linear += load.Compile() * dx
        form.Assemble()
        linear.Assemble()

        following = ng.GridFunction(self.space, "temperature")
        following.Set(boundary_values, ng.BND)
        rhs = linear.vec.CreateVector()
        rhs.data = linear.vec - form.mat * following.vec
        following.vec.data += self.linear.solve(form.mat, rhs)
        if not np.all(np.isfinite(following.vec.FV().NumPy())):
            raise FloatingPointError("bioheat step produced non-finite temperatures")
        return following
