"""The one JSON writer of feh_jax's outputs: strict JSON, written atomically.

Strict: `NaN`, `inf` and `-inf` (which Python's `json` writes as the non-standard `NaN`,
`Infinity`) become `null`, so that every JSON reader accepts the file; numpy and JAX scalars
and arrays become numbers and lists. Atomic: the text goes to a temporary file in the same
folder, then `os.replace` puts it in place, so a reader (or a crash) never sees half a file.
"""

from __future__ import annotations

import json
import math
import os
import uuid

import numpy as np

__all__ = ["strict_json", "write_json"]


def strict_json(obj):
    """`obj` with non-finite floats as None, numpy/JAX scalars and arrays as Python numbers
    and lists, tuples as lists and mapping keys as strings."""
    if isinstance(obj, dict):
        return {str(k): strict_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [strict_json(v) for v in obj]
    if obj is None or isinstance(obj, str | bool):
        return obj
    if isinstance(obj, int):
        return obj
    if isinstance(obj, float):
        return float(obj) if math.isfinite(obj) else None
    if hasattr(obj, "shape") and hasattr(obj, "dtype"):  # numpy or JAX array or scalar
        a = np.asarray(obj)
        return strict_json(a.tolist()) if a.ndim else strict_json(a.item())
    raise TypeError(f"cannot write {type(obj).__name__} to JSON")


def write_json(path, obj, indent: int = 2) -> None:
    """Write `obj` to `path` as strict JSON (module docstring), ending with a newline.

    **Raises:** `TypeError` for a value that has no JSON form (the file is left as it was).
    """
    text = json.dumps(strict_json(obj), indent=indent, allow_nan=False) + "\n"
    path = os.fspath(path)
    # A unique name beside the target (same file system, so os.replace is atomic); opened
    # with "x" so that the user's umask sets its permissions, as for a plain open().
    tmp = os.path.join(
        os.path.dirname(os.path.abspath(path)),
        f".{os.path.basename(path)}.{uuid.uuid4().hex}.tmp",
    )
    try:
        with open(tmp, "x") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
