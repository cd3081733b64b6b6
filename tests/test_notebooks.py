"""Every notebook (`notebooks/NN_*.py`, jupytext percent format) executes with fast settings
(FEH_JAX_FAST=1), and its stored, executed `.ipynb` is in sync with it and shows figures."""

import importlib.util
import json
import os
import re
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


# A build machine's paths: the checkout, a home, a temporary folder (a kernel's cell files,
# /tmp/ipykernel_NNN/...), an installed package's folder.
_MACHINE = re.compile(
    "|".join([re.escape(str(ROOT)), r"/work/", r"/home/", r"/Users/", r"/tmp/", r"site-packages"])
)


@pytest.mark.parametrize("py", SOURCES, ids=[p.name for p in SOURCES])
def test_stored_outputs_show_no_machine_path(py):
    """The stored outputs are what a reader sees: no path of the machine that ran them (a
    tqdm.auto warning from site-packages and a kernel's /tmp cell file stood in them)."""
    stored = nbformat.read(py.with_suffix(".ipynb"), as_version=4)
    found = [
        (i, m.group(0))
        for i, c in enumerate(stored.cells)
        if c.cell_type == "code"
        for o in c.get("outputs", [])
        for m in [_MACHINE.search(json.dumps(o))]
        if m
    ]
    assert not found, (
        f"{py.with_suffix('.ipynb').name}: machine paths in the outputs of cells {found}: "
        f"run python3 quickstart.py notebooks"
    )


def test_kernel_setup_drops_the_warning_path():
    """The notebooks' kernels print a warning as "Category: message" (no cell-file path)."""
    import warnings

    before = warnings.formatwarning
    try:
        exec(run_notebooks.KERNEL_SETUP, {})
        text = warnings.formatwarning("near_divergence: U", UserWarning, "/tmp/x.py", 3)
    finally:
        warnings.formatwarning = before
    assert text == "UserWarning: near_divergence: U\n"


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
