"""``rfasim validate``: run the verification items and write validation.json and validation.md
(the tables of docs/validation.md are this file's output, committed)."""

from __future__ import annotations

import inspect
import json
import math
import time
from pathlib import Path
from typing import Callable, Optional

import typer

from rfasim.atomic import write_text
from rfasim.cli_support import EXIT_SOLVER_FAILURE, fail
from rfasim.threads import FALLBACK_THREADS, THREADS_ENV

#: validate's exit code when a check fails (the report is still written)
EXIT_CHECK_FAILED = EXIT_SOLVER_FAILURE


def run_checks(names: list[str], out: Path, on_item: Callable[[str], None] | None = None) -> tuple[list[dict], dict[str, float]]:
    """Rows of :class:`~rfasim.verification.checks.Check` for the named items, and each item's
    wall time [s]; the items that write files write them into ``out``."""
    import ngsolve as ng

    from rfasim.verification.checks import CHECKS, WRITES_FILES

    rows, timings = [], {}
    with ng.TaskManager():
        for name in names:
            if on_item is not None:
                on_item(name)
            start = time.perf_counter()
            item = CHECKS[name]
            rows += [check.row() | {"item": name} for check in (item(out) if name in WRITES_FILES else item())]
            timings[name] = time.perf_counter() - start
    return rows, timings


def _number(value: float) -> str:
    if not math.isfinite(value):
        return str(value)
    if value == 0 or 1e-3 <= abs(value) < 1e5:
        return f"{value:.6g}"
    return f"{value:.3e}"


INTRODUCTION = """# Verification and validation

Written by `rfasim validate --out docs` (this file and validation.json beside it); do not edit by
hand. Each item below states what it solves and what the exact answer is; its table gives the
measured value, the expected one with the tolerance that counts as agreement, and the source of
the expected value. Rerun a single item with `rfasim validate --only NAME --out DIR`: its rows
replace that item's rows of the report already in DIR, the other items are kept.

Criteria: "≥ e − t" for convergence rates (the observed order may exceed the theoretical one),
"≤ e + t" for error bands (the grid-convergence index), "e ± t" absolute, "e ± t rel." relative.
"""


def merged(previous: dict | None, rows: list[dict], timings: dict[str, float], order: list[str]) -> tuple[list[dict], dict[str, float]]:
    """The rows and timings of a report ``previous`` (validation.json's content, or None) with
    the items rerun now (``rows``, ``timings``) replacing theirs, in the verification items'
    ``order``; items no longer known are dropped."""
    if previous is None:
        return rows, timings
    kept = [row for row in previous["checks"] if row["item"] in order and row["item"] not in timings]
    all_timings = previous["wall_time_s"] | timings
    return (sorted(kept + rows, key=lambda row: order.index(row["item"])),
            {name: all_timings[name] for name in order if name in all_timings})


def markdown(rows: list[dict], timings: dict[str, float], descriptions: dict[str, str],
             open_failures: dict[str, str] | None = None) -> str:
    """The report: per item its description (the check function's docstring), the reason for a
    known open failure (``open_failures``), and one table per section, in the order of the rows."""
    criteria = {"at least": "≥ {e} − {t}", "at most": "≤ {e} + {t}", "within": "{e} ± {t}", "within relative": "{e} ± {t} rel."}
    lines = [INTRODUCTION]
    item = section = None
    for row in rows:
        if row["item"] != item:
            item, section = row["item"], None
            lines += ["", f"## `{item}` ({timings[item]:.0f} s)", "", " ".join(descriptions[item].split())]
            if item in (open_failures or {}) and not all(r["passed"] for r in rows if r["item"] == item):
                lines += ["", f"**Known open result:** {open_failures[item]}."]
        if row["section"] != section:
            section = row["section"]
            lines += ["", f"**{section}**", "", "| quantity | measured | expected | unit | source | |", "|---|---|---|---|---|---|"]
        expected = criteria[row["criterion"]].format(e=_number(row["expected"]), t=_number(row["tolerance"]))
        cells = [cell.replace("|", "\\|") for cell in (row["quantity"], row["unit"], row["source"])]
        lines.append(f"| {cells[0]} | {_number(row['measured'])} | {expected} | {cells[1]} | {cells[2]} | "
                     f"{'pass' if row['passed'] else '**FAIL**'} |")
    lines += ["", f"{sum(r['passed'] for r in rows)} of {len(rows)} checks pass; wall time {sum(timings.values()):.0f} s."]
    return "\n".join(lines) + "\n"


def validate_command(
    out: Path = typer.Option(Path("results/validation"), "--out", help="folder for validation.json and validation.md"),
    only: Optional[list[str]] = typer.Option(None, "--only", help="run only this item (repeatable)"),
    threads: int = typer.Option(FALLBACK_THREADS, "--threads", min=1, envvar=THREADS_ENV, help="NGSolve TaskManager threads"),
) -> None:
    """Run the verification items of docs/validation.md (manufactured solutions, Hertz, Navier–Stokes
    benchmark, power / energy / mass balances): measured against expected, written to OUT."""
    from rfasim.report.writer import OutputError, check_writable
    from rfasim.verification.checks import CHECKS, OPEN_FAILURES

    names = list(only) if only else list(CHECKS)
    unknown = [name for name in names if name not in CHECKS]
    if unknown:
        fail(f"unknown verification item {unknown[0]!r}; choose from {', '.join(CHECKS)}")
    try:
        check_writable(out)
    except OutputError as error:
        fail(str(error))
    import ngsolve as ng

    ng.SetNumThreads(threads)
    report = out / "validation.json"
    previous = json.loads(report.read_text()) if only and report.exists() else None
    out.mkdir(parents=True, exist_ok=True)
    rows, timings = run_checks(names, out, on_item=lambda name: print(f"rfasim validate: {name} …", flush=True))
    rows, timings = merged(previous, rows, timings, list(CHECKS))
    failed = [row for row in rows if not row["passed"]]
    write_text(report, json.dumps({"checks": rows, "wall_time_s": timings}, indent=2, allow_nan=True))
    descriptions = {name: inspect.getdoc(CHECKS[name]) or "" for name in timings}
    write_text(out / "validation.md", markdown(rows, timings, descriptions, OPEN_FAILURES))
    print(f"{len(rows) - len(failed)} of {len(rows)} checks pass; report in {out}")
    for row in failed:
        print(f"FAILED: {row['section']}: {row['quantity']}: measured {row['measured']}, expected {row['expected']}")
    if failed:
        raise typer.Exit(EXIT_CHECK_FAILED)
