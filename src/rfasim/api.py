"""The Python API: what ``rfasim run`` does, for scripts and notebooks.

    import rfasim
    scenario = rfasim.load_scenario("my.toml", {"placement": {"angle_deg": 30}})
    result = rfasim.run(scenario, out="results/tilted")   # out=None: nothing written
    result.metrics["depth_mm"], result.timeseries[-1]["impedance_ohm"]

Inputs are in the scenario's user units (mm, °C, g, mL/min), like the TOML files; the metrics
are summary.json's. Several protocols on one placement share the stages before the
electro-thermal one: ``prepared = rfasim.prepare(scenario, *other_protocols)``, then
``rfasim.run(other_protocol, prepared=prepared)`` for scenarios that differ only in
``[protocol]`` (examples/protocol_comparison.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import ngsolve as ng

from rfasim import config
from rfasim.config import Scenario
from rfasim.pipeline import Configuration, RunResult, StageLog, configure, irrigation_phases, run_scenario
from rfasim.threads import thread_count

__all__ = ["Result", "load_scenario", "prepare", "run"]


@dataclass
class Result:
    """One simulated ablation: ``metrics`` (summary.json's numbers), the per-step
    ``timeseries`` (timeseries.csv's rows), the fields at RF off and at the end, and the
    pipeline's whole ``run`` (every stage's artefacts); ``out``: where it was written, if it was."""

    metrics: dict
    run: RunResult
    out: Path | None = None

    @property
    def timeseries(self) -> list[dict[str, float]]:
        from rfasim.report.summary import timeseries_rows

        return timeseries_rows(self.run)

    @property
    def temperature_at_rf_off(self) -> ng.GridFunction:
        """T [°C] on ``mesh`` when the RF stops."""
        return self.run.electrothermal.rf_off.temperature

    @property
    def temperature_final(self) -> ng.GridFunction:
        return self.run.electrothermal.final.temperature

    @property
    def mesh(self) -> ng.Mesh:
        return self.run.mesh


def load_scenario(path: str | Path | None = None, overrides: dict | None = None) -> Scenario:
    """The scenario of a TOML file (None: the defaults) with ``overrides`` (nested tables, as in
    the file) on top; raises ConfigError with the first problem in one line."""
    return config.load_scenario(None if path is None else Path(path), overrides)


def prepare(scenario: Scenario, *others: Scenario, threads: int | None = None) -> Configuration:
    """The stages before the electro-thermal one (contact, deformed mesh, flow) of ``scenario``, to
    be shared by runs whose scenarios differ from it only in ``[protocol]``: pass those as
    ``others`` where their irrigation rates differ, so that a flow field is solved for every rate
    that any of them meets."""
    rates: list[float] = []
    for each in (scenario, *others):
        rates += [rate for rate in irrigation_phases(each) if rate not in rates]
    ng.SetNumThreads(thread_count(threads))
    with ng.TaskManager():
        return configure(scenario, StageLog(), rates=rates)


def run(scenario: Scenario | str | Path | None = None, out: str | Path | None = None, threads: int | None = None,
        prepared: Configuration | None = None, on_step: Callable[[float, float], None] | None = None) -> Result:
    """Run every stage of ``scenario`` (a Scenario, a TOML path, or None for the defaults) and,
    with ``out``, write the outputs of ``rfasim run`` there (replaced atomically). ``on_step(t,
    t_end)`` is called after every time step. Raises ConfigError for a bad scenario and the
    pipeline's stage failures (SolverDivergence, …) instead of returning a lesion of bad fields."""
    from rfasim.report.summary import summary
    from rfasim.report.writer import write_run

    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    result = run_scenario(scenario, on_step, threads=thread_count(threads), configuration=prepared)
    if out is None:
        return Result(summary(result), result)
    return Result(write_run(result, Path(out)), result, Path(out).absolute())
