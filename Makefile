# Quick start: `make run` then `make test`. Both create .venv on first use.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= results/run
ARGS   ?=
# one pytest-xdist worker per core, a test file per worker (its module fixtures are built once;
# files that share cached solves together: tests/conftest.py SHARED_WORKER)
TEST_WORKERS ?= auto

.PHONY: run test install clean benchmark

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $(STAMP)

install: $(STAMP)

run: $(STAMP)
	$(BIN)/rfasim run --out $(OUT) $(ARGS)

test: $(STAMP)
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadgroup $(ARGS)

benchmark: $(STAMP)
	$(BIN)/python benchmarks/stages.py

clean:
	rm -rf $(VENV) results .pytest_cache
