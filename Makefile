# Quick start: `make demo` runs the paper's model on the embedded data; `make test` runs the tests.
# Each target creates the virtual environment and installs feh_jax into it when needed.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
OUT ?= out

.PHONY: demo test lint bench notebooks defaults clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[dev]"
	touch $@

demo: $(BIN)/.installed
	$(BIN)/feh-jax reproduce --out $(OUT)/reproduce

test: $(BIN)/.installed
	$(BIN)/python -m pytest -q -n 2 --durations=10

lint: $(BIN)/.installed
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

bench: $(BIN)/.installed
	$(BIN)/python -m pip install -q -e ".[dev,bench]"
	$(BIN)/python benchmarks/run.py --out bench_results

notebooks: $(BIN)/.installed
	$(BIN)/python scripts/build_notebooks.py

defaults: $(BIN)/.installed
	$(BIN)/python scripts/infer_defaults.py

clean:
	rm -rf $(VENV) $(OUT) bench_results
