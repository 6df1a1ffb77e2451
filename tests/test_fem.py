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


def test_fixed_pattern_blocks_equal_scipy_slices_and_replan_for_another_pattern(poisson):
    """FixedPatternBlocks: each block equals SciPy's slice of the matrix, for a second matrix of
    the same pattern (new values, the planned gather) and for a matrix of another pattern."""
    from scipy.sparse import csr_matrix

    from rfasim.physics.fem import FixedPatternBlocks, free_mask

    space, matrix, _ = poisson
    free = np.flatnonzero(free_mask(space.FreeDofs()))
    odd, even = free[1::2], free[::2]
    blocks = FixedPatternBlocks({"free": (free, free), "odd-even": (odd, even)})

    def scipy_of(m):
        values, columns, pointers = m.CSR()
        return csr_matrix((np.asarray(values), np.asarray(columns), np.asarray(pointers)), shape=(m.height, m.width))

    u, v = space.TnT()
    wider = ng.BilinearForm(space)  # the same pattern, other values
    wider += (ng.grad(u) * ng.grad(v) + 3 * u * v) * ng.dx
    wider.Assemble()
    other = ng.BilinearForm(ng.H1(space.mesh, order=2, dirichlet=".*"))  # another pattern
    p, q = other.space.TnT()
    other += ng.grad(p) * ng.grad(q) * ng.dx
    other.Assemble()
    for m in (matrix, wider.mat, other.mat):  # the order-2 matrix: the vertex dofs' rows, another pattern
        full = scipy_of(m)
        got = blocks(m)
        for name, (rows, columns) in (("free", (free, free)), ("odd-even", (odd, even))):
            expected = full[rows][:, columns]
            assert got[name].shape == expected.shape and got[name].nnz == expected.nnz
            assert abs(got[name] - expected).max() == 0


@pytest.fixture(scope="module")
def advection_diffusion():
    """A non-symmetric P1 operator on a 3D box (mass + diffusion + a convection), with Dirichlet
    dofs on one face."""
    from netgen.occ import X, Box, OCCGeometry

    box = Box((0, 0, 0), (1, 1, 1))
    box.faces.Min(X).name = "inlet"
    mesh = ng.Mesh(OCCGeometry(box).GenerateMesh(maxh=0.08))
    space = ng.H1(mesh, order=1, dirichlet="inlet")
    u, v = space.TnT()
    form = ng.BilinearForm((10 * u * v + 0.1 * ng.grad(u) * ng.grad(v) + ng.grad(u)[0] * v) * ng.dx).Assemble()
    rhs = ng.LinearForm((1 + ng.x * ng.y) * v * ng.dx).Assemble()
    return space, form.mat, rhs.vec


def test_superlu_with_nested_dissection_solves_the_free_system_with_less_fill_than_minimum_degree(advection_diffusion):
    """SuperLUInverse's x = A⁻¹b on the free dofs (zero elsewhere) against NGSolve's UMFPACK, and
    its METIS ordering (a permutation) leaves less fill than SuperLU's minimum degree on A + Aᵀ."""
    from scipy.sparse.linalg import splu

    from rfasim.physics.fem import NestedDissectionCache, SuperLUInverse, free_block, free_mask, nested_dissection

    space, matrix, rhs = advection_diffusion
    freedofs = space.FreeDofs()
    cache = NestedDissectionCache()
    inverse = SuperLUInverse(matrix, freedofs, cache)
    x = rhs.CreateVector()
    x.data = inverse * rhs
    expected = rhs.CreateVector()
    expected.data = matrix.Inverse(freedofs, inverse="umfpack") * rhs
    assert np.linalg.norm(x.FV().NumPy() - expected.FV().NumPy()) < 1e-12 * np.linalg.norm(expected.FV().NumPy())
    assert np.all(x.FV().NumPy()[~free_mask(freedofs)] == 0)

    block = free_block(matrix, np.flatnonzero(free_mask(freedofs)))
    order = nested_dissection(block)
    assert np.array_equal(np.sort(order), np.arange(block.shape[0]))
    assert cache(block) is cache(block)  # computed once per pattern
    minimum_degree = splu(block.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.01, options={"SymmetricMode": True})
    fill = inverse.lu.L.nnz + inverse.lu.U.nnz
    assert fill < minimum_degree.L.nnz + minimum_degree.U.nnz


@pytest.mark.parametrize("size", [0, 1, 2, 5])
def test_nested_dissection_orders_tiny_and_edgeless_graphs(size):
    """No free dofs, one, or a diagonal matrix (no edges): a permutation, no METIS failure."""
    from scipy.sparse import identity

    from rfasim.physics.fem import nested_dissection

    assert np.array_equal(np.sort(nested_dissection(identity(size, format="csr"))), np.arange(size))
