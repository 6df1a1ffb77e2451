"""Bad input to the CLI fails before any stage (no meshing) with exit code 2 and one line on
stderr, and leaves the output folder uncreated.

Most cases run in-process with typer's CliRunner, where the pipeline's stages are patched to
fail the test if reached; a few run the installed ``rfasim`` script in a subprocess, as a user
would, where the single stderr line shows that no stage started (each prints one).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rfasim.cli import app
from rfasim.cli_support import EXIT_BAD_INPUT
from rfasim.config import Scenario, build_scenario

RFASIM = Path(sys.executable).with_name("rfasim")
if not RFASIM.exists():  # pragma: no cover - the console script sits beside the venv's python
    RFASIM = Path(shutil.which("rfasim") or "rfasim")

runner = CliRunner()


def snapshot(folder: Path) -> set[str]:
    """Every path under ``folder``, hidden ones included."""
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def one_error_line(stderr: str) -> str:
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1, f"expected one line on stderr, got {len(lines)}:\n{stderr}"
    assert lines[0].startswith("rfasim: error: "), lines[0]
    return lines[0].removeprefix("rfasim: error: ")


def invoke(args: list[str]):
    return runner.invoke(app, args)


def run_script(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "NO_COLOR": "1", "COLUMNS": "120"}
    return subprocess.run([str(RFASIM), *args], cwd=cwd, capture_output=True, text=True, timeout=60, env=env)


@pytest.fixture(autouse=True)
def no_stage_is_reached(monkeypatch):
    """Bad input must be refused before the pipeline: reaching a stage fails the test (the
    CliRunner then reports exit code 1 with this exception)."""

    def reached(*args, **kwargs):
        raise AssertionError("a pipeline stage was reached on bad input")

    monkeypatch.setattr("rfasim.pipeline.run_scenario", reached)
    monkeypatch.setattr("rfasim.pipeline.configure", reached)


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """An empty working folder (so the default ``results/run`` would land here, not in the repo)."""
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    return work


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


# --------------------------------------------------------------------------- bad flags and files


BAD_FLAGS = {
    "force -5": (["--force", "-5"], "placement.contact_force_g"),
    "angle 95": (["--angle", "95"], "placement.angle_deg"),
    "angle 91": (["--angle", "91"], "placement.angle_deg"),
    "angle -1": (["--angle", "-1"], "placement.angle_deg"),
    "power -1": (["--power", "-1"], "protocol.power_w"),
    "power 0": (["--power", "0"], "protocol.power_w"),
    "duration -3": (["--duration", "-3"], "protocol.rf_duration_s"),
    "tilt sideways": (["--tilt-direction", "sideways"], "placement.tilt_direction"),
    "unknown preset": (["--protocol", "turbo"], "protocol.preset"),
}


@pytest.mark.parametrize("case", list(BAD_FLAGS))
def test_bad_flag_value(workdir, case):
    flags, key = BAD_FLAGS[case]
    before = snapshot(workdir)
    result = invoke(["run", *flags, "--out", str(workdir / "out")])
    assert result.exit_code == EXIT_BAD_INPUT, result.output
    message = one_error_line(result.stderr)
    assert message.startswith(f"{key}: "), message
    assert result.stdout == ""
    assert not (workdir / "out").exists()
    assert snapshot(workdir) == before


BAD_FILES = {
    "unknown key": ("[protocol]\npowr_w = 30\n", "unknown key 'protocol.powr_w'"),
    "unknown section": ("[protocoll]\npower_w = 30\n", "unknown key 'protocoll'"),
    "wrong type": ('[protocol]\npower_w = "abc"\n', "protocol.power_w: "),
    "negative force": ("[placement]\ncontact_force_g = -5.0\n", "placement.contact_force_g: "),
    "bad resolution": ('[mesh]\nresolution = "ultra"\n', "mesh.resolution: "),
    "catheter": ("[catheter]\npore_height_mm = 1.0\n", "catheter pores must lie on the cylindrical part"),
    "invalid toml": ("[protocol\npower_w = 30\n", "invalid TOML"),
    "wall thinner than 1.5 mm": ("[domain]\ntissue_thickness_mm = 1.2\n", "domain.tissue_thickness_mm: "),
    "empty segments": ("[protocol]\nsegments = []\n", "protocol.segments is empty"),
    "segment power 0": ("[[protocol.segments]]\nduration_s = 5.0\npower_w = 0.0\n", "protocol.segments.0.power_w: "),
    "segment duration -1": ("[[protocol.segments]]\nduration_s = -1.0\n", "protocol.segments.0.duration_s: "),
    "target below body temperature": (
        '[[protocol.segments]]\nduration_s = 4.0\nmode = "temperature"\ntarget_temperature_c = 35.0\n',
        "protocol.segments[0].target_temperature_c = 35 °C must exceed the body temperature (37 °C)"),
    "power limit -90": ('[[protocol.segments]]\nduration_s = 4.0\nmode = "temperature"\npower_w = -90.0\n',
                        "protocol.segments.0.power_w: "),
    "segments and shorthand": ("[protocol]\npower_w = 40.0\n[[protocol.segments]]\nduration_s = 4.0\n", "not both"),
    "unknown preset": ('[protocol]\npreset = "fast"\n', "protocol.preset: "),
    "negative field interval": ("[output]\nfield_interval_s = -1.0\n", "output.field_interval_s: "),
}


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_bad_scenario_file(workdir, case):
    text, expected = BAD_FILES[case]
    scenario = write(workdir / "scenario.toml", text)
    before = snapshot(workdir)
    result = invoke(["run", str(scenario), "--out", str(workdir / "out")])
    assert result.exit_code == EXIT_BAD_INPUT, result.output
    assert expected in one_error_line(result.stderr)
    assert snapshot(workdir) == before


def test_missing_scenario_file(workdir):
    result = invoke(["run", str(workdir / "nope.toml"), "--out", str(workdir / "out")])
    assert result.exit_code == EXIT_BAD_INPUT, result.output
    assert one_error_line(result.stderr) == f"scenario file not found: {workdir / 'nope.toml'}"
    assert snapshot(workdir) == set()


def test_flags_override_a_valid_file_and_are_still_checked(workdir):
    scenario = write(workdir / "scenario.toml", "[placement]\nangle_deg = 30.0\n")
    before = snapshot(workdir)
    result = invoke(["run", str(scenario), "--angle", "95", "--out", str(workdir / "out")])
    assert result.exit_code == EXIT_BAD_INPUT
    assert one_error_line(result.stderr).startswith("placement.angle_deg: ")
    assert snapshot(workdir) == before


def test_segments_in_the_file_and_the_power_flag(workdir):
    """The flag --power is the shorthand: with a file's segments the RF would be given twice."""
    scenario = write(workdir / "scenario.toml", "[[protocol.segments]]\nduration_s = 4.0\npower_w = 50.0\n")
    before = snapshot(workdir)
    result = invoke(["run", str(scenario), "--power", "40", "--out", str(workdir / "out")])
    assert result.exit_code == EXIT_BAD_INPUT
    assert "not both" in one_error_line(result.stderr)
    assert snapshot(workdir) == before


def test_default_out_is_not_created_on_bad_input(workdir):
    result = invoke(["run", "--power", "-1"])
    assert result.exit_code == EXIT_BAD_INPUT
    one_error_line(result.stderr)
    assert not (workdir / "results").exists()


@pytest.mark.parametrize(("flag", "value"), [("--power", "abc"), ("--angle", "ten"), ("--resolution", "ultra"), ("--threads", "x")])
def test_typer_parsing_errors_exit_2(workdir, flag, value):
    result = invoke(["run", flag, value, "--out", str(workdir / "out")])
    assert result.exit_code == 2, result.output
    assert flag in result.stderr
    assert snapshot(workdir) == set()


def test_unknown_option_exits_2(workdir):
    result = invoke(["run", "--powr", "30", "--out", str(workdir / "out")])
    assert result.exit_code == 2
    assert snapshot(workdir) == set()


# --------------------------------------------------------------------------- unwritable --out


def test_out_under_a_regular_file(workdir):
    blocker = write(workdir / "file.txt", "not a folder\n")
    before = snapshot(workdir)
    for out in (blocker / "out", blocker / "a" / "b"):
        result = invoke(["run", "--out", str(out)])
        assert result.exit_code == EXIT_BAD_INPUT, result.output
        assert one_error_line(result.stderr) == f"cannot create output folder {out}: {blocker} is not a folder"
    assert snapshot(workdir) == before
    assert blocker.read_text() == "not a folder\n"


def test_out_is_an_existing_regular_file(workdir):
    blocker = write(workdir / "out", "keep me\n")
    before = snapshot(workdir)
    result = invoke(["run", "--out", str(blocker)])
    assert result.exit_code == EXIT_BAD_INPUT
    assert one_error_line(result.stderr) == f"output path exists and is not a folder: {blocker}"
    assert snapshot(workdir) == before
    assert blocker.read_text() == "keep me\n"


def test_out_under_a_read_only_folder(workdir):
    locked = workdir / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        if os.access(locked, os.W_OK):
            pytest.skip(
                "running as root (or with CAP_DAC_OVERRIDE): a 0o555 folder is writable for this user, so rfasim "
                "would rightly go on to simulate; test_out_under_a_regular_file covers the unwritable case"
            )
        before = snapshot(workdir)
        out = locked / "out"
        result = invoke(["run", "--out", str(out)])
        assert result.exit_code == EXIT_BAD_INPUT, result.output
        assert one_error_line(result.stderr) == f"cannot create output folder {out}: {out.parent} is not a folder"
        assert not out.exists()
        assert snapshot(workdir) == before
    finally:
        locked.chmod(0o755)


UNUSABLE_SYSTEM_PATHS = ["/proc/rfasim-x", "/proc/rfasim-x/deeper", "/proc/self/rfasim-x", "/sys/rfasim-x"]


@pytest.mark.parametrize("out", UNUSABLE_SYSTEM_PATHS)
def test_out_on_a_virtual_file_system(workdir, out):
    """/proc and /sys refuse new folders even to root, for whom os.access says yes: the probe
    folder finds out, before the checkpoint folder beside OUT is made (which raised a traceback
    and exit 1 before)."""
    out = Path(out)
    if not out.parent.parent.is_dir():
        pytest.skip(f"no {out.parent.parent} on this machine")
    result = invoke(["run", "--out", str(out)])
    assert result.exit_code == EXIT_BAD_INPUT, result.output
    assert one_error_line(result.stderr).startswith("cannot create output folder") or "not writable" in result.stderr
    assert not out.exists() and not Path(out.parent, f".{out.name}.checkpoint").exists()


def test_out_on_a_read_only_file_system(workdir):
    """A read-only file system (sysfs in a container): EROFS or EPERM from the probe."""
    out = Path("/sys/kernel/rfasim-x")
    if not out.parent.is_dir():
        pytest.skip("no /sys/kernel on this machine")
    result = invoke(["run", "--out", str(out)])
    assert result.exit_code == EXIT_BAD_INPUT, result.output
    assert one_error_line(result.stderr).startswith(f"cannot create output folder {out}")


def test_subprocess_out_in_proc(workdir):
    """The held-out check of issue 15 as a user runs it."""
    proc = run_script(["run", "--out", "/proc/rfasim-x"], workdir)
    assert proc.returncode == EXIT_BAD_INPUT, proc.stderr
    assert one_error_line(proc.stderr) == "cannot create output folder /proc/rfasim-x: No such file or directory"
    assert snapshot(workdir) == set()


def test_bad_input_is_reported_before_the_out_check(workdir):
    """With both a bad value and a bad --out, the scenario error comes first (and only it)."""
    blocker = write(workdir / "file.txt", "")
    result = invoke(["run", "--angle", "95", "--out", str(blocker / "out")])
    assert result.exit_code == EXIT_BAD_INPUT
    assert one_error_line(result.stderr).startswith("placement.angle_deg: ")


# --------------------------------------------------------------------------- as a user: subprocess

SUBPROCESS_CASES = {
    "force -5": (["run", "--force", "-5"], "placement.contact_force_g: "),
    "angle 95": (["run", "--angle", "95"], "placement.angle_deg: "),
    "duration -3": (["run", "--duration", "-3"], "protocol.rf_duration_s: "),
    "unknown preset": (["run", "--protocol", "turbo"], "protocol.preset: "),
    "missing file": (["run", "missing.toml"], "scenario file not found: missing.toml"),
}


@pytest.mark.parametrize("case", list(SUBPROCESS_CASES))
def test_subprocess_bad_input(workdir, case):
    args, expected = SUBPROCESS_CASES[case]
    proc = run_script([*args, "--out", "results/out"], workdir)
    assert proc.returncode == EXIT_BAD_INPUT, proc.stderr
    assert one_error_line(proc.stderr).startswith(expected)
    assert proc.stdout == ""
    assert snapshot(workdir) == set()


def test_subprocess_unknown_key_in_file(workdir):
    write(workdir / "s.toml", "[placement]\nangle_deg = 30.0\nforce_g = 10.0\n")
    proc = run_script(["run", "s.toml", "--out", "out"], workdir)
    assert proc.returncode == EXIT_BAD_INPUT
    assert one_error_line(proc.stderr) == "unknown key 'placement.force_g'"
    assert snapshot(workdir) == {"s.toml"}


def test_subprocess_out_under_a_file(workdir):
    write(workdir / "file.txt", "")
    proc = run_script(["run", "--out", "file.txt/out"], workdir)
    assert proc.returncode == EXIT_BAD_INPUT
    assert one_error_line(proc.stderr) == (
        f"cannot create output folder {workdir / 'file.txt' / 'out'}: {workdir / 'file.txt'} is not a folder"
    )
    assert snapshot(workdir) == {"file.txt"}


def test_subprocess_typer_parse_error(workdir):
    proc = run_script(["run", "--power", "abc", "--out", "out"], workdir)
    assert proc.returncode == 2
    assert "--power" in proc.stderr
    assert snapshot(workdir) == set()


# --------------------------------------------------------------------------- rfasim config


def test_subprocess_config_prints_valid_toml(workdir):
    proc = run_script(["config"], workdir)
    assert proc.returncode == 0, proc.stderr
    data = tomllib.loads(proc.stdout)
    assert build_scenario(data) == Scenario()
    assert data["protocol"]["power_w"] == 30.0
    assert snapshot(workdir) == set()


def test_config_of_a_file_resolves_it(workdir):
    scenario = write(workdir / "s.toml", "[protocol]\npower_w = 20\n[placement]\nangle_deg = 45\n")
    result = invoke(["config", str(scenario)])
    assert result.exit_code == 0, result.output
    s = build_scenario(tomllib.loads(result.stdout))
    assert (s.protocol.power_w, s.placement.angle_deg) == (20.0, 45.0)
    assert s.protocol.rf_duration_s == 30.0


def test_config_output_feeds_back_into_run_validation(workdir):
    """`rfasim config > s.toml` gives a file that `rfasim config s.toml` reproduces exactly."""
    first = invoke(["config"])
    path = write(workdir / "s.toml", first.stdout)
    second = invoke(["config", str(path)])
    assert second.exit_code == 0
    assert second.stdout == first.stdout


def test_config_of_a_bad_file_is_one_line(workdir):
    scenario = write(workdir / "s.toml", "[protocol]\npower_w = -30\n")
    result = invoke(["config", str(scenario)])
    assert result.exit_code == EXIT_BAD_INPUT
    assert one_error_line(result.stderr).startswith("protocol.power_w: ")
