"""The one home of feh_jax's file writes: every output goes through [`atomic_path`][], and
JSON through [`write_json`][], strict, CSV through [`write_csv`][].

Atomic: the bytes go to a temporary file in the same folder, and `os.replace` puts it in
place only once it is complete, so that a reader, a kill or a full disk never leaves half a
file: the target is the previous complete file, or the new complete one, or absent.
Strict: `NaN`, `inf` and `-inf` (which Python's `json` writes as the non-standard `NaN`,
`Infinity`) become `null`, so that every JSON reader accepts the file; numpy and JAX scalars
and arrays become numbers and lists.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import uuid

import numpy as np

__all__ = ["atomic_path", "strict_json", "write_csv", "write_json"]


@contextlib.contextmanager
def atomic_path(path):
    """A temporary path beside `path` to write to; on leaving the block without an error it
    replaces `path` (`os.replace`, atomic on one file system), on any error or interrupt
    (`KeyboardInterrupt` too) it is removed and `path` is left as it was.

    The temporary name ends in `.tmp`, so writers that pick a format from the name
    (matplotlib's `savefig`) must be told it. An `OSError` names `path`, not the
    temporary file.

    **Arguments:** `path` the file to write (str or path-like).

    **Yields:** the temporary path (str), not yet created.
    """
    path = os.fspath(path)
    # A unique hidden name in the target's folder (same file system, so os.replace is
    # atomic); the writer creates it with a plain open(), so the user's umask applies.
    tmp = os.path.join(
        os.path.dirname(os.path.abspath(path)),
        f".{os.path.basename(path)}.{uuid.uuid4().hex}.tmp",
    )
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if isinstance(e, OSError) and e.errno and e.filename in (None, tmp):
            raise OSError(e.errno, e.strerror, path) from e
        raise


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
    """Write `obj` to `path` as strict JSON (module docstring), ending with a newline,
    atomically ([`atomic_path`][]).

    **Raises:** `TypeError` for a value that has no JSON form (the file is left as it was).
    """
    text = json.dumps(strict_json(obj), indent=indent, allow_nan=False) + "\n"
    with atomic_path(path) as tmp, open(tmp, "x") as fh:
        fh.write(text)


def write_csv(path, header, rows) -> None:
    """Write a CSV file atomically ([`atomic_path`][]): the `header` row, then `rows` (an
    iterable of rows, each a sequence of already formatted fields)."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(header)
        wr.writerows(rows)
