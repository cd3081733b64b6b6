"""What triggers compilation, the persistent compilation cache, and stored programs.

feh_jax's compiled programs (`simulate`, `sweep`, calibration, diagnosis) are traced once per
*structure* and reused for new *values*:

- values (U, initial state, every model and table parameter, tolerances, the fixed step)
  are traced arrays: a new value never recompiles;
- the number of saved samples is padded to a size bucket (`bucket`), so a new `t1` or `fs`
  compiles once per bucket, and the number of sweep lanes likewise;
- a new structure compiles: another solver, adaptive versus fixed step, `n_modes`, the set
  of effects, the table's grid shape, `max_steps`, `throw`, an adjoint.

[`enable_compilation_cache`][] keeps the compiled programs on disk (JAX's persistent cache),
so a second process skips compilation. The CLI turns it on; the Python API on request. JAX
caches no program that holds a host callback, and equinox's runtime checks (`eqx.error_if`,
diffrax's checks of the saved times among them) are host callbacks unless the environment
sets `EQX_ON_ERROR=nan` (or `off`) before equinox is imported: the `feh-jax` command sets it
for its own process (`_feh_jax_cli`); in Python it is the user's choice.

The persistent cache skips compilation, not tracing: a second process still traces and
lowers each program in Python (seconds for the large ones). The main programs are therefore
wrapped in [`exported`][]: with the cache and the store on, their lowered program is also
kept on disk in `jax.export`'s own serialisation (`Exported.serialize`, which cannot run
code when read), keyed by the structure and shapes of the arguments, the static values, how
equinox lowers a check, the versions of the libraries and a hash of feh_jax's own source, so
that a second process loads it instead of tracing (the persistent cache then supplies the
compiled binary). Anything that cannot be stored (a host callback, several devices, a
static argument without a stable key) is traced as by `eqx.filter_jit`. A fault of the cache
never breaks a run: an unusable folder is skipped with one warning, a damaged or
mismatched stored program is removed, named and stored afresh.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import importlib.metadata as md
import inspect
import json
import os
import sys
import warnings
from pathlib import Path

import equinox as eqx
import jax
import jax.flatten_util
import numpy as np

__all__ = [
    "enable_compilation_cache",
    "cache_dir",
    "bucket",
    "exported",
    "float_array",
    "ravel_pytree",
]

# Whether the persistent cache is on, and where (None: off).
_CACHE_DIR: list = [None]
# Stored (jax.export) programs: opt-in in the library, on in the CLI.
_STORE: list = [False]
_SUFFIX = ".exported"
_NO_SERIALISER: list = []  # the ImportError, once warned
_WARNED: set = set()  # the folders where storing failed, each warned about once


def bucket(n: int, minimum: int = 64) -> int:
    """The padded size for `n` items: the smallest 2^k or 3·2^(k-1) >= n (at most a third
    wasted), and at least `minimum`."""
    n = max(int(n), int(minimum))
    p = 1 << (n - 1).bit_length()  # smallest power of two >= n
    return 3 * p // 4 if 3 * p // 4 >= n else p


def float_array(x):
    """`jnp.asarray(x, dtype=float)`, for host values (Python numbers, sequences, NumPy
    arrays) without the conversion program that jnp.asarray compiles, or loads from the
    cache, for each new shape in every process: the same float64 array, put on the device.
    Device arrays and tracers go through jnp.asarray."""
    if isinstance(x, (bool, int, float, list, tuple, np.ndarray, np.generic)):
        return jax.device_put(np.asarray(x, dtype=float))
    return jax.numpy.asarray(x, dtype=float)


def env_flag(name: str, default: bool = False) -> bool:
    """An on/off switch from the environment: unset is `default`, empty or "0" is off,
    anything else on."""
    value = os.environ.get(name)
    if value is None:
        return default
    return value.strip() not in ("", "0")


def cache_dir() -> Path:
    """`$FEH_JAX_CACHE_DIR`, else `$XDG_CACHE_HOME/feh_jax`, else `~/.cache/feh_jax`."""
    if os.environ.get("FEH_JAX_CACHE_DIR"):
        return Path(os.environ["FEH_JAX_CACHE_DIR"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base).expanduser() / "feh_jax"


def enable_compilation_cache(path=None, *, store_programs: bool | None = None) -> Path | None:
    """Turn on JAX's persistent compilation cache for this process, in `path` (default
    [`cache_dir`][]: `~/.cache/feh_jax`; JAX's entries go to its `xla/` folder).

    `FEH_JAX_NO_CACHE=1` in the environment turns it off (returns None).

    `store_programs` (default: `FEH_JAX_STORE_PROGRAMS=1` in the environment) also stores
    the main programs with `jax.export` ([`exported`][]), so that a later process skips
    tracing them too. Off by default in Python, on in the CLI.

    Programs that hold a host callback are neither cached nor stored. equinox's runtime
    checks, diffrax's among them, are host callbacks unless `EQX_ON_ERROR=nan` (or `off`)
    is in the environment before equinox is imported (equinox reads it once); a one-time
    `UserWarning` says so when they are. feh_jax checks its values in Python, so it loses
    nothing with `EQX_ON_ERROR=nan`; your own `eqx.error_if` then returns NaN instead of
    raising.

    A folder that cannot be used (a file in its place, read-only, no home folder, its lock
    file not openable) is proved so before anything is set, and the process runs without
    the cache, with one `UserWarning` that names it (docs: compilation, what survives what).

    **Returns:** the cache folder, or None when turned off or unusable.
    """
    if env_flag("FEH_JAX_NO_CACHE"):
        return None
    try:
        path = Path(path).expanduser() if path is not None else cache_dir()
        _prepare(path)
    except (OSError, RuntimeError) as e:  # RuntimeError: no home folder to expand
        warnings.warn(
            f"feh_jax: the compilation cache folder {path or '~/.cache/feh_jax'} cannot be "
            f"used ({e}); running without the cache (set FEH_JAX_CACHE_DIR to a writable "
            "folder, or FEH_JAX_NO_CACHE=1)",
            UserWarning,
            stacklevel=2,
        )
        return None
    jax.config.update("jax_compilation_cache_dir", str(path / "xla"))
    # JAX (0.10.2) also points XLA's GPU autotuning cache into the folder, and that path is
    # part of every entry's key: a cache moved or restored elsewhere would never hit. The
    # compiled programs hold the autotuned kernels already; without it the key has no path.
    jax.config.update("jax_persistent_cache_enable_xla_caches", "none")
    # Every program, however small: loading one takes milliseconds, compiling the many small
    # eager ops of a CLI call took seconds of a warm start (benchmarks/README.md).
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    # A size limit turns on JAX's file lock around cache reads and writes (filelock). Without
    # it an entry is written in place, and a second process (a test worker, a notebook
    # kernel) can read it half-written: an XLA abort, seen once in a two-worker suite run.
    jax.config.update("jax_compilation_cache_max_size", 4 * 2**30)
    _CACHE_DIR[0] = path
    if store_programs is None:
        store_programs = env_flag("FEH_JAX_STORE_PROGRAMS")
    _STORE[0] = bool(store_programs)
    if checks_are_callbacks():
        warnings.warn(
            "feh_jax: equinox's runtime checks are host callbacks in this process "
            f"(EQX_ON_ERROR={os.environ.get('EQX_ON_ERROR', 'raise')!r} when equinox was "
            "imported), and JAX caches no program that holds one: simulate's and the sweep's "
            "programs will compile in every process. Set EQX_ON_ERROR=nan in the environment "
            "before starting Python (the feh-jax command does).",
            UserWarning,
            stacklevel=2,
        )
    return path


def _prepare(path: Path) -> None:
    """Create the cache's folders and prove them writable, as JAX and the store will need
    them: an entry, JAX's lock file (`xla/.lockfile`), a stored program.

    **Raises:** `OSError` (a file where the folder belongs, a read-only folder, a full disk).
    """
    # A folder of its own for JAX's entries: with a size limit JAX 0.10.2 reads the access
    # time of every entry before each write, and one entry written without a limit (another
    # tool, an older feh_jax, which wrote to `path` itself) made every later write fail.
    for sub in ("xla", "exported"):
        (path / sub).mkdir(parents=True, exist_ok=True)
        probe = path / sub / f".probe-{os.getpid()}-{id(path)}"
        probe.write_bytes(b"feh_jax")
        probe.unlink()
    with open(path / "xla" / ".lockfile", "a"):
        pass


def _warn_folder(folder: Path, e: Exception) -> None:
    """One warning per folder and process that stored programs cannot be kept or read
    there (the run goes on, tracing them)."""
    if str(folder) not in _WARNED:
        _WARNED.add(str(folder))
        warnings.warn(
            f"feh_jax: programs cannot be stored in or read from {folder} ({e}); running "
            "without them",
            UserWarning,
            stacklevel=4,
        )


@functools.cache
def _error_check_lowering() -> str:
    """The jaxpr of one `eqx.error_if` in this process: how equinox lowers its runtime
    checks (set by `EQX_ON_ERROR` when equinox was imported)."""
    x = np.float64(1.0)
    return str(jax.make_jaxpr(lambda v: eqx.error_if(v, v < 0, "feh_jax probe"))(x))


def checks_are_callbacks() -> bool:
    """Whether equinox's runtime checks are host callbacks in this process (`EQX_ON_ERROR`
    neither `nan` nor `off` when equinox was imported)."""
    return "callback" in _error_check_lowering()


# ---------------------------------------------------------------------------------------
# Stored (exported) programs: a second process skips tracing and lowering.

_PLAIN = (str, int, float, bool, complex, type(None))
# Modules whose code is covered by the fingerprint's versions or feh_jax's source hash.
_LIBRARIES = (
    "feh_jax", "equinox", "diffrax", "jax", "jaxlib", "optax", "lineax", "optimistix",
    "interpax", "numpy", "builtins",
)  # fmt: skip


class _Unkeyable(Exception):
    """A static argument with no stable key across processes."""


@functools.cache
def _fingerprint() -> str:
    """What a stored program depends on besides its arguments: the library versions and
    feh_jax's own source and data files (any edit invalidates every stored program)."""
    h = hashlib.sha256()
    for lib in ("jax", "jaxlib", "equinox", "diffrax", "interpax", "optimistix", "lineax"):
        try:
            h.update(f"{lib}={md.version(lib)};".encode())
        except md.PackageNotFoundError:
            h.update(f"{lib}=?;".encode())
    here = Path(__file__).parent
    data = [f for f in (here / "data").glob("*") if f.is_file() and f.suffix != ".pyc"]
    for f in sorted(here.glob("*.py")) + sorted(data):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def _aval_key(x):
    a = jax.typeof(x)
    return (tuple(a.shape), str(a.dtype), bool(a.weak_type))


@dataclasses.dataclass(frozen=True)
class Unravel:
    """The inverse of [`ravel_pytree`][] for one structure: a static argument of a stored
    program with a key (the function `jax.flatten_util.ravel_pytree` returns has none)."""

    treedef: jax.tree_util.PyTreeDef
    avals: tuple  # (shape, dtype) of each leaf

    def __call__(self, flat):
        template = jax.tree.unflatten(self.treedef, [np.zeros(s, d) for s, d in self.avals])
        return jax.flatten_util.ravel_pytree(template)[1](flat)


def ravel_pytree(tree):
    """`jax.flatten_util.ravel_pytree(tree)`: the leaves as one 1-D array, and the function
    back, here an [`Unravel`][] that can be a static argument of an [`exported`][] program."""
    flat, _ = jax.flatten_util.ravel_pytree(tree)
    leaves, treedef = jax.tree.flatten(tree)
    avals = tuple((tuple(np.shape(x)), np.dtype(jax.numpy.result_type(x)).str) for x in leaves)
    return flat, Unravel(treedef, avals)


def _static_key(x):
    """A key for a static (non-array) argument that is the same in every process and
    differs for any two values that could trace differently; `_Unkeyable` otherwise."""
    if isinstance(x, _PLAIN):
        return (type(x).__name__, x)
    if isinstance(x, tuple | list):
        return (type(x).__name__, tuple(_static_key(v) for v in x))
    if isinstance(x, jax.tree_util.PyTreeDef):
        return ("treedef", _printed(x))
    if isinstance(x, np.dtype) or (isinstance(x, type) and issubclass(x, np.generic)):
        return ("dtype", str(np.dtype(x)))
    if isinstance(x, Unravel):
        return ("unravel", _printed(x.treedef), x.avals)
    if isinstance(x, functools.partial):
        kw = tuple(sorted((k, _static_key(v)) for k, v in x.keywords.items()))
        return ("partial", _static_key(x.func), _static_key(tuple(x.args)), kw)
    if callable(x) and _is_global(x):
        # A module's own function is the same object in every process (its code is keyed by
        # the library versions and feh_jax's source); a local one may close over values.
        # A user's function is not in feh_jax's source hash: its source is keyed too.
        return ("function", x.__module__, x.__qualname__, _source_key(x) if _is_users(x) else "")
    raise _Unkeyable(x)


def _printed(treedef) -> str:
    # A summarised array ("...") or an object printed by its address, in a static field,
    # could stand for different values under one key.
    s = str(treedef)
    if "..." in s or " at 0x" in s:
        raise _Unkeyable(s)
    return s


def _source_key(obj) -> str:
    """A hash of the source code of a function or class outside the libraries (an effect a
    user wrote), which feh_jax's source hash does not cover; `_Unkeyable` without source
    (defined in a REPL or by `exec`)."""
    try:
        src = inspect.getsource(obj)
    except (OSError, TypeError) as e:
        raise _Unkeyable(obj) from e
    return hashlib.sha256(src.encode()).hexdigest()[:16]


def _user_code_key(args) -> str:
    """A hash of the source of every class in `args` defined outside the libraries: its
    name and fields print in the treedef, its methods do not, and an edit of them must not
    load the program traced from the old code."""
    seen: dict = {}

    def visit(x):
        if isinstance(x, list | tuple):
            for v in x:
                visit(v)
        elif isinstance(x, dict):
            for v in x.values():
                visit(v)
        elif isinstance(x, eqx.Module):
            for cls in type(x).__mro__:
                if issubclass(cls, eqx.Module) and cls not in seen and _is_users(cls):
                    seen[cls] = _source_key(cls)
            for f in dataclasses.fields(x):
                visit(getattr(x, f.name, None))

    visit(args)
    if not seen:
        return ""
    names = sorted(f"{c.__module__}.{c.__qualname__}={k}" for c, k in seen.items())
    return "|user:" + hashlib.sha256(";".join(names).encode()).hexdigest()[:16]


def _is_users(obj) -> bool:
    return (getattr(obj, "__module__", "") or "").split(".")[0] not in _LIBRARIES


def _is_global(f) -> bool:
    obj = sys.modules.get(getattr(f, "__module__", None) or "")
    for part in (getattr(f, "__qualname__", None) or "<>").split("."):
        obj = getattr(obj, part, None)
    return obj is f


def exported(fn):
    """Wrap `fn` (a pure function of pytrees, jitted with `eqx.filter_jit` semantics: arrays
    are traced, everything else is static) so that, while the persistent compilation cache
    and the store are on ([`enable_compilation_cache`][]), its lowered program is stored on
    disk with `jax.export` and later processes load it instead of tracing `fn`.

    The stored program is keyed by the arguments' structure, shapes and dtypes, the static
    values, how equinox lowers a check, the backend and [`_fingerprint`][]. With the cache
    or the store off, under a transformation, with several devices, with equinox's checks as
    host callbacks, or whenever the export fails (a host callback in the program), `fn` is
    traced and compiled as by `eqx.filter_jit`. The compiled program is named after `fn`."""
    jitted = eqx.filter_jit(fn)
    programs: dict = {}  # key -> (jitted call, output treedef, file it came from); None: refused

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        if kwargs or _CACHE_DIR[0] is None or not _STORE[0] or jax.device_count() > 1:
            return jitted(*args, **kwargs)  # keyword calls: traced, as by eqx.filter_jit
        keyed = None if checks_are_callbacks() else _program_key(fn, args)
        if keyed is None:
            return jitted(*args)
        key, leaves, dyn_tree, static = keyed
        if key not in programs:
            programs[key] = _load_or_export(fn, key, leaves, dyn_tree, static)
        prog = programs[key]
        if prog is None:
            return jitted(*args)
        call, out_tree, path = prog
        if path is None:
            return jax.tree.unflatten(out_tree, call(*leaves))
        # The first call of a program read from disk: one that fails to compile or run (a
        # file that does not match its key) is removed and exported afresh.
        try:
            out = call(*leaves)
        except Exception as e:
            _discard(path, e)
            # Not removable (a read-only cache): traced, as without a store.
            programs[key] = None if path.exists() else _load_or_export(fn, *keyed)
            return wrapper(*args)
        programs[key] = (call, out_tree, None)
        return jax.tree.unflatten(out_tree, out)

    wrapper.jitted = jitted
    wrapper.programs = programs
    return wrapper


def _program_key(fn, args):
    """`(key, array leaves, their treedef, the static part)` of a call of `fn`, the key the
    same in every process for the same program; None where the call cannot be keyed (traced
    arguments, a static value without a stable key)."""
    dyn, static = eqx.partition(args, eqx.is_array)
    leaves, dyn_tree = jax.tree.flatten(dyn)
    st_leaves, st_tree = jax.tree.flatten(static)
    if any(isinstance(x, jax.core.Tracer) for x in leaves):
        return None
    try:
        st_key = [_static_key(x) for x in st_leaves]
        own = _source_key(fn) if _is_users(fn) else ""
        structure = _printed(dyn_tree) + _printed(st_tree) + _user_code_key(args)
    except _Unkeyable:
        return None
    key_src = repr(
        (
            fn.__module__,
            fn.__qualname__,
            own,
            structure,
            st_key,
            [_aval_key(x) for x in leaves],
            _error_check_lowering(),
            jax.default_backend(),
            bool(jax.config.jax_enable_x64),
            _fingerprint(),
        )
    )
    return hashlib.sha256(key_src.encode()).hexdigest()[:40], leaves, dyn_tree, static


# The output's structure is stored as JSON beside the program: jax.export serialises only
# built-in containers, and an equinox Module's treedef has no serialisation of its own.
class _Leaf:
    pass


_LEAF = _Leaf()


def _describe(x):
    """`x` (an output with `_LEAF` for each array) as JSON-able nested data."""
    if x is _LEAF:
        return "leaf"
    if isinstance(x, bool | int | float | str | type(None)):
        return {"value": x}
    if type(x) in (tuple, list):
        return {type(x).__name__: [_describe(v) for v in x]}
    if type(x) is dict and all(type(k) is str for k in x):
        return {"dict": {k: _describe(v) for k, v in x.items()}}
    if isinstance(x, eqx.Module) and not _is_users(type(x)):
        fields = {f.name: _describe(getattr(x, f.name)) for f in dataclasses.fields(x)}
        return {"module": type(x).__module__, "class": type(x).__qualname__, "fields": fields}
    raise _Unkeyable(x)


def _rebuild(d):
    """The inverse of `_describe`, with 0 for each array; only classes of modules already
    imported, and only equinox Modules, are rebuilt (the file names them)."""
    if d == "leaf":
        return 0
    if "value" in d:
        return d["value"]
    if "tuple" in d or "list" in d:
        items = [_rebuild(v) for v in d.get("tuple", d.get("list"))]
        return tuple(items) if "tuple" in d else items
    if "dict" in d:
        return {k: _rebuild(v) for k, v in d["dict"].items()}
    cls = sys.modules[d["module"]]
    for part in d["class"].split("."):
        cls = getattr(cls, part)
    if not (isinstance(cls, type) and issubclass(cls, eqx.Module)):
        raise TypeError(f"{d['module']}.{d['class']} is not an equinox Module")
    obj = object.__new__(cls)  # the fields as they were, without __init__'s conversions
    for k, v in d["fields"].items():
        object.__setattr__(obj, k, _rebuild(v))
    return obj


def _named_call(exp, name):
    """The stored program as a jitted call named `NAME_stored` (compile counts by name still
    find `NAME`; its trace, which only binds the stored program, is told apart)."""

    def call(*leaves):
        return exp.call(*leaves)

    call.__name__ = call.__qualname__ = f"{name}_stored"
    return jax.jit(call)


def _read(path: Path, key: str, leaves):
    """(Exported, output treedef) from a stored file, or None where it is absent or cannot
    be used: a damaged file (truncated, altered: its checksum tells) or one that does not
    match the call is removed, with a warning naming it, and stored afresh."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as e:  # an unreadable folder: run without it
        _warn_folder(path.parent, e)
        return None
    try:
        head, _, body = data.partition(b"\n")
        meta = json.loads(head)
        if meta.get("key") != key:
            raise ValueError("the key inside differs from its name")
        if meta.get("sha256") != hashlib.sha256(body).hexdigest():
            raise ValueError("its checksum does not match: truncated or altered")
        exp = jax.export.deserialize(bytearray(body))
        if [(tuple(a.shape), str(a.dtype)) for a in exp.in_avals] != [
            _aval_key(x)[:2] for x in leaves
        ]:
            raise ValueError("its arguments' shapes differ from the call's")
        out_tree = jax.tree.structure(_rebuild(meta["out"]))
        if out_tree.num_leaves != len(exp.out_avals):
            raise ValueError("its outputs differ from the structure it records")
        return exp, out_tree
    except Exception as e:
        _discard(path, e)
        return None


def _discard(path: Path, e: Exception) -> None:
    """Remove a stored program that cannot be used, saying which and why."""
    try:
        path.unlink(missing_ok=True)
        done = "removed; storing it afresh"
    except OSError as err:
        done = f"could not be removed ({err})"
    warnings.warn(f"feh_jax: stored program {path} unusable ({e}); {done}", stacklevel=5)


def _load_or_export(fn, key, leaves, dyn_tree, static):
    """(jitted call, output treedef, the file it was read from or None) from the stored
    program, else export and store it; None where `fn` cannot be exported."""
    folder = Path(_CACHE_DIR[0]) / "exported"
    path = folder / f"{fn.__name__}-{key}{_SUFFIX}"
    stored = _read(path, key, leaves)
    if stored is not None:
        return _named_call(stored[0], fn.__name__), stored[1], path
    box = []

    def flat(*xs):
        out = fn(*eqx.combine(jax.tree.unflatten(dyn_tree, xs), static))
        out_leaves, out_tree = jax.tree.flatten(out)
        box.append(out_tree)
        return out_leaves

    specs = [jax.ShapeDtypeStruct(*_aval_key(x)[:2], weak_type=_aval_key(x)[2]) for x in leaves]
    try:
        exp = jax.export.export(jax.jit(flat))(*specs)
        out_tree = box[-1]
        skeleton = jax.tree.unflatten(out_tree, [_LEAF] * out_tree.num_leaves)
        out = _describe(skeleton)
        if jax.tree.structure(_rebuild(json.loads(json.dumps(out)))) != out_tree:
            return None
        # Without its VJP (`vjp_order=0`): the stored program is for calls outside `grad`.
        body = exp.serialize()
        meta = json.dumps({"key": key, "sha256": hashlib.sha256(body).hexdigest(), "out": out})
    except ImportError as e:  # jax.export serialises with flatbuffers, a dependency
        if not _NO_SERIALISER:
            _NO_SERIALISER.append(e)
            warnings.warn(f"feh_jax: programs are not stored ({e})", stacklevel=3)
        return None
    except Exception:  # not exportable (host callback, non-array output, ...): trace as usual
        return None
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tmp.write_bytes(meta.encode() + b"\n" + body)
        os.replace(tmp, path)
    except OSError as e:  # a read-only or full cache still runs, without the stored program
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        _warn_folder(folder, e)
    # The same program as a later process reads, so both compile one module.
    return _named_call(jax.export.deserialize(bytearray(body)), fn.__name__), out_tree, None
