# Convenience targets; each delegates to quickstart.py, which needs only Python and pip.
PYTHON ?= python3

.PHONY: demo test lint bench notebooks defaults clean

demo:
	$(PYTHON) quickstart.py demo

test:
	$(PYTHON) quickstart.py test

lint:
	$(PYTHON) quickstart.py lint

bench:
	$(PYTHON) quickstart.py bench

notebooks:
	$(PYTHON) quickstart.py notebooks

defaults:
	.venv/bin/python scripts/infer_defaults.py

clean:
	rm -rf .venv out bench_results
