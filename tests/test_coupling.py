"""Flow → heat coupling (issue 4, item 2): the phase's velocity advects heat in ElectroThermal."""

from __future__ import annotations

import functools

import ngsolve as ng
import pytest

from rfasim.geometry import names
from rfasim.geometry.meshing import generate_mesh
from rfasim.physics.electrothermal import ElectroThermal
from rfasim.physics.flow import FlowSolverSettings, solve_flow
from rfasim.pipeline import irrigation_phases, measure
from tests.conftest import SHORT_PROTOCOL, scenario

#: the RT0 projection makes every field exactly conservative; a few Picard steps suffice here
QUICK = FlowSolverSettings(max_iterations=3)
RF_ONLY = SHORT_PROTOCOL | {"relaxation_s": 0.0}


@functools.lru_cache(maxsize=None)
def _meshed():
    with ng.TaskManager():
        return generate_mesh(scenario())


@functools.lru_cache(maxsize=None)
def _ablation(irrigation: float | None):
    """3 s of RF at 30 W with still blood (None) or blood flow and ``irrigation`` mL/min."""
    meshed = _meshed()
    mesh = meshed.mesh
    if irrigation is None:
        sc, flow = scenario(protocol=RF_ONLY, flow={"model": "still"}), {}
    else:
        sc = scenario(protocol=RF_ONLY, flow={"irrigation_rf_ml_min": irrigation})
    with ng.TaskManager():
        if irrigation is not None:
            flow = {irrigation: solve_flow(mesh, sc, meshed, irrigation, settings=QUICK)}
        solver = ElectroThermal(mesh, sc, flow)
        lows = [float(solver.initial_temperature().vec.FV().NumPy().min())]
        step = solver.heat.step

        def recording_step(*args, **kwargs):  # the lowest temperature of every step
            following = step(*args, **kwargs)
            lows.append(float(following.vec.FV().NumPy().min()))
            return following

        solver.heat.step = recording_step
        result = solver.run()
        lesion = measure(sc, solver.tissue, result)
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


def test_the_saline_channel_starts_at_the_saline_temperature_only_with_flow():
    mesh = _meshed().mesh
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
