# The README's two commands: `make demo` and `make test`. Both create .venv if needed.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP_CORE := $(VENV)/.stamp-core
STAMP_TEST := $(VENV)/.stamp-test

.PHONY: demo test test-slow lint bench clean

# Tiny matrices: multithreaded BLAS only adds contention on small machines.
export OPENBLAS_NUM_THREADS := 1
export OMP_NUM_THREADS := 1
export MKL_NUM_THREADS := 1

# Byte-compile the sources before a run: Python reads a current .pyc even where
# PYTHONDONTWRITEBYTECODE keeps it from writing one (as on these machines), and each process
# then imports passivebot about 0.2 s sooner (the sweep's workers, the CLI, the tests'
# subprocesses). Current files are skipped; a stale .pyc is ignored (its source mtime differs).
COMPILE := $(BIN)/python -m compileall -q src

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP_CORE): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[video]"
	touch $@

$(STAMP_TEST): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $@ $(STAMP_CORE)

demo: $(STAMP_CORE)
	$(COMPILE)
	$(BIN)/python -m passivebot.demo --out results

test: $(STAMP_TEST)
	$(COMPILE)
	$(BIN)/python -m pytest -q -m "not slow"

test-slow: $(STAMP_TEST)
	$(COMPILE)
	$(BIN)/python -m pytest -q -m slow

lint: $(STAMP_TEST)
	$(BIN)/ruff check src tests bench
	$(BIN)/mypy

bench: $(STAMP_TEST)
	$(COMPILE)
	$(BIN)/python -m bench

clean:
	rm -rf $(VENV) results .pytest_cache .mypy_cache .ruff_cache .hypothesis src/passivebot/_fast/__pycache__
