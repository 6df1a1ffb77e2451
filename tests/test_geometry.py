"""Areas of the named boundaries and volumes of the subdomains against hand-computed values."""

from __future__ import annotations

import math

import ngsolve as ng
import pytest
from scipy.integrate import quad

from rfasim.geometry import names
from tests.conftest import scenario

MM = 1e-3
S = scenario()
r = S.catheter.diameter_mm / 2 * MM
L = S.catheter.electrode_length_mm * MM
r_ch = S.catheter.channel_diameter_mm / 2 * MM
z_ch = S.catheter.channel_bottom_mm * MM
a = S.catheter.pore_diameter_mm / 2 * MM
r_th = S.catheter.thermistor_diameter_mm / 2 * MM
n_pores = S.catheter.pore_count
delta = S.placement.indentation_mm * MM
R = S.domain.radius_mm * MM
H_b, H_t, H_p = (S.domain.blood_height_mm * MM, S.domain.tissue_thickness_mm * MM, S.domain.board_thickness_mm * MM)


def opening_on_cylinder(radius: float) -> float:
    """Area a radial pore of radius a cuts out of a coaxial cylinder of ``radius``."""
    return quad(lambda s: 2 * radius * math.asin(math.sqrt(a * a - s * s) / radius), -a, a)[0]


def pore_wall() -> float:
    """Lateral area of one pore between the channel wall and the electrode surface."""
    return quad(lambda psi: a * (math.sqrt(r**2 - (a * math.cos(psi)) ** 2) - math.sqrt(r_ch**2 - (a * math.cos(psi)) ** 2)), 0, 2 * math.pi)[0]


def pore_volume() -> float:
    """Volume of one pore between the channel wall and the electrode surface."""
    return quad(lambda y: 2 * math.sqrt(a * a - y * y) * (math.sqrt(r * r - y * y) - math.sqrt(r_ch**2 - y * y)), -a, a)[0]


capsule = 2 / 3 * math.pi * r**3 + math.pi * r**2 * (L - r)
cap_volume = math.pi * delta**2 * (3 * r - delta) / 3
irrigation = math.pi * r_ch**2 * (L - z_ch) + n_pores * pore_volume()
thermistor = 4 / 3 * math.pi * r_th**3
shaft = math.pi * r**2 * (H_b - (L - delta))
electrode_outer = 2 * math.pi * r**2 + 2 * math.pi * r * (L - r) - n_pores * opening_on_cylinder(r)

TILT_INVARIANT_AREAS = {
    names.ELECTRODE_TOP: math.pi * (r**2 - r_ch**2),
    names.IRRIGATION_INLET: math.pi * r_ch**2,
    names.PORE_OUTLET: n_pores * opening_on_cylinder(r),
    names.THERMISTOR_SURFACE: 4 * math.pi * r_th**2,
    names.IRRIGATION_WALL: 2 * math.pi * r_ch * (L - z_ch) - n_pores * opening_on_cylinder(r_ch) + math.pi * r_ch**2
    + n_pores * pore_wall(),
    names.BOARD_TOP: math.pi * R**2,
    names.BOARD_BOTTOM: math.pi * R**2,
    names.BOARD_LATERAL: 2 * math.pi * R * H_p,
    names.TISSUE_LATERAL: 2 * math.pi * R * H_t,
    names.BLOOD_LATERAL: 2 * math.pi * R * H_b,
}
VERTICAL_AREAS = TILT_INVARIANT_AREAS | {
    names.ELECTRODE_TISSUE: 2 * math.pi * r * delta,
    names.ELECTRODE_BLOOD: electrode_outer - 2 * math.pi * r * delta,
    names.TISSUE_TOP: math.pi * (R**2 - (2 * r * delta - delta**2)),
    names.SHAFT_BLOOD: 2 * math.pi * r * (H_b - (L - delta)),
    names.SHAFT_EXIT: math.pi * r**2,
    names.BLOOD_TOP: math.pi * (R**2 - r**2),
}
VERTICAL_VOLUMES = {
    names.ELECTRODE: capsule - irrigation - thermistor,
    names.IRRIGATION: irrigation,
    names.THERMISTOR: thermistor,
    names.SHAFT: shaft,
    names.TISSUE: math.pi * R**2 * H_t - cap_volume,
    names.BOARD: math.pi * R**2 * H_p,
    names.BLOOD: math.pi * R**2 * H_b - (capsule - cap_volume) - shaft,
}


def area(mesh: ng.Mesh, name: str) -> float:
    return ng.Integrate(1, mesh, ng.BND, definedon=mesh.Boundaries(name))


def volume(mesh: ng.Mesh, name: str) -> float:
    return ng.Integrate(1, mesh, definedon=mesh.Materials(name))


def test_every_boundary_and_subdomain_is_named(coarse_mesh):
    assert set(coarse_mesh.GetBoundaries()) == set(VERTICAL_AREAS)
    assert set(coarse_mesh.GetMaterials()) == set(names.SUBDOMAINS)


@pytest.mark.parametrize("name", sorted(VERTICAL_AREAS))
def test_boundary_area_vertical(coarse_mesh, name):
    assert area(coarse_mesh, name) == pytest.approx(VERTICAL_AREAS[name], rel=0.01)


@pytest.mark.parametrize("name", sorted(VERTICAL_VOLUMES))
def test_subdomain_volume_vertical(coarse_mesh, name):
    assert volume(coarse_mesh, name) == pytest.approx(VERTICAL_VOLUMES[name], rel=0.01)


def test_tilted_catheter_keeps_its_parts(mesh_at):
    mesh = mesh_at(60.0, "downstream")
    for name in (names.ELECTRODE_TOP, names.IRRIGATION_INLET, names.PORE_OUTLET, names.THERMISTOR_SURFACE, names.IRRIGATION_WALL):
        assert area(mesh, name) == pytest.approx(TILT_INVARIANT_AREAS[name], rel=0.01), name
    outer = area(mesh, names.ELECTRODE_BLOOD) + area(mesh, names.ELECTRODE_TISSUE)
    assert outer == pytest.approx(electrode_outer, rel=0.01)
    for name in (names.ELECTRODE, names.IRRIGATION, names.THERMISTOR, names.BOARD):
        assert volume(mesh, name) == pytest.approx(VERTICAL_VOLUMES[name], rel=0.01), name
    # the subdomains tile the cylinder (the far-field curved-geometry error is ~2e-5 relative)
    total = sum(volume(mesh, name) for name in names.SUBDOMAINS)
    assert total == pytest.approx(math.pi * R**2 * (H_b + H_t + H_p), rel=1e-4)


def test_tilt_leans_the_shaft_downstream(mesh_at):
    mesh = mesh_at(30.0, "downstream")
    centroid_x = ng.Integrate(ng.x, mesh, definedon=mesh.Materials(names.SHAFT)) / volume(mesh, names.SHAFT)
    assert centroid_x > 5 * MM
    mirrored = mesh_at(30.0, "upstream")
    centroid_mirror = ng.Integrate(ng.x, mirrored, definedon=mirrored.Materials(names.SHAFT)) / volume(mirrored, names.SHAFT)
    assert centroid_mirror == pytest.approx(-centroid_x, rel=0.01)


@pytest.fixture(scope="module")
def layered_mesh():
    from rfasim.geometry.meshing import generate_mesh
    return generate_mesh(scenario(mesh={"resolution": "coarse", "wall_layer_count": 4})).mesh


def test_wall_layers_are_thin_tetrahedra_in_the_blood_that_keep_every_area_and_volume(layered_mesh, coarse_mesh):
    from rfasim.geometry.meshing import vertex_positions, wall_layer_thicknesses
    assert all(e.type == ng.ET.TET for e in layered_mesh.Elements(ng.VOL))
    assert layered_mesh.ne > coarse_mesh.ne
    for name in VERTICAL_AREAS:
        assert area(layered_mesh, name) == pytest.approx(VERTICAL_AREAS[name], rel=0.01), name
    for name in VERTICAL_VOLUMES:
        assert volume(layered_mesh, name) == pytest.approx(VERTICAL_VOLUMES[name], rel=0.01), name
    # beside the catheter the layers stack up from the tissue surface: 0.02, 0.05, 0.095, 0.1625 mm
    heights = wall_layer_thicknesses(scenario(mesh={"wall_layer_count": 4}))
    assert [h / MM for h in heights] == pytest.approx([0.02, 0.03, 0.045, 0.0675])
    points = vertex_positions(layered_mesh)
    beside = points[(abs(points[:, 0] - 4 * MM) < 1 * MM) & (abs(points[:, 1]) < 1 * MM) & (points[:, 2] > 0) & (points[:, 2] < 0.3 * MM)]
    levels = sorted(set(round(z / MM, 4) for z in beside[:, 2]))
    assert levels[:4] == pytest.approx([0.02, 0.05, 0.095, 0.1625], abs=1e-4)
    # and none far from it (full within mesh.wall_layer_radius_mm = 6 mm of the tip, none beyond 9 mm)
    far = points[(abs(points[:, 0] - 20 * MM) < 3 * MM) & (abs(points[:, 1]) < 3 * MM) & (points[:, 2] > 0) & (points[:, 2] < 0.3 * MM)]
    assert len(far) == 0


def inverted_elements(mesh: ng.Mesh) -> int:
    """Elements of the curved mesh with a Jacobian ≤ 0 at an integration point."""
    determinant = ng.Det(ng.specialcf.JacobianMatrix(3))
    return int((ng.Integrate(ng.IfPos(-determinant, 1.0, 0.0), mesh, element_wise=True).NumPy() > 0).sum())


@pytest.mark.parametrize("angle", [60.0])
def test_wall_layers_mesh_at_tilt_and_keep_the_catheters_parts(angle, mesh_at):
    # netgen's own boundary layers failed to mesh from ~20° tilt (docs/calibration.md)
    from rfasim.geometry.meshing import generate_mesh
    mesh = generate_mesh(scenario(mesh={"resolution": "coarse", "wall_layer_count": 4}, placement={"angle_deg": angle})).mesh
    # the layers invert no curved element the unlayered mesh has not (the stacks next to one are left out)
    assert inverted_elements(mesh) <= inverted_elements(mesh_at(angle, "downstream"))
    for name in (names.ELECTRODE_TOP, names.IRRIGATION_INLET, names.PORE_OUTLET, names.THERMISTOR_SURFACE):
        assert area(mesh, name) == pytest.approx(TILT_INVARIANT_AREAS[name], rel=0.01), name
    for name in (names.ELECTRODE, names.IRRIGATION, names.THERMISTOR, names.BOARD):
        assert volume(mesh, name) == pytest.approx(VERTICAL_VOLUMES[name], rel=0.01), name
    total = sum(volume(mesh, name) for name in names.SUBDOMAINS)
    assert total == pytest.approx(math.pi * R**2 * (H_b + H_t + H_p), rel=1e-4)


def _surface_triangles(mesh: ng.Mesh, name: str) -> tuple[list[float], list[float]]:
    """Areas [m²] and centroid distances from the axis [m] of the flat triangles of ``name``."""
    points = mesh.ngmesh.Coordinates()
    areas, radii = [], []
    for element in mesh.Elements(ng.BND):
        if element.mat == name:
            a, b, c = (points[v.nr] for v in element.vertices)
            cross = [(b[1] - a[1]) * (c[2] - a[2]) - (b[2] - a[2]) * (c[1] - a[1]),
                     (b[2] - a[2]) * (c[0] - a[0]) - (b[0] - a[0]) * (c[2] - a[2]),
                     (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])]
            areas.append(math.hypot(*cross) / 2)
            radii.append(math.hypot((a[0] + b[0] + c[0]) / 3, (a[1] + b[1] + c[1]) / 3))
    return areas, radii


def test_wall_refinement_quarters_the_washed_wall_triangles_near_the_tip_and_keeps_the_geometry(coarse_mesh):
    from rfasim.geometry.meshing import generate_mesh
    refined = generate_mesh(scenario(mesh={"wall_refinement_levels": 1})).mesh
    for name in VERTICAL_AREAS:
        assert area(refined, name) == pytest.approx(VERTICAL_AREAS[name], rel=0.01), name
    for name in VERTICAL_VOLUMES:
        assert volume(refined, name) == pytest.approx(VERTICAL_VOLUMES[name], rel=0.01), name
    # the whole electrode lies within the refinement radius: each of its blood-side triangles
    # is split into four
    before, _ = _surface_triangles(coarse_mesh, names.ELECTRODE_BLOOD)
    after, _ = _surface_triangles(refined, names.ELECTRODE_BLOOD)
    assert len(after) == 4 * len(before)
    # far from the tip (beyond twice the 4.5 mm radius) the tissue surface is not refined to the
    # wall level: only netgen's conformity closure bisects some of its triangles (168 → 390)
    far_before = [a for a, r in zip(*_surface_triangles(coarse_mesh, names.TISSUE_TOP)) if r > 9 * MM]
    far_after = [a for a, r in zip(*_surface_triangles(refined, names.TISSUE_TOP)) if r > 9 * MM]
    assert len(far_after) < 2.5 * len(far_before)


def test_a_cached_mesh_is_the_generated_one_and_the_cache_key_follows_the_geometry(tmp_path, monkeypatch):
    from rfasim.geometry.meshing import MESH_CACHE_ENV, cached_mesh_path, generate_mesh
    monkeypatch.setenv(MESH_CACHE_ENV, str(tmp_path))
    s = scenario()
    path = cached_mesh_path(s, 0.0)
    assert not path.exists()
    generated = generate_mesh(s).mesh
    assert path.exists()
    loaded = generate_mesh(s).mesh
    assert (loaded.ne, loaded.nv) == (generated.ne, generated.nv)
    assert loaded.ngmesh.Coordinates().tolist() == generated.ngmesh.Coordinates().tolist()  # both read from the file
    monkeypatch.delenv(MESH_CACHE_ENV)
    fresh = generate_mesh(s).mesh  # without the cache: the file rounds at ~1e-17 m
    assert abs(fresh.ngmesh.Coordinates() - loaded.ngmesh.Coordinates()).max() < 1e-15
    for name in VERTICAL_VOLUMES:  # curved again from the same shape (measured: equal to ~1e-9)
        assert volume(loaded, name) == pytest.approx(volume(fresh, name), rel=1e-7), name
    for name in VERTICAL_AREAS:
        assert area(loaded, name) == pytest.approx(area(fresh, name), rel=1e-7), name
    # the protocol does not change the mesh, the tilt and the preset do
    monkeypatch.setenv(MESH_CACHE_ENV, str(tmp_path))
    assert cached_mesh_path(scenario(protocol={"power_w": 20.0}), 0.0) == path
    assert cached_mesh_path(scenario(placement={"angle_deg": 30.0}), 0.0) != path
    assert cached_mesh_path(scenario(mesh={"resolution": "medium"}), 0.0) != path
    assert cached_mesh_path(s, -1e-4) != path
    assert cached_mesh_path(scenario(mesh={"wall_layer_count": 4}), 0.0) != path
    # curving, refining and the element order come after the cached mesh: they share it
    after = {"geometry_order": 1, "element_order": 2, "wall_refinement_levels": 1, "wall_refinement_band_mm": 0.5}
    assert cached_mesh_path(scenario(mesh=after), 0.0) == path


def test_processes_meshing_the_same_domain_take_turns(tmp_path):
    """The cache's lock: a second holder waits until the first has released it (so a domain that
    two processes need at once is meshed by one and loaded by the other)."""
    import threading
    import time

    from rfasim.geometry.meshing import _generation_lock
    events = []

    def hold(name: str) -> None:
        with _generation_lock(tmp_path / "domain.vol"):
            events.append(f"{name} in")
            time.sleep(0.2)
            events.append(f"{name} out")

    threads = [threading.Thread(target=hold, args=(name,)) for name in "ab"]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert events in (["a in", "a out", "b in", "b out"], ["b in", "b out", "a in", "a out"])
