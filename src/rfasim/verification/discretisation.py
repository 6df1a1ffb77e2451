"""Discretisation studies of the lesion: D, W, V of one case at several time steps.

The stages before the electro-thermal one (contact, deformed mesh, flow) do not depend on the
protocol's time steps, so they run once (:func:`rfasim.pipeline.configure`) and each level only
reruns the electro-thermal transient and the lesion measurement. Levels scale both protocol
steps (RF and relaxation) by the same factor. With three levels refined by a constant ratio r,
the observed order is p = log(|q₁ − q₂| / |q₂ − q₃|) / log r and the Richardson estimate of the
error left at the middle level is |q₂ − q₃| · r^p / (r^p − 1) (Roache 1998, §5.4).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import ngsolve as ng

from rfasim.config.schema import Scenario
from rfasim.pipeline import StageLog, configure, run_scenario

LESION_QUANTITIES = ("depth_mm", "width_mm", "volume_mm3")


@dataclass(frozen=True)
class Level:
    """One time-step level's lesion and cost."""

    time_step_rf_s: float
    time_step_relaxation_s: float
    depth_mm: float
    width_mm: float
    volume_mm3: float
    wall_time_s: float  # the level's setup, electro-thermal stage and lesion [s]


def with_time_steps(scenario: Scenario, factor: float) -> Scenario:
    """``scenario`` with both protocol time steps multiplied by ``factor``."""
    p = scenario.protocol
    protocol = p.model_copy(update={
        "time_step_rf_s": p.time_step_rf_s * factor, "time_step_relaxation_s": p.time_step_relaxation_s * factor,
    })
    return scenario.model_copy(update={"protocol": protocol})


def time_step_levels(scenario: Scenario, factors: tuple[float, ...], threads: int | None = None) -> list[Level]:
    """The lesion of ``scenario`` with its time steps scaled by each of ``factors`` (``threads``:
    NGSolve threads, None keeps the current count)."""
    if threads is not None:
        ng.SetNumThreads(threads)
    with ng.TaskManager():
        configuration = configure(scenario, StageLog())
    levels = []
    for factor in factors:
        variant = with_time_steps(scenario, factor)
        start = time.perf_counter()
        run = run_scenario(variant, threads=threads, configuration=configuration)
        damage = run.lesion.damage.to_mm()
        levels.append(Level(
            variant.protocol.time_step_rf_s, variant.protocol.time_step_relaxation_s,
            *(damage[name] for name in LESION_QUANTITIES), time.perf_counter() - start,
        ))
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
