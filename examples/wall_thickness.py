# %% [markdown]
# # Does the lesion go through the wall?
#
# The paper's 30 W / 30 s on walls of 1.5, 3 and 5 mm (atrium) and 20 mm (the paper's slab,
# a ventricle), with the paper's PMMA board below, or blood (`domain.backing = "blood"`, as
# behind an interatrial septum): whether the lesion reaches the far surface (`transmural`) and
# how much tissue is left below it otherwise (`transmural_margin_mm`). Every thickness is its own
# mesh, contact and flow; the backing changes the materials and the electrical boundaries only.
# Run it as a script (`python examples/wall_thickness.py`) or open it in Jupyter with jupytext.

# %% tags=["parameters"]
import os

#: RFASIM_EXAMPLE_QUICK=1 (the test suite): the thinnest and the thickest wall only, coarse mesh,
#: prescribed indentation, still blood (so the cut-offs are off: a still-blood thermistor reads the
#: bare electrode), 8 s of RF in two steps and a short relaxation
QUICK = os.environ.get("RFASIM_EXAMPLE_QUICK") == "1"
THICKNESSES_MM = (1.5, 20.0) if QUICK else (1.5, 3.0, 5.0, 20.0)
RESOLUTION = "coarse" if QUICK else "medium"
RF_DURATION_S = 8.0 if QUICK else 30.0
RELAXATION_S = 4.0 if QUICK else 900.0
TIME_STEP_RF_S = 4.0 if QUICK else 1.0
BACKINGS = ("board", "blood")
#: (thickness, backing) cases; quick: blood below the thinnest wall only
CASES = [(t, b) for t in THICKNESSES_MM for b in BACKINGS if not (QUICK and b == "blood" and t > 1.5)]
FIGURE = "wall_thickness.png"

# %%
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

import rfasim

overrides = {"mesh": {"resolution": RESOLUTION},
             "protocol": {"power_w": 30.0, "rf_duration_s": RF_DURATION_S, "relaxation_s": RELAXATION_S,
                          "time_step_rf_s": TIME_STEP_RF_S}}
if QUICK:
    overrides |= {"placement": {"method": "prescribed"}, "flow": {"model": "still"}}
    overrides["protocol"]["generator_cutoffs"] = False

results = {}
for thickness, backing in CASES:
    scenario = rfasim.load_scenario(None, overrides | {"domain": {"tissue_thickness_mm": thickness, "backing": backing}})
    results[thickness, backing] = rfasim.run(scenario).metrics

# %%
print(f"{'wall [mm]':>9} {'backing':>7} {'D [mm]':>7} {'V [mm³]':>8} {'transmural':>10} {'margin [mm]':>11} {'R_sys [Ω]':>9}")
for (thickness, backing), m in results.items():
    print(f"{thickness:9.1f} {backing:>7} {m['depth_mm']:7.2f} {m['volume_mm3']:8.1f} {str(m['transmural']):>10} "
          f"{m['transmural_margin_mm']:11.2f} {m['initial_impedance_ohm']:9.1f}")

# %%
fig, ax = plt.subplots(figsize=(7, 4))
width = 0.8 / len(BACKINGS)
for index, thickness in enumerate(THICKNESSES_MM):
    ax.bar(index, thickness, 0.9, color="0.9", label="wall" if index == 0 else None)
    for offset, (backing, colour) in enumerate(zip(BACKINGS, ("tab:red", "tab:purple"))):
        if (thickness, backing) not in results:
            continue
        m = results[thickness, backing]
        x = index - 0.4 + width * (offset + 0.5)
        ax.bar(x, min(m["depth_mm"], thickness), width, color=colour, label=f"lesion depth, {backing} below" if index == 0 else None)
        ax.text(x, thickness, "T" if m["transmural"] else f"{m['transmural_margin_mm']:.1f}", ha="center", va="bottom",
                fontsize="small")
ax.set_xticks(range(len(THICKNESSES_MM)), [f"{t:g}" for t in THICKNESSES_MM])
ax.set_xlabel("wall thickness [mm] (T: transmural, else the margin left [mm])")
ax.set_ylabel("depth [mm]")
ax.set_yscale("log")
ax.legend(fontsize="small")
fig.tight_layout()
fig.savefig(FIGURE, dpi=120)
print(f"figure: {FIGURE}")
