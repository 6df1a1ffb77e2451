"""The default NGSolve thread count: the caller's, else $RFASIM_THREADS, else at most two."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from rfasim.cli import app
from rfasim.threads import FALLBACK_THREADS, THREADS_ENV, thread_count


def test_requested_count_wins_over_the_environment(monkeypatch):
    monkeypatch.setenv(THREADS_ENV, "3")
    assert thread_count(5) == 5
    assert thread_count() == 3


def test_without_the_environment_at_most_two(monkeypatch):
    monkeypatch.delenv(THREADS_ENV, raising=False)
    assert thread_count() == FALLBACK_THREADS and 1 <= FALLBACK_THREADS <= 2


@pytest.mark.parametrize("value", ["0", "-1", "two", ""])
def test_a_bad_environment_value_is_one_clear_error(monkeypatch, value):
    monkeypatch.setenv(THREADS_ENV, value)
    with pytest.raises(ValueError, match=rf"^{THREADS_ENV}='{value}': expected a positive integer$"):
        thread_count()


def test_the_cli_reads_the_environment_and_rejects_a_bad_value_with_exit_2(monkeypatch):
    monkeypatch.setenv(THREADS_ENV, "0")
    result = CliRunner().invoke(app, ["run", "--out", "unused"])
    assert result.exit_code == 2 and "--threads" in result.output
