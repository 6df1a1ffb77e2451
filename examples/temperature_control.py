# %% [markdown]
# # Temperature control: the generator's PI loop holding the thermistor
#
# A temperature-controlled segment (docs/protocols.md, "Temperature control"): the generator
# sets each step's power from the thermistor, P = clip(K_p e + I, 0, limit), e = target − T.
# Here without irrigation and in still blood, where the thermistor follows the electrode within
# seconds (the irrigated tip of the presets never reaches a 60 °C target): target 60 °C, a 15 W
# limit that binds during the rise, then the loop holds the reading. The figure shows the power
# against its limit and the thermistor against its target. Run it as a script (`python
# examples/temperature_control.py`) or open it in Jupyter with jupytext.

# %% tags=["parameters"]
import os

#: RFASIM_EXAMPLE_QUICK=1 (the test suite): the coarse mesh; otherwise the default resolution
QUICK = os.environ.get("RFASIM_EXAMPLE_QUICK") == "1"
RESOLUTION = "coarse" if QUICK else "medium"
TARGET_C = 60.0
LIMIT_W = 15.0
DURATION_S = 5.0
TIME_STEP_S = 0.25
FIGURE = "temperature_control.png"

# %%
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

import rfasim

# still blood has no thermal boundary layer for the wall layers to resolve: none (on the coarse
# mesh with them the loop overshoots the target by 1.25 K instead of < 1 K)
scenario = rfasim.load_scenario(None, {
    "mesh": {"resolution": RESOLUTION, "wall_layer_count": 0}, "placement": {"method": "prescribed"}, "flow": {"model": "still"},
    "protocol": {"segments": [{"duration_s": DURATION_S, "mode": "temperature", "power_w": LIMIT_W,
                               "target_temperature_c": TARGET_C}],
                 "relaxation_s": 0.0, "time_step_rf_s": TIME_STEP_S, "generator_cutoffs": False},
})
rows = rfasim.run(scenario).timeseries

# %%
times = [row["time_s"] for row in rows]
print(f"{'t [s]':>6} {'P [W]':>6} {'thermistor [°C]':>15}")
for row in rows:
    print(f"{row['time_s']:6.2f} {row['power_w']:6.2f} {row['thermistor_c']:15.2f}")

fig, (power, thermistor) = plt.subplots(2, 1, sharex=True, figsize=(6, 5))
power.step(times, [row["power_w"] for row in rows], where="pre", label="delivered")
power.axhline(LIMIT_W, color="0.5", linestyle="--", label="limit")
power.set_ylabel("power [W]")
power.legend(fontsize="small")
thermistor.plot(times, [row["thermistor_c"] for row in rows], marker=".", label="thermistor")
thermistor.axhline(TARGET_C, color="0.5", linestyle="--", label="target")
thermistor.axhspan(TARGET_C - 1, TARGET_C + 1, color="0.9", label="±1 °C")
thermistor.set_xlabel("time [s]")
thermistor.set_ylabel("temperature [°C]")
thermistor.legend(fontsize="small")
fig.suptitle(f"Temperature control, still blood, {RESOLUTION} mesh")
fig.tight_layout()
fig.savefig(FIGURE, dpi=120)
print(f"figure: {FIGURE}")
