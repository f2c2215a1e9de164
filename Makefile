# The two commands of the README. Each makes its own virtual environment in .venv.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test test-fast test-integration test-interop test-statistical lint bench load-check clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# Install and run the main job: a complete emulated 10-drone survey (summary + runs/<time>/).
demo: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	$(BIN)/locus fly --sim 10 --speedup 10 --fail 3@150 --fail 2,5@350 --log-style plain

# Install with the test extras and run the whole test suite.
test: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	$(BIN)/python -m pytest

# One tier of the suite each (markers in pyproject.toml; README "Running the tests").
# test-fast is the unit tier: no sockets, no child processes, virtual time.
test-fast: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	$(BIN)/python -m pytest -m unit

test-integration: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	$(BIN)/python -m pytest -m integration

test-interop: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	$(BIN)/python -m pytest -m interop

test-statistical: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	$(BIN)/python -m pytest -m statistical

# The import contracts (pyproject.toml [tool.importlinter]) and ruff; CI runs it before test.
lint: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	$(BIN)/lint-imports
	$(BIN)/ruff check .

bench: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	$(BIN)/python bench/formation_bench.py
	$(BIN)/python bench/heir_paths.py
	$(BIN)/python bench/sim_speed.py

# The main job, the emulated flights at the speed-ups the docs show, and the whole suite,
# each with two CPU-bound processes beside it (bench/under_load.py; see docs/performance.md).
load-check: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	$(BIN)/python bench/under_load.py --hogs 2 -- $(BIN)/locus fly --sim 10 --speedup 10 --fail 3@150 --fail 2,5@350 --quiet
	$(BIN)/python bench/under_load.py --hogs 2 -- $(BIN)/locus fly --sim 6 --quiet
	$(BIN)/python bench/under_load.py --hogs 2 -- $(BIN)/locus fly --sim 5 --speedup 20 --fail 3@120 --quiet
	$(BIN)/python bench/under_load.py --hogs 2 -- $(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis
