"""Stored programs (`feh_jax._compile.exported`): a later process loads the stored program
instead of tracing it, with the same results, from a file in jax.export's own serialisation;
anything that cannot be stored falls back to tracing."""

import functools
import json
import os
import re
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import monitoring

import feh_jax as fj
from feh_jax._compile import _static_key, _Unkeyable, exported


class _Traces:
    """Counts the top-level traces (jaxpr) by function name while active."""

    def __init__(self):
        self.names, self.active = [], False
        monitoring.register_event_duration_secs_listener(self)

    def __call__(self, event, duration, fun_name=None, **kw):
        if self.active and event == "/jax/core/compile/jaxpr_trace_duration":
            self.names.append(fun_name)


_TRACES = _Traces()


@pytest.fixture(autouse=True)
def _store_programs():
    """The stored programs are opt-in (`feh_jax._compile._STORE`); these tests turn them on."""
    old = fj._compile._STORE[0]
    fj._compile._STORE[0] = True
    yield
    fj._compile._STORE[0] = old


@exported
def _toy(x, n):
    return {"y": jnp.sin(x) * n, "n": jnp.asarray(n)}


@exported
def _with_callback(x):
    jax.debug.callback(lambda v: None, x)
    return 2.0 * x


def test_stored_program_is_loaded_not_traced(model, table):
    # A second process is simulated by forgetting the in-process programs: the next call
    # must load the stored one from the cache folder (no trace of the solve) and give the
    # same numbers to the last bit.
    assert fj._compile._CACHE_DIR[0] is not None  # conftest turns the cache on
    a = fj.simulate(model, U=0.61, table=table, t1=1.9, fs=50.0)
    stored = list((fj._compile._CACHE_DIR[0] / "exported").glob("_solve_impl-*.exported"))
    assert stored
    fj._simulate._solve.programs.clear()
    _TRACES.names.clear()
    _TRACES.active = True
    try:
        b = fj.simulate(model, U=0.61, table=table, t1=1.9, fs=50.0)
    finally:
        _TRACES.active = False
    assert "_solve_impl_stored" in _TRACES.names  # loaded from the folder
    assert not [n for n in _TRACES.names if n in ("_solve_impl", "flat")], _TRACES.names
    np.testing.assert_array_equal(np.asarray(a.y), np.asarray(b.y))
    np.testing.assert_array_equal(np.asarray(a.out["F_l"]), np.asarray(b.out["F_l"]))


def test_static_values_and_shapes_are_keyed():
    # A new static value or a new shape is another program, never a stale one.
    x = jnp.linspace(0.0, 1.0, 5)
    for n in (2, 3):
        np.testing.assert_allclose(np.asarray(_toy(x, n)["y"]), n * np.sin(np.asarray(x)))
    x7 = jnp.linspace(0.0, 1.0, 7)
    np.testing.assert_allclose(np.asarray(_toy(x7, 3)["y"]), 3 * np.sin(np.asarray(x7)))
    _toy.programs.clear()  # from the stored programs, as a new process would
    np.testing.assert_allclose(np.asarray(_toy(x, 2)["y"]), 2 * np.sin(np.asarray(x)))
    assert int(_toy(x, 3)["n"]) == 3


def test_transformations_and_callbacks_fall_back():
    # Under grad the arguments are tracers: the traced program, with its derivative.
    g = jax.grad(lambda x: _toy(x, 3)["y"])(0.4)
    assert float(g) == pytest.approx(3 * np.cos(0.4), rel=1e-12)
    # A host callback cannot be stored: the program is traced as usual and runs.
    assert float(_with_callback(jnp.asarray(1.5))) == 3.0
    assert not list((fj._compile._CACHE_DIR[0] / "exported").glob("_with_callback-*"))


def test_static_keys():
    assert _static_key(0.1) != _static_key(float(np.nextafter(0.1, 1.0)))
    assert _static_key(1) != _static_key(1.0) != _static_key(True)
    assert _static_key(np.sin) == ("function", "numpy", "sin", "")
    p = functools.partial(np.add, 1.0)
    assert _static_key(p) != _static_key(functools.partial(np.add, 2.0))
    with pytest.raises(_Unkeyable):
        _static_key(lambda v: v)  # a local function may carry anything
    with pytest.raises(_Unkeyable):
        _static_key(object())


_KEYS = """
import sys
if sys.argv[1] == "1":  # another history of allocations before the functions are made
    junk = [compile(f"x = {i}", "junk", "exec") for i in range(3000)]
    import matplotlib.pyplot
import jax.numpy as jnp, numpy as np
import feh_jax as fj
from feh_jax import _compile, _stability, _sweep
m, tb = fj.default_model(), fj.default_table()
x = jnp.asarray(np.linspace(0.55, 0.7, 8)[:, None])
ts = jnp.asarray(np.arange(64) / 50.0)
calls = [
    (_sweep._run_lanes, (m, tb, x, ("U",), ts, jnp.asarray(60), jnp.asarray(0.01),
                         jnp.asarray(1e-3), 512)),
    (_stability._rest_scan, (m, tb, "U", jnp.linspace(0.5, 0.7, 5), None)),
]
print(" ".join(_compile._program_key(f.__wrapped__, a)[0] for f, a in calls))
"""


def test_keys_are_the_same_in_every_process():
    # The stored program is found by its key: the key must not depend on addresses or on
    # the string hash seed (a lambda inside the function, a set in a static field).
    def keys(seed):
        env = dict(os.environ, PYTHONHASHSEED=str(seed))
        out = subprocess.run(
            [sys.executable, "-c", _KEYS, str(seed)],
            env=env,
            capture_output=True,
            text=True,
            check=True,
        )
        return out.stdout.split()

    a, b = keys(1), keys(2)
    assert len(a) == 2 and a == b


_USER = """
import equinox as eqx
import jax.numpy as jnp


class Pump(eqx.Module):
    F: float

    def __call__(self, t):
        return self.F * jnp.{f}(t)


def drive(t):
    return jnp.{f}(t)
"""


def test_user_code_is_keyed(monkeypatch, tmp_path):
    # A class or function a user wrote is not in feh_jax's source hash: an edit of its body
    # under the same name must key another program, never load the old one.
    import importlib.util

    from feh_jax._compile import _user_code_key

    keys = []
    for i, f in enumerate(("sin", "cos", "cos")):
        path = tmp_path / str(i) / "user_effects.py"
        path.parent.mkdir()
        path.write_text(_USER.format(f=f))
        spec = importlib.util.spec_from_file_location("user_effects", path)
        mod = importlib.util.module_from_spec(spec)
        monkeypatch.setitem(sys.modules, "user_effects", mod)
        spec.loader.exec_module(mod)
        keys.append((_user_code_key((fj.default_model(), [mod.Pump(1.0)])), _static_key(mod.drive)))
    assert keys[0][0] != keys[1][0] and keys[0][1] != keys[1][1]
    assert keys[1] == keys[2]  # the same code, the same key
    assert _user_code_key((fj.default_model(), fj.default_table())) == ""  # the library's own


def test_code_without_source_is_not_stored(monkeypatch):
    # A class defined by exec (or in a REPL) has no source to key: its programs are traced.
    import types

    mod = types.ModuleType("user_exec")
    exec(_USER.format(f="sin"), mod.__dict__)
    monkeypatch.setitem(sys.modules, "user_exec", mod)
    with pytest.raises(_Unkeyable):
        _static_key(mod.drive)
    assert fj._compile._program_key(_toy.__wrapped__, ([mod.Pump(1.0)], 2)) is None


def test_stored_file_is_jax_export_not_pickle(tmp_path):
    # The file is a JSON line (key and output structure) then `Exported.serialize()`: reading
    # it runs no code. A damaged file is reported by name and stored afresh.
    x = jnp.linspace(0.0, 1.0, 9)
    np.testing.assert_allclose(np.asarray(_toy(x, 4)["y"]), 4 * np.sin(np.asarray(x)))
    folder = fj._compile._CACHE_DIR[0] / "exported"
    path = folder / f"_toy-{fj._compile._program_key(_toy.__wrapped__, (x, 4))[0]}.exported"
    head, _, body = path.read_bytes().partition(b"\n")
    meta = json.loads(head)
    assert meta["out"] == {"dict": {"n": "leaf", "y": "leaf"}}
    exp = jax.export.deserialize(bytearray(body))
    assert [a.shape for a in exp.in_avals] == [(9,)]
    path.write_bytes(head + b"\n" + body[: len(body) // 2])  # truncated
    _toy.programs.clear()
    with pytest.warns(UserWarning, match=re.escape(path.name)):
        np.testing.assert_allclose(np.asarray(_toy(x, 4)["y"]), 4 * np.sin(np.asarray(x)))
    jax.export.deserialize(bytearray(path.read_bytes().partition(b"\n")[2]))  # whole again


def test_module_outputs_are_rebuilt():
    # An equinox Module's output structure (static fields included) survives the JSON form.
    from feh_jax._compile import _LEAF, _describe, _rebuild

    tr = fj.simulate(fj.default_model(), 0.63, t1=0.5, fs=20.0, check=False)
    tree = jax.tree.structure((tr, {"a": None, "b": [1.5, "s"]}))
    d = _describe(jax.tree.unflatten(tree, [_LEAF] * tree.num_leaves))
    assert jax.tree.structure(_rebuild(json.loads(json.dumps(d)))) == tree


def test_ravel_pytree_unravel_is_a_keyed_static_argument():
    from feh_jax._compile import ravel_pytree

    theta = {"a": jnp.asarray(1.5), "b": jnp.arange(3.0), "c": jnp.ones((2, 2))}
    flat, unravel = ravel_pytree(theta)
    ref_flat, ref_unravel = jax.flatten_util.ravel_pytree(theta)
    np.testing.assert_array_equal(np.asarray(flat), np.asarray(ref_flat))
    back, ref = unravel(2 * flat), ref_unravel(2 * flat)
    assert jax.tree.structure(back) == jax.tree.structure(ref)
    for u, v in zip(jax.tree.leaves(back), jax.tree.leaves(ref), strict=True):
        assert u.dtype == v.dtype
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))
    assert unravel == ravel_pytree(theta)[1] and hash(unravel) == hash(ravel_pytree(theta)[1])
    assert _static_key(unravel) == _static_key(ravel_pytree(theta)[1])


_RAISE = """
import warnings
import jax.numpy as jnp
import feh_jax as fj
from feh_jax import _compile
with warnings.catch_warnings(record=True) as w:
    warnings.simplefilter("always")
    fj.enable_compilation_cache(store_programs=True)
print(_compile.checks_are_callbacks(), any("EQX_ON_ERROR=nan" in str(x.message) for x in w))
"""


def test_checks_as_callbacks_warn_and_are_not_stored():
    # The suite runs as the CLI does (conftest: EQX_ON_ERROR=nan); under equinox's default a
    # program holds host callbacks, which JAX does not cache: said once, nothing stored.
    assert not fj._compile.checks_are_callbacks()
    env = dict(os.environ, EQX_ON_ERROR="raise")
    env.pop("FEH_JAX_NO_CACHE", None)
    out = subprocess.run(
        [sys.executable, "-c", _RAISE], env=env, capture_output=True, text=True, check=True
    )
    assert out.stdout.split() == ["True", "True"]


@pytest.mark.parametrize(
    "x", [0.63, 3, True, [0.1, 0.2], np.arange(4), np.float32(1.5), np.ones((2, 3), np.int32)]
)
def test_float_array_is_jnp_asarray_without_a_program(x, compiles):
    from feh_jax._compile import float_array

    jax.clear_caches()  # so that jnp.asarray would compile here (checked: 1 program)
    with compiles() as c:
        got = float_array(x)
    assert c.count() == 0
    ref = jnp.asarray(x, dtype=float)
    assert got.aval == ref.aval and got.weak_type == ref.weak_type
    np.testing.assert_array_equal(np.asarray(got), np.asarray(ref))
    traced = jax.jit(float_array)(jnp.asarray(x))  # tracers: jnp.asarray's own path
    assert traced.dtype == ref.dtype


def test_import_leaves_the_solver_libraries_for_tracing():
    """diffrax, optimistix and lineax are imported where a program is traced, not by
    `import feh_jax`: a warm CLI call that loads stored programs never needs them (0.2 s)."""
    code = (
        "import sys, feh_jax; "
        "print(sorted(m for m in ('diffrax', 'optimistix', 'lineax') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
