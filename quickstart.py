"""Set-up and entry points that need nothing but Python 3.11 and pip.

    python3 quickstart.py demo   # create .venv, install feh_jax, run `feh-jax reproduce`
    python3 quickstart.py test   # create .venv if needed, run the test suite
    python3 quickstart.py lint   # ruff check and format check
    python3 quickstart.py bench  # benchmarks against SciPy and Numba

The virtual environment is (re)installed when pyproject.toml is newer than it.
"""

import os
import subprocess
import sys
import venv

ROOT = os.path.dirname(os.path.abspath(__file__))
VENV = os.path.join(ROOT, ".venv")
BIN = os.path.join(VENV, "Scripts" if os.name == "nt" else "bin")
STAMP = os.path.join(VENV, ".installed")


def run(*cmd):
    print("+", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True, cwd=ROOT)


def ensure_env(extras="dev"):
    py = os.path.join(BIN, "python")
    stale = not os.path.exists(STAMP) or os.path.getmtime(STAMP) < os.path.getmtime(
        os.path.join(ROOT, "pyproject.toml")
    )
    if not os.path.exists(py):
        venv.create(VENV, with_pip=True)
        stale = True
    if stale:
        run(py, "-m", "pip", "install", "-q", "--upgrade", "pip")
        run(py, "-m", "pip", "install", "-q", "-e", f".[{extras}]")
        open(STAMP, "w").close()
    return py


def main(argv):
    if len(argv) != 1 or argv[0] not in ("demo", "test", "lint", "bench"):
        print(__doc__)
        return 2
    py = ensure_env()
    try:
        if argv[0] == "demo":
            run(
                os.path.join(BIN, "feh-jax"), "reproduce", "--out", os.path.join("out", "reproduce")
            )
        elif argv[0] == "test":
            run(py, "-m", "pytest", "-q", "-n", "2", "--dist", "worksteal", "--durations=10")
        elif argv[0] == "lint":
            run(os.path.join(BIN, "ruff"), "check", ".")
            run(os.path.join(BIN, "ruff"), "format", "--check", ".")
        else:
            run(py, "-m", "pip", "install", "-q", "-e", ".[dev,bench]")
            run(py, os.path.join("benchmarks", "run.py"), "--out", "bench_results")
    except subprocess.CalledProcessError as e:
        return e.returncode
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
