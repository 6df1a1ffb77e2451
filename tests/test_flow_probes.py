"""Flow probes (rfasim.physics.flow.probes): region means of the P1 velocity, checked on fields
whose means are known by hand, and the window measure on a made-up record."""

from __future__ import annotations

import math

import ngsolve as ng
import pytest

from rfasim.geometry import names
from rfasim.geometry.tissue import boundary_vertices
from rfasim.physics.flow.probes import FlowProbes, probe_regions
from rfasim.physics.flow.settings import FLUID
from tests.conftest import meshed_at

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def probes():
    meshed = meshed_at()
    velocity = ng.VectorH1(meshed.mesh, order=1, definedon=FLUID)
    with ng.TaskManager():
        return FlowProbes(velocity, probe_regions(meshed.mesh, meshed.tip_centre, 5e-3, 1e-3)), velocity


def _field(space, values) -> ng.GridFunction:
    gf = ng.GridFunction(space)
    gf.Set(ng.CF(values), definedon=space.mesh.Materials(FLUID))
    return gf


def test_a_uniform_velocity_is_every_region_mean(probes):
    recorder, space = probes
    recorder.reset()
    recorder.record(0.002, _field(space, (0.5, -0.2, 0.1)))
    expected = {"ux": 0.5, "uy": -0.2, "uz": 0.1}
    series = recorder.series()
    assert series["time_s"] == [0.002]
    assert set(series) == {"time_s"} | {f"{r}_{c}" for r in ("tip", "upstream", "downstream") for c in expected}
    for name, values in series.items():
        if name != "time_s":
            assert values == pytest.approx([expected[name.rsplit("_", 1)[1]]], abs=1e-12)


def test_the_layer_probes_see_a_shear_flow_at_half_the_layer(probes):
    # u_x = s (z − z_s) over the 1 mm layer above the surface z_s: mean s · 0.5 mm wherever the layer
    # is all fluid; the indented surface and the electrode take a few per cent of it at 0°
    recorder, space = probes
    mesh = space.mesh
    surface = mesh.ngmesh.Coordinates()[boundary_vertices(mesh, names.TISSUE_TOP), 2].max()
    shear = 100.0  # 1/s
    recorder.reset()
    recorder.record(0.0, _field(space, (shear * (ng.z - surface), 0, 0)))
    series = recorder.series()
    for side in ("upstream", "downstream"):
        assert series[f"{side}_ux"][0] == pytest.approx(shear * 0.5e-3, rel=0.05)
        assert series[f"{side}_uz"][0] == pytest.approx(0.0, abs=1e-12)


def test_the_window_change_compares_the_halves_of_the_last_steps(probes):
    recorder, space = probes
    recorder.reset()
    for t, speed in enumerate((9.0, 1.0, 1.0, 3.0, 3.0)):  # the first record lies before the window
        recorder.record(t, _field(space, (speed, 0, 0)))
    # halves (1, 1) and (3, 3): |1 − 3| / 0.5 m/s
    assert recorder.window_change(4, 0.5) == pytest.approx(4.0)
    assert math.isnan(recorder.window_change(1, 0.5)) and math.isnan(recorder.window_change(6, 0.5))
