"""One JSON writer for every output: strict JSON, written atomically."""

from __future__ import annotations

import json
import math
import os
import tempfile

__all__ = ["write_json"]


def _strict(x):
    """`x` with every non-finite float as None (JSON has no NaN or infinity)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _strict(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_strict(v) for v in x]
    return x


def write_json(path, obj) -> None:
    """Write `obj` to `path` as strict JSON (NaN and infinities as null), through a
    temporary file in the same folder moved into place (`os.replace`) once complete, so a
    reader never sees a partial file."""
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(_strict(obj), fh, indent=2, allow_nan=False)
            fh.write("\n")
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise
