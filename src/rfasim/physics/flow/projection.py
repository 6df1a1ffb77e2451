"""Conservative divergence-free H(div) velocity from a P1 one: the L2 projection onto the
divergence-free RT0 fields (hybridised), or the BDM1 field of the velocity with the least RT0
correction of its divergence."""

from __future__ import annotations

import functools
import time

import ngsolve as ng
import numpy as np
import pyamg

from rfasim.physics.fem import free_mask, scipy_matrix
from rfasim.physics.flow.settings import FLUID

#: largest element net outflux, relative to the total prescribed flux, that the hybrid solve may
#: leave (round-off: ~1e-16; the defect it guards against: 1e-7 to 1e-1, docs/flow.md)
CONSERVATION_TOLERANCE = 1e-10
#: largest element net outflux, relative to the total prescribed flux, that the least face-flux
#: correction repairs; above it the projection is redone as the saddle point. A repair changes
#: the field by about this much, far below the momentum steps' own tolerance (1e-3, docs/flow.md)
REPAIRABLE_DEFECT = 1e-6
#: relative residual of the repair's CG solve (its defect falls from ≤ REPAIRABLE_DEFECT to ~1e-16)
REPAIR_TOLERANCE = 1e-10


class DivergenceFreeProjection:
    """L2 projection onto the divergence-free RT0 fields on ``definedon`` with given face fluxes
    (dof of ``HDiv(order=0, RT=True, definedon)`` → coefficient) and zero flux through ``wall``;
    faces of the fluid boundary in neither are free (their Lagrange multiplier, a pressure,
    vanishes: the do-nothing outflow).

    ``method="mixed"``: the RT0/P0 saddle point, UMFPACK. ``"hybrid"`` (same solution): broken RT0
    and P0 per element, normal continuity by a face multiplier (the pressure trace λ); the
    element unknowns are condensed and the face system, symmetric and definite, is factorised
    by sparse Cholesky, about 20× faster (docs/flow.md). Its result is checked: a curved
    element inverted at face integration points breaks its conservation. A small defect (every
    element's net outflux ≤ REPAIRABLE_DEFECT of the total prescribed flux) is repaired by the
    least face-flux correction (:meth:`_repair`, counted in ``repairs``); a larger one makes the
    projection the saddle point's from then on (``fallback``). The matrices and factorisations
    depend only on which faces carry a prescribed flux, so they are built once and reused by
    every projection with the same prescribed faces (the irrigation phases).

    ``order=1`` (BDM1): an RT0 field is a + b x in each element, so its tangential part is about
    the element's mean and at a no-slip wall it slips by about the velocity half an element
    out. BDM1 (full P1 per element, normal-continuous) holds every P1 field, so the result is
    w = Πu + δ. Πu is the BDM1 interpolant of the velocity u (u itself for a P1 u on straight
    elements), with its dofs on the walls and the prescribed faces zeroed, so that the normal
    flux is zero on the walls and constant on the prescribed faces, as the heat's inflow
    condition has it. δ is the least RT0 field (in L2) with div δ = −div Πu, zero flux through
    the walls and the prescribed fluxes: the same hybrid or mixed RT0 system as the projection,
    with another right-hand side (and the same fallback). w is divergence-free, carries the same
    face fluxes as the RT0 projection, and departs from u only by δ, which is as small as u's
    divergence (the heated sphere's Nusselt number in the pipeline's flow: 1.14 × Whitaker's
    with RT0, 1.07 × with BDM1; docs/flow.md, "The advecting velocity at the walls")."""

    def __init__(self, mesh: ng.Mesh, wall: str, definedon: str = FLUID, method: str = "hybrid", order: int = 0):
        if method not in ("mixed", "hybrid"):
            raise ValueError(f"unknown projection method {method!r}")
        if order not in ADVECTING_SPACE_ORDERS.values():
            raise ValueError(f"projection order must be one of {sorted(ADVECTING_SPACE_ORDERS.values())}, not {order!r}")
        self.mesh, self.wall, self.definedon, self.method, self.order = mesh, wall, definedon, method, order
        self.flux_space = ng.HDiv(mesh, order=0, RT=True, dirichlet=wall, definedon=definedon)
        #: the space of the result: RT0 (``flux_space``) or BDM1
        self.velocity_space = self.flux_space if order == 0 else advecting_space(mesh, order, definedon)
        self._prescribed_faces: frozenset[int] | None = None
        self._face_dofs_of: tuple[frozenset[int] | None, np.ndarray | None] = (None, None)  # (faces, _held_face_dofs)
        self._inverse = None
        self._to_velocity_space = None  # flux_space → velocity_space (built on first use)
        self._correction = None  # (free RT0 dofs, their element incidence B, AMG of B Bᵀ) of _repair
        self.fallback = False  # whether a hybrid solve failed its conservation check beyond repair
        self.repairs = 0  # hybrid solves whose small defect _repair removed

    def __call__(self, velocity: ng.CoefficientFunction, normal_flux_dofs: dict[int, float],
                 timings: dict | None = None) -> ng.GridFunction:
        start = time.perf_counter()
        prescribed_faces = frozenset(normal_flux_dofs)
        refactor = prescribed_faces != self._prescribed_faces
        projected = ng.GridFunction(self.flux_space, "velocity")
        target, base = velocity, None
        if self.order > 0:  # the RT0 solve finds δ for the interpolant Πu (class doc)
            target, base = ng.CF((0.0,) * self.mesh.dim), ng.GridFunction(self.velocity_space, "velocity")
            base.Set(velocity)
            # the walls' and prescribed faces' normal flux is δ's alone: zero on the walls, and
            # constant on the prescribed faces, as the heat's inflow condition has it
            base.vec.FV().NumPy()[self._held_face_dofs(prescribed_faces)] = 0.0
        if self.method == "hybrid":
            prescribed = self._prescribed_field(normal_flux_dofs)
            assembled = self._hybrid(target, normal_flux_dofs, prescribed, refactor, projected, base)
            result = self._result(projected, base)
            # a curved element inverted at face integration points (a sliver at a curved wall)
            # makes its broken face fluxes disagree with its neighbours': the saddle point's
            # shared face dofs cannot (docs/flow.md)
            net, total = self._net_outflux(result), max(self._reference_flux(result, prescribed), 1e-300)
            defect = np.abs(net).max() / total
            if CONSERVATION_TOLERANCE < defect <= REPAIRABLE_DEFECT:
                self._repair(projected, net, normal_flux_dofs, refactor)
                result = self._result(projected, base)
                defect = np.abs(self._net_outflux(result)).max() / total
                self.repairs += 1
            if defect > CONSERVATION_TOLERANCE:
                self.method, self.fallback = "mixed", True
                refactor = True
        if self.method == "mixed":
            assembled = self._mixed(target, normal_flux_dofs, refactor, projected, base)
            result = self._result(projected, base)
        self._prescribed_faces = prescribed_faces
        if timings is not None:
            timings["projection_assembly_s"] = assembled - start
            timings["projection_solve_s"] = time.perf_counter() - assembled
            timings["projection_fallback_to_mixed"] = float(self.fallback)
            timings["projection_repairs"] = float(self.repairs)
        return result

    def _result(self, projected: ng.GridFunction, base: ng.GridFunction | None) -> ng.GridFunction:
        """The RT0 solution, or base + δ in ``velocity_space`` with ``projected`` = δ."""
        if base is None:
            return projected
        if self._to_velocity_space is None:  # a few seconds at medium: kept for the later phases
            self._to_velocity_space = ng.ConvertOperator(self.flux_space, self.velocity_space)
        combined = ng.GridFunction(self.velocity_space, "velocity")
        combined.vec.data = base.vec + self._to_velocity_space * projected.vec
        return combined

    def _mixed(self, velocity, normal_flux_dofs, refactor: bool, projected: ng.GridFunction,
               base: ng.GridFunction | None = None) -> float:
        """The RT0/P0 saddle point by UMFPACK into ``projected`` (with ``base``: div = −div base,
        the prescribed fluxes δ's alone, as base has none there); returns when assembly ended."""
        if refactor:
            space = self.flux_space * ng.L2(self.mesh, order=0, definedon=self.definedon)
            (u, phi), (v, psi) = space.TnT()
            form = ng.BilinearForm(space)
            form += (u * v + phi * ng.div(v) + psi * ng.div(u)) * ng.dx
            self._space, self._form = space, form.Assemble()
            free = space.FreeDofs()
            for dof in normal_flux_dofs:
                free[dof] = False
            self._free = free
        space, form = self._space, self._form
        v, psi = space.TestFunction()
        rhs = ng.LinearForm(space)
        rhs += velocity * v * ng.dx
        if base is not None:
            rhs += -ng.div(base) * psi * ng.dx
        rhs.Assemble()
        solution = ng.GridFunction(space)
        for dof, value in normal_flux_dofs.items():
            solution.vec[dof] = value
        r = rhs.vec.CreateVector()
        r.data = rhs.vec - form.mat * solution.vec
        assembled = time.perf_counter()
        if refactor:
            self._inverse = form.mat.Inverse(self._free, inverse="umfpack")
        solution.vec.data += self._inverse * r
        projected.vec.data = solution.components[0].vec
        return assembled

    def _hybrid(self, velocity, normal_flux_dofs, prescribed: ng.GridFunction, refactor: bool,
                projected: ng.GridFunction, base: ng.GridFunction | None = None) -> float:
        """The hybridised solve (class doc) into ``projected``; ``prescribed``: the prescribed fluxes
        as a conforming RT0 field (its normal trace is nonzero only on those faces). With ``base``
        (an H(div) field) the result δ has div δ = −div base and (δ + base)·n = prescribed·n on
        average over the boundary faces instead. Returns when assembly ended."""
        mesh, definedon = self.mesh, self.definedon
        if refactor:
            broken = ng.Discontinuous(ng.HDiv(mesh, order=0, RT=True, definedon=definedon))
            pressure = ng.L2(mesh, order=0, definedon=definedon)
            trace = ng.FacetFESpace(mesh, order=0, definedon=definedon)
            space = broken * pressure * trace
            (u, phi, lam), (v, psi, mu) = space.TnT()
            n = ng.specialcf.normal(mesh.dim)
            form = ng.BilinearForm(space, condense=True)
            form += (u * v + phi * ng.div(v) + psi * ng.div(u)) * ng.dx
            form += (lam * (v * n) + mu * (u * n)) * ng.dx(element_boundary=True)
            form.Assemble()
            # λ = 0 (do-nothing) on the faces of the fluid's boundary that are neither wall nor prescribed
            free = space.FreeDofs(True)
            offset = broken.ndof + pressure.ndof
            for d in np.flatnonzero(_do_nothing_facets(mesh, trace, self.wall, normal_flux_dofs, definedon)):
                free[offset + int(d)] = False
            self._space, self._form, self._free = space, form, free
            self._from_broken = ng.ConvertOperator(broken, self.flux_space)
        space, form = self._space, self._form
        (v, psi, mu) = space.TestFunction()
        n = ng.specialcf.normal(mesh.dim)
        rhs = ng.LinearForm(space)
        rhs += velocity * v * ng.dx
        # on an interior face the two elements' base·n cancel (base is normal-continuous)
        boundary_flux = prescribed if base is None else prescribed - base
        rhs += (boundary_flux * n) * mu * ng.dx(element_boundary=True)
        if base is not None:
            rhs += -ng.div(base) * psi * ng.dx
        rhs.Assemble()
        solution = ng.GridFunction(space)
        r = rhs.vec
        r.data += form.harmonic_extension_trans * r
        assembled = time.perf_counter()
        if refactor:
            self._inverse = form.mat.Inverse(self._free, inverse="sparsecholesky")
        solution.vec.data = self._inverse * r
        solution.vec.data += form.harmonic_extension * solution.vec
        solution.vec.data += form.inner_solve * r
        projected.vec.data = self._from_broken * solution.components[0].vec
        return assembled

    def _held_face_dofs(self, prescribed_dofs: frozenset[int]) -> np.ndarray:
        """The dofs of ``velocity_space`` on the wall faces and on the faces of the RT0 dofs
        ``prescribed_dofs``."""
        if self._face_dofs_of[0] != prescribed_dofs:
            walls = set(self.wall.split("|"))
            dofs = [d for element in self.mesh.Elements(ng.BND)
                    if element.mat in walls or self.flux_space.GetDofNrs(element.faces[0])[0] in prescribed_dofs
                    for d in self.velocity_space.GetDofNrs(element.faces[0])]
            self._face_dofs_of = (prescribed_dofs, np.array(sorted(set(dofs)), dtype=int))
        return self._face_dofs_of[1]

    def _prescribed_field(self, normal_flux_dofs) -> ng.GridFunction:
        field = ng.GridFunction(self.flux_space)
        for dof, value in normal_flux_dofs.items():
            field.vec[dof] = value
        return field

    @functools.cached_property
    def _elements(self) -> ng.FESpace:
        """P0 on ``definedon``: one dof per element (built on first use, kept for the later checks)."""
        return ng.L2(self.mesh, order=0, definedon=self.definedon)

    def _net_outflux(self, field: ng.GridFunction) -> np.ndarray:
        """Each element's net outflux ∫_T div w (by the dofs of :meth:`_elements`)."""
        elements = self._elements
        form = ng.LinearForm(elements)
        form += ng.div(field) * elements.TestFunction() * ng.dx
        return form.Assemble().vec.FV().NumPy().copy()

    def _reference_flux(self, field: ng.GridFunction, prescribed: ng.GridFunction) -> float:
        """The total prescribed flux Σ_F |∫_F w·n| (without prescribed faces: the largest
        ∫_∂T |w·n| of an element), which the net outfluxes are measured against."""
        n = ng.specialcf.normal(self.mesh.dim)
        total = ng.Integrate(ng.sqrt((prescribed * n) ** 2), self.mesh, ng.BND)  # its flux is on boundary faces only
        if total > 0:
            return float(total)
        region = self.mesh.Materials(self.definedon)
        return float(np.max(ng.Integrate(ng.sqrt((field * n) ** 2) * ng.dx(element_boundary=True, definedon=region),
                                         self.mesh, element_wise=True).NumPy()))

    def _repair(self, projected: ng.GridFunction, net: np.ndarray, normal_flux_dofs, refactor: bool) -> None:
        """Add to the RT0 field ``projected`` the correction δ with the least Σ_F δ_F² over the
        faces that are neither wall nor prescribed such that every element's net outflux ``net``
        vanishes: B δ = −net, δ = −Bᵀ q, (B Bᵀ) q = net, where B_TF = ∫_T div φ_F (± one
        constant) is the element–face incidence. B Bᵀ is a graph Laplacian of the elements
        (definite where the fluid has a free boundary face, the do-nothing outflow): CG with
        smoothed-aggregation AMG."""
        if refactor or self._correction is None:
            elements = self._elements
            form = ng.BilinearForm(trialspace=self.flux_space, testspace=elements)
            form += ng.div(self.flux_space.TrialFunction()) * elements.TestFunction() * ng.dx
            free = free_mask(self.flux_space.FreeDofs())
            free[list(normal_flux_dofs)] = False
            free = np.flatnonzero(free)
            incidence = scipy_matrix(form.Assemble().mat)[:, free].tocsr()
            laplacian = (incidence @ incidence.T).tocsr()
            self._correction = free, incidence, pyamg.smoothed_aggregation_solver(laplacian, symmetry="symmetric")
        free, incidence, amg = self._correction
        potential = amg.solve(net, tol=REPAIR_TOLERANCE, accel="cg")
        projected.vec.FV().NumPy()[free] -= incidence.T @ potential


#: the polynomial order of each advecting velocity space (flow.advecting_velocity_space)
ADVECTING_SPACE_ORDERS = {"RT0": 0, "BDM1": 1}


def advecting_space(mesh: ng.Mesh, order: int, definedon: str = FLUID) -> ng.FESpace:
    """The H(div) space of the advecting velocity: RT0 (``order`` 0) or BDM1 (1)."""
    return ng.HDiv(mesh, order=order, RT=order == 0, definedon=definedon)


def divergence_free_projection(mesh: ng.Mesh, velocity: ng.CoefficientFunction, normal_flux_dofs: dict[int, float],
                               wall: str, definedon: str = FLUID, method: str = "hybrid", timings: dict | None = None,
                               order: int = 0):
    """One projection by a new :class:`DivergenceFreeProjection`."""
    return DivergenceFreeProjection(mesh, wall, definedon, method, order)(velocity, normal_flux_dofs, timings)


def _do_nothing_facets(mesh: ng.Mesh, trace: ng.FESpace, wall: str, prescribed_dofs, definedon: str) -> np.ndarray:
    """Mask over the dofs of ``trace`` (P0 on the faces of ``definedon``): faces on the boundary
    of ``definedon`` that are not in ``wall`` and carry no prescribed flux."""
    mu = trace.TestFunction()
    n = ng.specialcf.normal(mesh.dim)

    def facet_integral(integrand, measure):
        form = ng.LinearForm(trace)
        form += integrand * mu * measure
        form.Assemble()
        return form.vec.FV().NumPy().copy()

    boundary = ng.dx(element_boundary=True)
    total = facet_integral(ng.CF(1.0), boundary)  # (number of elements on the face) × area
    # Σ_T ∫ n_T vanishes on interior faces (opposite normals), is area · n on boundary faces
    normal_sum = np.sqrt(sum(facet_integral(n[i], boundary) ** 2 for i in range(mesh.dim)))
    on_boundary = normal_sum > 0.5 * total
    on_wall = facet_integral(ng.CF(1.0), ng.ds(definedon=mesh.Boundaries(wall))) != 0
    marker = ng.GridFunction(ng.HDiv(mesh, order=0, RT=True, definedon=definedon))
    for dof in prescribed_dofs:
        marker.vec[dof] = 1.0
    is_prescribed = facet_integral(ng.sqrt((marker * n) ** 2), boundary) != 0
    return on_boundary & ~on_wall & ~is_prescribed
