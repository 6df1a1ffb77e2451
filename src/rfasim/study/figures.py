"""The Fig. 1 (|E|) and Fig. 3 (temperature and lesion) panels from the cases' plane samples."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from rfasim.atomic import atomic_write
from rfasim.study.spec import Study
from rfasim.study.case import PLANE_FILE, case_folder


def load_planes(out: Path, rows: list[dict]) -> dict[tuple[float, float], dict[str, np.ndarray]]:
    planes = {}
    for row in rows:
        path = case_folder(out, row["key"]) / PLANE_FILE
        if row["status"] == "ok" and path.is_file():
            with np.load(path) as data:
                planes[(row["force_g"], row["angle_deg"])] = {name: data[name] for name in data.files}
    return planes


def _decorate(ax, plane: dict[str, np.ndarray], title: str) -> None:
    from rfasim.report.figures import catheter_mask  # lazy: matplotlib only when drawing
    ax.contourf(plane["x_mm"], plane["z_mm"], catheter_mask(plane).astype(float), levels=[0.5, 1.5], colors=["0.6"])
    ax.axhline(0.0, color="k", lw=0.5, ls="--")
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)


def _blank(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes)
    ax.set_xticks([])
    ax.set_yticks([])


def _save(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def fig1_panel(study: Study, rows: list[dict], planes: dict, path: Path) -> None:
    """Fig. 1: |E| (log scale) in the xz-plane at RF off for each tilt, at 10 g (else the lowest force)."""
    from rfasim.report.figures import catheter_mask
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    force = 10.0 if 10.0 in study.grid.forces_g else min(study.grid.forces_g)
    angles = study.grid.angles_deg
    ncols = 2 if len(angles) > 1 else 1
    nrows = math.ceil(len(angles) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.2 * ncols, 3.4 * nrows), squeeze=False, layout="constrained")
    fields = [np.ma.masked_where(catheter_mask(p) | (p["electric_field_v_per_m"] <= 0), p["electric_field_v_per_m"])
              for (f, _), p in planes.items() if f == force]
    vmax = max((float(f.max()) for f in fields if f.count()), default=1.0)
    norm = LogNorm(vmin=vmax * 1e-3, vmax=vmax)
    image = None
    for ax, angle in zip(axes.flat, angles):
        plane = planes.get((force, angle))
        if plane is None:
            _blank(ax, f"{angle:g}°: no result")
            continue
        field_ = np.ma.masked_where(catheter_mask(plane) | (plane["electric_field_v_per_m"] <= 0), plane["electric_field_v_per_m"])
        image = ax.pcolormesh(plane["x_mm"], plane["z_mm"], np.ma.clip(field_, vmax * 1e-3, vmax), norm=norm, cmap="viridis", shading="auto")
        _decorate(ax, plane, f"{angle:g}°")
    for ax in list(axes.flat)[len(angles):]:
        ax.set_axis_off()
    if image is not None:
        fig.colorbar(image, ax=axes, label="|E| [V/m]", shrink=0.8)
    fig.suptitle(f"|E| at RF off, {force:g} g (x, z in mm)", fontsize=10)
    _save(fig, path)


def fig3_panel(study: Study, rows: list[dict], planes: dict, path: Path) -> None:
    """Fig. 3: per case (rows tilts, column pairs forces) the xz-section with T at RF off, the
    final lesion (white) and the saline streamlines from the in-plane pores (blue), and beside
    it the top view of the irreversible surface damage (the lesion quantity on the undeformed
    tissue surface, the lesion threshold as a white contour)."""
    from rfasim.report.figures import catheter_mask
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rfasim.geometry import names

    forces, angles = study.grid.forces_g, study.grid.angles_deg
    fig, axes = plt.subplots(len(angles), 2 * len(forces), figsize=(6.4 * len(forces) + 1.6, 2.9 * len(angles) + 0.6),
                             squeeze=False, layout="constrained", gridspec_kw={"width_ratios": [1.6, 1.0] * len(forces)})
    tmax = max([60.0] + [float(np.nanmax(np.where(catheter_mask(p), np.nan, p["temperature_c"]))) for p in planes.values()])
    levels = np.linspace(37.0, tmax, 30)
    image = damage = None
    for i, angle in enumerate(angles):
        for j, force in enumerate(forces):
            section, top, plane = axes[i, 2 * j], axes[i, 2 * j + 1], planes.get((force, angle))
            if plane is None:
                _blank(section, f"{force:g} g, {angle:g}°: no result")
                _blank(top, "")
                continue
            threshold = float(plane["lesion_threshold"])
            temperature = np.ma.masked_where(catheter_mask(plane), plane["temperature_c"])
            image = section.contourf(plane["x_mm"], plane["z_mm"], temperature, levels=levels, cmap="inferno", extend="both")
            tissue = plane["region"] == names.SUBDOMAINS.index(names.TISSUE)
            lesion = np.where(tissue, plane["lesion_field"], 0.0)
            if lesion.max() >= threshold:
                section.contour(plane["x_mm"], plane["z_mm"], lesion, levels=[threshold], colors="white", linewidths=1.2)
            if "streamline_starts_mm" in plane and "velocity_x" in plane:
                fluid = np.isin(plane["region"], [names.SUBDOMAINS.index(n) for n in names.FLUID])
                ux, uz = (np.where(fluid, plane[k], 0.0).astype(float) for k in ("velocity_x", "velocity_z"))
                section.streamplot(plane["x_mm"][0].astype(float), plane["z_mm"][:, 0].astype(float), ux, uz,
                                   start_points=plane["streamline_starts_mm"].astype(float), color="deepskyblue",
                                   linewidth=0.7, arrowsize=0.5, density=4, integration_direction="forward")
            _decorate(section, plane, f"{force:g} g, {angle:g}°: section")
            if "surface_lesion_field" in plane:
                x, y, surface = plane["surface_x_mm"], plane["surface_y_mm"], plane["surface_lesion_field"]
                damage = top.pcolormesh(x, y, np.ma.masked_invalid(surface), vmin=0.0, vmax=1.0, cmap="magma", shading="auto")
                if np.nanmax(surface) >= threshold:
                    top.contour(x, y, np.nan_to_num(surface), levels=[threshold], colors="white", linewidths=1.0)
                top.set_aspect("equal")
                top.set_title("surface damage (top view)", fontsize=9)
            else:
                _blank(top, "no surface map")
    if image is not None:
        fig.colorbar(image, ax=axes[:, 0::2], label="T at RF off [°C]", shrink=0.8,
                     ticks=np.arange(40.0, tmax + 0.1, 10.0 if tmax > 80 else 5.0))
    if damage is not None:
        fig.colorbar(damage, ax=axes[:, 1::2], label="lesion quantity on the surface", shrink=0.8)
    fig.suptitle("T at RF off, final lesion (white), saline streamlines (blue); surface damage in reference x, y [mm]",
                 fontsize=10)
    _save(fig, path)
