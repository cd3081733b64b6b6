"""The cache can never break a run: every fault injected into the cache folder or a stored
program ends in a correct result, with one warning that names the folder or the file."""

import hashlib
import json
import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import feh_jax as fj
from feh_jax import _compile
from feh_jax._compile import exported


@exported
def _wave(x, n):
    return {"y": jnp.cos(x) * n}


def _ref(x, n):
    return n * np.cos(np.asarray(x))


@pytest.fixture
def store(monkeypatch, tmp_path):
    """The stored programs on, in a folder of this test (JAX's entries stay in the suite's);
    the warnings already given forgotten."""
    folder = tmp_path / "cache"
    (folder / "exported").mkdir(parents=True)
    monkeypatch.setattr(_compile, "_CACHE_DIR", [folder])
    monkeypatch.setattr(_compile, "_STORE", [True])
    monkeypatch.setattr(_compile, "_WARNED", set())
    _wave.programs.clear()
    yield folder
    _wave.programs.clear()


def _stored(folder, x, n):
    key = _compile._program_key(_wave.__wrapped__, (x, n))[0]
    return folder / "exported" / f"_wave-{key}.exported"


def _deny_writes_under(monkeypatch, root):
    """Every `Path.write_bytes` under `root` raises PermissionError: a read-only folder
    (the suite runs as root, so chmod would not stop a write)."""
    real = Path.write_bytes

    def write_bytes(self, data):
        if str(self).startswith(str(root)):
            raise PermissionError(13, "Permission denied", str(self))
        return real(self, data)

    monkeypatch.setattr(Path, "write_bytes", write_bytes)


def _cache_warnings(record, text):
    return [str(w.message) for w in record if text in str(w.message)]


def _enable_fails(path_or_env, monkeypatch):
    """`enable_compilation_cache` on a folder that cannot be used: None, one warning naming
    the folder, and the process's cache (the suite's) left as it was."""
    before = (_compile._CACHE_DIR[0], _compile._STORE[0], jax.config.jax_compilation_cache_dir)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        assert fj.enable_compilation_cache(path_or_env) is None
    msgs = _cache_warnings(rec, "compilation cache folder")
    assert len(msgs) == 1 and "running without the cache" in msgs[0], msgs
    after = (_compile._CACHE_DIR[0], _compile._STORE[0], jax.config.jax_compilation_cache_dir)
    assert after == before
    return msgs[0]


def test_cache_dir_on_a_file(monkeypatch, tmp_path):
    f = tmp_path / "not-a-folder"
    f.write_text("x")
    monkeypatch.setenv("FEH_JAX_CACHE_DIR", str(f))
    assert str(f) in _enable_fails(None, monkeypatch)


def test_read_only_cache_folder(monkeypatch, tmp_path):
    _deny_writes_under(monkeypatch, tmp_path)
    msg = _enable_fails(tmp_path / "ro", monkeypatch)
    assert str(tmp_path / "ro") in msg and "Permission denied" in msg


def test_lock_file_that_cannot_be_opened(monkeypatch, tmp_path):
    (tmp_path / "c" / "xla" / ".lockfile").mkdir(parents=True)  # JAX's lock: not a file
    assert str(tmp_path / "c") in _enable_fails(tmp_path / "c", monkeypatch)


@pytest.mark.parametrize("where", ["cache_dir", "home"])
def test_defaults_command_runs_without_a_usable_cache(tmp_path, where):
    # A fresh `feh-jax defaults` process: the cache folder on a file, or a home that is a
    # file (as unwritable as a read-only home, for root too): one warning, the files written.
    f = tmp_path / "file"
    f.write_text("x")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("FEH_JAX_", "XDG_"))}
    env |= {"FEH_JAX_CACHE_DIR": str(f)} if where == "cache_dir" else {"HOME": str(f)}
    out = tmp_path / "out"
    r = subprocess.run(
        [sys.executable, "-m", "_feh_jax_cli", "defaults", "--out", str(out)],
        env=env,
        capture_output=True,
        text=True,
        cwd=Path(fj.__file__).parents[1],
    )
    assert r.returncode == 0, r.stderr
    assert r.stderr.count("compilation cache folder") == 1 and str(f) in r.stderr, r.stderr
    assert fj.load_params(out / "params.json") and fj.ForceTable.from_csv(out / "force_table.csv")


def test_store_write_fails_mid_run(store, monkeypatch):
    _deny_writes_under(monkeypatch, store)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        for n in (2, 3):  # two programs, one warning
            x = jnp.linspace(0.0, 1.0, 4 + n)
            np.testing.assert_allclose(np.asarray(_wave(x, n)["y"]), _ref(x, n))
    msgs = _cache_warnings(rec, "programs cannot be stored")
    assert len(msgs) == 1 and str(store / "exported") in msgs[0]
    assert not list((store / "exported").iterdir())  # no temporary file left either


def _damage_truncated(data):
    return data[:40]  # a kill mid-write: the JSON line cut


def _damage_flipped(data):
    i = len(data) // 2 + 7
    return data[:i] + bytes([data[i] ^ 0x10]) + data[i + 1 :]  # one bit of the program


@pytest.mark.parametrize("damage", [_damage_truncated, _damage_flipped])
def test_damaged_program_is_removed_and_rebuilt(store, damage):
    x = jnp.linspace(0.0, 1.0, 11)
    _wave(x, 5)
    path = _stored(store, x, 5)
    whole = path.read_bytes()
    path.write_bytes(damage(whole))
    _wave.programs.clear()  # a new process
    with pytest.warns(UserWarning, match=rf"{path.name} unusable .*removed; storing it afresh"):
        np.testing.assert_allclose(np.asarray(_wave(x, 5)["y"]), _ref(x, 5))
    head, _, body = path.read_bytes().partition(b"\n")
    assert json.loads(head)["sha256"] == hashlib.sha256(body).hexdigest()  # whole again
    _wave.programs.clear()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # and read without a word
        np.testing.assert_allclose(np.asarray(_wave(x, 5)["y"]), _ref(x, 5))


def test_mismatched_program_is_removed_and_rebuilt(store):
    # Another call's program under this call's key (a checksum that holds): refused by its
    # arguments' shapes, not run.
    x9, x7 = jnp.linspace(0.0, 1.0, 9), jnp.linspace(0.0, 1.0, 7)
    _wave(x9, 2)
    head, _, body = _stored(store, x9, 2).read_bytes().partition(b"\n")
    meta = json.loads(head) | {"key": _compile._program_key(_wave.__wrapped__, (x7, 2))[0]}
    path = _stored(store, x7, 2)
    path.write_bytes(json.dumps(meta).encode() + b"\n" + body)
    _wave.programs.clear()
    with pytest.warns(UserWarning, match=rf"{path.name} unusable .*shapes differ.*removed"):
        np.testing.assert_allclose(np.asarray(_wave(x7, 2)["y"]), _ref(x7, 2))
    assert path.read_bytes() != json.dumps(meta).encode() + b"\n" + body


def test_program_failing_on_its_first_call_is_rebuilt(store, monkeypatch):
    x = jnp.linspace(0.0, 1.0, 6)
    _wave(x, 4)
    path = _stored(store, x, 4)
    _wave.programs.clear()
    real, made = _compile._named_call, []

    def named_call(exp, name):  # the program read from disk does not compile here
        made.append(name)
        if len(made) > 1:
            return real(exp, name)

        def broken(*leaves):
            raise RuntimeError("INVALID_ARGUMENT: executable built for another platform")

        return broken

    monkeypatch.setattr(_compile, "_named_call", named_call)
    with pytest.warns(UserWarning, match=rf"{path.name} unusable .*another platform.*removed"):
        np.testing.assert_allclose(np.asarray(_wave(x, 4)["y"]), _ref(x, 4))
    assert len(made) == 2 and path.exists()  # exported and stored afresh


def test_a_moved_store_still_hits(store, monkeypatch):
    x = jnp.linspace(0.0, 1.0, 5)
    _wave(x, 3)
    moved = store.parent / "elsewhere"
    shutil.move(store, moved)
    monkeypatch.setattr(_compile, "_CACHE_DIR", [moved])
    _wave.programs.clear()
    exports = []
    real = jax.export.export
    monkeypatch.setattr(jax.export, "export", lambda *a, **k: exports.append(1) or real(*a, **k))
    np.testing.assert_allclose(np.asarray(_wave(x, 3)["y"]), _ref(x, 3))
    assert exports == []  # loaded from the moved folder, not traced and exported again


_JAX_HIT = """
import sys
import jax, jax.numpy as jnp
from jax import monitoring
import feh_jax as fj
hits = []
monitoring.register_event_listener(lambda e, **k: hits.append(e) if e.endswith("cache_hits") else 0)
fj.enable_compilation_cache(sys.argv[1])
jax.jit(lambda x: jnp.sin(x) * 3.25 + x**2)(jnp.arange(5.0)).block_until_ready()
print(len(hits))
"""


def test_jax_entries_hit_after_the_folder_moves(tmp_path):
    # JAX 0.10.2 hashes its XLA autotuning folder, inside the cache, into every key unless
    # that XLA cache is off (feh_jax turns it off): a moved cache would never hit.
    env = {k: v for k, v in os.environ.items() if k != "FEH_JAX_NO_CACHE"}

    def hits(folder):
        r = subprocess.run(
            [sys.executable, "-c", _JAX_HIT, str(folder)],
            env=env,
            capture_output=True,
            text=True,
            check=True,
        )
        return int(r.stdout.split()[-1])

    assert hits(tmp_path / "a") == 0
    shutil.move(tmp_path / "a", tmp_path / "b")
    assert hits(tmp_path / "b") >= 1
