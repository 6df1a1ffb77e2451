"""Outputs of the contact stage: a VTK file of the tissue block (displacement, Cauchy stress, von
Mises stress) and a PNG of the deformed tissue top around the electrode.

The stress is the Cauchy stress of the Costa law (:mod:`rfasim.materials.costa`) in the deformed
configuration, σ = J⁻¹ P Fᵀ with P = ∂Ψ/∂F differentiated exactly by NGSolve, F = I + ∇u. It is
written on the block's reference mesh (ParaView: "Warp By Vector" with ``displacement`` shows the
deformed block); stresses are in Pa, the displacement in m.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import ngsolve as ng  # noqa: E402
import numpy as np  # noqa: E402

from rfasim.materials.costa import CostaLaw  # noqa: E402
from rfasim.physics.contact import ContactResult, capsule_signed_distance  # noqa: E402

MM = 1e-3
COMPONENTS = ("xx", "yy", "zz", "xy", "yz", "xz")
_INDEX = {"x": 0, "y": 1, "z": 2}


def _law(result: ContactResult, law: CostaLaw | None) -> CostaLaw:
    law = law if law is not None else result.law
    if law is None:
        raise ValueError("the result carries no material law: pass law=")
    return law


def cauchy_stress_cf(result: ContactResult, law: CostaLaw | None = None) -> ng.CoefficientFunction:
    """σ = J⁻¹ (∂Ψ/∂F) Fᵀ [Pa] of the result's displacement (3×3 CoefficientFunction)."""
    law = _law(result, law)
    u = result.displacement
    F = ng.Id(3) + ng.Grad(u)
    piola = law.energy(F).Diff(F)
    return (1.0 / ng.Det(F)) * piola * F.trans


def von_mises_cf(stress: ng.CoefficientFunction) -> ng.CoefficientFunction:
    """√(3/2 s:s), s the deviatoric part of ``stress``."""
    deviator = stress - (ng.Trace(stress) / 3.0) * ng.Id(3)
    return ng.sqrt(1.5 * ng.InnerProduct(deviator, deviator))


def stress_fields(result: ContactResult, law: CostaLaw | None = None) -> dict[str, ng.CoefficientFunction]:
    """Named fields of the VTK file: displacement [m], σ components and von Mises stress [Pa].

    σ is compiled once: VTKOutput evaluates each field on its own, and the symbolic ∂Ψ/∂F of
    every component would otherwise be re-evaluated in full (5× slower on the coarse block)."""
    sigma = cauchy_stress_cf(result, law).Compile()
    fields: dict[str, ng.CoefficientFunction] = {"displacement": result.displacement}
    for name in COMPONENTS:
        fields[f"stress_{name}"] = sigma[_INDEX[name[0]], _INDEX[name[1]]]
    fields["von_mises"] = von_mises_cf(sigma)
    return fields


def write_contact_vtk(result: ContactResult, path, law: CostaLaw | None = None, subdivision: int = 0) -> Path:
    """A ParaView-readable .vtu of the tissue block with ``displacement`` [m], the Cauchy stress
    components ``stress_xx`` … ``stress_xz`` and ``von_mises`` [Pa] (``path`` with or without
    the suffix). ``law`` defaults to the law the result was solved with."""
    path = Path(path)
    base = path.with_suffix("") if path.suffix == ".vtu" else path
    base.parent.mkdir(parents=True, exist_ok=True)
    fields = stress_fields(result, law)
    mesh = result.displacement.space.mesh
    ng.VTKOutput(ma=mesh, coefs=list(fields.values()), names=list(fields), filename=str(base), subdivision=subdivision).Do()
    return base.with_suffix(".vtu")


def _footprint_distance(x: np.ndarray, y: np.ndarray, result: ContactResult) -> np.ndarray:
    """Signed distance, in the xy plane, to the electrode's vertical projection (a semi-infinite
    stadium: the tip circle swept along the projected axis towards the shaft)."""
    centre = np.asarray(result.tip_centre[:2])
    axis = np.asarray(result.axis[:2])
    d = np.stack([x - centre[0], y - centre[1]], axis=-1)
    t = np.maximum(d @ axis, 0.0) / max(float(axis @ axis), 1e-300) if np.any(axis) else np.zeros(x.shape)
    return np.linalg.norm(d - t[..., None] * axis, axis=-1) - result.electrode_radius


def surface_samples(result: ContactResult, half_width: float | None = None, n: int = 161):
    """Reference grid of the tissue top around the patch and its deformed positions (n², 3) [m]."""
    cx = result.contact_centroid[0] if math.isfinite(result.contact_centroid[0]) else 0.0
    if half_width is None:
        half_width = max(3 * MM, 2.5 * math.sqrt(max(result.contact_area, 0.0) / math.pi) + abs(cx), 2.5 * result.electrode_radius)
    half_width = min(half_width, 0.95 * result.block_radius)
    ticks = np.linspace(-half_width, half_width, n)
    gx, gy = np.meshgrid(ticks + cx, ticks)
    reference = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    keep = np.hypot(reference[:, 0], reference[:, 1]) < 0.98 * result.block_radius
    reference = reference[keep]
    return reference, result.displaced_positions(reference)


def contact_figure(result: ContactResult, path, gap_tolerance_mm: float = 1e-3, half_width_mm: float | None = None) -> Path:
    """PNG of the deformed tissue top: u_z [mm] over the deformed xy positions, the contact patch
    (gap ≤ ``gap_tolerance_mm``) outlined and the electrode's vertical projection dashed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    reference, deformed = surface_samples(result, None if half_width_mm is None else half_width_mm * MM)
    uz = (deformed[:, 2] - reference[:, 2]) / MM
    gap = capsule_signed_distance(deformed, result.tip_centre, result.axis, result.electrode_radius) / MM
    x, y = deformed[:, 0] / MM, deformed[:, 1] / MM
    fig, ax = plt.subplots(figsize=(6.4, 5.4), dpi=120)
    levels = np.linspace(min(uz.min(), -1e-6), 0.0, 21)
    image = ax.tricontourf(x, y, uz, levels=levels, cmap="viridis")
    fig.colorbar(image, ax=ax, label="$u_z$ [mm]")
    if np.any(gap <= gap_tolerance_mm):
        ax.tricontour(x, y, gap, levels=[gap_tolerance_mm], colors="red", linewidths=1.5)
    ax.plot([], [], color="red", label=f"contact patch (gap ≤ {gap_tolerance_mm * 1e3:g} µm)")
    gx, gy = np.meshgrid(np.linspace(x.min(), x.max(), 241), np.linspace(y.min(), y.max(), 241))
    footprint = _footprint_distance(gx * MM, gy * MM, result)
    if footprint.min() < 0 < footprint.max():
        ax.contour(gx, gy, footprint, levels=[0.0], colors="white", linestyles="--", linewidths=1.2)
    ax.plot([], [], color="grey", linestyle="--", label="electrode (vertical projection)")
    angle = math.degrees(math.atan2(result.axis[0], result.axis[2]))
    ax.set_title(
        f"F = {result.force_g:.1f} g, {angle:.0f}°, δ = {result.indentation_mm:.3f} mm, A = {result.contact_area_mm2:.2f} mm²",
        fontsize=10,
    )
    ax.set_xlabel("x [mm] (deformed)")
    ax.set_ylabel("y [mm] (deformed)")
    ax.set_aspect("equal")
    ax.legend(loc="lower left", fontsize=7, framealpha=0.7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
