"""Contact mechanics (the Hertz limit is in test_costa.py): force control at 10/20 g and 0°/60°, penetration, ±θ mirror
symmetry, monotonicity, bordered vs secant force control, the edge blend of the displaced
surface, and divergence reporting. Coarse meshes (contact_h 0.6 mm, block radius 10 mm): the
numbers at the default resolution are in docs/contact.md."""

from __future__ import annotations

import functools
import math
from dataclasses import replace

import numpy as np
import pytest

from rfasim.materials.costa import COEFFICIENT_SETS, CostaLaw
from rfasim.physics.contact import (
    GRAM_FORCE,
    ContactDivergence,
    ContactSettings,
    ContactSolver,
    RIM_FRACTION,
    capsule_signed_distance,
    edge_weight,
    solver_for,
)
from rfasim.units import to_si
from tests.conftest import scenario

#: whole coarse simulations or solver runs: skipped by the quick development subset (README)
pytestmark = pytest.mark.slow


RADIUS = 2.33e-3 / 2  # 7 Fr tip
THICKNESS = 20e-3
#: coarse settings for the tests (docs/contact.md: default contact_h 0.25 mm)
COARSE = ContactSettings(contact_h_mm=0.6, block_radius_mm=10.0)


@functools.lru_cache(maxsize=None)
def solver(signed_angle: float) -> ContactSolver:
    law = CostaLaw(10.3e3, 500e3, COEFFICIENT_SETS["usyk2002"])
    return ContactSolver(law, RADIUS, signed_angle, THICKNESS, 40e-3, COARSE)


@functools.lru_cache(maxsize=None)
def result(signed_angle: float, grams: float):
    return solver(signed_angle).solve_force(grams * GRAM_FORCE)


def test_signed_distance_of_the_capsule():
    centre, axis = np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.0])
    points = np.array([[0, 0, 0], [0, 0, -1], [2, 0, 1], [2, 0, 5], [0, 0, 1], [0.5, 0, 3]], dtype=float)
    np.testing.assert_allclose(capsule_signed_distance(points, centre, axis, 1.0), [0, 1, 1, 1, -1, -0.5])


@pytest.mark.parametrize("angle", [0.0, 60.0])
@pytest.mark.parametrize("grams", [10.0, 20.0])
def test_force_target_and_penetration(angle, grams):
    state = result(angle, grams)
    print(f"{angle:.0f}° {grams:.0f} g: {state.summary()}")
    assert state.converged
    assert state.force_g == pytest.approx(grams, rel=0.01)
    assert state.max_penetration <= 0.02 * state.indentation
    # the controlled force is the magnitude of the resultant (the default), pushed along the axis
    assert state.force == pytest.approx(float(np.linalg.norm(state.force_vector)), rel=1e-12)
    assert state.push_direction == pytest.approx(tuple(-a for a in state.axis))


@functools.lru_cache(maxsize=None)
def controlled(component: str, angle: float = 60.0, grams: float = 10.0):
    """The state under ``grams`` of the ``component`` force and the log of its solver (for the
    default component, the shared solver of :func:`result`: its log covers every force solved on it)."""
    if component == COARSE.force_component:
        return result(angle, grams), solver(angle).log
    law = CostaLaw(10.3e3, 500e3, COEFFICIENT_SETS["usyk2002"])
    own = ContactSolver(law, RADIUS, angle, THICKNESS, 40e-3, replace(COARSE, force_component=component))
    return own.solve_force(grams * GRAM_FORCE), own.log


@pytest.mark.parametrize("component", ["magnitude", "push", "vertical"])
def test_each_force_component_is_controlled_at_60deg(component):
    """At 60° the three forces differ: the frictionless resultant is close to the tissue normal,
    so its component along the tilted axis is about half its magnitude. Whichever is controlled
    meets the target within 1 % (the bordered Newton on the push force, its target corrected by
    the ratio), and the resultant points into the tissue, tilted less than the catheter."""
    state, log = controlled(component)
    vector = np.array(state.force_vector)
    forces = {"magnitude": np.linalg.norm(vector), "push": vector @ np.array(state.push_direction), "vertical": -vector[2]}
    print(f"{component}: {({k: round(v / GRAM_FORCE, 4) for k, v in forces.items()})} g, δ {state.indentation_mm:.4f} mm, "
          f"{state.newton_iterations} Newton its, {state.load_steps} solves")
    assert forces[component] == pytest.approx(10 * GRAM_FORCE, rel=0.01)
    assert state.force == pytest.approx(forces[component], rel=1e-12)
    tilt_of_resultant = math.degrees(math.acos(forces["vertical"] / forces["magnitude"]))
    assert tilt_of_resultant < 30.0
    assert forces["push"] < 0.7 * forces["magnitude"]
    assert not any("falling back to the secant" in line for line in log)


def test_magnitude_control_indents_less_than_push_control_at_60deg():
    """10 g of resultant (what the catheter displays) is less load than 10 g along the axis."""
    (magnitude, _), (push, _) = controlled("magnitude"), controlled("push")
    assert magnitude.indentation < 0.85 * push.indentation
    assert np.linalg.norm(push.force_vector) > 1.4 * np.linalg.norm(magnitude.force_vector)


def test_indentation_at_10g_0deg_is_in_the_published_range():
    """Ijima et al. 2024 (model.md §4): 0.7 ± 0.3 mm at 10 g (porcine tissue)."""
    state = result(0.0, 10.0)
    print(f"10 g / 0°: indentation {state.indentation_mm:.3f} mm (published 0.7 ± 0.3 mm), area {state.contact_area_mm2:.3f} mm²")
    assert 0.4 <= state.indentation_mm <= 1.0


@pytest.mark.parametrize("angle", [0.0, 60.0])
def test_more_force_pushes_deeper_over_a_larger_area(angle):
    low, high = result(angle, 10.0), result(angle, 20.0)
    assert high.indentation > low.indentation
    assert high.contact_area > low.contact_area


def test_mirror_symmetry():
    plus, minus = result(60.0, 10.0), result(-60.0, 10.0)
    assert minus.indentation == pytest.approx(plus.indentation, rel=0.02)
    # the patch under 10 g of resultant (1.5 mm²) spans ~10 top triangles of the coarse mesh, and
    # the ±θ meshes are not mirror images: their areas differ by 3.3 % (at 10 g along the axis,
    # 2.5 mm², by < 3 %)
    assert minus.contact_area == pytest.approx(plus.contact_area, rel=0.04)
    assert minus.contact_centroid[0] == pytest.approx(-plus.contact_centroid[0], rel=0.03)
    assert abs(plus.contact_centroid[1]) < 0.02 * abs(plus.contact_centroid[0])
    assert abs(plus.contact_centroid[0]) > 0.3e-3  # the tilted patch is off-centre


def test_displaced_top_surface():
    state = result(0.0, 10.0)
    result(0.0, 20.0)  # a later solve on the same solver must not change the earlier result
    points = np.array([[0.0, 0.0, 0.0], [8e-3, 0.0, 0.0], [20e-3, 0.0, 0.0]])
    moved = state.displaced_positions(points)
    assert moved[0, 2] == pytest.approx(-state.indentation, rel=0.02)  # the point under the tip follows it
    assert abs(moved[1, 2]) < 0.1 * state.indentation  # far field: ~F(1−ν)/(2πμr), 6 % of δ at 8 mm
    np.testing.assert_array_equal(moved[2], points[2])  # outside the block: unchanged


def test_solver_for_scenario_reads_the_config():
    sc = scenario(placement={"angle_deg": 30.0, "tilt_direction": "upstream", "contact_force_g": 10.0})
    s = solver_for(sc, ContactSettings(contact_h_mm=1.0, block_radius_mm=6.0))
    assert s.radius == pytest.approx(sc.catheter.si("diameter_mm") / 2)
    assert s.axis[0] == pytest.approx(-math.sin(math.radians(30.0)))
    assert s.law.stiffness == pytest.approx(10.3e3)
    assert to_si(10.0, "g") == pytest.approx(10 * GRAM_FORCE)


def test_impossible_settings_raise():
    law = CostaLaw(10.3e3, 500e3, COEFFICIENT_SETS["usyk2002"])
    one_iteration = ContactSettings(contact_h_mm=1.0, block_radius_mm=6.0, max_newton_iterations=1, max_bordered_iterations=1, max_cutbacks=1)
    with pytest.raises(ContactDivergence, match="Newton|cutback"):
        ContactSolver(law, RADIUS, 0.0, THICKNESS, 40e-3, one_iteration).solve_force(10 * GRAM_FORCE)
    few_solves = ContactSettings(contact_h_mm=1.0, block_radius_mm=6.0, max_force_iterations=2, max_step_mm=0.05, force_control="secant")
    with pytest.raises(ContactDivergence, match="force control"):
        ContactSolver(law, RADIUS, 0.0, THICKNESS, 40e-3, few_solves).solve_force(20 * GRAM_FORCE)


def test_bordered_and_secant_force_control_agree():
    """The bordered Newton (push s as an unknown, the default) and the secant on F^{2/3}(s) find
    the same state; the bordered one in a single solve with the force at the target to roundoff."""
    bordered = result(0.0, 10.0)
    # at 0° the resultant is vertical but for the mesh's asymmetry (4e-5 of its magnitude): one
    # bordered solve on the push force and at most one correction of its target
    assert bordered.load_steps <= 2 and len(bordered.history) == bordered.load_steps
    assert bordered.force_g == pytest.approx(10.0, rel=1e-5)
    law = CostaLaw(10.3e3, 500e3, COEFFICIENT_SETS["usyk2002"])
    secant_settings = ContactSettings(contact_h_mm=0.6, block_radius_mm=10.0, force_control="secant")
    secant = ContactSolver(law, RADIUS, 0.0, THICKNESS, 40e-3, secant_settings).solve_force(10 * GRAM_FORCE)
    print(f"bordered: {bordered.newton_iterations} Newton its, secant: {secant.newton_iterations} its / {len(secant.history)} solves")
    assert secant.force_g == pytest.approx(10.0, rel=0.01)
    # the secant stops within force_tolerance (0.4 %): δ ∝ F^{2/3} differs by ≤ 0.3 %
    assert secant.indentation == pytest.approx(bordered.indentation, rel=0.004)
    assert secant.contact_area == pytest.approx(bordered.contact_area, rel=0.02)


def test_coarser_presolve_gives_the_cold_start_state_in_fewer_iterations():
    """Nested iteration (ContactSettings.presolve_h_mm): the bordered Newton started from a
    coarser block's state, interpolated, converges to the same discrete state as the cold start
    at 20 g / 60°, with fewer iterations on this mesh."""
    cold = result(60.0, 20.0)
    law = CostaLaw(10.3e3, 500e3, COEFFICIENT_SETS["usyk2002"])
    nested = ContactSolver(law, RADIUS, 60.0, THICKNESS, 40e-3, replace(COARSE, presolve_h_mm=1.2)).solve_force(20 * GRAM_FORCE)
    print(f"cold {cold.newton_iterations} its; nested {nested.newton_iterations} (+{nested.presolve_newton_iterations} coarse)")
    assert cold.presolve_newton_iterations == 0 < nested.presolve_newton_iterations
    assert nested.newton_iterations < cold.newton_iterations
    assert nested.force_g == pytest.approx(20.0, rel=1e-4)
    assert nested.indentation == pytest.approx(cold.indentation, rel=1e-4)
    assert nested.contact_area == pytest.approx(cold.contact_area, rel=1e-3)


def test_displaced_positions_accept_points_a_hair_outside_the_block():
    """The reference-coordinate iteration of the deformed mesh can step a roundoff below the
    fixed bottom (20 g / 30°, medium: 0.7 µm) or above the top: such points are clamped into the
    block, where u vanishes at the bottom, instead of failing the point search."""
    state = result(0.0, 10.0)
    points = np.array([[1e-3, 2e-3, -THICKNESS - 7e-7], [1e-3, 2e-3, -THICKNESS], [0.0, 0.0, 1e-7]])
    moved = state.displaced_positions(points)
    np.testing.assert_allclose(moved[:2], points[:2], atol=1e-9)  # fixed bottom: u = 0
    assert moved[2, 2] < 0  # the top point follows the indented surface


def test_displaced_surface_is_blended_to_zero_at_the_block_edge():
    state = result(0.0, 10.0)
    rim = RIM_FRACTION * state.block_radius
    radii = np.linspace(0.5 * rim, 1.2 * state.block_radius, 200)
    points = np.column_stack([radii, np.zeros_like(radii), np.zeros_like(radii)])
    uz = state.displaced_positions(points)[:, 2]
    assert np.all(uz[radii >= rim] == 0.0)  # no step at the edge
    assert abs(uz[np.argmin(abs(radii - (rim - state.edge_blend)))]) > 0  # full u inside the blend
    assert np.max(np.abs(np.diff(uz))) < 0.01 * state.indentation  # continuous
    assert edge_weight(np.array([0.0, rim - state.edge_blend, rim]), state.block_radius, state.edge_blend) == pytest.approx([1, 1, 0])


def test_a_catheter_lying_flat_is_pushed_straight_down():
    """At 90° the axis is horizontal, so the axis push cannot load the tissue: the catheter is
    pushed straight down, onto its side, and the controlled resultant meets the target."""
    state, log = controlled("magnitude", angle=90.0)
    assert state.push_direction == pytest.approx((0.0, 0.0, -1.0))
    assert state.force_g == pytest.approx(10.0, rel=1e-4)
    assert 0 < state.indentation < controlled("magnitude")[0].indentation  # a cylinder's side: a line contact
    assert not any("falling back to the secant" in line for line in log)
