"""What every command-line entry point shares: exit codes, the one-line error, the presets."""

from __future__ import annotations

import sys
from enum import Enum

import typer

EXIT_BAD_INPUT = 2
EXIT_SOLVER_FAILURE = 3


class Resolution(str, Enum):
    coarse = "coarse"
    medium = "medium"
    fine = "fine"


def fail(message: str, code: int = EXIT_BAD_INPUT) -> None:
    """One line on stderr, then exit."""
    print(f"rfasim: error: {message}", file=sys.stderr)
    raise typer.Exit(code)
