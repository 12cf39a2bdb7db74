# Everything a fresh machine with python3 (>= 3.11) and make needs: `make run`, `make test`, `make reproduce`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install run test lint reproduce reproduce-standard reproduce-full bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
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

# The tests run in three pytest processes (by file name): jaxlib 0.10.1 segfaulted now and then inside
# compilation or the persistent-cache write after ~150 tests in one process (docs/results/performance.md).
TESTS := $(sort $(wildcard tests/test_*.py))
TESTS_1 := $(filter tests/test_a% tests/test_b% tests/test_c% tests/test_d% tests/test_e% tests/test_f% \
	tests/test_g% tests/test_h% tests/test_i% tests/test_j% tests/test_k% tests/test_l% tests/test_m%,$(TESTS))
TESTS_2 := $(filter tests/test_n% tests/test_o% tests/test_p% tests/test_q% tests/test_r%,$(TESTS))
TESTS_3 := $(filter-out $(TESTS_1) $(TESTS_2),$(TESTS))

test: $(STAMP)
	$(BIN)/ruff check sphere_md tests experiments benchmarks
	$(BIN)/python -m pytest -q $(TESTS_1)
	$(BIN)/python -m pytest -q $(TESTS_2)
	$(BIN)/python -m pytest -q $(TESTS_3)

lint: $(STAMP)
	$(BIN)/ruff check sphere_md tests experiments benchmarks

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache run.nc reproduce_out reproduce_standard
