"""Tests of the three-state cell-death models and their exponential integrator."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from rfasim.physics.celldeath import (
    ALIVE,
    DEAD,
    VULNERABLE,
    ArrheniusThreeState,
    ONeillThreeState,
    advance,
    generator_exponential,
    half_kill_temperature,
    node_substeps,
    rate_matrix_from_rates,
    replay,
    step_state,
    substeps_for,
)

PER_MS_TO_PER_S = 1000.0
BODY_TEMPERATURE_C = 37.0

# Reference three-state Arrhenius parameters; published prefactors are per ms.
ARRHENIUS = ArrheniusThreeState(
    a1_low=8.87e70 * PER_MS_TO_PER_S,
    e1_low=467.6e3,
    a1_high=3.56e19 * PER_MS_TO_PER_S,
    e1_high=144.7e3,
    switch_temperature_c=55.0,
    a2=5.35e8 * PER_MS_TO_PER_S,
    e2=85.9e3,
    a3=1.6e12 * PER_MS_TO_PER_S,
    e3=105.1e3,
    gas_constant=8.314462618,
)
# O'Neill et al. (2011).
ONEILL = ONeillThreeState(kf_bar=3.33e-3, kb=7.77e-3, t_k=40.5, body_temperature_c=BODY_TEMPERATURE_C)
MODELS = [ARRHENIUS, ONEILL]
MODEL_IDS = [model.name for model in MODELS]


def run_profile(model, temperatures: np.ndarray, dt: float, substeps: int) -> np.ndarray:
    """States at every step time for step temperatures ``temperatures`` (steps+1, n)."""
    state = model.initial_state(temperatures.shape[1])
    history = [state]
    for t_start, t_end in zip(temperatures[:-1], temperatures[1:]):
        state = advance(model, state, t_start, t_end, dt, substeps)
        history.append(state)
    return np.array(history)


# ---------------------------------------------------------------------------
# Independent reference right-hand sides, written from the model equations.


def arrhenius_rate(prefactor: float, energy: float, temperature_c: float) -> float:
    return prefactor * math.exp(-energy / (ARRHENIUS.gas_constant * (temperature_c + 273.15)))


def arrhenius_rhs(temperature_c: float, y: np.ndarray) -> np.ndarray:
    p = ARRHENIUS
    if temperature_c <= p.switch_temperature_c:
        k1 = arrhenius_rate(p.a1_low, p.e1_low, temperature_c)
    else:
        k1 = arrhenius_rate(p.a1_high, p.e1_high, temperature_c)
    k2 = arrhenius_rate(p.a2, p.e2, temperature_c)
    k3 = arrhenius_rate(p.a3, p.e3, temperature_c)
    alive, vulnerable, _ = y
    return np.array(
        [
            -k1 * alive + k2 * vulnerable,
            k1 * alive - k2 * vulnerable - k3 * vulnerable,
            k3 * vulnerable,
        ]
    )


def oneill_rhs(temperature_c: float, y: np.ndarray) -> np.ndarray:
    alive, vulnerable, _ = y
    kf = ONEILL.kf_bar * math.exp(temperature_c / ONEILL.t_k) * (1.0 - alive)
    kb = ONEILL.kb
    return np.array(
        [
            -kf * alive + kb * vulnerable,
            kf * alive - kb * vulnerable - kf * vulnerable,
            kf * vulnerable,
        ]
    )


REFERENCE_RHS = {ARRHENIUS.name: arrhenius_rhs, ONEILL.name: oneill_rhs}


def reference_profile(model, temperatures: np.ndarray, dt: float) -> np.ndarray:
    """solve_ivp solution at the step times, T piecewise linear between them.

    Each step interval is integrated separately so that the solver never
    steps across a kink of T(t).
    """
    rhs = REFERENCE_RHS[model.name]
    n_nodes = temperatures.shape[1]
    state = model.initial_state(n_nodes)
    history = [state]
    for t_start, t_end in zip(temperatures[:-1], temperatures[1:]):

        def all_nodes_rhs(time: float, flat: np.ndarray, t_start=t_start, t_end=t_end) -> np.ndarray:
            temperature = t_start + (t_end - t_start) * time / dt
            y = flat.reshape(n_nodes, 3)
            return np.concatenate([rhs(temperature[i], y[i]) for i in range(n_nodes)])

        solution = solve_ivp(
            all_nodes_rhs, (0.0, dt), state.ravel(), method="LSODA", rtol=1e-10, atol=1e-12
        )
        assert solution.success
        state = solution.y[:, -1].reshape(n_nodes, 3)
        history.append(state)
    return np.array(history)


def ramp_and_decay_c(time_s: np.ndarray) -> np.ndarray:
    """37 °C ramped linearly to 80 °C over 30 s, then decaying back towards 37 °C."""
    peak_c, ramp_s, decay_time_s = 80.0, 30.0, 15.0
    ramp = BODY_TEMPERATURE_C + (peak_c - BODY_TEMPERATURE_C) * time_s / ramp_s
    decay = BODY_TEMPERATURE_C + (peak_c - BODY_TEMPERATURE_C) * np.exp(-(time_s - ramp_s) / decay_time_s)
    return np.where(time_s <= ramp_s, ramp, decay)


def oscillating_about_switch_c(time_s: np.ndarray) -> np.ndarray:
    """52 ± 5 °C with a 10 s period: crosses the 55 °C switch twice per period."""
    return 52.0 + 5.0 * np.sin(2.0 * np.pi * time_s / 10.0)


# ---------------------------------------------------------------------------
# Closed-form matrix exponential.


def test_generator_exponential_matches_scipy_expm():
    rng = np.random.default_rng(12345)
    n = 400
    p, q, r = 10.0 ** rng.uniform(-12.0, 3.0, size=(3, n))
    step = 10.0 ** rng.uniform(-3.0, 1.0, size=n)
    rates = rate_matrix_from_rates(p, q, r) * step[:, None, None]
    # Degenerate and edge cases: zero matrix, a Jordan block (q = 0, r = p),
    # a nearly coincident pair of eigenvalues, no recovery, no death.
    special = rate_matrix_from_rates(
        np.array([0.0, 2.0, 2.0, 1.0, 3.0]),
        np.array([0.0, 0.0, 1e-9, 0.0, 2.0]),
        np.array([0.0, 2.0, 2.0, 5.0, 0.0]),
    )
    stack = np.concatenate([rates, special])
    closed_form = generator_exponential(stack)
    norms = np.abs(stack).max(axis=(1, 2))
    error = np.abs(closed_form - expm(stack)).max(axis=(1, 2))
    assert np.all(error <= 1e-14 * (1.0 + norms))


def test_generator_exponential_jordan_block_by_hand():
    # q = 0, r = p: B = [[-p, 0], [p, -p]], exp(B) = e^{-p} [[1, 0], [p, 1]].
    p = 2.0
    exponential = generator_exponential(rate_matrix_from_rates(np.array([p]), np.array([0.0]), np.array([p])))[0]
    decay = math.exp(-p)
    expected = np.array(
        [
            [decay, 0.0, 0.0],
            [p * decay, decay, 0.0],
            [1.0 - decay - p * decay, 1.0 - decay, 1.0],
        ]
    )
    np.testing.assert_allclose(exponential, expected, rtol=0.0, atol=1e-15)


@pytest.mark.parametrize(
    "corrupt",
    [
        lambda m: m.__setitem__((0, DEAD, DEAD), -1.0),  # dead state not absorbing
        lambda m: m.__setitem__((0, ALIVE, VULNERABLE), -0.5),  # negative off-diagonal rate
        lambda m: m.__setitem__((0, ALIVE, ALIVE), -2.0),  # column does not sum to zero
        lambda m: m.__setitem__((0, ALIVE, ALIVE), np.nan),
    ],
)
def test_generator_exponential_rejects_invalid_matrices(corrupt):
    matrix = rate_matrix_from_rates(np.array([1.0]), np.array([0.5]), np.array([0.25]))
    corrupt(matrix)
    with pytest.raises(ValueError):
        generator_exponential(matrix)


# ---------------------------------------------------------------------------
# Rates and initial states.


def test_arrhenius_rates_at_55c_by_hand():
    # k = A exp(-E / (R (55 + 273.15))), e.g. k1_low = exp(ln 8.87e73 - 467600 / 2728.41).
    at_switch = np.array([55.0])
    k1, k2, k3 = (float(k[0]) for k in ARRHENIUS.rates(at_switch))
    assert k1 == pytest.approx(0.329006, rel=1e-5)
    assert k2 == pytest.approx(0.0113535, rel=1e-5)
    assert k3 == pytest.approx(0.0298344, rel=1e-5)


def test_forward_offset_shifts_k1_and_its_switch_only():
    # offset 3 K: k1 at 52 °C is k1 at 55 °C (0.329006 1/s, hand value above); k2 and k3 stay the
    # 52 °C ones; at 52.5 °C the high branch applies: A1_high exp(-E1_high / (R (55.5 + 273.15)))
    shifted = dataclasses.replace(ARRHENIUS, forward_temperature_offset_c=3.0)
    k1, k2, k3 = (float(k[0]) for k in shifted.rates(np.array([52.0])))
    assert k1 == pytest.approx(0.329006, rel=1e-5)
    _, k2_plain, k3_plain = (float(k[0]) for k in ARRHENIUS.rates(np.array([52.0])))
    assert (k2, k3) == (k2_plain, k3_plain)
    k1_high = 3.56e22 * math.exp(-144.7e3 / (8.314462618 * (55.5 + 273.15)))
    assert float(shifted.rates(np.array([52.5]))[0][0]) == pytest.approx(k1_high, rel=1e-12)


def test_k1_continuous_at_switch_within_one_percent():
    switch = ARRHENIUS.switch_temperature_c
    just_above = np.nextafter(switch, np.inf)
    k1_low = ARRHENIUS.rates(np.array([switch]))[0][0]
    k1_high = ARRHENIUS.rates(np.array([just_above]))[0][0]
    assert abs(k1_high - k1_low) / k1_low < 0.01


def test_initial_states():
    np.testing.assert_array_equal(ARRHENIUS.initial_state(4), np.tile([1.0, 0.0, 0.0], (4, 1)))
    # A0 = 7.77e-3 / (3.33e-3 exp(37 / 40.5)) = 7.77e-3 / 8.3024e-3 = 0.93588.
    oneill_start = ONEILL.initial_state(3)
    np.testing.assert_allclose(oneill_start[:, ALIVE], 0.93588, rtol=1e-4)
    np.testing.assert_allclose(oneill_start.sum(axis=1), 1.0, rtol=0.0, atol=1e-15)
    assert np.all(oneill_start[:, DEAD] == 0.0)
    # Quasi-equilibrium: dA/dt = 0 at body temperature.
    derivative = oneill_rhs(BODY_TEMPERATURE_C, oneill_start[0])
    assert abs(derivative[ALIVE]) < 1e-15
    cold_body = ONeillThreeState(kf_bar=3.33e-3, kb=7.77e-3, t_k=40.5, body_temperature_c=0.0)
    np.testing.assert_array_equal(cold_body.initial_state(1), [[1.0, 0.0, 0.0]])


def test_rate_matrix_columns_sum_to_zero():
    temperatures = np.linspace(20.0, 120.0, 11)
    for model in MODELS:
        matrix = model.rate_matrix(temperatures, model.initial_state(temperatures.size))
        column_scale = np.abs(matrix).sum(axis=1)
        assert np.all(np.abs(matrix.sum(axis=1)) <= 1e-15 * column_scale)


# ---------------------------------------------------------------------------
# Substeps and integrator interface.


@pytest.mark.parametrize(
    ("dt", "max_substep", "expected"),
    [(0.25, 0.05, 5), (1.0, 0.05, 20), (0.26, 0.05, 6), (0.01, 0.05, 1), (0.0, 0.05, 1)],
)
def test_substeps_for(dt, max_substep, expected):
    assert substeps_for(dt, max_substep) == expected


def test_node_substeps_follow_the_hot_end_rate_by_hand():
    # dt = 4 s, max_substep 0.05 s: at most 80 substeps; κ = 0.01
    temperatures = np.array([37.0, 45.0, 62.0, 100.0])
    start, end = temperatures, temperatures - 2.0  # cooling: the start is the hot end
    state = ARRHENIUS.initial_state(4)
    k1, k2, k3 = ARRHENIUS.rates(temperatures)
    outflow = np.maximum(k1, k2 + k3)
    wanted = np.clip(np.ceil(4.0 * outflow / 0.01), 1, 80)
    expected = np.minimum(2 ** np.ceil(np.log2(wanted)), 80)
    counts = node_substeps(ARRHENIUS, state, start, end, 4.0, 0.05, 0.01)
    np.testing.assert_array_equal(counts, expected)
    assert counts[0] <= 4 < counts[1] < counts[2] == counts[3] == 80  # body temperature: a few; 62 °C: capped
    np.testing.assert_array_equal(node_substeps(ARRHENIUS, state, end, start, 4.0, 0.05, 0.01), counts)  # heating
    np.testing.assert_array_equal(node_substeps(ARRHENIUS, state, start, end, 4.0, 0.05, 0.0), 80)


@pytest.mark.parametrize("model", MODELS, ids=MODEL_IDS)
def test_rate_adapted_substeps_keep_every_state_within_1e_4_of_the_fixed_ones(model):
    """Heating for 30 s to 40-105 °C and cooling over 900 s in the protocol's growing steps (1 s,
    4 s, up to 20 s), 200 nodes: the state of every node stays within 1e-4 of the fixed
    0.05 s substeps while the nodes take together at least 5x fewer substeps."""
    steps = np.concatenate([np.full(30, 1.0), np.full(15, 4.0), np.minimum(4.0 * 1.25 ** np.arange(1, 60), 20.0)])
    times = np.concatenate([[0.0], np.cumsum(steps)])
    times = times[times <= 930.0]
    rng = np.random.default_rng(7)
    peak = 40.0 + 65.0 * rng.random(200)
    decay = 5.0 + 40.0 * rng.random(200)
    shape = np.where(times[:, None] <= 30.0, np.sqrt(times[:, None] / 30.0), np.exp(-(times[:, None] - 30.0) / decay))
    temperatures = BODY_TEMPERATURE_C + (peak - BODY_TEMPERATURE_C) * shape
    fixed = replay(model, times, temperatures, 0.05)
    adapted = replay(model, times, temperatures, 0.05, max_rate_step=0.01)
    assert np.abs(adapted - fixed).max() <= 1e-4
    assert np.ptp(fixed[:, DEAD]) > 0.4  # the history damages some nodes far more than others
    state, adapted_work, fixed_work = model.initial_state(200), 0, 0
    for k, dt in enumerate(np.diff(times)):
        adapted_work += node_substeps(model, state, temperatures[k], temperatures[k + 1], dt, 0.05, 0.01).sum()
        fixed_work += 200 * substeps_for(dt, 0.05)
        state = step_state(model, state, temperatures[k], temperatures[k + 1], dt, 0.05, 0.01)
    np.testing.assert_array_equal(state, adapted)
    assert adapted_work * 5 <= fixed_work


def test_advance_returns_new_array_and_validates_shapes():
    state = ONEILL.initial_state(2)
    original = state.copy()
    temperature = np.array([60.0, 70.0])
    advanced = advance(ONEILL, state, temperature, temperature, 1.0, 4)
    np.testing.assert_array_equal(state, original)
    assert advanced.shape == (2, 3)
    np.testing.assert_allclose(advance(ONEILL, state, temperature, temperature, 0.0, 1), state, atol=1e-15)
    with pytest.raises(ValueError):
        advance(ONEILL, state, temperature[:1], temperature, 1.0, 1)
    with pytest.raises(ValueError):
        advance(ONEILL, state, temperature, temperature, 1.0, 0)


def test_replay_is_the_stepwise_advance_of_a_recorded_history():
    times = np.array([0.0, 1.0, 3.0, 13.0])
    temperatures = np.array([[37.0, 37.0], [50.0, 60.0], [70.0, 55.0], [40.0, 38.0]])
    state = ARRHENIUS.initial_state(2)
    for k, dt in enumerate(np.diff(times)):
        state = advance(ARRHENIUS, state, temperatures[k], temperatures[k + 1], dt, substeps_for(dt, 0.05))
    np.testing.assert_array_equal(replay(ARRHENIUS, times, temperatures, 0.05), state)
    with pytest.raises(ValueError, match="decrease"):
        replay(ARRHENIUS, times[::-1], temperatures, 0.05)
    with pytest.raises(ValueError, match="need times"):
        replay(ARRHENIUS, times[:-1], temperatures, 0.05)


def test_a_larger_forward_offset_kills_more_at_every_node():
    # heating to 45-65 °C for 20 s and cooling back: k1 grows with the offset, so V and then D do
    times = np.linspace(0.0, 60.0, 31)
    peak = np.linspace(45.0, 65.0, 5)
    temperatures = 37.0 + np.outer(np.where(times <= 20.0, times / 20.0, np.exp(-(times - 20.0) / 10.0)), peak - 37.0)
    dead = [replay(dataclasses.replace(ARRHENIUS, forward_temperature_offset_c=offset), times, temperatures, 0.05)[:, DEAD]
            for offset in (-2.0, 0.0, 2.0, 4.0)]
    assert np.all(np.diff(dead, axis=0) > 0.0)


# ---------------------------------------------------------------------------
# Physics checks.


def test_arrhenius_plausibility_at_55c_and_45c():
    # Hand check: at 55 °C k1 = 0.329, k2 = 0.0114, k3 = 0.0298 /s, so A ≈ 0.017
    # after 30 s; at 45 °C k1 = 1.51e-3 /s, A ≈ exp(-0.045) ≈ 0.958.
    dt, duration = 1.0, 30.0
    steps = int(duration / dt)
    temperatures = np.tile([55.0, 45.0], (steps + 1, 1))
    final = run_profile(ARRHENIUS, temperatures, dt, substeps_for(dt, 0.05))[-1]
    assert final[0, ALIVE] < 0.5
    assert final[1, ALIVE] > 0.9


@pytest.mark.parametrize("temperature_c", [40.0, 55.0, 60.0, 80.0, 100.0])
def test_arrhenius_constant_temperature_matches_eigendecomposition(temperature_c):
    k1, k2, k3 = (float(k[0]) for k in ARRHENIUS.rates(np.array([temperature_c])))
    matrix = np.array([[-k1, k2, 0.0], [k1, -k2 - k3, 0.0], [0.0, k3, 0.0]])
    eigenvalues, eigenvectors = np.linalg.eig(matrix)
    initial = np.array([1.0, 0.0, 0.0])
    coefficients = np.linalg.solve(eigenvectors, initial)
    dt, steps = 2.0, 10
    state = ARRHENIUS.initial_state(1)
    temperature = np.array([temperature_c])
    for step in range(1, steps + 1):
        state = advance(ARRHENIUS, state, temperature, temperature, dt, substeps=1)
        exact = (eigenvectors @ (coefficients * np.exp(eigenvalues * step * dt))).real
        np.testing.assert_allclose(state[0], exact, rtol=0.0, atol=1e-10)


@pytest.mark.parametrize("dt", [0.25, 1.0])
@pytest.mark.parametrize("model", MODELS, ids=MODEL_IDS)
def test_matches_solve_ivp_on_prescribed_profiles(model, dt):
    duration = 90.0
    times = np.arange(0.0, duration + dt / 2, dt)
    temperatures = np.column_stack([ramp_and_decay_c(times), oscillating_about_switch_c(times)])
    integrated = run_profile(model, temperatures, dt, substeps_for(dt, 0.05))
    reference = reference_profile(model, temperatures, dt)
    error = np.abs(integrated - reference).max()
    assert error < 1e-4
    # The O'Neill model changes the state far less than the Arrhenius model
    # over these profiles: also require the error to be small relative to
    # the change of state, so that the comparison is not trivial.
    largest_change = np.abs(reference[-1] - reference[0]).max()
    assert largest_change > 0.01
    assert error < 1e-3 * largest_change


@pytest.mark.parametrize("model", MODELS, ids=MODEL_IDS)
def test_hotter_constant_temperature_gives_more_damage(model):
    temperatures_c = np.array([40.0, 45.0, 50.0, 54.0, 55.0, 56.0, 60.0, 70.0, 80.0])
    dt, steps = 1.0, 60
    held = np.tile(temperatures_c, (steps + 1, 1))
    damage = run_profile(model, held, dt, substeps_for(dt, 0.1))[-1, :, DEAD]
    assert np.all(np.diff(damage) > 0.0)


@settings(max_examples=40, deadline=None)
@given(
    model_index=st.integers(0, len(MODELS) - 1),
    temperatures=st.integers(1, 12).flatmap(
        lambda steps: arrays(
            float,
            (steps + 1, 3),
            elements=st.floats(20.0, 120.0, allow_nan=False, allow_infinity=False),
        )
    ),
    dt=st.floats(0.01, 5.0),
)
def test_conservation_bounds_and_monotone_damage(model_index, temperatures, dt):
    model = MODELS[model_index]
    history = run_profile(model, temperatures, dt, substeps_for(dt, 0.5))
    np.testing.assert_allclose(history.sum(axis=2), 1.0, rtol=0.0, atol=1e-12)
    assert np.all(history >= 0.0)
    assert np.all(history <= 1.0)
    assert np.all(np.diff(history[:, :, DEAD], axis=0) >= -1e-15)


def test_second_order_convergence_in_substeps():
    # One 4 s step with T rising linearly 50 -> 90 °C: halving the substep
    # should cut the error about fourfold for the exponential midpoint rule.
    dt = 4.0
    temperatures = np.array([[50.0], [90.0]])
    errors = []
    for model in MODELS:
        reference = reference_profile(model, temperatures, dt)[-1]
        model_errors = [
            np.abs(run_profile(model, temperatures, dt, substeps)[-1] - reference).max()
            for substeps in (4, 8, 16)
        ]
        errors.append(model_errors)
    for coarse, medium, fine in errors:
        assert 3.0 < coarse / medium < 5.0
        assert 3.0 < medium / fine < 5.0


def test_vulnerable_column_is_used():
    # Sanity check of the column convention: with V only, the Arrhenius
    # model moves mass to D at rate k3 and to A at rate k2.
    temperature = np.array([60.0])
    k1, k2, k3 = (float(k[0]) for k in ARRHENIUS.rates(temperature))
    state = np.array([[0.0, 1.0, 0.0]])
    short = 1e-4
    advanced = advance(ARRHENIUS, state, temperature, temperature, short, 1)
    np.testing.assert_allclose(advanced[0, ALIVE], k2 * short, rtol=1e-3)
    np.testing.assert_allclose(advanced[0, DEAD], k3 * short, rtol=1e-3)
    np.testing.assert_allclose(advanced[0, VULNERABLE], 1.0 - (k2 + k3) * short, rtol=1e-6)


def test_half_kill_temperature_leaves_half_the_cells_dead_by_an_independent_integration():
    """30 s at T½, 900 s at 37 °C: D = 0.5 by solve_ivp (the 0.01 s ramps of the replay moved
    aside), and a larger forward offset kills half at a lower temperature."""
    t_half = half_kill_temperature(ARRHENIUS, BODY_TEMPERATURE_C)
    state = ARRHENIUS.initial_state(1)[0]
    for temperature, duration in ((t_half, 30.0), (BODY_TEMPERATURE_C, 900.0)):
        solution = solve_ivp(lambda _, y, temperature=temperature: arrhenius_rhs(temperature, y), (0.0, duration), state,
                             method="LSODA", rtol=1e-10, atol=1e-12)
        state = solution.y[:, -1]
    assert state[DEAD] == pytest.approx(0.5, abs=2e-3)
    assert 45.0 < t_half < 60.0
    assert half_kill_temperature(dataclasses.replace(ARRHENIUS, forward_temperature_offset_c=4.0), BODY_TEMPERATURE_C) < t_half - 2.0
