"""Transient bioheat equation (paper eq. (1)), implicit Euler with lagged coefficients.

    ρc(T) (∂T/∂t + w·∇T) − div(k(T)∇T) = q      in Ω,
    T = T_D on the Dirichlet boundaries (body temperature outside, saline at the channel inlet),
    k∇T·n = 0 elsewhere (shaft exit).

One step from Tⁿ to Tⁿ⁺¹ with ρc, k evaluated at Tⁿ:
    ∫ ρc(Tⁿ) (Tⁿ⁺¹ − Tⁿ)/Δt v + ρc(Tⁿ)(w·∇Tⁿ⁺¹) v + k(Tⁿ)∇Tⁿ⁺¹·∇v dx = ∫ q v dx.
"""

from __future__ import annotations

from typing import Callable

import ngsolve as ng
import numpy as np

from rfasim.physics.fem import ReusedFactorization, curved_quadrature_bonus

PropertyLaw = Callable[[ng.CoefficientFunction], ng.CoefficientFunction]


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
    ):
        self.mesh = mesh
        self.space = ng.H1(mesh, order=order, dirichlet=dirichlet)
        self.heat_capacity = heat_capacity
        self.conductivity = conductivity
        self.velocity = velocity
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
        form += (rho_c / dt * u * v + k * ng.grad(u) * ng.grad(v)) * dx
        if self.velocity is not None:
            form += rho_c * (self.velocity * ng.grad(u)) * v * dx
        form.Assemble()
        linear = ng.LinearForm(self.space)
        linear += (rho_c / dt * previous + source) * v * dx
        linear.Assemble()

        following = ng.GridFunction(self.space, "temperature")
        following.Set(boundary_values, ng.BND)
        rhs = linear.vec.CreateVector()
        rhs.data = linear.vec - form.mat * following.vec
        following.vec.data += self.linear.solve(form.mat, rhs)
        if not np.all(np.isfinite(following.vec.FV().NumPy())):
            raise FloatingPointError("bioheat step produced non-finite temperatures")
        return following
