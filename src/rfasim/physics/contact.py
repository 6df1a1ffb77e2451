"""Frictionless contact of the rigid electrode with the hyperelastic tissue (paper §2.2–2.3).

Tissue: a cylindrical block (radius ``block_radius_mm``, the full slab thickness by default) with
its top at z = 0, fixed at the bottom, traction-free elsewhere, made of the Costa law
(:mod:`rfasim.materials.costa`).  The electrode is rigid: a capsule of radius r = diameter/2
(hemispherical tip, cylinder along the catheter axis; the shaft has the same diameter and is
treated as a rigid continuation, so the body is a semi-infinite capsule).  Its analytic signed
distance g(x) is the gap, evaluated at the *deformed* position x = X + u of the tissue top.

Contact is enforced by a penalty energy  ½ ε ∫_{Γtop} ⟨−g(X+u)⟩² dA₀  added to the elastic
energy; the whole potential is a NGSolve symbolic energy, so Newton uses exact derivatives.
Placement: the catheter is tilted about the centre of its tip sphere and starts touching the
surface at the origin (lowest point at z = 0); it is then translated by ``s`` along the push
direction (the catheter axis towards the tip by default, or vertical).  The indentation depth is
δ = s·|p_z| (the lowest point of the capsule stays on the hemisphere for tilts in [0°, 90°]).

Force control: the controlled force is the magnitude of the resultant by default (what a
contact-force catheter displays). s is a Newton unknown beside u (bordered Newton on the force
along the push, its target corrected by the ratio to the controlled force), with a safeguarded
secant on F^{2/3}(s) as the fallback (Hertz: F ∝ δ^{3/2}, so F^{2/3} is nearly linear in s).
See docs/contact.md for the choices and their justification.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Literal

import ngsolve as ng
import numpy as np
from netgen.meshing import MeshingParameters
from netgen.occ import Cylinder, OCCGeometry, Pnt, Z

from rfasim.config.schema import Scenario
from rfasim.materials.costa import CostaLaw
from rfasim.physics.fem import ReusedFactorization, free_mask
from rfasim.units import STANDARD_GRAVITY

MM = 1e-3
GRAM_FORCE = 1e-3 * STANDARD_GRAVITY  # N per gram-force (same factor as rfasim.units "g")

TOP, BOTTOM, LATERAL = "top", "bottom", "lateral"


class ContactDivergence(RuntimeError):
    """Newton or the force-control iteration failed; the state is not returned."""


@dataclass(frozen=True)
class ContactSettings:
    """Numerical and modelling choices of the contact stage (defaults justified in docs/contact.md)."""

    #: direction in which the catheter is pushed: along its axis (towards the tip; straight down
    #: when it lies flat, at 90°) or straight down
    push_direction: Literal["axis", "vertical"] = "axis"
    #: which force of the electrode on the tissue is controlled: the magnitude of the resultant
    #: (what a contact-force catheter displays, docs/contact.md), its component along the push
    #: direction, or its vertical component
    force_component: Literal["push", "vertical", "magnitude"] = "magnitude"
    #: radius of the solved tissue block [mm] (None: the domain radius); force insensitive, docs
    block_radius_mm: float | None = 15.0
    #: depth of the solved block [mm] (None: the full tissue thickness)
    block_depth_mm: float | None = None
    #: polynomial order of the displacement (2: no volumetric locking at κ/C ~ 50)
    order: int = 2
    #: mesh size on/under the expected contact patch [mm]
    contact_h_mm: float = 0.25
    #: the refined patch: top points within this distance of the capsule placed at
    #: ``refine_indentation_mm`` [mm]
    refine_margin_mm: float = 0.5
    refine_indentation_mm: float = 1.5
    #: depth of the refined layer below the patch [mm]
    refine_depth_mm: float = 0.5
    max_h_mm: float = 6.0
    grading: float = 0.3
    #: penalty ε = penalty_factor · μ_ref / h_contact with μ_ref = C·max(b) (the stiffest
    #: small-strain shear modulus)
    penalty_factor: float = 100.0
    #: force control: "bordered" (the push is a Newton unknown, docs/contact.md; for a force
    #: other than the one along the push, its target is corrected by the force ratio) or
    #: "secant" (a secant on F^{2/3}(s), one Newton solve per trial push); "bordered" falls
    #: back to the secant when it fails
    force_control: Literal["bordered", "secant"] = "bordered"
    #: relative tolerance on the force target (the secant's stopping test)
    force_tolerance: float = 0.004
    #: relative tolerance of the controlled force in the bordered force control: it meets the
    #: force along the push to roundoff, another force by push-target corrections, each a warm
    #: solve of ~4 Newton iterations
    bordered_force_tolerance: float = 1e-5
    max_force_iterations: int = 20
    #: first load step and the largest load step, as increments of the indentation depth [mm]
    #: (the push increment is this divided by |p_z|)
    initial_step_mm: float = 0.1
    max_step_mm: float = 0.8
    #: step halvings allowed after a failed Newton solve (per load step)
    max_cutbacks: int = 5
    max_newton_iterations: int = 25
    #: Newton iterations of the bordered force control (one solve from u = 0 replaces the load
    #: steps: a cold 20 g / 0° start at the default mesh needs ~27)
    max_bordered_iterations: int = 50
    #: nested iteration: solve the force target first on a block meshed with this contact h [mm]
    #: and start the bordered Newton from that state, interpolated (most of a cold start's
    #: iterations move the active set, which the coarse solve finds at a fraction of the cost);
    #: None, or not coarser than ``contact_h_mm``: a cold start (docs/contact.md)
    presolve_h_mm: float | None = 0.6
    #: Newton stops when the sup-norm of the increment is below this fraction of the tip radius
    newton_tolerance: float = 1e-6
    #: looser tolerance for the trial solves of the force control; a solve that meets the force
    #: target is then polished to ``newton_tolerance``
    trial_newton_tolerance: float = 1e-4
    #: smallest line-search step length before Newton gives up
    min_line_search_step: float = 1.0 / 256
    #: Newton matrix of the contact term: "exact" (second derivative of ½ε⟨−g⟩², whose curvature
    #: part −ε⟨−g⟩∇²g is negative and makes the matrix indefinite while a trial state penetrates
    #: deeply) or "gauss_newton" (normal frozen at the iterate: ε H(−g) n⊗n, positive
    #: semi-definite; the residual and the line-search energy stay exact)
    contact_hessian: Literal["gauss_newton", "exact"] = "gauss_newton"
    #: switch to the exact Hessian (quadratic convergence) once a full Newton step is below this
    #: fraction of the tip radius (5e-2, was 1e-3: the dropped curvature term, pressure/R ≈ 3e7 Pa/m, is
    #: comparable to the tangential stiffness μ/h of the surface, so the Gauss–Newton iteration
    #: converges only linearly (rate 0.75 at 60°, where the tissue slides along the tilted tip);
    #: coarse 10 g / 60°: 25+ iterations at 1e-3, 20 at 1e-2, 15 at 5e-2)
    exact_hessian_below: float = 5e-2
    #: precondition CG with the factorization of an earlier Newton matrix, refactor when CG needs
    #: more than 25 iterations (rfasim.physics.fem.ReusedFactorization)
    reuse_factorization: bool = False
    #: linear solver for the Newton systems: NGSolve's sparse LDLᵀ (15x faster than umfpack here),
    #: and a pivoting LU when it breaks down or gives no descent direction (the contact Hessian
    #: need not be positive definite)
    inverse: str = "sparsecholesky"
    fallback_inverse: str = "umfpack"
    #: displaced_positions blends u to zero over this width [mm] inside the block edge (the far
    #: field is ~2 % of δ at 15 mm: without the blend the deformed surface has a step there)
    edge_blend_mm: float = 3.0
    #: a tissue point is "in contact" where its gap is at most this [mm] (deformed configuration)
    gap_tolerance_mm: float = 1e-3
    #: extra quadrature order on the contact surface (the penalty integrand has a kink)
    contact_bonus_intorder: int = 4


@dataclass
class ContactResult:
    """A converged contact state (lengths in SI unless the name says mm)."""

    displacement: ng.GridFunction  # own copy, on the tissue block mesh (``displacement.space.mesh``)
    block_radius: float  # radius of the solved block [m]
    push_distance: float  # s [m] along ``push_direction`` from first touch
    indentation: float  # δ: depth of the electrode's lowest point below z = 0 [m]
    tip_centre: tuple[float, float, float]  # centre of the tip sphere after pushing [m]
    axis: tuple[float, float, float]  # catheter axis (tip → shaft)
    push_direction: tuple[float, float, float]
    force_vector: tuple[float, float, float]  # total force of the electrode on the tissue [N]
    force: float  # the controlled component [N] (see ContactSettings.force_component)
    contact_area: float  # deformed area of the tissue top with gap ≤ tolerance [m²]
    contact_centroid: tuple[float, float, float]  # centroid of that patch (deformed) [m]
    max_penetration: float  # max of −g over the tissue top [m]
    newton_iterations: int  # total over every solve of this result (on this mesh)
    load_steps: int
    converged: bool
    wall_time_s: float
    ndof: int
    history: list[tuple[float, float]] = field(default_factory=list)  # (s [m], force [N]) of every solve
    electrode_radius: float = math.nan  # r of the capsule [m]
    law: CostaLaw | None = None  # the tissue law solved with (stress output)
    edge_blend: float = 0.0  # displaced_positions blends u to 0 over this width inside the block edge [m]
    presolve_newton_iterations: int = 0  # of the coarser block's solve that gave the start (nested iteration)

    @property
    def force_g(self) -> float:
        return self.force / GRAM_FORCE

    @property
    def indentation_mm(self) -> float:
        return self.indentation / MM

    @property
    def contact_area_mm2(self) -> float:
        return self.contact_area / MM**2

    @property
    def penetration_ratio(self) -> float:
        return self.max_penetration / self.indentation if self.indentation > 0 else 0.0

    def displaced_positions(self, points: np.ndarray) -> np.ndarray:
        """Deformed position X + u(X) of reference points (n, 3) of the tissue top [m]."""
        return displaced_positions(self.displacement, points, self.block_radius, self.edge_blend)

    def summary(self) -> dict[str, float]:
        return {
            "force_g": self.force_g,
            "indentation_mm": self.indentation_mm,
            "contact_area_mm2": self.contact_area_mm2,
            "max_penetration_mm": self.max_penetration / MM,
            "centroid_x_mm": self.contact_centroid[0] / MM,
            "newton_iterations": self.newton_iterations,
            "presolve_newton_iterations": self.presolve_newton_iterations,
            "load_steps": self.load_steps,
            "wall_time_s": self.wall_time_s,
            "ndof": self.ndof,
        }


#: the block's faceted rim lies inside the circle: u is used within this fraction of the radius
RIM_FRACTION = 0.97


def edge_weight(radial: np.ndarray, block_radius: float, edge_blend: float) -> np.ndarray:
    """Weight of u at the radial distance ``radial``: 1 up to ``RIM_FRACTION·R − edge_blend``,
    a C¹ smoothstep down to 0 at ``RIM_FRACTION·R``, 0 beyond (no step at the block edge)."""
    rim = RIM_FRACTION * block_radius
    if edge_blend <= 0:
        return (radial < rim).astype(float)
    t = np.clip((radial - (rim - edge_blend)) / edge_blend, 0.0, 1.0)
    return 1.0 - t * t * (3.0 - 2.0 * t)


def displaced_positions(displacement: ng.GridFunction, points: np.ndarray, block_radius: float, edge_blend: float = 0.0) -> np.ndarray:
    """X + w(r) u(X) for reference points (n, 3) of the tissue top [m], w = :func:`edge_weight`:
    u is blended to zero over ``edge_blend`` inside the block edge, and points outside the block
    are returned unchanged (u is ~2 % of δ there, docs/contact.md); z is clamped into the block
    (a hair inside its top and its fixed bottom, where u = 0) so that points on, or a roundoff
    outside, those faces are found by the point search."""
    points = np.asarray(points, dtype=float)
    out = points.copy()
    weight = edge_weight(np.hypot(points[:, 0], points[:, 1]), block_radius, edge_blend)
    inside = weight > 0
    if inside.any():
        mesh = displacement.space.mesh
        p = points[inside]
        bottom = float(np.min(np.asarray(mesh.ngmesh.Coordinates())[:, 2]))
        inset = 1e-9 * (0.0 - bottom)
        z = np.clip(p[:, 2], bottom + inset, -inset)
        values = np.asarray(displacement(mesh(p[:, 0], p[:, 1], z))).reshape(-1, 3)
        out[inside] = p + weight[inside, None] * values
    return out


# --------------------------------------------------------------------------- geometry
def capsule_signed_distance(points: np.ndarray, centre, axis, radius: float) -> np.ndarray:
    """Signed distance of ``points`` (n, 3) to the semi-infinite capsule (numpy)."""
    d = np.asarray(points, dtype=float) - np.asarray(centre)
    s = np.maximum(d @ np.asarray(axis), 0.0)
    return np.linalg.norm(d - s[:, None] * np.asarray(axis)[None, :], axis=1) - radius


def _capsule_gap_cf(position: ng.CoefficientFunction, centre, axis: ng.CoefficientFunction, radius: float):
    """Signed distance g and outward unit normal ∇g of the capsule at ``position`` (NGSolve)."""
    d = position - centre
    s = ng.InnerProduct(d, axis)
    w = d - ng.IfPos(s, s, 0.0) * axis
    norm = ng.sqrt(ng.InnerProduct(w, w))
    return norm - radius, w / norm


def catheter_axis(signed_angle_deg: float) -> np.ndarray:
    """Unit vector tip → shaft after the tilt about +y (positive: shaft towards +x)."""
    theta = math.radians(signed_angle_deg)
    return np.array([math.sin(theta), 0.0, math.cos(theta)])


def block_mesh(radius: float, depth: float, refine_points: np.ndarray, settings: ContactSettings) -> ng.Mesh:
    """Tetrahedral mesh of the tissue block {x²+y² ≤ radius², −depth ≤ z ≤ 0} with faces
    ``top``/``bottom``/``lateral``, refined to ``contact_h`` at ``refine_points`` (n, 3)."""
    block = Cylinder(Pnt(0, 0, -depth), Z, radius, depth)
    for face in block.faces:
        z = face.center.z
        face.name = TOP if abs(z) < 1e-9 * depth else (BOTTOM if abs(z + depth) < 1e-9 * depth else LATERAL)
    block.mat("tissue")
    params = MeshingParameters(maxh=settings.max_h_mm * MM, grading=settings.grading)
    h = settings.contact_h_mm * MM
    for p in refine_points:
        params.RestrictH(float(p[0]), float(p[1]), float(p[2]), h)
    return ng.Mesh(OCCGeometry(block).GenerateMesh(params))


def refinement_points(centre0, axis, push, radius: float, settings: ContactSettings) -> np.ndarray:
    """Points of the refined zone: top-surface points within ``refine_margin`` of the capsule
    pushed to ``refine_indentation``, and copies of them down to ``refine_depth``."""
    h = settings.contact_h_mm * MM
    s = settings.refine_indentation_mm * MM / abs(push[2])
    centre = np.asarray(centre0) + s * np.asarray(push)
    extent = 4 * radius + 2 * s + settings.refine_margin_mm * MM
    ticks = np.arange(-extent, extent + h / 2, h)
    x, y = np.meshgrid(ticks + centre[0], ticks)
    top = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    top = top[capsule_signed_distance(top, centre, axis, radius) <= settings.refine_margin_mm * MM]
    layers = [top]
    for z in np.arange(h, settings.refine_depth_mm * MM + h / 2, h):
        layers.append(top * [1, 1, 0] - [0, 0, z])
    return np.vstack(layers)


# --------------------------------------------------------------------------- the solver
class ContactSolver:
    """Penalty contact of a rigid capsule with a Costa-law tissue block; see the module doc.

    ``solve_displacement(s)`` solves for a prescribed push distance, ``solve_force(F)`` for a
    prescribed contact force; both return a :class:`ContactResult` or raise
    :class:`ContactDivergence`.
    """

    def __init__(
        self,
        law: CostaLaw,
        electrode_radius: float,
        signed_angle_deg: float,
        tissue_thickness: float,
        domain_radius: float,
        settings: ContactSettings = ContactSettings(),
    ):
        self.law = law
        self.radius = electrode_radius
        self.settings = settings
        self._geometry = (signed_angle_deg, tissue_thickness, domain_radius)  # for a coarser sibling
        self.axis = catheter_axis(signed_angle_deg)
        # a catheter lying flat (90°) cannot be pushed along its axis into the tissue: straight down
        lying_flat = self.axis[2] < 1e-6
        self.push = -self.axis if settings.push_direction == "axis" and not lying_flat else np.array([0.0, 0.0, -1.0])
        self.centre0 = np.array([0.0, 0.0, electrode_radius])  # first touch at the origin
        block_radius = domain_radius if settings.block_radius_mm is None else min(settings.block_radius_mm * MM, domain_radius)
        depth = tissue_thickness if settings.block_depth_mm is None else min(settings.block_depth_mm * MM, tissue_thickness)
        self.block_radius, self.block_depth = block_radius, depth
        t0 = time.perf_counter()
        self.mesh = block_mesh(block_radius, depth, refinement_points(self.centre0, self.axis, self.push, electrode_radius, settings), settings)
        self.mesh_time_s = time.perf_counter() - t0
        self.space = ng.VectorH1(self.mesh, order=settings.order, dirichlet=BOTTOM)
        self.u = ng.GridFunction(self.space)
        self._centre = [ng.Parameter(float(c)) for c in self.centre0]
        centre_cf = ng.CF(tuple(self._centre))
        axis_cf = ng.CF(tuple(float(a) for a in self.axis))
        b = law.b
        mu_ref = law.stiffness * max(b.b_ff, b.b_ss, b.b_nn, b.b_fs, b.b_fn, b.b_sn)
        self.penalty = settings.penalty_factor * mu_ref / (settings.contact_h_mm * MM)

        w = self.space.TrialFunction()
        # one quadrature rule for every contact-surface integral of the solver (energy, residual,
        # Hessian, force, coupling of the bordered Newton): the force is then exactly ∂Π/∂s
        self._top_order = 2 * settings.order + settings.contact_bonus_intorder
        top = ng.ds(TOP, intrules={ng.TRIG: ng.IntegrationRule(ng.TRIG, self._top_order)})
        gap, _ = _capsule_gap_cf(ng.CF((ng.x, ng.y, ng.z)) + w, centre_cf, axis_cf, electrode_radius)
        self.form = ng.BilinearForm(self.space, symmetric=True)
        # .Compile() flattens the expression trees: ~6x faster assembly of the AD Hessian
        elastic = ng.Variation(law.energy(ng.Id(3) + ng.Grad(w)).Compile() * ng.dx)
        self.form += elastic
        self.form += ng.Variation((0.5 * self.penalty * ng.IfPos(-gap, gap * gap, 0.0)).Compile() * top)
        # the matrix of each Newton step (see ContactSettings.contact_hessian)
        self.newton_form = self.form
        if settings.contact_hessian == "gauss_newton":
            gap_k, normal_k = _capsule_gap_cf(ng.CF((ng.x, ng.y, ng.z)) + self.u, centre_cf, axis_cf, electrode_radius)
            linear_gap = gap_k + ng.InnerProduct(normal_k, w - self.u)
            self.newton_form = ng.BilinearForm(self.space, symmetric=True)
            self.newton_form += ng.Variation(law.energy(ng.Id(3) + ng.Grad(w)).Compile() * ng.dx)
            self.newton_form += ng.Variation((0.5 * self.penalty * ng.IfPos(-linear_gap, linear_gap * linear_gap, 0.0)).Compile() * top)

        # post-processing coefficient functions of the current state
        X = ng.CF((ng.x, ng.y, ng.z))
        self._position = X + self.u
        self._gap, normal = _capsule_gap_cf(self._position, centre_cf, axis_cf, electrode_radius)
        self._traction = self.penalty * ng.IfPos(-self._gap, -self._gap, 0.0) * normal  # on the tissue, per dA₀
        F = ng.Id(3) + ng.Grad(self.u)
        nanson = ng.Det(F) * ng.Inv(F).trans * ng.CF((0, 0, 1))
        self._area_ratio = ng.sqrt(ng.InnerProduct(nanson, nanson))
        self._intorder = 2 * settings.order + settings.contact_bonus_intorder + 4
        self._states: list[tuple[float, np.ndarray]] = [(0.0, np.zeros(len(self.u.vec)))]
        self.newton_iterations = 0
        self.load_steps = 0
        self._history: list[tuple[float, float]] = []  # (push, controlled force) of every converged state
        self._push_history: list[tuple[float, float]] = []  # (push, force along the push) of the same states
        # bordered Newton of the force control (see _newton): the Gauss–Newton coupling of u and
        # the push s, b(v) = ∂²Π/∂u∂s = −ε∫H(−g)(n·p)(n·v) dA₀, and c = ∂²Π/∂s² = ε∫H(−g)(n·p)² dA₀
        gap_k, normal_k = _capsule_gap_cf(X + self.u, centre_cf, axis_cf, electrode_radius)
        active = ng.IfPos(-gap_k, 1.0, 0.0)
        n_dot_p = ng.InnerProduct(normal_k, ng.CF(tuple(float(c) for c in self.push)))
        v = self.space.TestFunction()
        self._coupling = ng.LinearForm(self.space)
        self._coupling += (-self.penalty * active * n_dot_p * ng.InnerProduct(normal_k, v)).Compile() * top
        self._coupling_ss = self.penalty * active * n_dot_p * n_dot_p
        self._s = 0.0  # the push of the current state (self.u)
        self._linear = ReusedFactorization(self.space.FreeDofs(), symmetric=True, tolerance=1e-9)
        self._free = free_mask(self.space.FreeDofs())
        self.log: list[str] = []  # one line per Newton iteration and per load step (diagnostics)

    # ---------------------------------------------------------------- placement
    def _place(self, s: float) -> None:
        for parameter, value in zip(self._centre, self.centre0 + s * self.push):
            parameter.Set(float(value))

    # ---------------------------------------------------------------- Newton
    def _energy(self, vec) -> float:
        value = self.form.Energy(vec)
        return value if math.isfinite(value) else math.inf

    def _newton(self, tolerance: float | None = None, force_target: float | None = None) -> int:
        """Damped Newton from the current ``u`` (and push ``self._s``); returns the iterations or
        raises ContactDivergence.

        With ``force_target`` the push s is a second unknown (bordered Newton): the total potential
        Π(u, s) = ∫Ψ + ½ε∫⟨−g⟩² − F_target·s is minimised over (u, s); ∂Π/∂s = F_push − F_target,
        so its minimiser is the state whose force along the push direction is the target. The
        Newton system [[K, b], [bᵀ, c]] is solved with one factorization of K (two solves and the
        Schur complement c − bᵀK⁻¹b, the contact stiffness dF/ds)."""
        st = self.settings
        u = self.u.vec
        res, trial = u.CreateVector(), u.CreateVector()
        tol = (st.newton_tolerance if tolerance is None else tolerance) * self.radius
        bordered = force_target is not None
        s = self._s

        def potential(vec, push: float) -> float:
            self._place(push)
            value = self._energy(vec)
            return value - force_target * push if bordered else value

        energy = potential(u, s)
        if not math.isfinite(energy):
            raise ContactDivergence("initial guess has a non-finite energy (inverted elements)")
        increment_prev = math.inf
        increment = math.inf
        max_iterations = st.max_bordered_iterations if bordered else st.max_newton_iterations
        for iteration in range(1, max_iterations + 1):
            self._place(s)
            self.form.Apply(u, res)
            close = increment_prev <= st.exact_hessian_below * self.radius
            # the exact Hessian near convergence; where it gives no descent direction or no positive
            # contact stiffness (indefinite), this iteration falls back to the Gauss–Newton matrix
            candidates = [self.form, self.newton_form] if close and self.newton_form is not self.form else [self.form if close else self.newton_form]
            for form in candidates:
                exact = form is self.form
                form.AssembleLinearization(u)  # (newton_form is linearised at self.u: u is self.u.vec)
                du, slope, solver, ds, r_s, failure = None, math.nan, None, 0.0, 0.0, None
                for solver in dict.fromkeys((st.inverse, st.fallback_inverse)):
                    try:
                        if solver == st.inverse and st.reuse_factorization:
                            solve = lambda rhs, mat=form.mat: self._linear.solve(mat, rhs)  # noqa: E731
                        else:
                            inverse = form.mat.Inverse(self.space.FreeDofs(), inverse=solver)
                            solve = lambda rhs, inverse=inverse: (inverse * rhs).Evaluate()  # noqa: E731
                        du = solve(res)
                        if bordered:
                            r_s = float(self.force_vector() @ self.push) - force_target
                            if exact:  # exact b, c (central differences in s) with the exact K
                                coupling, c_ss = self._exact_coupling(s, res)
                            else:
                                self._coupling.Assemble()
                                coupling = self._coupling.vec
                                c_ss = ng.Integrate(self._coupling_ss, self.mesh, ng.BND, order=self._top_order, definedon=self.mesh.Boundaries(TOP))
                            x2 = solve(coupling)
                            schur = c_ss - ng.InnerProduct(coupling, x2)
                            if not schur > 1e-9 * max(c_ss, 1e-300):
                                raise ContactDivergence(f"force control: no contact stiffness (electrode not touching; c {c_ss:.3e}, Schur complement {schur:.3e})")
                            ds = (r_s - ng.InnerProduct(coupling, du)) / schur
                            du.data -= ds * x2
                    except ContactDivergence as error:
                        failure, du = error, None
                        break
                    except Exception:  # noqa: BLE001 - factorization breakdown: try the fallback
                        continue
                    slope = -ng.InnerProduct(du, res) - ds * r_s
                    if math.isfinite(slope):  # (a pivoting LU solves the same system: no use unless breakdown)
                        break
                last = form is candidates[-1]
                if failure is not None:
                    if last:
                        raise failure
                    self.log.append(f"newton {iteration}: exact Hessian rejected ({failure}); Gauss–Newton")
                    continue
                if du is not None and math.isfinite(slope) and (slope <= 0 or last):
                    break
                if not last:
                    self.log.append(f"newton {iteration}: exact Hessian gives no descent direction; Gauss–Newton")
            if du is None or not math.isfinite(slope):
                raise ContactDivergence(f"no finite Newton direction at iteration {iteration} (solvers {st.inverse}, {st.fallback_inverse})")
            if slope > 0:  # not a descent direction (indefinite Hessian): scaled steepest descent
                scale = float(np.max(np.abs(du.FV().NumPy()))) / max(float(np.max(np.abs(res.FV().NumPy()))), 1e-300)
                du.data = scale * res
                ds = scale * r_s * (1e-6 if bordered else 0.0)
                slope = -scale * ng.InnerProduct(res, res) - ds * r_s
            increment = max(float(np.max(np.abs(du.FV().NumPy()))), abs(ds))
            if increment <= tol:  # quadratic convergence: the full step is below roundoff of the energy
                u.data -= du
                s -= ds
                self._s = s
                self._place(s)
                self.log.append(f"newton {iteration}: |res| {self._free_norm(res):.3e} |du| {increment:.3e} converged")
                return iteration
            step = 1.0
            while True:
                trial.data = u - step * du
                new_energy = potential(trial, s - step * ds)
                if new_energy <= energy + 1e-4 * step * slope + 1e-13 * abs(energy):
                    break
                step *= 0.5
                if step < st.min_line_search_step:
                    self._place(s)
                    raise ContactDivergence(
                        f"line search failed at Newton iteration {iteration} (energy {energy:.6e}, slope {slope:.3e})"
                    )
            u.data = trial
            s -= step * ds
            self._s = s
            self._place(s)
            energy = new_energy
            increment_prev = increment if step == 1.0 else math.inf
            self.log.append(
                f"newton {iteration}: |res| {self._free_norm(res):.3e} slope {slope:.3e} step {step:g} |du| {increment:.3e}"
                + (f" s {s / MM:.5f} mm F-F_t {r_s / GRAM_FORCE:+.4f} g ds {ds / MM:+.5f} mm S {schur:.3e} c {c_ss:.3e}" if bordered else "")
                + f" ({solver})"
            )
        raise ContactDivergence(
            f"Newton did not converge in {max_iterations} iterations (last increment {increment:.3e} m, tolerance {tol:.1e} m)"
        )

    def _exact_coupling(self, s: float, res) -> tuple:
        """b = ∂(∂Π/∂u)/∂s and c = ∂F_push/∂s at the current u by central differences in s
        (step 1e-7·r: truncation and roundoff both ≲ 1e-6 relative)."""
        h = 1e-7 * self.radius
        plus, minus, coupling = res.CreateVector(), res.CreateVector(), res.CreateVector()
        self._place(s + h)
        self.form.Apply(self.u.vec, plus)
        f_plus = float(self.force_vector() @ self.push)
        self._place(s - h)
        self.form.Apply(self.u.vec, minus)
        f_minus = float(self.force_vector() @ self.push)
        self._place(s)
        coupling.data = (1.0 / (2 * h)) * (plus - minus)
        return coupling, (f_plus - f_minus) / (2 * h)

    def _free_norm(self, vec) -> float:
        return float(np.linalg.norm(vec.FV().NumPy()[self._free]))

    def _predict(self, s: float) -> None:
        """Initial guess for push ``s``: linear extrapolation from the two nearest converged states."""
        ordered = sorted(self._states, key=lambda state: abs(state[0] - s))
        s1, u1 = ordered[0]
        guess = u1.copy()
        if len(ordered) > 1 and ordered[1][0] != s1:
            s2, u2 = ordered[1]
            guess += (s - s1) / (s1 - s2) * (u1 - u2)
        self.u.vec.FV().NumPy()[:] = guess
        if not math.isfinite(self._energy(self.u.vec)):
            self.u.vec.FV().NumPy()[:] = u1

    def _solve_at(self, s: float, tolerance: float | None = None) -> float:
        """Converged state at push ``s`` (with step cutbacks from the nearest state); returns the force."""
        nearest = min(self._states, key=lambda state: abs(state[0] - s))[0]
        targets = [s]
        cutbacks = 0
        while targets:
            target = targets[-1]
            self._place(target)
            self._s = target
            self._predict(target)
            try:
                self.newton_iterations += self._newton(tolerance)
            except ContactDivergence as error:
                cutbacks += 1
                if cutbacks > self.settings.max_cutbacks:
                    raise ContactDivergence(
                        f"no convergence at push {s / MM:.4f} mm after {cutbacks - 1} step cutbacks: {error}"
                    ) from error
                nearest = min(self._states, key=lambda state: abs(state[0] - target))[0]
                targets.append(0.5 * (nearest + target))
                continue
            self.load_steps += 1
            self.log.append(f"converged at push {target / MM:.5f} mm")
            self._states.append((target, self.u.vec.FV().NumPy().copy()))
            targets.pop()
        vector = self.force_vector()
        force = self._controlled_force(vector)
        if not math.isfinite(force):
            raise ContactDivergence(f"non-finite contact force at push {s / MM:.4f} mm")
        self._history.append((s, force))
        self._push_history.append((s, float(vector @ self.push)))
        return force

    # ---------------------------------------------------------------- outputs
    def force_vector(self) -> np.ndarray:
        """Total force of the electrode on the tissue [N] (integral of the penalty traction)."""
        value = ng.Integrate(self._traction, self.mesh, ng.BND, order=self._top_order, definedon=self.mesh.Boundaries(TOP))
        return np.array(value, dtype=float)

    def _controlled_force(self, vector: np.ndarray) -> float:
        component = self.settings.force_component
        if component == "push":
            return float(vector @ self.push)
        if component == "vertical":
            return float(-vector[2])
        return float(np.linalg.norm(vector))

    def _top_sample_points(self) -> np.ndarray:
        """Reference vertices and edge midpoints of the top-surface triangles."""
        ngmesh = self.mesh.ngmesh
        top_index = [i for i, fd in enumerate(ngmesh.FaceDescriptors(), start=1) if fd.bcname == TOP]
        surface = ngmesh.Elements2D().NumPy()
        tri = surface["nodes"][np.isin(surface["index"], top_index), :3].astype(np.int64) - 1
        points = np.asarray(ngmesh.Coordinates())
        edges = np.unique(np.sort(np.vstack([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1), axis=0)
        samples = np.vstack([points[np.unique(tri)], 0.5 * (points[edges[:, 0]] + points[edges[:, 1]])])
        samples[:, 2] = 0.0
        return samples

    def displaced_positions(self, points: np.ndarray) -> np.ndarray:
        """X + u(X) for the solver's current state (see :func:`displaced_positions`)."""
        return displaced_positions(self.u, points, self.block_radius, self.settings.edge_blend_mm * MM)

    def _result(self, s: float, t0: float) -> ContactResult:
        top = self.mesh.Boundaries(TOP)
        tol = self.settings.gap_tolerance_mm * MM
        indicator = ng.IfPos(tol - self._gap, 1.0, 0.0) * self._area_ratio
        area = ng.Integrate(indicator, self.mesh, ng.BND, order=self._intorder, definedon=top)
        if area > 0:
            moment = np.array(ng.Integrate(indicator * self._position, self.mesh, ng.BND, order=self._intorder, definedon=top))
            centroid = tuple(float(c) for c in moment / area)
        else:
            centroid = (math.nan,) * 3
        samples = self._top_sample_points()
        centre = self.centre0 + s * self.push
        gaps = capsule_signed_distance(self.displaced_positions(samples), centre, self.axis, self.radius)
        vector = self.force_vector()
        values = [float(np.max(gaps)), area, *vector]
        if not all(math.isfinite(v) for v in values):
            raise ContactDivergence("non-finite output (displacement, area or force)")
        displacement = ng.GridFunction(self.space, name="displacement")
        displacement.vec.data = self.u.vec
        return ContactResult(
            displacement=displacement,
            block_radius=self.block_radius,
            push_distance=s,
            indentation=s * abs(self.push[2]),
            tip_centre=tuple(float(c) for c in centre),
            axis=tuple(float(a) for a in self.axis),
            push_direction=tuple(float(p) for p in self.push),
            force_vector=tuple(float(f) for f in vector),
            force=self._controlled_force(vector),
            contact_area=float(area),
            contact_centroid=centroid,
            max_penetration=float(max(0.0, -np.min(gaps))),
            newton_iterations=self.newton_iterations,
            load_steps=self.load_steps,
            converged=True,
            wall_time_s=time.perf_counter() - t0,
            ndof=int(sum(self.space.FreeDofs())),
            history=list(self._history),
            electrode_radius=self.radius,
            law=self.law,
            edge_blend=self.settings.edge_blend_mm * MM,
        )

    # ---------------------------------------------------------------- drivers
    def _ramp_to(self, s: float, tolerance: float | None = None) -> None:
        """Continuation from the nearest converged state to ``s`` in increments ≤ max_step."""
        st = self.settings
        current = min(self._states, key=lambda state: abs(state[0] - s))[0]
        first = current == 0.0
        while abs(s - current) > 1e-15:
            limit = (st.initial_step_mm if first else st.max_step_mm) * MM / abs(self.push[2])
            current = current + math.copysign(min(limit, abs(s - current)), s - current)
            first = False
            self._solve_at(current, tolerance)

    def _solve_to(self, s: float, tolerance: float | None = None) -> float:
        """Force at push ``s``, ramping in load steps when ``s`` is far from every converged state."""
        nearest = min(self._states, key=lambda state: abs(state[0] - s))[0]
        limit = (self.settings.initial_step_mm if nearest == 0.0 else self.settings.max_step_mm) * MM / abs(self.push[2])
        if abs(s - nearest) > limit:
            self._ramp_to(s, tolerance)
            return self._history[-1][1]
        return self._solve_at(s, tolerance)

    def solve_displacement(self, s: float) -> ContactResult:
        """Contact state for the catheter pushed by ``s`` [m] from first touch."""
        t0 = time.perf_counter()
        self._reset_counters()
        self._ramp_to(s)
        return self._result(s, t0)

    def solve_force(self, target: float) -> ContactResult:
        """Contact state whose controlled force equals ``target`` [N] within ``force_tolerance``."""
        if not target > 0:
            raise ValueError("the target force must be positive")
        st = self.settings
        t0 = time.perf_counter()
        self._reset_counters()
        if st.force_control == "bordered":
            try:
                start = self._coarse_start(target) if not self._history else None
                return self._solve_force_bordered(target, t0, start)
            except ContactDivergence as error:  # fall back to the secant on F^{2/3}(s)
                self.log.append(f"bordered force control failed ({error}); falling back to the secant")
        lo, hi = (0.0, 0.0), None  # (s, F) with F < target, F > target
        known = sorted(self._history)
        for s_k, f_k in known:
            if f_k < target and s_k > lo[0]:
                lo = (s_k, f_k)
            if f_k > target and (hi is None or s_k < hi[0]):
                hi = (s_k, f_k)
        s = st.initial_step_mm * MM / abs(self.push[2]) if lo[0] == 0.0 else lo[0]
        if hi is not None and lo[0] > 0.0:
            s = self._next_push([lo, hi], lo, hi, target)
        points: list[tuple[float, float]] = []
        for _ in range(st.max_force_iterations):
            force = self._solve_to(s, st.trial_newton_tolerance)
            points.append((s, force))
            if abs(force - target) <= st.force_tolerance * target:
                self.newton_iterations += self._newton()  # polish to the final tolerance
                force = self._controlled_force(self.force_vector())
                self._states[-1] = (s, self.u.vec.FV().NumPy().copy())
                self._history[-1] = (s, force)
                if abs(force - target) <= st.force_tolerance * target:
                    return self._result(s, t0)
                points[-1] = (s, force)
            if force < target:
                lo = max(lo, (s, force))
            elif hi is None or s < hi[0]:
                hi = (s, force)
            s = self._next_push(points, lo, hi, target)
        raise ContactDivergence(
            f"force control did not reach {target / GRAM_FORCE:.3f} g within {st.max_force_iterations} solves; "
            f"history (s mm, F g): {[(round(a / MM, 4), round(b / GRAM_FORCE, 3)) for a, b in points]}"
        )

    def _force_is_conjugate(self) -> bool:
        """Whether the controlled force is ∂Π/∂s (the force along the push direction)."""
        component = self.settings.force_component
        return component == "push" or (component == "vertical" and self.settings.push_direction == "vertical")

    def hertz_push(self, force: float) -> float:
        """Push s at which a Hertz contact of the tip sphere would carry ``force`` [N]:
        δ = (3F / (16 μ √R))^{2/3} (incompressible), μ the geometric mean of the three
        small-strain shear moduli C b_fs, C b_fn, C b_sn; s = δ / |p_z|."""
        b = self.law.b
        mu = self.law.stiffness * (b.b_fs * b.b_fn * b.b_sn) ** (1.0 / 3.0)
        delta = (3.0 * force / (16.0 * mu * math.sqrt(self.radius))) ** (2.0 / 3.0)
        return delta / abs(self.push[2])

    def _coarse_start(self, target: float) -> tuple[float, np.ndarray, int] | None:
        """(s, u interpolated onto this mesh, Newton iterations) of the force target solved on a
        block meshed with ``presolve_h_mm``; None when there is no coarser presolve or it fails."""
        st = self.settings
        if st.presolve_h_mm is None or st.presolve_h_mm <= st.contact_h_mm:
            return None
        coarse = ContactSolver(self.law, self.radius, *self._geometry,
                               settings=replace(st, contact_h_mm=st.presolve_h_mm, presolve_h_mm=None))
        try:
            result = coarse.solve_force(target)
        except ContactDivergence as error:
            self.log.append(f"presolve at contact h {st.presolve_h_mm} mm failed ({error}); cold start")
            return None
        interpolated = ng.GridFunction(self.space)
        interpolated.Set(coarse.u)  # evaluated on the other mesh (point search)
        self.log.append(f"presolve at contact h {st.presolve_h_mm} mm: push {result.push_distance / MM:.5f} mm, "
                        f"{result.newton_iterations} Newton iterations, {result.wall_time_s:.1f} s")
        return result.push_distance, interpolated.vec.FV().NumPy().copy(), result.newton_iterations

    def _solve_force_bordered(self, target: float, t0: float, start: tuple[float, np.ndarray, int] | None = None) -> ContactResult:
        """Force control by the bordered Newton (s an unknown, see :meth:`_newton`).

        The bordered Newton controls the force along the push, F_push = ∂Π/∂s. When the
        controlled force is another one F_c (the magnitude of the resultant, or its vertical
        component under the axis push), the push target is corrected by their ratio,
        F_push ← F_push · F_target / F_c, and solved again from the last state, until F_c meets
        the target: the direction of the frictionless resultant barely moves with the
        indentation, so this converges in two or three warm bordered solves. The first push
        target assumes a vertical resultant, F_push = F_target |p_z|."""
        st = self.settings
        push_target = target if self._force_is_conjugate() else target * abs(self.push[2])
        presolve_iterations = 0 if start is None else start[2]
        for _ in range(st.max_force_iterations):
            try:
                self._bordered_newton(push_target, start)
            except ContactDivergence as error:
                if start is not None or self._push_history:
                    raise
                # a cold start from u = 0 can fail at a tilt, where the tissue slides along the tip
                # while the active set forms: start again from a converged state at the Hertz push
                self.log.append(f"cold bordered start failed ({error}); from the displacement solve at the Hertz push")
                self._solve_to(self.hertz_push(target), st.trial_newton_tolerance)
                self._bordered_newton(push_target, None)
            start = None
            force = self._controlled_force(self.force_vector())
            if abs(force - target) <= st.bordered_force_tolerance * target:
                return replace(self._result(self._s, t0), presolve_newton_iterations=presolve_iterations)
            if not force > 0:
                raise ContactDivergence(f"bordered force control: no contact force ({force:.3e} N)")
            push_target *= target / force
        raise ContactDivergence(
            f"bordered force control: the {st.force_component} force did not reach {target / GRAM_FORCE:.3f} g "
            f"in {st.max_force_iterations} push-target corrections (last {force / GRAM_FORCE:.4f} g)"
        )

    def _bordered_newton(self, push_target: float, start: tuple[float, np.ndarray, int] | None) -> None:
        """One bordered Newton solve to F_push = ``push_target``, started from ``start`` (a coarser
        solve's state, :meth:`_coarse_start`), else from the converged state whose force along
        the push is nearest the target (s scaled by Hertz, u by s) or, for the first solve, from
        u = 0 at the Hertz push :meth:`hertz_push` of the push force."""
        known = [(abs(math.log(f / push_target)), s_k) for s_k, f in self._push_history if f > 0]
        states = dict(self._states)
        if start is not None:
            s, guess, _ = start
        elif known:
            s_k = min(known)[1]
            f_k = dict(self._push_history)[s_k]
            s = s_k * (push_target / f_k) ** (2.0 / 3.0)
            guess = states[s_k] * (s / s_k) if s_k in states else np.zeros(len(self.u.vec))
        else:
            s = self.hertz_push(push_target)
            guess = np.zeros(len(self.u.vec))
        self.u.vec.FV().NumPy()[:] = guess
        self._s = s
        self._place(s)
        if not math.isfinite(self._energy(self.u.vec)):
            self.u.vec.FV().NumPy()[:] = 0.0
        self.newton_iterations += self._newton(force_target=push_target)
        s = self._s
        self.load_steps += 1
        self.log.append(f"converged (force control, bordered) at push {s / MM:.5f} mm")
        self._states.append((s, self.u.vec.FV().NumPy().copy()))
        vector = self.force_vector()
        self._history.append((s, self._controlled_force(vector)))
        self._push_history.append((s, float(vector @ self.push)))

    def _next_push(self, points, lo, hi, target: float) -> float:
        """Secant on F^{2/3}(s) through the last two solves (or through the origin), clamped to the
        bracket [lo, hi] (bisection when it leaves it) and to max_step beyond lo."""
        st = self.settings
        g = lambda f: max(f, 0.0) ** (2.0 / 3.0)  # noqa: E731
        step = st.max_step_mm * MM / abs(self.push[2])
        (s1, f1) = points[-1]
        s0, f0 = points[-2] if len(points) > 1 else (0.0, 0.0)
        if g(f1) - g(f0) > 0 and s1 != s0:
            s = s1 + (g(target) - g(f1)) * (s1 - s0) / (g(f1) - g(f0))
        elif f1 <= 0:
            s = s1 + step  # no contact yet
        else:
            s = s1 * (target / f1) ** (2.0 / 3.0)
        if hi is not None:
            if not lo[0] < s < hi[0]:
                s = 0.5 * (lo[0] + hi[0])
        else:
            s = min(max(s, lo[0] + 0.1 * st.initial_step_mm * MM), lo[0] + step)
        return s

    def _reset_counters(self) -> None:
        self.newton_iterations = 0
        self.load_steps = 0


def solver_for(scenario: Scenario, settings: ContactSettings = ContactSettings()) -> ContactSolver:
    """The contact solver of a scenario (tilt, catheter diameter, tissue thickness, material)."""
    return ContactSolver(
        law=CostaLaw.from_config(scenario.mechanics),
        electrode_radius=scenario.catheter.si("diameter_mm") / 2,
        signed_angle_deg=scenario.placement.signed_angle_deg,
        tissue_thickness=scenario.domain.si("tissue_thickness_mm"),
        domain_radius=scenario.domain.si("radius_mm"),
        settings=settings,
    )


def solve_contact(scenario: Scenario, settings: ContactSettings = ContactSettings()) -> tuple[ContactSolver, ContactResult]:
    """Force-controlled contact for ``scenario.placement`` (force in g → N via rfasim.units)."""
    solver = solver_for(scenario, settings)
    return solver, solver.solve_force(scenario.placement.si("contact_force_g"))
