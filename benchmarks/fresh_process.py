"""Shared by the benchmark scripts: run one case in a fresh Python process (so peak memory and
start-up are per case) and collect the JSON line it prints last."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path


class CaseFailed(RuntimeError):
    """The case's process exited non-zero; the message is its last stderr line."""


def run_in_fresh_process(command: list[str]) -> dict:
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        lines = done.stderr.strip().splitlines()
        raise CaseFailed(lines[-1] if lines else f"exit code {done.returncode}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def append_json_line(path: str | Path | None, row: dict) -> None:
    if path:
        with open(path, "a") as handle:
            handle.write(json.dumps(row) + "\n")
