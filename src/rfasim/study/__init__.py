"""The paper's parameter study (contact force × catheter tilt, Table 2, Figs. 1 and 3) on dask.distributed.

A study file is TOML::

    [study]
    forces_g = [10, 20]             # contact forces [g], ≥ 0
    angles_deg = [0, 30, 45, 60]    # tilts from the vertical [deg], 0–90
    tilt_direction = "downstream"   # optional; else [base.placement] or the scenario default

    [base]                          # a scenario table, same schema as a scenario file
    protocol.power_w = 30

Every case (one force, one angle) is the base scenario with those two placement values and
runs through :func:`rfasim.pipeline.run_scenario` and :func:`rfasim.report.writer.write_run` in
a dask task. A finished case lives in ``OUT/cases/<key>/`` where ``key`` is derived from the
sha256 of its resolved config and of the package source (:func:`case_key`); the folder appears atomically and complete, so
a rerun (or a task rescheduled after its worker died) reuses it instead of recomputing. A case
that raises is reported in the results and does not stop the others.

Study outputs in ``OUT`` (each written atomically): ``results.json``, ``results.csv``,
``table2.md`` and the panels ``fig1_electric_field.png`` and ``fig3_temperature_lesion.png``,
drawn from the xz-plane samples (``plane.npz``) that each case task stores in its folder.
"""

from rfasim.study.spec import Case, Study, StudyFile, StudyGrid, case_key, load_study, study_from_data
from rfasim.study.case import case_folder, is_complete, run_case, sample_case_plane
from rfasim.study.engine import StudyOutcome, StudyProgress, dask_client, run_study, write_outputs
from rfasim.study.tables import PUBLISHED, results_csv, table2_markdown
from rfasim.study.figures import fig1_panel, fig3_panel
from rfasim.study.cli import study_command

__all__ = [
    "Case", "Study", "StudyFile", "StudyGrid", "case_key", "load_study", "study_from_data", "case_folder", "is_complete",
    "run_case", "sample_case_plane", "StudyOutcome", "StudyProgress", "dask_client", "run_study", "write_outputs",
    "PUBLISHED", "results_csv", "table2_markdown", "fig1_panel", "fig3_panel", "study_command",
]
