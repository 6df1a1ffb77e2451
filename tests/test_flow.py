"""Blood-flow stage: NS benchmark, mass conservation on the catheter mesh, coupling to heat."""

from __future__ import annotations

import functools

import ngsolve as ng
import numpy as np
import pytest

from rfasim.geometry import names
from rfasim.geometry.meshing import generate_mesh
from rfasim.physics.flow import SCHAEFER_TUREK_2D1, FlowSolverSettings, schaefer_turek_2d1, solve_flow

#: mass conservation comes from the RT0 projection, not from converging the momentum: a few
#: Picard steps keep the file under a minute
QUICK = FlowSolverSettings(max_iterations=3)
from tests.conftest import scenario


def test_schaefer_turek_2d1_coarse():
    """Coarse version of the docs' benchmark (docs/flow.md: 0.01 % drag, 1 % lift when refined)."""
    with ng.TaskManager():
        result = schaefer_turek_2d1(maxh=0.05, cylinder_h=0.01, order=2)
    assert result["converged"]
    assert result["drag"] == pytest.approx(SCHAEFER_TUREK_2D1["drag"], rel=0.01)
    assert result["lift"] == pytest.approx(SCHAEFER_TUREK_2D1["lift"], rel=0.2)


@functools.lru_cache(maxsize=None)
def _catheter():
    sc = scenario()
    with ng.TaskManager():
        meshed = generate_mesh(sc)
    return sc, meshed


@functools.lru_cache(maxsize=None)
def _flow(rate: float):
    sc, meshed = _catheter()
    with ng.TaskManager():
        return solve_flow(meshed.mesh, sc, meshed, rate, settings=QUICK)


@pytest.mark.parametrize("rate", [17.0, 2.0])
def test_mass_conservation_on_the_catheter_mesh(rate):
    d = _flow(rate).diagnostics
    assert d["irrigation_flux_ml_min"] == pytest.approx(rate, rel=0.01)
    assert abs(d["mass_imbalance"]) < 1e-3
    assert d["chamber_inflow_m3_s"] > 0


def test_velocity_is_divergence_free_and_zero_outside_the_fluid():
    sc, meshed = _catheter()
    mesh = meshed.mesh
    velocity = _flow(17.0).velocity
    outside = mesh.Materials("tissue|electrode|shaft|board|thermistor")
    assert ng.Integrate(ng.InnerProduct(velocity, velocity), mesh, definedon=outside) == 0.0
    div2 = np.array(ng.Integrate(ng.div(velocity) ** 2, mesh, element_wise=True))
    volume = np.array(ng.Integrate(ng.CF(1.0), mesh, element_wise=True))
    speed = sc.flow.blood_velocity_m_s
    assert np.sqrt(div2.sum() / volume.sum()) < 1e-8 * speed / 1e-3


@functools.lru_cache(maxsize=None)
def _ablation(rate: float | None):
    """Short ablation (3 s RF at 30 W) with still blood (None) or the flow at ``rate`` mL/min."""
    from rfasim.physics.electrothermal import ElectroThermal
    from rfasim.pipeline import measure
    from tests.conftest import SHORT_PROTOCOL

    _, meshed = _catheter()
    sc = scenario(protocol=SHORT_PROTOCOL | {"relaxation_s": 0.0})
    velocity = None if rate is None else _flow(rate).velocity
    mesh = meshed.mesh
    with ng.TaskManager():
        solver = ElectroThermal(mesh, sc, velocity=velocity)
        lows = []
        step = solver.heat.step

        def recording_step(*args, **kwargs):  # the lowest temperature of every step
            following = step(*args, **kwargs)
            lows.append(float(following.vec.FV().NumPy().min()))
            return following

        solver.heat.step = recording_step
        new_field = solver.heat.new_field

        def saline_filled(value):  # the channel starts full of saline (docs/flow.md)
            field = new_field(value)
            field.Set(mesh.MaterialCF({names.IRRIGATION: sc.thermal.saline_temperature_c}, default=value))
            return field

        solver.heat.new_field = saline_filled
        result = solver.run()
        lesion = measure(sc, solver.tissue, result)
    mesh = meshed.mesh
    interface = sorted({v.nr for el in mesh.Elements(ng.BND) if el.mat == names.ELECTRODE_TISSUE for v in el.vertices})
    temperature = result.rf_off.temperature.vec.FV().NumPy()
    return {"interface_max": float(temperature[interface].max()), "lowest": min(lows),
            "surface_width": lesion.isotherm.surface_width}


def test_irrigation_cools_the_interface_and_nothing_undershoots_the_saline():
    irrigated, dry = _ablation(17.0), _ablation(0.0)
    assert irrigated["interface_max"] < dry["interface_max"]
    assert irrigated["lowest"] > 27.5 and dry["lowest"] > 27.5


def test_blood_stream_narrows_the_surface_lesion():
    assert _ablation(17.0)["surface_width"] < _ablation(None)["surface_width"]
