"""Discretisation studies of the lesion: D, W, V of one case at several time steps or mesh sizes.

Time steps: the stages before the electro-thermal one (contact, deformed mesh, flow) do not
depend on the protocol's time steps, so they run once (:func:`rfasim.pipeline.configure`) and
each level only reruns the electro-thermal transient and the lesion measurement. Levels scale
both protocol steps (RF and relaxation) by the same factor.
Mesh: each level runs the whole pipeline with every mesh size of the resolution preset scaled by
the level's factor (``mesh.size_factor``; contact patch, electrode, lesion zone, far field), and
R recalibrated on the calibration case's mesh of that level (10 g / 0°: the paper tunes R there on
its model and keeps it for every scenario). With three levels refined by a constant ratio r,
the observed order is p = log(|q₁ − q₂| / |q₂ − q₃|) / log r and the Richardson estimate of the
error left at the middle level is |q₂ − q₃| · r^p / (r^p − 1) (Roache 1998, §5.4).
The acceptance is Roache's grid-convergence index of the middle level,
GCI = F_s |q₂ − q₃| r^p / ((r^p − 1) |q₂|) with the safety factor F_s = 1.25 of a three-level
study, and only where that estimate can be trusted: the triple converges monotonically
(0 < (q₂ − q₃)/(q₁ − q₂) < 1) and the observed order lies within a band around the formal order of
the scheme (Roache 1998, §5.6; ASME V&V 20-2009 §2.4); otherwise there is no GCI and the check fails.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

import ngsolve as ng

from rfasim.config.schema import Scenario
from rfasim.pipeline import StageLog, configure, run_scenario

LESION_QUANTITIES = ("depth_mm", "width_mm", "volume_mm3")


@dataclass(frozen=True)
class Level:
    """One level's lesion and cost."""

    factor: float  # on the default time steps or mesh sizes
    depth_mm: float
    width_mm: float
    volume_mm3: float
    wall_time_s: float  # the level's stages that were rerun [s]
    elements: int
    #: the first irrigation phase's steps of flow.time_step_s and whether its window settled
    #: (summary.json's flow_phases; 0 and NaN without flow)
    flow_steps: int = 0
    flow_settled: float = float("nan")


def _level(factor: float, run, start: float, on_level: Callable[[Level], None] | None = None) -> Level:
    """The :class:`Level` of ``run``, timed from ``start`` (perf_counter), handed to ``on_level`` if given."""
    damage = run.lesion.damage.to_mm()
    flow = next(iter(run.flow.values())).diagnostics if run.flow else {}
    level = Level(factor, *(damage[name] for name in LESION_QUANTITIES), time.perf_counter() - start, run.mesh.ne,
                  int(flow.get("steps", 0)), float(flow.get("settled", float("nan"))))
    if on_level is not None:
        on_level(level)
    return level


def with_time_steps(scenario: Scenario, factor: float) -> Scenario:
    """``scenario`` with every protocol time step (RF, relaxation, its longest) multiplied by
    ``factor`` and the relaxation steps' growth raised to ``factor``: the step as a function of
    time, dt(t) with d(ln dt)/dt = ln g / dt, is then scaled by ``factor`` everywhere."""
    p = scenario.protocol
    protocol = p.model_copy(update={
        name: getattr(p, name) * factor for name in ("time_step_rf_s", "time_step_relaxation_s", "time_step_relaxation_max_s")
    } | {"relaxation_step_growth": p.relaxation_step_growth**factor})
    return scenario.model_copy(update={"protocol": protocol})


def time_step_levels(scenario: Scenario, factors: tuple[float, ...], threads: int | None = None,
                     on_level: Callable[[Level], None] | None = None) -> list[Level]:
    """The lesion of ``scenario`` with its time steps scaled by each of ``factors`` (``threads``:
    NGSolve threads, None keeps the current count; ``on_level``: called with each level when done)."""
    if threads is not None:
        ng.SetNumThreads(threads)
    with ng.TaskManager():
        configuration = configure(scenario, StageLog())
    levels = []
    for factor in factors:
        variant = with_time_steps(scenario, factor)
        start = time.perf_counter()
        run = run_scenario(variant, threads=threads, configuration=configuration)
        levels.append(_level(factor, run, start, on_level))
    return levels


def with_mesh_size(scenario: Scenario, factor: float) -> Scenario:
    """``scenario`` with every mesh size of its preset multiplied by ``factor``."""
    return scenario.model_copy(update={"mesh": scenario.mesh.model_copy(update={"size_factor": scenario.mesh.size_factor * factor})})


def mesh_levels(scenario: Scenario, factors: tuple[float, ...], threads: int | None = None,
                on_level: Callable[[Level], None] | None = None) -> list[Level]:
    """The lesion of ``scenario`` on meshes with the sizes scaled by each of ``factors``, each with
    R recalibrated on the calibration case at that mesh size (the whole pipeline per level;
    ``on_level``: called with each level when done)."""
    from rfasim.physics.calibration import with_calibrated_resistance

    if threads is not None:
        ng.SetNumThreads(threads)
    levels = []
    for factor in factors:
        variant = with_mesh_size(scenario, factor)
        start = time.perf_counter()
        with ng.TaskManager():
            configuration = configure(variant, StageLog())
            variant = with_calibrated_resistance(variant, configuration.meshed.mesh)
        run = run_scenario(variant, threads=threads, configuration=configuration)
        levels.append(_level(factor, run, start, on_level))
    return levels


@dataclass(frozen=True)
class Richardson:
    """Observed order and extrapolated value of three levels, and the error left at the middle one."""

    order: float
    middle: float
    extrapolated: float

    @property
    def middle_error(self) -> float:
        return abs(self.middle - self.extrapolated)

    @property
    def middle_relative_error(self) -> float:
        return self.middle_error / abs(self.extrapolated) if self.extrapolated else math.nan


def richardson(coarse: float, middle: float, fine: float, ratio: float) -> Richardson:
    """Roache's three-level estimate for values on steps h·r², h·r, h (module docstring):
    q* = q₂ − (q₂ − q₃) r^p / (r^p − 1).

    A non-monotone or stalled triple has no order (NaN); its extrapolated value is then the
    finest level's, so the error stated for the middle one is the last difference."""
    upper, lower = coarse - middle, middle - fine
    if lower == 0 or upper / lower <= 0 or abs(upper) <= abs(lower):
        return Richardson(math.nan, middle, fine)
    order = math.log(abs(upper / lower)) / math.log(ratio)
    gain = ratio**order
    return Richardson(order, middle, middle - lower * gain / (gain - 1))


#: Roache's safety factor of a three-level convergence study (observed order)
GCI_SAFETY_FACTOR = 1.25
#: the observed order must lie within these multiples of the formal order for the GCI to count
ORDER_BAND = (0.5, 2.0)


@dataclass(frozen=True)
class GridConvergence:
    """Roache's grid-convergence index of the middle of three levels (module docstring)."""

    estimate: Richardson
    formal_order: float
    gci: float  # relative error band of the middle level; NaN where it cannot be trusted
    reason: str  # why there is no GCI ("" where there is one)


def grid_convergence_index(coarse: float, middle: float, fine: float, ratio: float, formal_order: float) -> GridConvergence:
    """GCI of ``middle`` for values on steps h·r², h·r, h of a scheme of order ``formal_order``:
    F_s |q₂ − q₃| r^p / ((r^p − 1)|q₂|), NaN unless the triple converges monotonically with an
    observed order p within ORDER_BAND × the formal order."""
    estimate = richardson(coarse, middle, fine, ratio)
    low, high = (factor * formal_order for factor in ORDER_BAND)
    if math.isnan(estimate.order):
        return GridConvergence(estimate, formal_order, math.nan, "not monotonically convergent")
    if not low <= estimate.order <= high:
        return GridConvergence(estimate, formal_order, math.nan,
                               f"observed order {estimate.order:.2f} outside [{low:g}, {high:g}]")
    gain = ratio**estimate.order
    gci = GCI_SAFETY_FACTOR * abs(middle - fine) * gain / ((gain - 1) * abs(middle))
    return GridConvergence(estimate, formal_order, gci, "")
