"""ReusedFactorization: Krylov solves preconditioned by an earlier factorisation, and its
rent-or-buy refresh rule, timed by an injected clock so that the test does not depend on the load."""

from __future__ import annotations

import ngsolve as ng
import numpy as np
import pytest
from netgen.geom2d import unit_square

from rfasim.physics.fem import ReusedFactorization

FACTORISATION_COST = 10.0


class TickingClock:
    """Advances by 1 s per reading; a factorisation adds FACTORISATION_COST on top."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        self.now += 1.0
        return self.now


@pytest.fixture(scope="module")
def poisson():
    mesh = ng.Mesh(unit_square.GenerateMesh(maxh=0.2))
    space = ng.H1(mesh, order=1, dirichlet=".*")
    u, v = space.TnT()
    a = ng.BilinearForm(ng.grad(u) * ng.grad(v) * ng.dx).Assemble()
    f = ng.LinearForm(v * ng.dx).Assemble()
    return space, a.mat, f.vec


def _solver(space, clock: TickingClock, rent_or_buy: bool) -> ReusedFactorization:
    def factorise(matrix, free):
        clock.now += FACTORISATION_COST
        return matrix.Inverse(free, inverse="sparsecholesky")

    return ReusedFactorization(space.FreeDofs(), symmetric=True, factorise=factorise, rent_or_buy=rent_or_buy,
                               clock=clock)


def test_krylov_solves_reuse_the_factorisation_and_match_the_direct_solution(poisson):
    space, matrix, rhs = poisson
    solver = _solver(space, TickingClock(), rent_or_buy=False)
    direct = solver.solve(matrix, rhs)
    for _ in range(20):
        again = solver.solve(matrix, rhs)
    assert solver.factorizations == 1 and solver.iterations >= 20
    assert np.allclose(again.FV().NumPy(), direct.FV().NumPy(), rtol=1e-8, atol=1e-14)


def test_rent_or_buy_refreshes_once_the_krylov_time_reaches_the_factorisation_time(poisson):
    """The factorisation reads the clock twice around its FACTORISATION_COST (cost 11 s); each
    Krylov solve costs 1 s. After 11 Krylov solves their time equals the factorisation's, so the
    13th solve refactorises."""
    space, matrix, rhs = poisson
    solver = _solver(space, TickingClock(), rent_or_buy=True)
    counts = []
    for _ in range(13):
        solver.solve(matrix, rhs)
        counts.append(solver.factorizations)
    assert counts == [1] * 12 + [2]
