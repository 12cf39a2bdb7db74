# Everything a fresh machine with python3 (>= 3.11) and make needs: `make run`, `make test`, `make reproduce`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install run test lint reproduce reproduce-full bench clean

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

reproduce-full: $(STAMP)
	$(BIN)/sphere-md reproduce --out reproduce_full

test: $(STAMP)
	$(BIN)/ruff check sphere_md tests experiments benchmarks
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check sphere_md tests experiments benchmarks

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache run.nc reproduce_out reproduce_full
