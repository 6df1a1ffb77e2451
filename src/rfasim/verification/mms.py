"""Manufactured-solution convergence studies on the unit cube (potential and heat solvers).

For an exact field u* and data derived from it, the discrete solution u_h on meshes of size h
has ‖u_h − u*‖_L2 = O(h^{p+1}) and |u_h − u*|_H1 = O(h^p) for elements of order p; the
observed rate between two meshes is log(e₂/e₁) / log(h₂/h₁) with h ~ ndof^(−1/3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import ngsolve as ng
import numpy as np
from netgen.occ import unit_cube

FACES = "left|right|front|back|bottom|top"

#: the potential problem's conductivity σ(x) [S/m], exact potential φ*(x) [V] and Robin R [Ω·m²]
POTENTIAL_SIGMA = 1 + ng.x**2 + 0.5 * ng.y * ng.z
POTENTIAL_EXACT = ng.sin(math.pi * ng.x) * ng.cos(0.5 * math.pi * ng.y) * ng.exp(ng.z) + 1
POTENTIAL_ROBIN_R = 0.5
#: the heat problem's ρc, k(x) and spatial shape s(x) of T*(x, t) = (1 + t) s(x), and its wind
HEAT_CAPACITY = 2.0
HEAT_CONDUCTIVITY = 1 + ng.x**2 + 0.5 * ng.y * ng.z
HEAT_SHAPE = ng.sin(math.pi * ng.x) * ng.cos(0.5 * math.pi * ng.y) * ng.exp(ng.z)
HEAT_VELOCITY = (1.0, 0.5, 0.0)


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


def observed_orders(steps, errs) -> np.ndarray:
    """log(e₂/e₁) / log(s₂/s₁) between consecutive levels of a step size s (h or Δt)."""
    s, e = np.asarray(steps, dtype=float), np.asarray(errs)
    return np.log(e[1:] / e[:-1]) / np.log(s[1:] / s[:-1])


def rates(sizes: list[int], errs: list[float]) -> np.ndarray:
    """Observed orders with h ~ ndof^(-1/3)."""
    return observed_orders(np.asarray(sizes, dtype=float) ** (-1 / 3), errs)


def _march(solver, temperature: ng.GridFunction, time: ng.Parameter, steps: int, dt: float, source, exact) -> ng.GridFunction:
    """``steps`` implicit Euler steps of ``dt`` from ``temperature``, the time Parameter at each new level."""
    for n in range(1, steps + 1):
        time.Set(n * dt)
        temperature = solver.step(temperature, dt, source, exact)
    return temperature


@dataclass(frozen=True)
class Convergence:
    """Errors of one manufactured solution on a sequence of meshes, and the observed rates."""

    order: int
    ndofs: list[int]
    l2: list[float]
    h1: list[float]

    @property
    def l2_rates(self) -> np.ndarray:
        return rates(self.ndofs, self.l2)

    @property
    def h1_rates(self) -> np.ndarray:
        return rates(self.ndofs, self.h1)


def potential_error(h: float, order: int) -> tuple[int, tuple[float, float]]:
    """−div(σ∇φ) = f in the cube, φ = φ* on "left" (driven) and "right" (ground), the Robin
    condition σ∂φ/∂n + φ/R = g on the other faces; f and g from φ*. Returns (ndof, errors)."""
    from rfasim.physics.electrical import PotentialSolver

    mesh = cube_mesh(h)
    solver = PotentialSolver(mesh, order, driven="left", ground="right", robin="front|back|bottom|top",
                             external_resistance=POTENTIAL_ROBIN_R)
    source = -divergence(POTENTIAL_SIGMA * gradient(POTENTIAL_EXACT))
    normal = ng.specialcf.normal(3)
    robin_data = -POTENTIAL_SIGMA * gradient(POTENTIAL_EXACT) * normal - POTENTIAL_EXACT / POTENTIAL_ROBIN_R
    uh, _ = solver.solve(POTENTIAL_SIGMA, POTENTIAL_EXACT, source=source, robin_data=robin_data)
    return solver.space.ndof, errors(mesh, uh, POTENTIAL_EXACT, order)


def heat_error(h: float, order: int, advected: bool = False, steps: int = 2, dt: float = 0.5,
               diffusivity_scale: float = 1.0, shock_capturing: float = 0.5,
               shock_capturing_form: str = "advective", steady: bool = False) -> tuple[int, tuple[float, float]]:
    """ρc ∂T/∂t + ρc w·∇T − div(k∇T) = q with T = T* on the whole boundary, for
    T*(x, t) = (1 + t) s(x), or T* = s(x) when ``steady``: implicit Euler is exact in time for
    both, so the error is spatial. ``diffusivity_scale`` multiplies k (1e-3: cell Péclet numbers
    ~10²–10³, advection-dominated, where SUPG and, with ``shock_capturing`` > 0, the crosswind
    term of ``shock_capturing_form`` act). Returns (ndof, errors) after ``steps`` steps of ``dt``."""
    from rfasim.physics.bioheat import HeatSolver

    mesh = cube_mesh(h)
    velocity = ng.CF(HEAT_VELOCITY) if advected else None
    conductivity = diffusivity_scale * HEAT_CONDUCTIVITY
    solver = HeatSolver(mesh, order, FACES, lambda T: ng.CF(HEAT_CAPACITY), lambda T: conductivity, velocity,
                        shock_capturing=shock_capturing, shock_capturing_form=shock_capturing_form)
    time = ng.Parameter(0.0)
    amplitude = ng.CF(1.0) if steady else 1 + time
    exact = amplitude * HEAT_SHAPE
    source = -amplitude * divergence(conductivity * gradient(HEAT_SHAPE))
    if not steady:
        source = source + HEAT_CAPACITY * HEAT_SHAPE
    if velocity is not None:
        source = source + HEAT_CAPACITY * amplitude * (velocity * gradient(HEAT_SHAPE))
    temperature = solver.new_field(0.0)
    temperature.Set(exact)
    temperature = _march(solver, temperature, time, steps, dt, source, exact)
    return solver.space.ndof, errors(mesh, temperature, exact, order)


#: the time-accuracy problem: T*(x, t) = T_0 + e^(−t) s(x) with temperature-dependent
#: ρc(T) = c_0 (1 + β_c T) and k(x, T) = k(x) (1 + β_k T), both lagged by the solver
TIME_BASE_TEMPERATURE = 1.0
TIME_HEAT_CAPACITY = 2.0
TIME_CAPACITY_SLOPE = 0.3
TIME_CONDUCTIVITY_SLOPE = 0.5
TIME_END = 1.0


def heat_time_error(dt: float, order: int = 3, h: float = 0.2) -> float:
    """ρc(T) ∂T/∂t − div(k(x, T)∇T) = q on the unit cube, T = T* on the boundary, for
    T* = T_0 + e^(−t) s(x) (q from T*), integrated to t = TIME_END with implicit Euler and the
    lagged ρc(Tⁿ), k(Tⁿ): both are first order in Δt, so the L2 error at the end must fall at
    order 1 (the P3 space error is far below it). Returns that error."""
    from rfasim.physics.bioheat import HeatSolver

    def heat_capacity(temperature):
        return TIME_HEAT_CAPACITY * (1 + TIME_CAPACITY_SLOPE * temperature)

    def conductivity(temperature):
        return HEAT_CONDUCTIVITY * (1 + TIME_CONDUCTIVITY_SLOPE * temperature)

    mesh = cube_mesh(h)
    solver = HeatSolver(mesh, order, FACES, heat_capacity, conductivity)
    time = ng.Parameter(0.0)
    exact = TIME_BASE_TEMPERATURE + ng.exp(-time) * HEAT_SHAPE
    rate = -ng.exp(-time) * HEAT_SHAPE
    source = heat_capacity(exact) * rate - divergence(conductivity(exact) * gradient(exact))
    temperature = solver.new_field(0.0)
    temperature.Set(exact)
    temperature = _march(solver, temperature, time, round(TIME_END / dt), dt, source, exact)
    return math.sqrt(ng.Integrate((temperature - exact) ** 2, mesh, order=2 * order + 4))


def convergence(error, sizes: tuple[float, ...], order: int, **options) -> Convergence:
    """Run ``error(h, order, **options)`` (:func:`potential_error`, :func:`heat_error`) over ``sizes``."""
    results = [error(h, order, **options) for h in sizes]
    return Convergence(order, [n for n, _ in results], [e[0] for _, e in results], [e[1] for _, e in results])
