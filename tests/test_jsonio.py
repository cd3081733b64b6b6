"""The one JSON writer: strict and atomic."""

import json
import os

import jax.numpy as jnp
import numpy as np
import pytest

from feh_jax._jsonio import write_json


def test_strict_json_numbers_arrays_and_non_finite(tmp_path):
    p = tmp_path / "x.json"
    write_json(
        p,
        {
            "a": np.float32(1.5),
            "b": [np.nan, np.inf, -np.inf],
            "c": np.arange(3),
            "d": jnp.asarray([[1.0, 2.0]]),
            "e": (True, None, "s"),
            3: np.int64(7),
            "f": np.bool_(True),
        },
    )
    text = p.read_text()
    assert "NaN" not in text and "Infinity" not in text and text.endswith("\n")
    d = json.loads(text)
    assert d == {
        "a": 1.5,
        "b": [None, None, None],
        "c": [0, 1, 2],
        "d": [[1.0, 2.0]],
        "e": [True, None, "s"],
        "3": 7,
        "f": True,
    }


def test_atomic_write_leaves_the_old_file_on_failure(tmp_path):
    p = tmp_path / "x.json"
    write_json(p, {"ok": 1})
    with pytest.raises(TypeError):
        write_json(p, {"bad": object()})
    assert json.loads(p.read_text()) == {"ok": 1}
    assert os.listdir(tmp_path) == ["x.json"]  # no temporary file left behind
