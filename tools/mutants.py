"""Reintroduce, one at a time, the defects that issue 18 names, and show that a test now fails.

Each mutant is one exact-text replacement in a copy of the tracked files (``git ls-files``); the
named tests then run on that copy (its ``src`` first on PYTHONPATH, so the editable install of
this checkout is shadowed, one thread, an empty mesh cache). A mutant is *killed* when at least one
of its tests fails; a mutant whose tests all pass *survived*, which means that the test is too
weak for the defect it is meant to catch. The table goes to stdout (markdown) and, with ``--out``,
to a file with each killed mutant's first failure.

    .venv/bin/python tools/mutants.py                 # all mutants (~30 min at 1 thread)
    .venv/bin/python tools/mutants.py --only gci-order-band --only study-key
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutant:
    name: str
    weakness: str  # the item of issue 18 that the mutant reintroduces
    path: str
    old: str
    new: str
    tests: tuple[str, ...]


MUTANTS = (
    Mutant("mirror-tilt", "±tilt mirror compared in SI with abs 1e-5",
           "src/rfasim/config/schema.py",
           'return self.angle_deg if self.tilt_direction == "downstream" else -self.angle_deg',
           'return self.angle_deg if self.tilt_direction == "downstream" else -0.5 * self.angle_deg',
           ("tests/test_pipeline.py::test_opposite_tilts_give_mirror_image_lesions",)),
    Mutant("supg-source", "no convergence check of the stabilised scheme at Pe >> 1",
           "src/rfasim/physics/bioheat.py",
           "linear += (self._tau * supg_heat * (self.velocity * ng.grad(v))).Compile() * self._advected_measure(0)",
           "linear += (0.0 * self._tau * supg_heat * (self.velocity * ng.grad(v))).Compile() * self._advected_measure(0)",
           ("tests/test_bioheat.py::test_supg_and_the_residual_crosswind_term_converge_when_advection_dominates",)),
    Mutant("frozen-heat-capacity", "heat MMS linear in t: time accuracy and lagged ρc(T) untested",
           "src/rfasim/physics/bioheat.py",
           "self._rho_c = heat_capacity(self.lagged)",
           "self._rho_c = heat_capacity(ng.CF(0.0))",
           ("tests/test_bioheat.py::test_implicit_euler_with_lagged_coefficients_is_first_order_in_time",)),
    Mutant("robin-coefficient", "power/current balances are identities; no analytic electrical reference",
           "src/rfasim/physics/electrical.py",
           "return 1 / self.external_resistance * u * v, ng.ds(",
           "return 2 / self.external_resistance * u * v, ng.ds(",
           ("tests/test_spreading.py",)),
    Mutant("p1-flow-grad-div", "flow benchmark only P2, not the pipeline's stabilised P1",
           "src/rfasim/physics/flow/momentum.py",
           "tau_c = h**2 / (6 * tau_m)",
           "tau_c = h**2 / (0.6 * tau_m)",
           ("tests/test_flow.py::test_schaefer_turek_2d1_coarse",
            "tests/test_flow.py::test_the_stabilised_p1_flow_has_the_benchmark_drag")),
    Mutant("gci-order-band", "Richardson criterion accepts orders far from the formal one",
           "src/rfasim/verification/discretisation.py",
           "if not low <= estimate.order <= high:",
           "if False:",
           ("tests/test_discretisation.py",)),
    Mutant("force-magnitude", "force control at tilt checked only against its own definition",
           "src/rfasim/physics/contact.py",
           "return float(np.linalg.norm(vector))",
           "return float(vector @ self.push)",
           ("tests/test_contact.py::test_each_force_component_is_controlled_at_60deg",
            "tests/test_contact.py::test_magnitude_control_indents_less_than_push_control_at_60deg")),
    Mutant("frame-offset", "deformed mesh and reference map checked only at 10 g / 0°",
           "src/rfasim/geometry/deformed.py",
           "return np.array([contact.tip_centre[0], contact.tip_centre[1], 0.0])",
           "return np.array([0.0, contact.tip_centre[1], 0.0])",
           ("tests/test_deformed.py",)),
    Mutant("width-from-axis", "lesion metrics without an exact reference at tilt",
           "src/rfasim/lesion.py",
           "width = max_feret_diameter_2d(lp[:, :2])",
           "width = 2 * float(np.max(np.hypot(lp[:, 0], lp[:, 1])))",
           ("tests/test_lesion.py",)),
    Mutant("angle-bound", "wall-clock asserts instead of patching the stage that must not be reached",
           "src/rfasim/config/schema.py",
           '"tilt of the catheter axis from the vertical", ge=0, le=90)',
           '"tilt of the catheter axis from the vertical", ge=0, le=100)',
           ("tests/test_cli_input.py::test_bad_flag_value",)),
    Mutant("checkpoint-frames", "a sleep before SIGKILL instead of a kill from the time loop",
           "src/rfasim/physics/checkpoint.py",
           '"rf_off_potential", "rf_off_cell_state", "field_temperatures", "field_dead_fractions")',
           '"rf_off_potential", "rf_off_cell_state", "field_dead_fractions")',
           ("tests/test_checkpoint.py::test_killed_run_resumes_to_the_same_lesion",)),
    Mutant("study-key", "the study's case key ignores the source: a rerun reuses stale results",
           "src/rfasim/study/spec.py",
           'text = scenario_to_json(scenario) + "\\n" + (source_fingerprint() if source is None else source)',
           "text = scenario_to_json(scenario)",
           ("tests/test_study.py::test_rerun_after_a_source_change_recomputes_every_case",)),
)


def tracked_copy(destination: Path) -> None:
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, check=True, capture_output=True).stdout.decode().split("\0")
    for name in filter(None, files):
        target = destination / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, target)


def apply(tree: Path, mutant: Mutant) -> None:
    path = tree / mutant.path
    text = path.read_text(encoding="utf-8")
    if text.count(mutant.old) != 1:
        raise SystemExit(f"mutant {mutant.name}: the text to replace occurs {text.count(mutant.old)} times in {mutant.path}")
    path.write_text(text.replace(mutant.old, mutant.new), encoding="utf-8")


def failures(report: Path) -> list[tuple[str, str]]:
    """(test id, first line of the failure message) of every failed or erroring test in a junit report."""
    out = []
    for case in ET.parse(report).getroot().iter("testcase"):
        for problem in list(case.findall("failure")) + list(case.findall("error")):
            message = (problem.get("message") or problem.text or "").strip().splitlines()
            out.append((f"{case.get('classname')}::{case.get('name')}", message[0][:200] if message else ""))
    return out


def run(mutant: Mutant, python: str) -> tuple[int, list[tuple[str, str]], float]:
    with tempfile.TemporaryDirectory(prefix=f"mutant-{mutant.name}-") as folder:
        tree = Path(folder)
        tracked_copy(tree)
        apply(tree, mutant)
        env = {**os.environ, "PYTHONPATH": f"{tree / 'src'}{os.pathsep}{tree}", "RFASIM_THREADS": "1",
               "RFASIM_MESH_CACHE": str(tree / ".mesh-cache")}
        report = tree / "report.xml"
        start = time.perf_counter()
        done = subprocess.run([python, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:xdist",
                               f"--junitxml={report}", *mutant.tests], cwd=tree, env=env, capture_output=True, text=True)
        elapsed = time.perf_counter() - start
        if not report.exists():
            raise SystemExit(f"mutant {mutant.name}: pytest wrote no report\n{done.stdout[-2000:]}{done.stderr[-2000:]}")
        return done.returncode, failures(report), elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", action="append", choices=[m.name for m in MUTANTS], help="run only this mutant (repeatable)")
    parser.add_argument("--out", type=Path, help="markdown file for the table and the failures")
    args = parser.parse_args()
    chosen = [m for m in MUTANTS if not args.only or m.name in args.only]
    lines = ["| mutant | weakness (issue 18) | change | result | failed tests | time |", "|---|---|---|---|---|---|"]
    details = []
    for mutant in chosen:
        code, failed, elapsed = run(mutant, sys.executable)
        verdict = "killed" if failed else ("SURVIVED" if code == 0 else f"pytest exit {code}")
        change = f"`{mutant.path}`: `{mutant.new.strip()[:70]}`"
        lines.append(f"| {mutant.name} | {mutant.weakness} | {change} | {verdict} | {len(failed)} | {elapsed:.0f} s |")
        details += [f"- **{mutant.name}** `{test}`: {message}" for test, message in failed[:3]]
        print(lines[-1], flush=True)
    text = "\n".join(lines + ["", "First failures:", ""] + details) + "\n"
    if args.out:
        args.out.write_text(text, encoding="utf-8")
    print(text)


if __name__ == "__main__":
    main()
