"""Set-up and entry points that need nothing but Python 3.11 and pip.

    python3 quickstart.py demo   # create .venv, install feh_jax, run `feh-jax reproduce`
    python3 quickstart.py test   # create .venv if needed, run the whole test suite
    python3 quickstart.py test --fast   # the day-to-day selection: without the slow proofs
    python3 quickstart.py notebooks     # re-execute notebooks/NN_*.py, store the .ipynb
    python3 quickstart.py lint   # ruff check and format check
    python3 quickstart.py bench  # benchmarks against SciPy and Numba
    python3 quickstart.py docs   # build the documentation site into site/ (mkdocs --strict)

The virtual environment is (re)installed when pyproject.toml is newer than it (`docs` adds
the documentation extra).
"""

import os
import subprocess
import sys
import venv

ROOT = os.path.dirname(os.path.abspath(__file__))
VENV = os.path.join(ROOT, ".venv")
BIN = os.path.join(VENV, "Scripts" if os.name == "nt" else "bin")


def run(*cmd):
    print("+", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True, cwd=ROOT)


def ensure_env(extras="dev"):
    # One stamp per set of extras: a venv installed for the tests still lacks the docs tools.
    stamp = os.path.join(VENV, ".installed" + ("" if extras == "dev" else "-" + extras))
    py = os.path.join(BIN, "python")
    stale = not os.path.exists(stamp) or os.path.getmtime(stamp) < os.path.getmtime(
        os.path.join(ROOT, "pyproject.toml")
    )
    if not os.path.exists(py):
        venv.create(VENV, with_pip=True)
        stale = True
    if stale:
        run(py, "-m", "pip", "install", "-q", "--upgrade", "pip")
        run(py, "-m", "pip", "install", "-q", "-e", f".[{extras}]")
        open(stamp, "w").close()
    return py


def main(argv):
    cmd, rest = (argv[0], argv[1:]) if argv else ("", [])
    ok = cmd in ("demo", "lint", "bench", "docs") and not rest
    ok = ok or (cmd == "test" and rest in ([], ["--fast"])) or cmd == "notebooks"
    if not ok:
        print(__doc__)
        return 2
    py = ensure_env("dev,docs" if cmd == "docs" else "dev")
    try:
        if cmd == "demo":
            # --overwrite: the demo may be run again into its own folder.
            out = os.path.join("out", "reproduce")
            run(os.path.join(BIN, "feh-jax"), "reproduce", "--out", out, "--overwrite")
        elif cmd == "test":
            # Everything (the slow proofs included) unless --fast.
            sel = ["-m", "not slow"] if rest else []
            run(py, "-m", "pytest", "-q", "-n", "2", "--dist", "worksteal", "--durations=10", *sel)
        elif cmd == "notebooks":
            run(py, os.path.join("scripts", "run_notebooks.py"), *rest)
        elif cmd == "docs":
            # The stored notebook outputs are shown, not re-executed: a build of seconds.
            run(os.path.join(BIN, "mkdocs"), "build", "--strict", "--site-dir", "site")
        elif cmd == "lint":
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
