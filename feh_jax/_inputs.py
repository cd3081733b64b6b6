"""Reading the files a user hands over (params.json, a force table, a campaign and its
records): whatever the file holds, a `ValueError` that names it, never a traceback.

A folder where a file belongs, a missing or unreadable file, bytes that are not UTF-8 text,
JSON that does not parse or that is nested deeper than Python's reader follows: each is one
line naming the file and what was wrong. The values inside are checked by their readers
against the ranges their classes declare ([`Coefficient`][]`.limits`).
"""

from __future__ import annotations

import json
import os

__all__ = ["read_text", "read_json"]


def read_text(path) -> str:
    """The text of the file at `path`, decoded as UTF-8 (a byte-order mark is dropped).

    **Raises:** `ValueError` naming the file for a folder, a missing or unreadable file,
    or bytes that are not UTF-8."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise ValueError(f"{path}: is a folder, not a file")
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file") from None
    except OSError as e:
        raise ValueError(f"{path}: cannot be read ({e.strerror or e})") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise ValueError(
            f"{path}: not UTF-8 text (byte {data[e.start]:#04x} at offset {e.start}); "
            f"save it as UTF-8"
        ) from None


def read_json(path):
    """The JSON document in the file at `path` ([`read_text`][]).

    **Raises:** `ValueError` naming the file for what `read_text` refuses, invalid JSON,
    or nesting deeper than the interpreter's recursion limit."""
    text = read_text(path)
    path = os.fspath(path)
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    except RecursionError:
        raise ValueError(
            f"{path}: JSON nested too deeply to read (the files of feh_jax are a few levels deep)"
        ) from None
