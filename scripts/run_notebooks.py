"""Re-execute the notebooks and store them executed, with their figures.

    python3 quickstart.py notebooks            # every notebooks/NN_*.py, full settings
    python scripts/run_notebooks.py 02 04      # only those whose name starts so
    python scripts/run_notebooks.py --fast     # FEH_JAX_FAST=1 (the tests' short settings)

A notebook is the jupytext percent-format source `notebooks/NN_name.py` (diff-able, linted)
paired with `notebooks/NN_name.ipynb`, written here from it, executed, outputs included.
"""

import argparse
import os
import sys
import time
from pathlib import Path

import jupytext
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOKS = ROOT / "notebooks"


def sources(prefixes=()):
    """The notebooks' `.py` sources, `NN_*.py` in order, optionally those matching `prefixes`."""
    found = sorted(p for p in NOTEBOOKS.glob("[0-9][0-9]_*.py"))
    return [p for p in found if not prefixes or p.name.startswith(tuple(prefixes))]


# Run in the kernel before the first cell: a warning shows as "Category: message", without
# the path of the cell's temporary file (/tmp/ipykernel_NNN/...py) that Python's default
# format puts first; stored outputs carry no machine path (tests/test_notebooks.py).
KERNEL_SETUP = (
    "import warnings; warnings.formatwarning = "
    "lambda message, category, *a, **k: f'{category.__name__}: {message}\\n'"
)


def execute(py: Path, timeout=3600):
    """The notebook of `py`, executed in `notebooks/` (a notebook that raises fails here)."""
    nb = jupytext.read(py)
    nb.metadata.setdefault("jupytext", {})["formats"] = "ipynb,py:percent"
    NotebookClient(
        nb,
        timeout=timeout,
        kernel_name="python3",
        resources={"metadata": {"path": str(py.parent)}},
        extra_arguments=[f"--InteractiveShellApp.exec_lines={[KERNEL_SETUP]!r}"],
    ).execute()
    return nb


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("prefixes", nargs="*", help="run only notebooks whose name starts so")
    ap.add_argument("--fast", action="store_true", help="FEH_JAX_FAST=1: the tests' settings")
    args = ap.parse_args(argv)
    # The kernels import this checkout's feh_jax, and inline figures (no MPLBACKEND).
    os.environ["PYTHONPATH"] = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    os.environ.pop("MPLBACKEND", None)
    if args.fast:
        os.environ["FEH_JAX_FAST"] = "1"
    else:
        os.environ.pop("FEH_JAX_FAST", None)
    paths = sources(args.prefixes)
    if not paths:
        print("no notebook matches", file=sys.stderr)
        return 1
    for py in paths:
        t0 = time.perf_counter()
        nb = execute(py)
        jupytext.write(nb, py.with_suffix(".ipynb"))
        print(f"{py.with_suffix('.ipynb').name}: executed in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
