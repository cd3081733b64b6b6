"""Every notebook (`notebooks/NN_*.py`, jupytext percent format) executes with fast settings
(FEH_JAX_FAST=1), and its stored, executed `.ipynb` is in sync with it and shows figures."""

import importlib.util
import os
from pathlib import Path

import jupytext
import nbformat
import pytest

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("run_notebooks", ROOT / "scripts/run_notebooks.py")
run_notebooks = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(run_notebooks)

SOURCES = run_notebooks.sources()


def _cells(nb):
    return [(c.cell_type, c.source.strip()) for c in nb.cells]


def test_every_notebook_is_found():
    assert len(SOURCES) >= 4
    assert sorted(p.stem for p in SOURCES) == sorted(
        p.stem for p in ROOT.glob("notebooks/[0-9][0-9]_*.ipynb")
    )


@pytest.mark.parametrize("py", SOURCES, ids=[p.name for p in SOURCES])
def test_stored_notebook_in_sync_and_executed(py):
    ipynb = py.with_suffix(".ipynb")
    assert ipynb.exists(), f"{ipynb.name} missing: run python3 quickstart.py notebooks"
    stored = nbformat.read(ipynb, as_version=4)
    assert _cells(stored) == _cells(jupytext.read(py)), (
        f"{ipynb.name} is out of sync with {py.name}: run python3 quickstart.py notebooks"
    )
    code = [c for c in stored.cells if c.cell_type == "code"]
    assert all(c.get("execution_count") for c in code), f"{ipynb.name} is not executed"
    outputs = [o for c in code for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    assert any("image/png" in o.get("data", {}) for o in outputs), f"{ipynb.name}: no figure"


@pytest.mark.parametrize("py", SOURCES, ids=[p.name for p in SOURCES])
def test_notebook_runs(py, monkeypatch):
    monkeypatch.setenv("FEH_JAX_FAST", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    nb = run_notebooks.execute(py, timeout=900)
    errors = [
        o
        for c in nb.cells
        if c.cell_type == "code"
        for o in c.get("outputs", [])
        if o.get("output_type") == "error"
    ]
    assert not errors
