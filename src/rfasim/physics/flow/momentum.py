"""Stabilised Navier–Stokes momentum solver (P1/P1 SUPG/PSPG/LSIC, Picard or implicit Euler) and
its sparse direct / reused-factorisation linear solvers."""

from __future__ import annotations

import math
import time
from typing import Protocol

import ngsolve as ng
import numpy as np

from rfasim.physics.fem import ReusedFactorization, SuperLUInverse, free_mask
from rfasim.physics.flow.block_solver import BlockPreconditionedSolver, MomentumSolveError
from rfasim.physics.flow.settings import FlowSolverSettings
from rfasim.physics.flow.stabilisation import smallest_height, viscous_length
from rfasim.physics.flow.vectorised import TetP1Operator


class MomentumLinearSolver(Protocol):
    """What the momentum steps ask of a linear solver that lives across steps
    (:class:`rfasim.physics.fem.ReusedFactorization`,
    :class:`rfasim.physics.flow.block_solver.BlockPreconditionedSolver`)."""

    #: whether ``solve(..., fallback=False)`` may raise MomentumSolveError instead of solving
    can_miss: bool
    factorizations: int  # factorisations or preconditioner set-ups so far
    iterations: int  # Krylov iterations so far

    def solve(self, matrix: ng.BaseMatrix, rhs: ng.BaseVector, initial: ng.BaseVector | None = None,
              fallback: bool = True) -> ng.BaseVector: ...


class StabilisedNavierStokes:
    """P1/P1 (or Pk/Pk) SUPG/PSPG/LSIC Navier–Stokes on ``definedon`` (2D or 3D).

    ``dirichlet``: boundary names where the velocity is given (values set by the caller on
    :attr:`boundary`); ``extra_dirichlet``: further velocity dofs held fixed (e.g. the inflow
    part of one face); everything else is do-nothing (ν∂u/∂n − p n = 0), on ``backflow_faces``
    (the vectorised assembly) the directional do-nothing condition of
    :meth:`TetP1Operator.set_backflow_faces`."""

    def __init__(self, mesh: ng.Mesh, viscosity: float, dirichlet: str, definedon: str | None = None, order: int = 1,
                 extra_dirichlet: np.ndarray | None = None, settings: FlowSolverSettings = FlowSolverSettings(),
                 backflow_faces: tuple[np.ndarray, np.ndarray] | None = None):
        self.mesh = mesh
        self.nu = viscosity
        self.settings = settings
        kwargs = {"definedon": definedon} if definedon else {}
        velocity = ng.VectorH1(mesh, order=order, dirichlet=dirichlet, **kwargs)
        pressure = ng.H1(mesh, order=order, **kwargs)
        self.space = velocity * pressure
        free = self.space.FreeDofs()
        if extra_dirichlet is not None:
            for dof in extra_dirichlet:
                free[int(dof)] = False
        self.freedofs = free
        self.boundary = ng.GridFunction(self.space)  # Dirichlet values (and initial guess)
        self.state = ng.GridFunction(self.space)
        self.order = order
        self.definedon = definedon
        self._inv_dt = ng.Parameter(0.0)
        self._system = None  # (form, rhs) with the wind and the previous step = self.state
        self._increment = None  # the last step's change of the state (initial guess of the next)
        self.timings = {"assembly_s": 0.0, "linear_solve_s": 0.0}
        #: (triangles, outward normals) of a do-nothing boundary stabilised against backflow
        #: (TetP1Operator.set_backflow_faces; the vectorised assembly only)
        self.backflow_faces = backflow_faces

    def restart(self, settings: FlowSolverSettings) -> None:
        """Begin a new solve (another irrigation phase) on the same operator: new settings, zeroed
        timings, and no increment guess from the previous solve."""
        self.settings = settings
        self.timings = {"assembly_s": 0.0, "linear_solve_s": 0.0}
        self._increment = None

    def _form(self, wind: ng.CoefficientFunction, inv_dt, previous=None):
        """Oseen operator with convecting velocity ``wind``; ``inv_dt`` = 1/Δt (0: steady; a
        number or an ng.Parameter)."""
        (u, p), (v, q) = self.space.TnT()
        nu = self.nu
        h = ng.specialcf.mesh_size
        dim = self.mesh.dim
        h_nu = viscous_length(h, smallest_height(dim), dim, self.settings.viscous_length)
        speed = ng.sqrt(ng.InnerProduct(wind, wind) + 1e-30)
        tau_m = 1 / ng.sqrt((2 * inv_dt) ** 2 + (2 * speed / h) ** 2 + 9 * (4 * nu / h_nu**2) ** 2)
        tau_c = h**2 / (6 * tau_m)
        conv = lambda f: ng.grad(f) * wind  # noqa: E731  (w·∇)f
        residual = inv_dt * u + conv(u) + ng.grad(p)
        if self.order > 1:
            hesse = u.Operator("hesse")
            residual = residual - nu * ng.CF(tuple(sum(hesse[i, j * dim + j] for j in range(dim)) for i in range(dim)))
        test = conv(v) + ng.grad(q)
        form = ng.BilinearForm(self.space)
        integrand = (inv_dt * u * v + conv(u) * v + nu * ng.InnerProduct(ng.grad(u), ng.grad(v))
                     - ng.div(v) * p + ng.div(u) * q + tau_m * residual * test + tau_c * ng.div(u) * ng.div(v))
        form += integrand.Compile() * ng.dx
        rhs = ng.LinearForm(self.space)
        if previous is not None and (isinstance(inv_dt, ng.Parameter) or inv_dt > 0):
            rhs += (inv_dt * previous * (v + tau_m * test)).Compile() * ng.dx
        return form, rhs

    def _linear_solver(self, max_iterations: int | None = None, tolerance: float | None = None) -> ReusedFactorization | None:
        """None: a fresh direct factorisation per system; else one factorisation reused as the
        GMRes preconditioner of the following systems (refreshed when GMRes needs more than
        ``max_iterations``)."""
        s = self.settings
        max_iterations = s.krylov_max_iterations if max_iterations is None else max_iterations
        if max_iterations <= 0:
            return None
        return ReusedFactorization(self.freedofs, symmetric=False, max_iterations=max_iterations,
                                   tolerance=s.krylov_tolerance if tolerance is None else tolerance,
                                   factorise=lambda matrix, free: sparse_factorisation(matrix, free, s.factorization),
                                   guess_norm="euclidean")  # what the flow's tolerances were chosen with (docs/flow.md)

    def _step(self, inv_dt: float, linear: MomentumLinearSolver | None, fallback: bool = True) -> ng.BaseVector:
        """The next Oseen / implicit-Euler iterate from :attr:`state` (wind and previous step);
        the forms are built once and re-assembled with the new wind (same sparsity). ``fallback``
        False: a solver that can miss raises MomentumSolveError instead of factorising."""
        start = time.perf_counter()
        if self._system is None:
            if self.settings.assembly == "vectorised" and self.mesh.dim == 3 and self.order == 1 and self.definedon:
                self._system = TetP1Operator(self.mesh, self.space, self.definedon, self.nu, self.settings.viscous_length)
                if self.backflow_faces is not None:
                    self._system.set_backflow_faces(self.mesh, *self.backflow_faces)
            else:
                self._system = self._form(self.state.components[0], self._inv_dt, self.state.components[0])
        if isinstance(self._system, TetP1Operator):
            rhs = self.state.vec.CreateVector()
            matrix = self._system.assemble(self.state.vec, inv_dt, rhs)
        else:
            form, linear_form = self._system
            self._inv_dt.Set(inv_dt)
            form.Assemble()
            linear_form.Assemble()
            matrix, rhs = form.mat, linear_form.vec
        # solve for the increment from the current state (Dirichlet values from :attr:`boundary`),
        # so that a Krylov tolerance is relative to the change of the step
        solution = self.state.vec.CreateVector()
        solution.data = self.state.vec
        fixed = self.fixed_dofs()
        solution.FV().NumPy()[fixed] = self.boundary.vec.FV().NumPy()[fixed]
        r = rhs.CreateVector()
        r.data = rhs - matrix * solution
        assembled = time.perf_counter()
        if linear is None:
            increment = sparse_factorisation(matrix, self.freedofs, self.settings.factorization) * r
        else:  # the previous increment is the Krylov guess (consecutive steps of a smooth transient)
            increment = linear.solve(matrix, r, initial=self._increment, fallback=fallback)
        self._increment = increment.CreateVector()
        self._increment.data = increment
        solution.data += self._increment
        self.timings["assembly_s"] += assembled - start
        self.timings["linear_solve_s"] += time.perf_counter() - assembled
        return solution

    def velocity_dofs(self) -> np.ndarray:
        """The velocity's dofs in :attr:`space`, one row per scalar dof (a vertex at order 1), one
        column per component (the pressure's dofs are the rest)."""
        # a product space, and VectorH1 within it, number their components' dofs in turn
        return np.arange(self.space.components[0].ndof).reshape(self.mesh.dim, -1).T

    def fixed_dofs(self) -> np.ndarray:
        """Mask of the dofs held fixed (not in :attr:`freedofs`), built once."""
        if getattr(self, "_fixed_mask", None) is None or len(self._fixed_mask) != self.space.ndof:
            self._fixed_mask = ~free_mask(self.freedofs)
        return self._fixed_mask

    def _velocity_change(self, new: ng.BaseVector, old: ng.BaseVector) -> float:
        velocity_dofs = self.space.Range(0)
        diff = new.CreateVector()
        diff.data = new - old
        return ng.Norm(diff[velocity_dofs]) / max(ng.Norm(new[velocity_dofs]), 1e-300)

    def steady(self, initial: ng.GridFunction | None = None) -> dict[str, float]:
        """Picard iterations (with pseudo-time continuation) to the steady state in :attr:`state`."""
        s = self.settings
        linear = self._linear_solver()
        self.state.vec.data = (initial or self.boundary).vec
        dt = s.pseudo_time_step_s
        change = math.inf
        for iteration in range(1, s.max_iterations + 1):
            new = self._step(0.0 if dt is None else 1.0 / dt, linear)
            change = self._velocity_change(new, self.state.vec)
            if s.verbose:
                print(f"flow iteration {iteration}: change {change:.2e}", flush=True)
            self.state.vec.data = new
            if not np.isfinite(change):
                raise FloatingPointError("flow solver produced non-finite values")
            if dt is not None:
                dt *= s.pseudo_time_growth
            if change < s.tolerance:
                break
        return {"iterations": iteration, "final_change": change, "converged": float(change < s.tolerance),
                **_counts(linear, iteration)}

    def transient(self, dt: float, steps: int, initial: ng.GridFunction | None = None, on_step=None,
                  average_steps: int = 0, linear: MomentumLinearSolver | None | str = "settings",
                  development: tuple[float, int] | None = None, settled=None, max_steps: int | None = None) -> dict[str, float]:
        """Implicit Euler with the convecting velocity lagged by one step (linearly implicit).

        ``development = (dt_dev, n)``: first the time n·dt_dev in steps of dt_dev (not averaged),
        then ``steps`` of dt. A development step on which the block solver misses its tolerance is
        taken again, it and the rest of the development in steps of half the size, as long as
        half is at least dt (no factorisation for a step whose size only serves to get there
        quickly; info's ``development_halvings``); a step of dt, or of less than 2·dt, falls back
        as the solver is set to.
        ``average_steps > 0``: afterwards :attr:`state` holds the mean of the last that many
        steps (and :attr:`halves` the means of the first and second half of that window).
        ``settled``: a callable asked at the end of the window; while it answers False the run goes
        on by another ``average_steps`` steps of dt, the window moving to the latest of them, up to
        ``max_steps`` steps of dt in all."""
        if linear == "settings":
            linear = self._linear_solver()
        if initial is not None:
            self.state.vec.data = initial.vec
        average_steps = min(average_steps, steps)
        first_half = average_steps // 2
        sums = [self.state.vec.CreateVector(), self.state.vec.CreateVector()]
        for v in sums:
            v[:] = 0.0
        change = math.nan
        before = _counts(linear, 0)
        t, count = 0.0, 0

        def advance(step_dt: float, fallback: bool = True) -> ng.BaseVector:
            nonlocal t, count, change
            new = self._step(1.0 / step_dt, linear, fallback)
            count += 1
            t += step_dt
            change = self._velocity_change(new, self.state.vec)
            self.state.vec.data = new
            if not np.isfinite(change):
                raise FloatingPointError("flow solver produced non-finite values")
            if self.settings.verbose:
                counts = _counts(linear, count, before)
                print(f"flow step {count} (t = {t * 1e3:.1f} ms, Δt {step_dt * 1e3:g} ms): change {change:.2e}, "
                      f"{counts['factorizations']} set-ups or factorisations, {counts['krylov_iterations']} GMRes its, "
                      f"assembly {self.timings['assembly_s']:.1f} s, solves {self.timings['linear_solve_s']:.1f} s",
                      flush=True)
            if on_step is not None:
                on_step(t, self.state)
            return new

        development_dt, left = development or (dt, 0)
        halvings = 0
        while left > 0:
            halvable = linear is not None and linear.can_miss and development_dt / 2 >= dt
            try:
                advance(development_dt, fallback=not halvable)
            except MomentumSolveError:
                if not halvable:
                    raise
                development_dt, left, halvings = development_dt / 2, 2 * left, halvings + 1
                continue
            left -= 1
        development_steps = count
        end = steps  # the last step of dt of the current window
        limit = max(steps, max_steps or steps)
        window_settled = False
        for step in range(1, limit + 1):
            new = advance(dt)
            window = step - (end - average_steps)  # 1.. average_steps inside the window
            if window > 0:
                sums[0 if window <= first_half else 1].data += new
            if step == end:
                window_settled = settled is None or average_steps == 0 or bool(settled())
                if window_settled or end + average_steps > limit:
                    break
                end += average_steps
                for v in sums:
                    v[:] = 0.0
        info = {"steps": count - development_steps, "development_steps": development_steps,
                "development_halvings": halvings, "final_change": change, **_counts(linear, count, before)}
        if settled is not None and average_steps > 0:
            info["settled"] = float(window_settled)
        if average_steps > 0:
            self.halves = []
            for v, n in zip(sums, (first_half, average_steps - first_half)):
                half = ng.GridFunction(self.space)
                half.vec.data = (1.0 / max(n, 1)) * v
                self.halves.append(half)
            self.state.vec.data = (1.0 / average_steps) * (sums[0] + sums[1])
            info["average_steps"] = average_steps
        return info

    def boundary_force(self, boundary: str) -> np.ndarray:
        """Force per unit density exerted by the fluid on ``boundary`` (a Dirichlet boundary),
        from the residual of the steady Oseen operator at the solution (consistent with the
        discretisation; more accurate than integrating the stress over the boundary)."""
        form, _ = self._form(self.state.components[0], 0.0)
        form.Assemble()
        residual = self.state.vec.CreateVector()
        residual.data = form.mat * self.state.vec
        force = []
        for c in range(self.mesh.dim):
            probe = ng.GridFunction(self.space)
            unit = [0.0] * self.mesh.dim
            unit[c] = 1.0
            probe.components[0].Set(ng.CF(tuple(unit)), ng.BND, definedon=self.mesh.Boundaries(boundary))
            force.append(-ng.InnerProduct(residual, probe.vec))
        return np.array(force)


def sparse_factorisation(matrix: ng.BaseMatrix, freedofs, method: str) -> ng.BaseMatrix:
    """The momentum solver's direct factorisation (``FlowSolverSettings.factorization``) on ``freedofs``."""
    if method == "superlu":
        return SuperLUInverse(matrix, freedofs)
    return matrix.Inverse(freedofs, inverse=method)


def transient_linear_solver(freedofs, settings: FlowSolverSettings,
                            velocity_dofs: np.ndarray | None = None) -> MomentumLinearSolver | None:
    """The transient momentum steps' solver (``settings.transient_solver``): with "block", FGMRes
    with a block preconditioner of every step's matrix (``velocity_dofs``: the velocity's dofs,
    one row per node, :meth:`StabilisedNavierStokes.velocity_dofs`; ``transient_block_fallback``: a step it does not converge on is solved with
    the factorisation ``settings.factorization`` of its matrix); else one factorisation (``settings.factorization``) reused as the GMRes
    preconditioner (``transient_krylov_*``, rent-or-buy refresh), or None (a fresh
    factorisation per step) when ``transient_krylov_max_iterations`` is 0."""
    if settings.transient_solver == "block":
        if velocity_dofs is None:
            raise ValueError("the block solver needs the velocity dofs")
        def factorise(matrix, free):
            return sparse_factorisation(matrix, free, settings.factorization)

        return BlockPreconditionedSolver(freedofs, velocity_dofs, settings.transient_krylov_tolerance,
                                         settings.transient_block_max_iterations,
                                         fallback=factorise if settings.transient_block_fallback else None)
    if settings.transient_krylov_max_iterations <= 0:
        return None
    method = settings.factorization
    return ReusedFactorization(freedofs, symmetric=False, tolerance=settings.transient_krylov_tolerance,
                               max_iterations=settings.transient_krylov_max_iterations, rent_or_buy=settings.transient_rent_or_buy,
                               factorise=lambda matrix, free: sparse_factorisation(matrix, free, method),
                               guess_norm="euclidean")


def _counts(linear, systems: int, before: dict[str, int] | None = None) -> dict[str, int]:
    """Factorisations and Krylov iterations for ``systems`` solves (since ``before``, a
    shared solver's earlier counts)."""
    if linear is None:
        return {"factorizations": systems, "krylov_iterations": 0, "block_fallbacks": 0}
    before = before or {"factorizations": 0, "krylov_iterations": 0, "block_fallbacks": 0}
    return {"factorizations": linear.factorizations - before["factorizations"],
            "krylov_iterations": linear.iterations - before["krylov_iterations"],
            "block_fallbacks": getattr(linear, "fallbacks", 0) - before["block_fallbacks"]}
