"""Flow → heat coupling (issue 4, item 2): the phase's velocity advects heat in ElectroThermal."""

from __future__ import annotations

import dataclasses
import functools
import math

import ngsolve as ng
import numpy as np
import pytest

from rfasim.geometry import names
from rfasim.physics.electrothermal import ElectroThermal
from rfasim.pipeline import irrigation_phases, measure
from tests.conftest import SHORT_PROTOCOL, coarse_flow, meshed_at, scenario

#: whole coarse simulations or solver runs: skipped by the quick development subset (README)
pytestmark = pytest.mark.slow

RF_ONLY = SHORT_PROTOCOL | {"relaxation_s": 0.0}


@functools.lru_cache(maxsize=None)
def _ablation(irrigation: float | None):
    """3 s of RF at 30 W with still blood (None) or blood flow and ``irrigation`` mL/min."""
    meshed = meshed_at()
    mesh = meshed.mesh
    if irrigation is None:
        sc, flow = scenario(protocol=RF_ONLY, flow={"model": "still"}), {}
    else:
        sc = scenario(protocol=RF_ONLY, flow={"irrigation_rf_ml_min": irrigation})
    with ng.TaskManager():
        if irrigation is not None:
            flow = {irrigation: coarse_flow(irrigation)}  # the scenario's protocol does not enter the flow
        solver = ElectroThermal(mesh, sc, flow)
        inlet = boundary_vertex_set(mesh, names.IRRIGATION_INLET)
        lows = [float(solver.initial_temperature().vec.FV().NumPy().min())]
        inflow_heat, inlet_lows = [], []
        step = solver.heat.step

        def recording_step(*args, **kwargs):  # the lowest temperature and the inflow heat of every step
            following = step(*args, **kwargs)
            lows.append(float(np.delete(following.vec.FV().NumPy()[: mesh.nv], inlet).min()))
            inlet_lows.append(float(following.vec.FV().NumPy()[inlet].min()))
            inflow_heat.append(solver.heat.inflow_heat(following))
            return following

        solver.heat.step = recording_step
        result = solver.run()
        lesion = measure(sc, solver.tissue, result)
    interface = boundary_vertex_set(mesh, names.ELECTRODE_TISSUE)
    rim = sorted(set(inlet) & set(boundary_vertex_set(mesh, names.IRRIGATION_WALL)))
    temperature = result.rf_off.temperature.vec.FV().NumPy()
    inlet_mean = ng.Integrate(result.rf_off.temperature, mesh, ng.BND, definedon=mesh.Boundaries(names.IRRIGATION_INLET))
    inlet_mean /= ng.Integrate(1, mesh, ng.BND, definedon=mesh.Boundaries(names.IRRIGATION_INLET))
    return {"interface_max": float(temperature[interface].max()), "lowest": min(lows),
            "surface_width": lesion.isotherm.surface_width, "inflow_heat": inflow_heat,
            "inlet_mean": inlet_mean, "rim_min": float(temperature[rim].min()), "inlet_centre_min": float(temperature[inlet].min()), "inlet_lowest": min(inlet_lows, default=math.nan)}


def boundary_vertex_set(mesh: ng.Mesh, boundary: str) -> list[int]:
    return sorted({v.nr for el in mesh.Elements(ng.BND) if el.mat == boundary for v in el.vertices})


def test_irrigation_cools_the_interface_and_nothing_undershoots_the_saline():
    """Away from the inlet nothing falls below the saline's 28 °C by more than 0.5 °C (SUPG alone
    undershoots by 1.4 °C here; the shock capturing prevents it). On the inlet disc itself the
    weak inflow condition carries exactly the saline's enthalpy ρcQ·28 °C, so where the rim is
    warmed by the electrode the centre vertex of this coarse disc (one inner vertex) compensates
    below 28 °C: bounded here by 1 °C."""
    irrigated, dry = _ablation(17.0), _ablation(0.0)
    assert irrigated["interface_max"] < dry["interface_max"]
    assert irrigated["lowest"] > 27.5 and dry["lowest"] > 27.5
    assert irrigated["inlet_lowest"] > 27.0


def test_saline_brings_its_temperature_in_only_while_it_flows():
    """The inlet condition is the enthalpy of the entering saline (bioheat module doc), not a
    Dirichlet face: with irrigation off it exchanges no heat and the channel warms; at 17 mL/min
    the inlet stays near 28 °C while the electrode metal at the inlet's rim is free (it was held
    at 28 °C by the Dirichlet face before)."""
    irrigated, dry = _ablation(17.0), _ablation(0.0)
    print({k: v for k, v in irrigated.items() if k != "inflow_heat"}, {k: v for k, v in dry.items() if k != "inflow_heat"})
    assert dry["inflow_heat"] == [0.0] * len(dry["inflow_heat"])
    assert dry["inlet_mean"] > 29.0
    assert all(abs(heat) > 0.01 for heat in irrigated["inflow_heat"])  # [W]: the condition acts while saline flows
    assert irrigated["inlet_mean"] < 29.0
    assert irrigated["rim_min"] > irrigated["inlet_centre_min"] + 1.0


def test_blood_stream_narrows_the_surface_lesion():
    assert _ablation(17.0)["surface_width"] < _ablation(None)["surface_width"]


def test_the_saline_channel_starts_at_the_saline_temperature_only_with_flow():
    mesh = meshed_at().mesh
    with ng.TaskManager():
        flowing = ElectroThermal(mesh, scenario(), {0.0: None}).initial_temperature()
        still = ElectroThermal(mesh, scenario(flow={"model": "still"})).initial_temperature()
    channel = mesh.Materials(names.IRRIGATION)
    volume = ng.Integrate(1, mesh, definedon=channel)
    # the channel is about one coarse element across, so its mean includes the wall vertices
    assert float(flowing.vec.FV().NumPy().min()) == pytest.approx(28.0, abs=1e-6)
    assert ng.Integrate(flowing, mesh, definedon=channel) / volume < 32.0
    assert float(flowing.vec.FV().NumPy().max()) == pytest.approx(37.0, abs=1e-6)
    assert ng.Integrate(still, mesh, definedon=channel) / volume == pytest.approx(37.0, abs=1e-9)


@pytest.mark.parametrize(
    ("protocol", "expected"),
    [
        ({"rf_duration_s": 30.0, "relaxation_s": 60.0}, [17.0, 2.0, 0.0]),
        ({"rf_duration_s": 30.0, "relaxation_s": 20.0}, [17.0, 2.0]),
        ({"rf_duration_s": 5.0, "relaxation_s": 0.0}, [17.0]),
    ],
)
def test_irrigation_phases_follow_the_protocol(protocol, expected):
    assert irrigation_phases(scenario(protocol=protocol)) == expected


def test_the_heat_matrix_follows_the_velocity_when_the_irrigation_phase_changes():
    """The heat solver assembles its advective, SUPG and inflow terms only when the velocity or Δt
    changes (HeatSolver.velocity_changed): after RF at 17 mL/min and a standby at 2 mL/min with
    the same Δt, the last step's matrix is the whole form assembled at that step's state. (The
    standby field is the jets' field scaled, as a stand-in for a second flow solve.)"""
    protocol = SHORT_PROTOCOL | {"time_step_relaxation_s": SHORT_PROTOCOL["time_step_rf_s"]}
    sc = scenario(protocol=protocol)
    assert irrigation_phases(sc) == [17.0, 2.0]
    mesh = meshed_at().mesh
    with ng.TaskManager():
        jets = coarse_flow(17.0)
        velocity, inlet_speed = ng.GridFunction(jets.velocity.space), ng.GridFunction(jets.inlet_speed.space)
        velocity.vec.data = 0.5 * jets.velocity.vec
        inlet_speed.vec.data = (2.0 / 17.0) * jets.inlet_speed.vec
        standby = dataclasses.replace(jets, velocity=velocity, inlet_speed=inlet_speed, irrigation_ml_min=2.0)
        solver = ElectroThermal(mesh, sc, {17.0: jets, 2.0: standby})
        assert solver.heat._per_phase
        solver.run()
        stepped = solver.heat.form.mat.AsVector().FV().NumPy().copy()
        solver.heat.form.Assemble()
        whole = solver.heat.form.mat.AsVector().FV().NumPy()
    assert abs(stepped - whole).max() < 1e-10 * abs(whole).max()
