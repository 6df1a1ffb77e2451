"""How many NGSolve TaskManager threads a run uses when the caller does not say."""

from __future__ import annotations

import os

#: threads when neither the caller nor the environment says: at most two, the cores of the machine
#: that BENCHMARKS.md was measured on
FALLBACK_THREADS = min(2, os.cpu_count() or 1)

#: environment variable that sets the default thread count of every entry point (CLI, API,
#: ``rfasim validate``); the test suite sets it to 1 in each of its parallel workers
THREADS_ENV = "RFASIM_THREADS"


def thread_count(requested: int | None = None) -> int:
    """``requested`` if given, else ``$RFASIM_THREADS`` if set (a positive integer), else
    :data:`FALLBACK_THREADS`."""
    if requested is not None:
        return requested
    value = os.environ.get(THREADS_ENV)
    if value is None:
        return FALLBACK_THREADS
    if not value.isdigit() or int(value) < 1:
        raise ValueError(f"{THREADS_ENV}={value!r}: expected a positive integer")
    return int(value)
