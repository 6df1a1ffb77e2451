# %% [markdown]
# # Where does the impedance drop come from?
#
# During an effective irrigated application the generator's impedance falls, clinically by
# about 5–15 Ω; the paper's 30 W / 30 s at 10 g / 0° falls by ~1.2 Ω in rfasim. This example
# splits the drop by region (the lead-field theorem, docs/model.md "Impedance split": the
# summary's `impedance_drop_by_region_ohm`) and bounds what each region could give. σ grows
# with T in tissue and blood, and R_sys falls as any σ grows (Rayleigh's monotonicity law), so
# R_sys with a whole region held at a uniform temperature bounds the drop that region can
# cause while no point of it is hotter. Run it as a script (`python examples/impedance_drop.py`)
# or open it in Jupyter with jupytext.

# %% tags=["parameters"]
import os

#: RFASIM_EXAMPLE_QUICK=1 (the test suite): coarse mesh, prescribed indentation, still blood,
#: 4 s of RF in two steps and a short relaxation
QUICK = os.environ.get("RFASIM_EXAMPLE_QUICK") == "1"
OVERRIDES = ({"mesh": {"resolution": "coarse"}, "placement": {"method": "prescribed"}, "flow": {"model": "still"},
              "protocol": {"rf_duration_s": 4.0, "time_step_rf_s": 2.0, "relaxation_s": 2.0, "time_step_relaxation_s": 2.0,
                           "generator_cutoffs": False}}
             if QUICK else {})
#: the uniform temperatures [°C] at which each region's bound is evaluated
BOUND_TEMPERATURES_C = {"tissue": (60.0, 80.0, 100.0), "blood": (28.0, 47.0)}

# %% [markdown]
# ## The run, and its impedance split
# At the first RF step R_sys is the regions' P_region/I² and the outside's (the paper's R,
# which does not depend on temperature); over the RF, each region's part of the drop.

# %%
import ngsolve as ng

import rfasim
from rfasim.geometry import names

scenario = rfasim.load_scenario(None, OVERRIDES)
result = rfasim.run(scenario)
metrics = result.metrics
start, drop = metrics["impedance_by_region_ohm"], metrics["impedance_drop_by_region_ohm"]
print(f"R_sys at the start {metrics['initial_impedance_ohm']:.2f} Ω, drop over the RF {metrics['impedance_drop_rf_ohm']:.3f} Ω")
print(f"{'region':<20}{'share of R_sys [Ω]':>20}{'part of the drop [Ω]':>22}")
for region, share in start.items():
    part = drop.get(region, 0.0)
    print(f"{region:<20}{share:>20.3f}{part:>22.4f}")

# %% [markdown]
# ## The bounds
# R_sys with the tissue (or the blood) at a uniform temperature and everything else at body
# temperature, at the run's power.

# %%
solver = result.run.solver
regions = {"tissue": (names.TISSUE,), "blood": names.blood_regions(scenario.domain.backing)}
body = scenario.thermal.body_temperature_c


def system_resistance(uniform_c: dict[str, float]) -> float:
    """R_sys [Ω] with the named subdomains at uniform temperatures [°C], the rest at body temperature."""
    temperature = solver.heat.new_field(body)
    temperature.Set(result.mesh.MaterialCF(uniform_c, default=body))
    return solver.potential.solve_at_power(solver.conductivity(temperature), scenario.protocol.rf_segments()[0].power_w).impedance


with ng.TaskManager():
    at_body = system_resistance({})
    bounds = {(region, t): at_body - system_resistance(dict.fromkeys(regions[region], t))
              for region, temperatures in BOUND_TEMPERATURES_C.items() for t in temperatures}
    hottest = {"tissue": metrics["max_tissue_temperature_c"], "blood": metrics["max_blood_temperature_c"]}
    whole_run_bound = at_body - system_resistance({part: hottest[region] for region, parts in regions.items() for part in parts})
print(f"R_sys with everything at {body:g} °C: {at_body:.2f} Ω")
for (region, t), value in bounds.items():
    print(f"the whole {region} at {t:g} °C: R_sys changes by {-value:+.2f} Ω")
print(f"tissue and blood each at the run's hottest ({hottest['tissue']:.1f}, {hottest['blood']:.1f} °C): "
      f"R_sys falls by {whole_run_bound:.2f} Ω, at least the run's {metrics['impedance_drop_rf_ohm']:.2f} Ω")
