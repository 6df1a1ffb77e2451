"""PNG figures: temperature with the lesion contour (paper Fig. 3), |E| (Fig. 1), time series."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import ngsolve as ng  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402

from rfasim.geometry import names  # noqa: E402

CATHETER_PARTS = (names.ELECTRODE, names.IRRIGATION, names.THERMISTOR, names.SHAFT)


def sample_plane(mesh: ng.Mesh, fields: dict[str, ng.CoefficientFunction], half_width_mm=10.0, below_mm=10.0,
                 above_mm=6.0, step_mm=0.05) -> dict[str, np.ndarray]:
    """Fields on the xz-plane through the catheter axis (y = 0); also the subdomain index."""
    x = np.arange(-half_width_mm, half_width_mm + step_mm / 2, step_mm)
    z = np.arange(-below_mm, above_mm + step_mm / 2, step_mm)
    xx, zz = np.meshgrid(x, z)
    lab = np.column_stack([xx.ravel(), np.zeros(xx.size), zz.ravel()]) * 1e-3
    points = mesh(lab[:, 0], lab[:, 1], lab[:, 2])
    region_index = {name: float(i) for i, name in enumerate(names.SUBDOMAINS)}
    sampled = {"x_mm": xx, "z_mm": zz, "region": mesh.MaterialCF(region_index, default=-1.0)(points).reshape(xx.shape)}
    for key, cf in fields.items():
        sampled[key] = np.asarray(cf(points)).reshape(xx.shape)
    return sampled


def catheter_mask(sampled: dict[str, np.ndarray]) -> np.ndarray:
    catheter = [names.SUBDOMAINS.index(name) for name in CATHETER_PARTS]
    return np.isin(sampled["region"], catheter)


def draw_catheter(ax, sampled) -> None:
    """The catheter (grey), the undeformed tissue surface (dashed) and the axes of an xz-plane sample."""
    ax.contourf(sampled["x_mm"], sampled["z_mm"], catheter_mask(sampled).astype(float), levels=[0.5, 1.5], colors=["0.6"])
    ax.axhline(0.0, color="k", lw=0.6, ls="--")
    ax.set_xlabel("x [mm] (blood flow →)")
    ax.set_ylabel("z [mm]")
    ax.set_aspect("equal")


def temperature_figure(sampled: dict[str, np.ndarray], threshold: float, title: str, path: Path,
                       streamline_starts_mm: np.ndarray | None = None) -> None:
    """T with the lesion (white) and the 50 °C isotherm (dashed) in the xz-plane; with a sampled
    in-plane velocity (``velocity_x``, ``velocity_z``), the saline streamlines from
    ``streamline_starts_mm`` ((n, 2) points (x, z), e.g. the in-plane pore outlets)."""
    fig, ax = plt.subplots(figsize=(7, 5))
    temperature = np.ma.masked_where(catheter_mask(sampled), sampled["temperature_c"])
    image = ax.contourf(sampled["x_mm"], sampled["z_mm"], temperature, levels=np.linspace(37, max(60.0, temperature.max()), 30), cmap="inferno", extend="both")
    fig.colorbar(image, ax=ax, label="T [°C]")
    tissue = sampled["region"] == names.SUBDOMAINS.index(names.TISSUE)
    lesion = np.where(tissue, sampled["lesion_field"], 0.0)
    ax.contour(sampled["x_mm"], sampled["z_mm"], lesion, levels=[threshold], colors="white", linewidths=1.5)
    ax.contour(sampled["x_mm"], sampled["z_mm"], np.where(tissue, sampled["temperature_c"], 0), levels=[50.0], colors="cyan", linewidths=0.8, linestyles="--")
    if streamline_starts_mm is not None and "velocity_x" in sampled:
        fluid = np.isin(sampled["region"], [names.SUBDOMAINS.index(n) for n in names.FLUID])
        ux, uz = (np.where(fluid, sampled[k], 0.0) for k in ("velocity_x", "velocity_z"))
        ax.streamplot(sampled["x_mm"][0], sampled["z_mm"][:, 0], ux, uz, start_points=streamline_starts_mm,
                      color="deepskyblue", linewidth=0.8, arrowsize=0.6, density=4, integration_direction="forward")
    draw_catheter(ax, sampled)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def field_figure(sampled: dict[str, np.ndarray], title: str, path: Path) -> None:
    """|E| in the xz-plane on a log scale."""
    fig, ax = plt.subplots(figsize=(7, 5))
    field = np.ma.masked_where(catheter_mask(sampled) | (sampled["electric_field_v_per_m"] <= 0), sampled["electric_field_v_per_m"])
    image = ax.pcolormesh(sampled["x_mm"], sampled["z_mm"], field, norm=LogNorm(vmin=max(field.min(), field.max() * 1e-3), vmax=field.max()), cmap="viridis", shading="auto")
    fig.colorbar(image, ax=ax, label="|E| [V/m]")
    draw_catheter(ax, sampled)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


#: how much of the relaxation the time-series figure shows after the RF [s]
TIMESERIES_AFTER_RF_S = 30.0


def timeseries_figure(rows: list[dict[str, float]], initial_impedance: float, rf_duration_s: float, path: Path) -> None:
    """What the generator and the clinician watch, over the RF phase and the first
    TIMESERIES_AFTER_RF_S after it: power and voltage; the impedance on its own scale with its
    drop from the start; the tissue, surface, blood and thermistor temperatures; the lesion's
    depth, width and volume (``rows`` as :func:`rfasim.report.summary.timeseries_rows`).
    ``rf_duration_s``: when the RF stopped (dashed); the boundaries between RF segments are
    dotted, and a temperature-controlled segment's thermistor target is drawn on the
    temperature panel, so that its power curve reads against it."""
    shown = [r for r in rows if r["time_s"] <= rf_duration_s + TIMESERIES_AFTER_RF_S + 1e-9]
    t = np.array([0.0] + [r["time_s"] for r in shown])
    boundaries = [previous["time_s"] for previous, row in zip(shown, shown[1:])
                  if not np.isnan(row["segment"]) and previous["segment"] != row["segment"]]
    fig, (power, impedance, temperature, lesion) = plt.subplots(4, 1, figsize=(7, 10), sharex=True)
    for key, label in (("power_w", "power [W]"), ("voltage_v", "voltage [V]")):  # constant over each step
        values = [r[key] for r in shown]
        power.plot(t, values[:1] + values, drawstyle="steps-pre", label=label)
    power.set_title("the generator")
    power.legend(fontsize=8)
    rf = [(0.0, initial_impedance)] + [(r["time_s"], r["impedance_ohm"]) for r in shown if r["time_s"] <= rf_duration_s + 1e-9]
    times, values = zip(*rf)
    impedance.plot(times, values, marker=".", color="C2")
    impedance.set_ylabel("impedance [Ω]")
    impedance.set_title(f"impedance drop over the RF: {values[0] - values[-1]:.2f} Ω ({values[0]:.1f} → {values[-1]:.1f} Ω)")
    # the hottest blood is often at the tissue surface: the surface is dashed on top of it
    for key, label, style in (("max_tissue_temperature_c", "max tissue", "-"), ("max_blood_temperature_c", "max blood", "-"),
                              ("max_tissue_surface_temperature_c", "max tissue surface", "--"), ("thermistor_c", "thermistor", "-")):
        temperature.plot(t[1:], [r[key] for r in shown], style, label=label)
    target = [r["thermistor_target_c"] for r in shown]
    if not np.all(np.isnan(target)):
        temperature.plot(t, target[:1] + target, drawstyle="steps-pre", color="k", lw=0.8, ls=":", label="thermistor target")
        power.set_title("the generator (temperature control: the PI loop sets the power)")
    temperature.set_ylabel("T [°C]")
    temperature.legend(fontsize=8)
    lesion.plot(t, [0.0] + [r["lesion_depth_mm"] for r in shown], color="C3", label="depth [mm]")
    lesion.plot(t, [0.0] + [r["lesion_width_mm"] for r in shown], color="C4", label="width [mm]")
    lesion.set_ylabel("lesion [mm]")
    lesion.set_xlabel("t [s]")
    volume = lesion.twinx()
    volume.plot(t, [0.0] + [r["lesion_volume_mm3"] for r in shown], color="C5", ls="--", label="volume [mm³]")
    volume.set_ylabel("volume [mm³]")
    lesion.legend(handles=lesion.get_lines() + volume.get_lines(), fontsize=8, loc="upper left")
    lesion.set_title("the lesion (cell death) growing")
    for ax in (power, impedance, temperature, lesion):
        ax.axvline(rf_duration_s, color="0.5", lw=0.8, ls="--")
        for boundary in boundaries:
            ax.axvline(boundary, color="0.5", lw=0.8, ls=":")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def ledger_figure(rows: list[dict[str, float]], rf_duration_s: float, path: Path) -> None:
    """The energy ledger (rfasim.physics.ledger): where the RF power goes (stacked, RF phase) and
    the heat terms against time over the RF phase and the first minute after it."""
    t = np.array([r["time_s"] for r in rows])
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 6.5))
    rf = t <= rf_duration_s + 1e-9
    powers = [key for key in rows[0] if key.startswith("power_") and key.endswith("_w")]
    top.stackplot(t[rf], *[[r[key] for r in rows if r["time_s"] <= rf_duration_s + 1e-9] for key in powers],
                  labels=[key.removeprefix("power_").removesuffix("_w").replace("_", " ") for key in powers])
    top.set_ylabel("power [W]")
    top.set_title("where the RF power goes")
    top.legend(loc="lower right", fontsize=8)
    top.grid(alpha=0.3)
    window = t <= rf_duration_s + 60.0
    for key in [k for k in rows[0] if k.startswith("heat_") and k.endswith("_w")]:
        values = np.array([r[key] for r in rows])
        if np.max(np.abs(values[window])) > 1e-3:
            bottom.plot(t[window], values[window], label=key.removeprefix("heat_").removesuffix("_w").replace("_", " "))
    bottom.axvline(rf_duration_s, color="0.5", lw=0.8, ls="--")
    bottom.set_ylabel("heat [W]")
    bottom.set_xlabel("t [s]")
    bottom.set_title(f"where the heat goes (largest step imbalance {max(r['ledger_imbalance'] for r in rows):.1e})")
    bottom.legend(fontsize=8)
    bottom.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
