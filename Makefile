# Two commands on a fresh machine: `make run` and `make test`.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
ARGS ?=

.PHONY: run test test-slow lint format bench clean

$(BIN)/python:
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "need $(PYTHON) on PATH (or make PYTHON=python3)"; exit 1; }
	$(PYTHON) -m venv $(VENV)

# torch is installed first, pinned, so pip takes the local CPU build instead of a CUDA one.
# The plugin starter kit (examples/agents/plugin) is installed too: its entry point is the
# installed-package kind the tests and tournaments/ladder.yaml enter.
$(STAMP): $(BIN)/python pyproject.toml constraints.txt examples/agents/plugin/pyproject.toml
	$(BIN)/pip install -q -c constraints.txt torch
	$(BIN)/pip install -q -c constraints.txt -e '.[dev,ray]' -e examples/agents/plugin
	@touch $(STAMP)

run: $(STAMP)
	$(BIN)/marketsim run scenarios/five_platforms.yaml $(ARGS)

# One pytest worker per core (pytest-xdist). --dist loadfile keeps each test file on one worker,
# so a module's shared fixture (a trained run) is built once. One file, serially:
# `.venv/bin/python -m pytest tests/test_X.py`.
test: $(STAMP)
	$(BIN)/python -m pytest -n auto --dist loadfile $(ARGS)

# Exit code 5 means no slow test was collected, which is not a failure.
test-slow: $(STAMP)
	$(BIN)/python -m pytest -n auto --dist loadfile -m slow $(ARGS) || [ $$? -eq 5 ]

lint: $(STAMP)
	$(BIN)/ruff check marketsim agents tests benchmarks tools examples
	$(BIN)/ruff format --check marketsim agents tests benchmarks tools examples

format: $(STAMP)
	$(BIN)/ruff format marketsim agents tests benchmarks tools examples
	$(BIN)/ruff check --fix marketsim agents tests benchmarks tools examples

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_env.py

clean:
	rm -rf $(VENV) .pytest_cache
