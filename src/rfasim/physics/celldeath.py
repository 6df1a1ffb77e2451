"""Three-state cell-death models (alive A, vulnerable V, dead D) on mesh nodes.

Every node carries a state row ``[A, V, D]`` with ``A + V + D = 1``; a field of
``n`` nodes is an array of shape ``(n, 3)``.  Both models are written as

    dy/dt = M(T, y) · y,

with a per-node 3×3 rate matrix ``M`` (shape ``(n, 3, 3)``) of the form

        ⎡ -p     q      0 ⎤
    M = ⎢  p   -(q+r)   0 ⎥ ,      p, q, r ≥ 0,
        ⎣  0     r      0 ⎦

where ``p`` is the alive → vulnerable rate, ``q`` the vulnerable → alive
(recovery) rate and ``r`` the vulnerable → dead rate.  The columns of ``M``
sum to zero, so ``A + V + D`` is conserved, and the dead state is absorbing.

:func:`advance` integrates a time step during which the temperature varies
linearly, with substeps of the exponential midpoint rule.  The matrix
exponential of this structure is evaluated in closed form
(:func:`generator_exponential`), which is exact and much faster than a batched
``scipy.linalg.expm`` on large meshes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Protocol

import numpy as np

CELSIUS_TO_KELVIN_OFFSET = 273.15
"""Add to a temperature in °C to obtain kelvin."""

ALIVE, VULNERABLE, DEAD = 0, 1, 2
"""Column indices of the state array and row/column indices of the rate matrix."""

N_STATES = 3

_ROUNDOFF_SLACK = 8.0 * np.finfo(float).eps
"""Relative tolerance on the zero column sums of a rate matrix."""


class CellDeathModel(Protocol):
    """A cell-death model ``dy/dt = M(T, y) · y`` over the states ``[A, V, D]``.

    ``rate_matrix`` must return matrices of the structure described in the
    module docstring (non-negative off-diagonal entries, zero column sums,
    absorbing dead state); :func:`generator_exponential` checks this.
    """

    name: ClassVar[str]

    def initial_state(self, n: int) -> np.ndarray:
        """State of ``n`` untreated nodes, shape ``(n, 3)``."""
        ...

    def rate_matrix(self, temperature_c: np.ndarray, state: np.ndarray) -> np.ndarray:
        """Rate matrices ``M(T, y)`` in 1/s, shape ``(n, 3, 3)``.

        ``temperature_c`` has shape ``(n,)`` (°C), ``state`` shape ``(n, 3)``.
        """
        ...


def rate_matrix_from_rates(
    alive_to_vulnerable: np.ndarray,
    vulnerable_to_alive: np.ndarray,
    vulnerable_to_dead: np.ndarray,
) -> np.ndarray:
    """Assemble ``M`` (shape ``(n, 3, 3)``) from the rates ``p, q, r`` (each ``(n,)``).

    ``M[:, i, j]`` is the rate of the flow from state ``j`` into state ``i``;
    the diagonal holds minus the total outflow of each state.
    """
    p = np.asarray(alive_to_vulnerable, dtype=float)
    q = np.asarray(vulnerable_to_alive, dtype=float)
    r = np.asarray(vulnerable_to_dead, dtype=float)
    p, q, r = np.broadcast_arrays(p, q, r)
    matrix = np.zeros(p.shape + (N_STATES, N_STATES))
    matrix[..., ALIVE, ALIVE] = -p
    matrix[..., VULNERABLE, ALIVE] = p
    matrix[..., ALIVE, VULNERABLE] = q
    matrix[..., VULNERABLE, VULNERABLE] = -(q + r)
    matrix[..., DEAD, VULNERABLE] = r
    return matrix


def _initial_state_array(n: int, alive: float) -> np.ndarray:
    """``n`` rows ``[alive, 1 - alive, 0]``."""
    if n < 0:
        raise ValueError(f"number of nodes must be non-negative, got {n}")
    state = np.zeros((n, N_STATES))
    state[:, ALIVE] = alive
    state[:, VULNERABLE] = 1.0 - alive
    return state


@dataclass(frozen=True)
class ArrheniusThreeState:
    """Three-state Arrhenius model with a temperature switch for ``k1``.

    Rates ``k_i = a_i exp(-e_i / (R T_K))`` with ``T_K = T + 273.15`` (T in °C),
    prefactors ``a_i`` in 1/s, activation energies ``e_i`` in J/mol and the
    gas constant ``R`` in J/(mol K)::

        dA/dt = -k1 A + k2 V
        dV/dt =  k1 A - k2 V - k3 V
        dD/dt =  k3 V

    ``k1`` (alive → vulnerable) uses ``(a1_low, e1_low)`` for
    ``T <= switch_temperature_c`` and ``(a1_high, e1_high)`` above it;
    ``k2`` is vulnerable → alive and ``k3`` vulnerable → dead.  The matrix
    does not depend on the state, and the initial state is ``(1, 0, 0)``.

    ``forward_temperature_offset_c`` (°C, default 0) evaluates ``k1`` — its
    switch included — at ``T + offset``: cells enter the vulnerable state as
    they would ``offset`` kelvin hotter (the one calibrated scalar of the
    ``paper-10g0`` profile, docs/calibration.md); ``k2`` and ``k3`` are unchanged.

    Published values are often given per millisecond; multiply those
    prefactors by 1000 to obtain 1/s.
    """

    a1_low: float
    e1_low: float
    a1_high: float
    e1_high: float
    switch_temperature_c: float
    a2: float
    e2: float
    a3: float
    e3: float
    gas_constant: float
    forward_temperature_offset_c: float = 0.0

    name: ClassVar[str] = "arrhenius_three_state"

    def __post_init__(self) -> None:
        for field_name in ("a1_low", "a1_high", "a2", "a3", "gas_constant"):
            if not getattr(self, field_name) > 0.0:
                raise ValueError(f"{field_name} must be positive")

    def _arrhenius(self, prefactor: float, energy: float, temperature_k: np.ndarray) -> np.ndarray:
        return prefactor * np.exp(-energy / (self.gas_constant * temperature_k))

    def rates(self, temperature_c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(k1, k2, k3)`` in 1/s at ``temperature_c`` (°C), each shaped like it."""
        temperature_c = np.asarray(temperature_c, dtype=float)
        temperature_k = temperature_c + CELSIUS_TO_KELVIN_OFFSET
        forward_c = temperature_c + self.forward_temperature_offset_c
        forward_k = forward_c + CELSIUS_TO_KELVIN_OFFSET
        k1 = np.where(
            forward_c <= self.switch_temperature_c,
            self._arrhenius(self.a1_low, self.e1_low, forward_k),
            self._arrhenius(self.a1_high, self.e1_high, forward_k),
        )
        k2 = self._arrhenius(self.a2, self.e2, temperature_k)
        k3 = self._arrhenius(self.a3, self.e3, temperature_k)
        return k1, k2, k3

    def initial_state(self, n: int) -> np.ndarray:
        """``n`` rows ``(A, V, D) = (1, 0, 0)``."""
        return _initial_state_array(n, alive=1.0)

    def rate_matrix(self, temperature_c: np.ndarray, state: np.ndarray) -> np.ndarray:
        """``M(T)`` from :meth:`rates`; the model is linear, so ``state`` is unused."""
        return rate_matrix_from_rates(*self.rates(temperature_c))


@dataclass(frozen=True)
class ONeillThreeState:
    """Three-state model of O'Neill et al. (2011) with damage-driven forward rate.

    With T in °C, ``k_f = kf_bar exp(T / t_k) (1 - A)`` and a constant ``k_b``::

        dA/dt = -k_f A + k_b V
        dV/dt =  k_f A - k_b V - k_f V
        dD/dt =  k_f V

    ``kf_bar`` and ``kb`` are in 1/s, ``t_k`` in °C.

    Initial state: since ``k_f`` vanishes at ``A = 1``, the state ``(1, 0, 0)``
    would never move.  The model starts instead from the quasi-equilibrium at
    body temperature ``Tb`` with ``D = 0`` (where ``dA/dt = 0``):
    ``A0 = kb / (kf_bar exp(Tb / t_k))``, clipped to at most 1, and
    ``V0 = 1 - A0``.
    """

    kf_bar: float
    kb: float
    t_k: float
    body_temperature_c: float

    name: ClassVar[str] = "oneill_three_state"

    def __post_init__(self) -> None:
        for field_name in ("kf_bar", "t_k"):
            if not getattr(self, field_name) > 0.0:
                raise ValueError(f"{field_name} must be positive")
        if not self.kb >= 0.0:
            raise ValueError("kb must be non-negative")

    def forward_rate(self, temperature_c: np.ndarray, state: np.ndarray) -> np.ndarray:
        """``k_f = kf_bar exp(T / t_k) (1 - A)`` in 1/s, shape ``(n,)``."""
        temperature_c = np.asarray(temperature_c, dtype=float)
        alive = np.asarray(state, dtype=float)[..., ALIVE]
        return self.kf_bar * np.exp(temperature_c / self.t_k) * (1.0 - alive)

    def initial_alive_fraction(self) -> float:
        """``A0 = min(1, kb / (kf_bar exp(Tb / t_k)))``."""
        return min(1.0, self.kb / (self.kf_bar * math.exp(self.body_temperature_c / self.t_k)))

    def initial_state(self, n: int) -> np.ndarray:
        """``n`` rows ``(A0, 1 - A0, 0)``, see the class docstring."""
        return _initial_state_array(n, alive=self.initial_alive_fraction())

    def rate_matrix(self, temperature_c: np.ndarray, state: np.ndarray) -> np.ndarray:
        """``M(T, y)`` with ``p = r = k_f`` and ``q = k_b``."""
        forward = self.forward_rate(temperature_c, state)
        return rate_matrix_from_rates(forward, np.full_like(forward, self.kb), forward)


def _check_rate_matrix(matrix: np.ndarray) -> None:
    """Raise ``ValueError`` unless ``matrix`` has the structure of the module docstring."""
    if matrix.ndim != 3 or matrix.shape[1:] != (N_STATES, N_STATES):
        raise ValueError(f"rate matrices must have shape (n, 3, 3), got {matrix.shape}")
    if not np.all(np.isfinite(matrix)):
        raise ValueError("rate matrices must be finite")
    if np.any(matrix[:, :, DEAD] != 0.0):
        raise ValueError("the dead state must be absorbing (third column zero)")
    off_diagonal = ~np.eye(N_STATES, dtype=bool)
    if np.any(matrix[:, off_diagonal] < 0.0):
        raise ValueError("off-diagonal rates must be non-negative")
    column_sums = matrix.sum(axis=1)
    if np.any(np.abs(column_sums) > _ROUNDOFF_SLACK * np.abs(matrix).sum(axis=1)):
        raise ValueError("rate matrix columns must sum to zero")


def generator_exponential(matrix: np.ndarray, check: bool = True) -> np.ndarray:
    """Closed-form ``expm(matrix)`` for a stack ``(n, 3, 3)`` of rate matrices.

    The matrices (already multiplied by the time step) must have the
    structure of the module docstring, ``[[-p, q, 0], [p, -(q+r), 0], [0, r, 0]]``;
    ``check`` verifies it (``ValueError`` otherwise), which costs about twice the
    exponential itself, so :func:`advance` checks only each step's first matrix.
    The alive/vulnerable block ``B = [[a, b], [c, d]]`` has real eigenvalues
    ``λ± = m ± s`` with ``m = (a + d)/2`` and ``s = sqrt(((a - d)/2)² + b c)``,
    and

        exp(B) = C I + S (B - m I),
        C = e^m cosh(s) = e^{λ+} (1 + e^{-2s}) / 2,
        S = e^m sinh(s)/s = e^{λ+} (1 - e^{-2s}) / (2 s)   (S → e^{λ+} as s → 0),

    written so that no intermediate over- or underflows.  The slow eigenvalue
    is taken as ``λ+ = det(B) / λ-`` with ``det(B) = p r`` rather than
    ``m + s``, which would cancel when the two rates are far apart.  Because
    the columns of the generator sum to zero, the columns of its exponential
    sum to one, which gives the dead row; the dead column is ``(0, 0, 1)``.
    """
    matrix = np.asarray(matrix, dtype=float)
    if check:
        _check_rate_matrix(matrix)
    a = matrix[:, ALIVE, ALIVE]
    b = matrix[:, ALIVE, VULNERABLE]
    c = matrix[:, VULNERABLE, ALIVE]
    d = matrix[:, VULNERABLE, VULNERABLE]
    death = matrix[:, DEAD, VULNERABLE]
    mean = 0.5 * (a + d)
    half_difference = 0.5 * (a - d)
    spread = np.hypot(half_difference, np.sqrt(b * c))
    fast_eigenvalue = mean - spread
    slow_eigenvalue = np.divide(
        c * death, fast_eigenvalue, out=np.zeros_like(c), where=fast_eigenvalue < 0.0
    )
    slow_mode_factor = np.exp(slow_eigenvalue)
    twice_spread = 2.0 * spread
    decay_ratio = np.divide(
        -np.expm1(-twice_spread),
        twice_spread,
        out=np.ones_like(twice_spread),
        where=twice_spread > 0.0,
    )
    cosh_term = slow_mode_factor * 0.5 * (1.0 + np.exp(-twice_spread))
    sinh_term = slow_mode_factor * decay_ratio

    exponential = np.zeros_like(matrix)
    exponential[:, ALIVE, ALIVE] = cosh_term + sinh_term * half_difference
    exponential[:, VULNERABLE, VULNERABLE] = cosh_term - sinh_term * half_difference
    exponential[:, ALIVE, VULNERABLE] = sinh_term * b
    exponential[:, VULNERABLE, ALIVE] = sinh_term * c
    exponential[:, DEAD, :DEAD] = (
        1.0 - exponential[:, ALIVE, :DEAD] - exponential[:, VULNERABLE, :DEAD]
    )
    exponential[:, DEAD, DEAD] = 1.0
    return exponential


def _propagate(rate_matrix: np.ndarray, duration: float, state: np.ndarray, check: bool) -> np.ndarray:
    """``expm(duration · M) y`` for every node."""
    return np.matmul(generator_exponential(duration * rate_matrix, check), state[:, :, None])[:, :, 0]


def _clip_and_normalise(state: np.ndarray) -> np.ndarray:
    """Set round-off negatives to 0 and rescale each row to sum 1."""
    state = np.clip(state, 0.0, None)
    return state / state.sum(axis=1, keepdims=True)


def substeps_for(dt: float, max_substep: float) -> int:
    """Number of substeps so that none is longer than ``max_substep``: ``max(1, ceil(dt / max_substep))``."""
    if not max_substep > 0.0:
        raise ValueError(f"max_substep must be positive, got {max_substep}")
    if not dt >= 0.0:
        raise ValueError(f"dt must be non-negative, got {dt}")
    return max(1, math.ceil(dt / max_substep))


def advance(
    model: CellDeathModel,
    state: np.ndarray,
    t_start_c: np.ndarray,
    t_end_c: np.ndarray,
    dt: float,
    substeps: int,
) -> np.ndarray:
    """Advance all nodes over a step ``dt`` (s) with temperature linear in time.

    The temperature of each node goes linearly from ``t_start_c`` to
    ``t_end_c`` (°C, shape ``(n,)``).  Each of the ``substeps`` substeps of
    length ``h = dt / substeps`` applies the exponential midpoint rule

        y_mid = expm(h/2 · M(T_mid, y)) y
        y    ← expm(h · M(T_mid, y_mid)) y

    with ``T_mid`` the linear interpolation at the substep midpoint.  The rule
    is exact for a constant, state-independent ``M`` and second order
    otherwise.  After each substep round-off negatives are set to 0 and each
    row is rescaled to sum 1.  Every node is integrated, whatever its
    temperature.  The rate matrices of the first substep are checked for the
    structure of the module docstring (:func:`generator_exponential`); the
    models build every later one the same way.  Returns a new ``(n, 3)`` array;
    ``state`` is not modified.
    """
    state = np.asarray(state, dtype=float)
    t_start_c = np.asarray(t_start_c, dtype=float)
    t_end_c = np.asarray(t_end_c, dtype=float)
    if state.ndim != 2 or state.shape[1] != N_STATES:
        raise ValueError(f"state must have shape (n, 3), got {state.shape}")
    expected_shape = (state.shape[0],)
    if t_start_c.shape != expected_shape or t_end_c.shape != expected_shape:
        raise ValueError(
            f"temperatures must have shape {expected_shape}, got {t_start_c.shape} and {t_end_c.shape}"
        )
    if not dt >= 0.0:
        raise ValueError(f"dt must be non-negative, got {dt}")
    if substeps < 1:
        raise ValueError(f"substeps must be at least 1, got {substeps}")

    substep = dt / substeps
    temperature_change = t_end_c - t_start_c
    current = state.copy()
    for index in range(substeps):
        midpoint_fraction = (index + 0.5) / substeps
        t_mid = t_start_c + midpoint_fraction * temperature_change
        check = index == 0
        predicted = _propagate(model.rate_matrix(t_mid, current), 0.5 * substep, current, check)
        current = _propagate(model.rate_matrix(t_mid, predicted), substep, current, check)
        current = _clip_and_normalise(current)
    return current


def node_substeps(
    model: CellDeathModel, state: np.ndarray, t_start_c: np.ndarray, t_end_c: np.ndarray, dt: float,
    max_substep: float, max_rate_step: float,
) -> np.ndarray:
    """Substeps of each node for a step ``dt`` (s): ``ceil(dt · λ / κ)``, rounded up to a power of
    two and at most ``substeps_for(dt, max_substep)``, at least 1.

    ``λ`` is the node's largest outflow rate ``max(p, q + r)`` (1/s) at the hotter end of the
    step with the current ``state`` (the rates of both models grow with temperature), so
    ``κ = max_rate_step`` bounds λ × substep: a node that barely reacts takes one or a few
    substeps, a hot one as many as the fixed ``max_substep`` gives. ``max_rate_step = 0``: that fixed count
    at every node. Powers of two keep the number of distinct counts, hence of vectorised
    groups in :func:`step_state`, to a few.
    """
    fixed = substeps_for(dt, max_substep)
    if not max_rate_step > 0.0:
        return np.full(len(state), fixed, dtype=np.int64)
    matrix = model.rate_matrix(np.maximum(t_start_c, t_end_c), state)
    outflow = np.max(-matrix[:, [ALIVE, VULNERABLE], [ALIVE, VULNERABLE]], axis=1)
    wanted = np.clip(np.ceil(dt * outflow / max_rate_step), 1.0, fixed)
    return np.minimum(2 ** np.ceil(np.log2(wanted)), fixed).astype(np.int64)


def step_state(
    model: CellDeathModel, state: np.ndarray, t_start_c: np.ndarray, t_end_c: np.ndarray, dt: float,
    max_substep: float, max_rate_step: float,
) -> np.ndarray:
    """One time step of every node (temperature linear from ``t_start_c`` to ``t_end_c``): the
    nodes with the same :func:`node_substeps` count are advanced together by :func:`advance`."""
    counts = node_substeps(model, state, t_start_c, t_end_c, dt, max_substep, max_rate_step)
    following = np.empty_like(np.asarray(state, dtype=float))
    for count in np.unique(counts):
        nodes = counts == count
        following[nodes] = advance(model, state[nodes], t_start_c[nodes], t_end_c[nodes], dt, int(count))
    return following


def replay(
    model: CellDeathModel, times: np.ndarray, temperatures_c: np.ndarray, max_substep: float,
    max_rate_step: float = 0.0, state: np.ndarray | None = None,
) -> np.ndarray:
    """The state after a recorded temperature history, by :func:`step_state` over each interval.

    ``times`` (s, shape ``(m + 1,)``, increasing) and ``temperatures_c`` (°C, shape
    ``(m + 1, n)``) are the nodal temperatures at the ends of the time steps, the first row at
    ``times[0]``; each interval gets the substeps of :func:`node_substeps` (``max_substep``,
    ``max_rate_step``), as the coupled loop uses.  ``state`` defaults to
    ``model.initial_state(n)``.  The cell-death models do not feed back into the temperature,
    so a history recorded once gives the lesion of any model.
    """
    times = np.asarray(times, dtype=float)
    temperatures_c = np.asarray(temperatures_c, dtype=float)
    if times.ndim != 1 or temperatures_c.ndim != 2 or temperatures_c.shape[0] != times.shape[0]:
        raise ValueError(f"need times (m+1,) and temperatures (m+1, n), got {times.shape} and {temperatures_c.shape}")
    if np.any(np.diff(times) < 0.0):
        raise ValueError("times must not decrease")
    current = model.initial_state(temperatures_c.shape[1]) if state is None else state
    for k, dt in enumerate(np.diff(times)):
        current = step_state(model, current, temperatures_c[k], temperatures_c[k + 1], float(dt), max_substep, max_rate_step)
    return current


def half_kill_temperature(model: CellDeathModel, recovery_c: float, hold_s: float = 30.0, recovery_s: float = 900.0,
                          bracket_c: tuple[float, float] = (40.0, 90.0)) -> float:
    """The temperature T [°C] at which a node held ``hold_s`` at T, then ``recovery_s`` at
    ``recovery_c`` (the body temperature, ``thermal.body_temperature_c``), ends half dead
    (D = 0.5): the onset of irreversible damage of a parameter set, to be judged against
    hyperthermia data (docs/calibration.md). The temperature changes in 0.01 s ramps; each
    interval is one step of :func:`advance`, exact where T is constant."""
    from scipy.optimize import brentq

    ramp = 0.01
    times = np.array([0.0, ramp, ramp + hold_s, 2 * ramp + hold_s, 2 * ramp + hold_s + recovery_s])

    def dead_minus_half(temperature_c: float) -> float:
        history = np.array([[recovery_c], [temperature_c], [temperature_c], [recovery_c], [recovery_c]])
        return float(replay(model, times, history, max_substep=math.inf)[0, DEAD]) - 0.5

    return float(brentq(dead_minus_half, *bracket_c, xtol=1e-4))
