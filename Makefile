# Quick start: `make run` (set up .venv, reproduce the paper, run the default sweep) and
# `make test` (set up, run lint and the tests).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run sweeps bench test test-all lint format clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/auvjax reproduce
	$(BIN)/auvjax sweep sweeps/default.toml --resume

sweeps: $(STAMP)
	for s in paper current gains default; do $(BIN)/auvjax sweep sweeps/$$s.toml --resume --no-progress || exit 1; done

bench: $(STAMP)
	benchmarks/bench.sh

test: $(STAMP)
	$(BIN)/ruff check auvjax tests benchmarks
	$(BIN)/ruff format --check auvjax tests benchmarks
	$(BIN)/python -m pytest

test-all: $(STAMP)
	$(BIN)/python -m pytest -m ''

lint: $(STAMP)
	$(BIN)/ruff check auvjax tests benchmarks

format: $(STAMP)
	$(BIN)/ruff format auvjax tests benchmarks
	$(BIN)/ruff check --fix auvjax tests benchmarks

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
