"""Block-preconditioned flexible GMRes for the transient momentum steps: no factorisation.

On the free dofs, the P1/P1 SUPG/PSPG/LSIC matrix of one implicit-Euler step splits into
velocity (u) and pressure (p) blocks,

    A = [F  Bᵀ]      F: mass/Δt, convection, viscosity, SUPG, LSIC;  Bᵀ: −∫ div v p;
        [B  C ]      B: ∫ div u q (+ PSPG);  C: the PSPG pressure Laplacian ∫ τ_M ∇p·∇q.

Right preconditioner, upper block-triangular (SIMPLE-type; Elman, Silvester & Wathen 2014,
"Finite Elements and Fast Iterative Solvers", §9.3):

    z_p = S̃⁻¹ r_p,   z_u = F̃⁻¹ (r_u − Bᵀ z_p),   S = C − B diag(F)⁻¹ Bᵀ,

with F̃⁻¹ one symmetric block Gauss–Seidel sweep on F, a block being the d velocity components
of one node (d × d, inverted once per step), and S̃⁻¹ one smoothed-aggregation AMG V-cycle on S
(pyamg; its coarsest level solved by sparse LU). The node blocks are what the LSIC term
τ_C (div u)(div v) needs: it couples a node's components, and where |w|/(3h) exceeds 1/Δt
(τ_C = h|w|/3 in the convective limit) it outweighs the mass term. A sweep over single
components then leaves FGMRes at 80–100 iterations on the 8 ms development steps of a medium mesh
(and the step falls back to a factorisation), against 15–20 with the node blocks and 12–14 with
F solved exactly; at 2 ms the two sweeps need about the same 5–7 (docs/flow.md, "The block
solver's velocity smoother"). Both parts are rebuilt from
every step's matrix: an old one preconditions a later step about twice as badly, and the set-up
costs about as much as two iterations. Flexible GMRes (pyamg.krylov.fgmres) because an AMG
cycle is not a fixed linear operator; it stops at |b − A x| ≤ tol |b| (Euclidean, from the
guess), the rule of the factorisation-preconditioned solver (``guess_norm = "euclidean"``).
Memory and work per iteration grow linearly with the dofs (docs/flow.md, BENCHMARKS.md).
"""

from __future__ import annotations

from typing import Callable

import ngsolve as ng
import numpy as np
import pyamg
import scipy.sparse as sp
from pyamg.krylov import fgmres
from pyamg.relaxation.relaxation import block_gauss_seidel
from pyamg.util.utils import get_block_diag
from scipy.sparse.linalg import LinearOperator

from rfasim.physics.fem import FixedPatternBlocks, free_mask


#: the Jacobi smoothing of the Schur AMG's tentative prolongator, damped row by row by the
#: Gershgorin bound of D⁻¹S (``"local"``) instead of by ω/ρ(D⁻¹S) from a randomly started
#: Arnoldi estimate (pyamg's default): on the default case's systems the set-up took a third of
#: the time, with the same FGMRes iterations, and it does not depend on a random start vector
#: (BENCHMARKS.md, 2026-12-24)
PROLONGATION_SMOOTHER = ("jacobi", {"omega": 4.0 / 3.0, "weighting": "local"})


class MomentumSolveError(RuntimeError):
    """The block-preconditioned Krylov solver missed its tolerance."""


class BlockTriangularPreconditioner:
    """P⁻¹ of the module docstring from the blocks F, Bᵀ, B, C (CSR) of the free-dof matrix;
    ``velocity``, ``pressure``: the positions of F's and C's rows among its rows, F's ordered node
    by node with the ``components`` of a node in turn."""

    def __init__(self, F: sp.csr_matrix, Bt: sp.csr_matrix, B: sp.csr_matrix, C: sp.csr_matrix,  # noqa: N803
                 velocity: np.ndarray, pressure: np.ndarray, components: int):
        self.u, self.p = velocity, pressure
        self.components = components
        self.F = F.tobsr(blocksize=(components, components))
        self.F_block_inverses = get_block_diag(self.F, blocksize=components, inv_flag=True)
        self.Bt = Bt
        schur = (C - B @ sp.diags(1.0 / F.diagonal()) @ Bt).tocsr()
        smoother = ("gauss_seidel", {"sweep": "symmetric"})
        self.schur = pyamg.smoothed_aggregation_solver(schur, symmetry="nonsymmetric", presmoother=smoother,
                                                       postsmoother=smoother, max_coarse=500, smooth=PROLONGATION_SMOOTHER,
                                                       coarse_solver="splu")

    def __call__(self, residual: np.ndarray) -> np.ndarray:
        z = np.empty_like(residual)
        z_p = self.schur.solve(residual[self.p], x0=np.zeros(len(self.p)), maxiter=1, tol=1e-300)
        z_u = np.zeros(len(self.u))
        block_gauss_seidel(self.F, z_u, residual[self.u] - self.Bt @ z_p, iterations=1, sweep="symmetric",
                           blocksize=self.components, Dinv=self.F_block_inverses)
        z[self.u], z[self.p] = z_u, z_p
        return z


class BlockPreconditionedSolver:
    """Solves each momentum step A x = b on ``freedofs`` by flexible GMRes with a block
    preconditioner built from that step's A (module docstring); ``velocity_dofs``: the velocity's
    dof numbers, one row per node and one column per component
    (:meth:`rfasim.physics.flow.momentum.StabilisedNavierStokes.velocity_dofs`), a node's
    components all free or all fixed. The interface of
    :class:`rfasim.physics.fem.ReusedFactorization` (``factorizations`` counts the set-ups).

    ``fallback(matrix, freedofs)``: a direct solver (an inverse operator) for a step on which
    FGMRes misses its tolerance (counted in ``fallbacks``); without one such a step raises
    MomentumSolveError."""

    #: a miss raises MomentumSolveError where no fallback solver is set or ``solve`` is told not to use it
    can_miss = True

    def __init__(self, freedofs, velocity_dofs: np.ndarray, tolerance: float, max_iterations: int,
                 fallback: Callable[[ng.BaseMatrix, object], ng.BaseMatrix] | None = None):
        self.freedofs = freedofs
        self.fallback = fallback
        self.fallbacks = 0
        free = free_mask(freedofs)
        self.free = np.flatnonzero(free)
        nodes = np.asarray(velocity_dofs)
        node_free = free[nodes]
        if np.any(node_free.any(axis=1) != node_free.all(axis=1)):
            raise ValueError("the block solver needs a node's velocity components all free or all fixed")
        self.components = nodes.shape[1]
        u = nodes[node_free.all(axis=1)].ravel()  # node by node
        is_velocity = np.zeros(len(free), dtype=bool)
        is_velocity[nodes.ravel()] = True
        p = np.flatnonzero(free & ~is_velocity)
        self.velocity, self.pressure = np.searchsorted(self.free, u), np.searchsorted(self.free, p)
        self.blocks = FixedPatternBlocks({"system": (self.free, self.free), "F": (u, u), "Bt": (u, p), "B": (p, u), "C": (p, p)})
        self.tolerance = tolerance
        self.max_iterations = max_iterations
        self.factorizations = 0
        self.iterations = 0

    def solve(self, matrix: ng.BaseMatrix, rhs: ng.BaseVector, initial: ng.BaseVector | None = None,
              fallback: bool = True) -> ng.BaseVector:
        """x on the free dofs (zero elsewhere) with |b − A x| ≤ tolerance |b| there; ``initial``:
        a guess (its free dofs; not modified); ``fallback`` False: a miss raises MomentumSolveError
        even with a fallback solver (the caller retries otherwise)."""
        blocks = self.blocks(matrix)
        system = blocks.pop("system")
        preconditioner = BlockTriangularPreconditioner(**blocks, velocity=self.velocity, pressure=self.pressure,
                                                       components=self.components)
        self.factorizations += 1
        n = len(self.free)
        guess = np.zeros(n) if initial is None else initial.FV().NumPy()[self.free].copy()
        residuals: list[float] = []
        solution, status = fgmres(system, rhs.FV().NumPy()[self.free], x0=guess, tol=self.tolerance,
                                  maxiter=self.max_iterations, M=LinearOperator((n, n), matvec=preconditioner),
                                  residuals=residuals)
        self.iterations += max(len(residuals) - 1, 0)
        out = rhs.CreateVector()
        missed = status != 0 or not np.all(np.isfinite(solution))
        if missed and fallback and self.fallback is not None:
            self.fallbacks += 1
            out.data = self.fallback(matrix, self.freedofs) * rhs
            return out
        if missed:
            reached = residuals[-1] / max(np.linalg.norm(rhs.FV().NumPy()[self.free]), 1e-300) if residuals else float("nan")
            raise MomentumSolveError(f"momentum step: block-preconditioned FGMRes reached a relative residual of "
                                     f"{reached:.2e} after {len(residuals) - 1} iterations, not {self.tolerance:.1e}")
        out.FV().NumPy()[:] = 0.0
        out.FV().NumPy()[self.free] = solution
        return out
