# Everything a fresh machine with python3 (>= 3.11) and make needs: `make run`, `make test`, `make reproduce`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install run test lint reproduce reproduce-standard reproduce-full bench clean

# --no-compile: pip byte-compiles every module it installs (~14 000, one by one: 44 of an 89 s install, measured
# 2026-12-24); Python compiles the ~1 900 a run or the tests import on first use instead (~10 s once).  So that
# those compiled files are kept, the targets below run with PYTHONDONTWRITEBYTECODE unset (an environment that
# sets it would otherwise recompile jax, scipy, xarray... in every process, ~10 s each).
unexport PYTHONDONTWRITEBYTECODE

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet --no-compile -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

run: $(STAMP)
	$(BIN)/sphere-md run --out run.nc

reproduce: $(STAMP)
	$(BIN)/sphere-md reproduce --quick --out reproduce_out

# the standard grid (about two hours on 2 cores); run again to continue an interrupted one
reproduce-standard: $(STAMP)
	$(BIN)/sphere-md reproduce --out reproduce_standard

reproduce-full: reproduce-standard

# The tests run in two pytest sessions (by file name), each on two xdist workers: --dist loadgroup sends every
# test to a worker on its own, except the tests of a file with a module-scoped fixture, which stay together so the
# fixture is built once (tests/conftest.py marks them).  Compilation is single-threaded and the CLI tests wait on
# subprocesses, so two workers keep the two cores busy (CI took 1616 s with one process per group,
# 1378 s with three workers a session, which contended for memory).
# Two sessions, so that no process runs more than ~90 tests: jaxlib 0.10.1 segfaulted now and
# then inside compilation or the persistent-cache write after ~150 tests in one process
# (docs/results/performance.md; .ci/run retries once on such a crash).
TESTS := $(sort $(wildcard tests/test_*.py))
TESTS_1 := $(filter tests/test_a% tests/test_b% tests/test_c% tests/test_d% tests/test_e% tests/test_f% \
	tests/test_g% tests/test_h% tests/test_i% tests/test_j% tests/test_k% tests/test_l% tests/test_m%,$(TESTS))
# the longest files first, so that no worker starts one near the end while the others wait
HEAVY := tests/test_reproduce.py tests/test_neighbors.py tests/test_resume.py tests/test_sensitivity.py \
	tests/test_notebooks.py
TESTS_2 := $(HEAVY) $(filter-out $(TESTS_1) $(HEAVY),$(TESTS))
PYTEST := $(BIN)/python -m pytest -q -n 2 --dist loadgroup

test: $(STAMP)
	$(BIN)/ruff check sphere_md tests experiments benchmarks
	$(PYTEST) $(TESTS_1)
	$(PYTEST) $(TESTS_2)

lint: $(STAMP)
	$(BIN)/ruff check sphere_md tests experiments benchmarks

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache run.nc reproduce_out reproduce_standard
