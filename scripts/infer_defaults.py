"""Infer the values the paper leaves out and rewrite feh_jax/data/ (see feh_jax/_infer_defaults.py)."""

import sys

import feh_jax._infer_defaults as inf

if __name__ == "__main__":
    out = sys.argv[1] if len(sys.argv) > 1 else None
    inf.infer_defaults(out)
