"""Small finite-element helpers shared by the solvers."""

from __future__ import annotations

import time
from typing import Callable

import ngsolve as ng
import numpy as np
from ngsolve.krylovspace import CGSolver, GMResSolver


def curved_quadrature_bonus(mesh: ng.Mesh) -> int:
    """Extra quadrature order for curved elements: the mapped integrands are rational, and the
    default rule misses ∫σ|∇Φ|² by ~0.04 % on the coarse mesh (geometry order 2)."""
    return 2 * (max(mesh.GetCurveOrder(), 1) - 1)


def free_mask(bits: ng.BitArray) -> np.ndarray:
    """A BitArray of free dofs as a boolean numpy mask."""
    return np.array(list(bits), dtype=bool)


def entry_positions(matrix: ng.SparseMatrixd, rows: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """Where the entries (rows[i], columns[i]) are among ``matrix``'s stored values (its CSR
    order, that of ``AsVector()``: row by row, columns sorted); every one must be in its pattern."""
    _, stored_columns, pointers = matrix.CSR()
    width = matrix.width
    keys = (np.repeat(np.arange(matrix.height, dtype=np.int64), np.diff(np.asarray(pointers, dtype=np.int64))) * width
            + np.asarray(stored_columns, dtype=np.int64))
    wanted = np.asarray(rows, dtype=np.int64) * width + np.asarray(columns, dtype=np.int64)
    positions = np.searchsorted(keys, wanted)
    if not np.array_equal(keys[np.minimum(positions, len(keys) - 1)], wanted):
        raise ValueError("entries missing from the matrix's pattern")
    return positions


def scipy_matrix(matrix: ng.SparseMatrixd):
    """An NGSolve sparse matrix as a SciPy CSR matrix (a copy)."""
    from scipy.sparse import csr_matrix

    values, columns, pointers = matrix.CSR()
    return csr_matrix((np.array(values), np.array(columns), np.array(pointers)), shape=(matrix.height, matrix.width))


def free_block(matrix: ng.SparseMatrixd, free: np.ndarray):
    """``matrix`` restricted to the rows and columns ``free`` (indices), as a SciPy CSR matrix."""
    return scipy_matrix(matrix)[free][:, free].tocsr()


def _same_pattern(pattern: tuple[np.ndarray, np.ndarray] | None, pointers: np.ndarray, columns: np.ndarray) -> bool:
    """Whether the CSR pattern (``pointers``, ``columns``) is the stored ``pattern`` (None: none stored)."""
    return pattern is not None and np.array_equal(pattern[0], pointers) and np.array_equal(pattern[1], columns)


class FixedPatternBlocks:
    """Blocks A[rows, columns] of a sequence of sparse matrices with one sparsity pattern (the
    steps of a time loop), as SciPy CSR matrices. Where each block's entries lie among A's
    stored values (CSR order) is found once, by slicing a matrix whose values are their own
    positions; a later matrix is then sliced by one gather of its values. A matrix of another
    pattern is planned anew. ``blocks``: name → (row indices, column indices)."""

    def __init__(self, blocks: dict[str, tuple[np.ndarray, np.ndarray]]):
        self.blocks = blocks
        self._pattern: tuple[np.ndarray, np.ndarray] | None = None  # (pointers, columns) planned for
        self._plans: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, int]]] = {}

    def _plan(self, columns: np.ndarray, pointers: np.ndarray, shape: tuple[int, int]) -> None:
        from scipy.sparse import csr_matrix

        # positions + 1, so that no stored entry is zero (slicing keeps explicit entries)
        numbered = csr_matrix((np.arange(1, len(columns) + 1, dtype=float), columns, pointers), shape=shape)
        self._plans = {}
        for name, (rows, cols) in self.blocks.items():
            block = numbered[rows][:, cols].tocsr()
            block.sort_indices()
            self._plans[name] = (block.data.astype(np.int64) - 1, block.indices.copy(), block.indptr.copy(), block.shape)
        self._pattern = (pointers.copy(), columns.copy())

    def __call__(self, matrix: ng.SparseMatrixd) -> dict:
        """The blocks of ``matrix`` by name."""
        from scipy.sparse import csr_matrix

        values, columns, pointers = (np.asarray(a) for a in matrix.CSR())
        if not _same_pattern(self._pattern, pointers, columns):
            self._plan(columns, pointers, (matrix.height, matrix.width))
        return {name: csr_matrix((values[positions], indices, indptr), shape=shape)
                for name, (positions, indices, indptr, shape) in self._plans.items()}


def _pattern_graph(block):
    """The graph of the pattern of A + Aᵀ (no diagonal) of a square SciPy matrix, as CSR."""
    from scipy.sparse import csr_matrix

    pattern = csr_matrix((np.ones(block.nnz), block.indices, block.indptr), shape=block.shape)
    graph = (pattern + pattern.T).tocsr()
    graph.setdiag(0)
    graph.eliminate_zeros()
    return graph


def nested_dissection(block) -> np.ndarray:
    """A fill-reducing ordering of the square SciPy CSR matrix ``block``: METIS's multilevel
    nested dissection (pymetis) of the graph of A + Aᵀ; the permuted matrix is A[p][:, p]."""
    import pymetis

    if block.shape[0] < 2:  # METIS divides by the number of vertices
        return np.arange(block.shape[0], dtype=np.int64)
    graph = _pattern_graph(block)
    order, _ = pymetis.nested_dissection(pymetis.CSRAdjacency(adj_starts=graph.indptr, adjacent=graph.indices))
    return np.asarray(order, dtype=np.int64)


class NestedDissectionCache:
    """:func:`nested_dissection`, computed once per sparsity pattern (a sequence of matrices with
    one pattern, refactorised now and then)."""

    def __init__(self) -> None:
        self._pattern: tuple[np.ndarray, np.ndarray] | None = None
        self._order: np.ndarray | None = None

    def __call__(self, block) -> np.ndarray:
        if not _same_pattern(self._pattern, block.indptr, block.indices):
            self._order = nested_dissection(block)
            self._pattern = (block.indptr.copy(), block.indices.copy())
        return self._order


class SuperLUInverse(ng.BaseMatrix):
    """Sparse LU (SciPy's SuperLU) of ``matrix`` on ``freedofs``, applied as an NGSolve operator
    (zero on the other dofs). The free dofs are ordered by ``ordering`` (a function of the
    free block giving its permutation; default: :func:`nested_dissection`), which SuperLU keeps,
    with diagonal pivots preferred (threshold 0.01): the operator has a symmetric pattern and a
    positive diagonal (the flow's momentum operator: mass, viscosity, SUPG, PSPG in the pressure
    block; the advected heat operator: mass, conduction, SUPG). METIS's nested dissection left
    42 % less fill than SuperLU's own minimum degree on A + Aᵀ on the medium advected heat
    matrix (factorisation 2.0–2.5 → 0.7–0.9 s, solve −30 %) and 39 % less on the medium
    momentum matrix (59 → 11 s; BENCHMARKS.md, 2026-12-24). Against UMFPACK: docs/flow.md."""

    def __init__(self, matrix: ng.BaseMatrix, freedofs, ordering: Callable | None = None):
        super().__init__()
        from scipy.sparse.linalg import splu

        free = np.flatnonzero(free_mask(freedofs))
        block = free_block(matrix, free)
        order = (ordering or nested_dissection)(block)
        self.free = free[order]  # the free dofs in the factor's order
        self.n = matrix.height
        self.lu = splu(block[order][:, order].tocsc(), permc_spec="NATURAL", diag_pivot_thresh=0.01,
                       options={"SymmetricMode": True})

    def Height(self) -> int:  # noqa: N802 (ngsolve.BaseMatrix interface)
        return self.n

    def Width(self) -> int:  # noqa: N802
        return self.n

    def IsComplex(self) -> bool:  # noqa: N802
        return False

    def CreateColVector(self):  # noqa: N802
        return ng.BaseVector(self.n)

    def CreateRowVector(self):  # noqa: N802
        return ng.BaseVector(self.n)

    def Mult(self, x, y) -> None:  # noqa: N802
        out = y.FV().NumPy()
        out[:] = 0.0
        out[self.free] = self.lu.solve(x.FV().NumPy()[self.free])


#: the Krylov tolerance of the heat and potential steps (ReusedFactorization's, relative to the
#: right-hand side in the preconditioned norm). 1e-9 instead of 1e-11 left the default case's
#: lesion unchanged to 1e-5 and its hottest temperature at RF off within 5e-5 K, with a fifth fewer
#: heat and a third fewer potential iterations (BENCHMARKS.md, 2026-12-20)
STEP_KRYLOV_TOLERANCE = 1e-9


class ReusedFactorization:
    """Solves a sequence of systems A_n x = b_n whose matrices change slowly (coefficients lagged
    in temperature, or a lagged wind): the sparse direct factorization of an earlier A
    preconditions CG (symmetric) or GMRes, and is refreshed whenever the Krylov solver needs more
    than ``max_iterations``. The first system, and every refresh, is solved directly;
    ``max_iterations = 0`` factorizes every system.

    ``rent_or_buy``: also refresh once the Krylov time spent since the last factorization exceeds
    what that factorization cost — total cost within a factor of two of the best refresh schedule
    without knowing how fast the matrices drift; the times are read from ``clock`` (seconds).
    ``factorise(matrix, freedofs)``: the direct solver (default: NGSolve's sparse Cholesky, or
    :class:`SuperLUInverse` with one nested-dissection ordering for the whole sequence when not
    symmetric)."""

    def __init__(self, freedofs, symmetric: bool, tolerance: float = 1e-11, max_iterations: int = 25,
                 factorise: Callable[[ng.BaseMatrix, object], ng.BaseMatrix] | None = None, rent_or_buy: bool = False,
                 clock: Callable[[], float] = time.perf_counter, guess_norm: str = "preconditioned"):
        if guess_norm not in ("preconditioned", "euclidean"):
            raise ValueError(f"unknown guess_norm {guess_norm!r}")
        self.freedofs = freedofs
        #: how solve() scales the tolerance to a guess's residual (see there)
        self.guess_norm = guess_norm
        self.symmetric = symmetric
        self.tolerance = tolerance
        self.max_iterations = max_iterations
        if factorise is None and not symmetric:
            ordering = NestedDissectionCache()  # the matrices of a sequence share their pattern

            def factorise(matrix, free):
                return SuperLUInverse(matrix, free, ordering)
        self.factorise = factorise or (lambda matrix, free: matrix.Inverse(free, inverse="sparsecholesky"))
        self.rent_or_buy = rent_or_buy
        self.clock = clock
        self._factor = None
        self._fixed = None  # mask of the dofs outside freedofs (built on first use)
        self._factor_s = 0.0
        self._krylov_s = 0.0
        self.factorizations = 0
        self.iterations = 0

    def _refactor(self, matrix: ng.BaseMatrix) -> None:
        self._factor = None  # free the old factors first (memory)
        start = self.clock()
        self._factor = self.factorise(matrix, self.freedofs)
        self._factor_s = self.clock() - start
        self._krylov_s = 0.0
        self.factorizations += 1

    def _krylov_norm(self, vector: ng.BaseVector) -> float:
        """The norm in which the Krylov solver measures a residual r: (rᵀP r)^½ (CG), |P r| (GMRes)."""
        preconditioned = vector.CreateVector()
        preconditioned.data = self._factor * vector
        if self.symmetric:
            return float(np.sqrt(abs(ng.InnerProduct(vector, preconditioned))))
        return float(ng.Norm(preconditioned))

    #: a system the Krylov solver does not converge on is factorised: ``solve`` never misses
    can_miss = False

    def solve(self, matrix: ng.BaseMatrix, rhs: ng.BaseVector, initial: ng.BaseVector | None = None,
              fallback: bool = True) -> ng.BaseVector:
        """x on the free dofs (zero elsewhere) with A x = b there (``fallback``: the interface of
        solvers that can miss, rfasim.physics.flow.momentum.MomentumLinearSolver; unused here).

        ``initial``: a guess x₀ (e.g. the previous step's solution; only its free dofs are
        used, and it is not modified); the Krylov solver then
        corrects it until the residual is ``tolerance`` times that of x = 0, |b|, rather than
        times |b − A x₀|, so a good guess saves iterations instead of buying accuracy. Both are
        measured in the Krylov solver's own preconditioned norm (GMRes: |P r|, CG: (rᵀP r)^½), as
        without a guess (``guess_norm = "preconditioned"``): a guess's residual is localised
        where b is smooth, and P weighs the two differently; in the Euclidean norm
        (``"euclidean"``, what the flow's tolerances were chosen with) the same tolerance left
        the heat steps less accurate than without a guess. In the preconditioned norm the
        target, ``tolerance`` |b|, is the Krylov solver's absolute tolerance (it measures
        |b − A x₀| itself, as its first residual)."""
        affordable = not self.rent_or_buy or self._krylov_s < self._factor_s
        if self._factor is not None and self.max_iterations > 0 and affordable:
            start = self.clock()
            # relative to the Krylov solver's first residual (|b| without a guess), or absolute
            relative, absolute, residual = self.tolerance, None, rhs
            if initial is not None:
                if self._fixed is None:
                    self._fixed = ~free_mask(self.freedofs)
                guess = initial.CreateVector()
                guess.data = initial
                guess.FV().NumPy()[self._fixed] = 0.0  # x is zero off the free dofs
                initial = guess
                residual = rhs.CreateVector()
                residual.data = rhs - matrix * initial
                residual.FV().NumPy()[self._fixed] = 0.0  # the residual of the free equations only
                if self.guess_norm == "preconditioned":  # tolerance·|b| in the Krylov solver's own norm
                    relative, absolute = None, max(self.tolerance * self._krylov_norm(rhs), 1e-300)
                else:  # relative to its first residual, scaled by the Euclidean norms' ratio
                    relative = self.tolerance * ng.Norm(rhs) / max(ng.Norm(residual), 1e-300)
                    if relative >= 1.0:
                        self._krylov_s += self.clock() - start
                        return initial
            krylov = (CGSolver if self.symmetric else GMResSolver)(
                mat=matrix, pre=self._factor, maxiter=self.max_iterations, tol=relative, atol=absolute
            )
            solution = krylov.Solve(residual)
            self._krylov_s += self.clock() - start
            self.iterations += krylov.iterations
            residuals = krylov.residuals
            if residuals and residuals[-1] <= (absolute if relative is None else relative * max(residuals[0], 1e-300)):
                if initial is not None:
                    solution.data += initial
                return solution
        self._refactor(matrix)
        solution = rhs.CreateVector()
        solution.data = self._factor * rhs
        return solution
