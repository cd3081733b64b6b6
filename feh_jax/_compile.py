"""What triggers compilation, and the persistent compilation cache.

feh_jax's compiled programs (`simulate`, `sweep`, calibration, diagnosis) are traced once per
*structure* and reused for new *values*:

- values (U, initial state, every model and table parameter, tolerances, the fixed step)
  are traced arrays: a new value never recompiles;
- the number of saved samples is padded to a size bucket (`bucket`), so a new `t1` or `fs`
  compiles once per bucket, and the number of sweep lanes likewise;
- a new structure compiles: another solver, adaptive versus fixed step, `n_modes`, the set
  of effects, the table's grid shape, `max_steps`, `throw`, an adjoint.

`enable_compilation_cache()` keeps the compiled programs on disk (JAX's persistent cache), so a
second process skips compilation. The CLI turns it on; the Python API on request. The
programs must hold no host callbacks to be cached: equinox's runtime checks
(`eqx.error_if`) are callbacks unless `EQX_ON_ERROR=nan`, so the switch also makes them return
NaN, and feh_jax checks values in Python before and after each compiled call instead.

The persistent cache skips compilation, not tracing: a second process still traces and
lowers each program in Python (seconds for the large ones). The main programs are therefore
wrapped in [`exported`][]: with the cache on, their lowered program is also kept on disk as
a serialised `jax.export.Exported`, keyed by the structure and shapes of the arguments, the
static values, the versions of jax and the libraries and a hash of feh_jax's own source, so a
second process loads it instead of tracing (and the persistent cache then supplies the
compiled binary). Anything that cannot be exported (a host callback, several devices, a
static argument that is not a plain value) falls back to tracing as before.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import os
import pickle
import time
import warnings
from pathlib import Path

import jax
import numpy as np

from . import _memory_maps

try:  # no public form in jax 0.10.2; without it the memory-map guard runs only when asked
    from jax._src.core import trace_state_clean
except ImportError:  # pragma: no cover

    def trace_state_clean() -> bool:
        return False


__all__ = ["enable_compilation_cache", "bucket", "errors_as_nan", "exported", "float_array"]

# Whether the persistent cache is on, and where (None: off).
_CACHE_DIR: list = [None]
# Stored (jax.export) programs: opt-in in the library, on in the CLI. They were made opt-in
# after test workers crashed in XLA while loading a stored program's executable; the cause
# turned out to be the kernel's memory-map cap, reached by any long-lived process whatever
# it loads (feh_jax._memory_maps), and the defaults were left as they were.
_STORE: list = [False]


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
    [`cache_dir`][]: `~/.cache/feh_jax`), and keep equinox's runtime checks out of the
    compiled programs so that they can be cached (`EQX_ON_ERROR=nan` unless the environment
    sets `EQX_ON_ERROR`; feh_jax validates values in Python instead).

    `FEH_JAX_NO_CACHE=1` in the environment turns it off (returns None).

    `store_programs` (default: `FEH_JAX_STORE_PROGRAMS=1` in the environment) also stores
    the main programs with `jax.export` ([`exported`][]), so that a later process skips
    tracing them too. Off by default in Python, on in the CLI (README, compilation).

    **Returns:** the cache folder, or None when turned off.
    """
    if env_flag("FEH_JAX_NO_CACHE"):
        return None
    path = Path(path).expanduser() if path is not None else cache_dir()
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    # Cache everything that took noticeable time: the small eager ops too add up at start-up.
    # Every program, however small: loading one takes milliseconds, compiling the many small
    # eager ops of a CLI call took seconds of a warm start (benchmarks/README.md).
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    # A size limit turns on JAX's file lock around cache reads and writes (filelock). Without
    # it an entry is written in place, and a second process (a test worker, a notebook
    # kernel) can read it half-written: an XLA abort, seen once in a two-worker suite run.
    jax.config.update("jax_compilation_cache_max_size", 4 * 2**30)
    _repair_access_times(path)
    if "EQX_ON_ERROR" not in os.environ:
        _set_equinox_on_error("nan")
    _CACHE_DIR[0] = path
    if store_programs is None:
        store_programs = env_flag("FEH_JAX_STORE_PROGRAMS")
    _STORE[0] = bool(store_programs)
    return path


def _repair_access_times(path: Path) -> int:
    """Give every cache entry its access-time file; returns how many were missing.

    With a size limit, JAX's cache (0.10.2, `lru_cache._evict_if_needed`) reads the access
    time of *every* entry before each write, and one entry without it (written by a process
    without a size limit: an older feh_jax, another tool sharing the folder) makes every
    later write fail with a warning, so the cache silently stops filling. Found here: a
    second `feh-jax sweep` recompiled its 10-s lane program because of one such entry."""
    try:
        names = set(os.listdir(path))
    except OSError:
        return 0
    stamp = time.time_ns().to_bytes(8, "little")
    missing = 0
    for name in names:
        if name.endswith("-cache") and name[: -len("-cache")] + "-atime" not in names:
            try:
                (path / (name[: -len("-cache")] + "-atime")).write_bytes(stamp)
                missing += 1
            except OSError:  # a read-only cache: JAX's own reads still work
                break
    return missing


def _set_equinox_on_error(value: str) -> str | None:
    """Set equinox's trace-time `EQX_ON_ERROR` (read from the environment at import, so a
    later `os.environ` change is not seen). Returns the previous value."""
    from equinox import _errors

    old = getattr(_errors, "EQX_ON_ERROR", None)
    if old is not None:
        _errors.EQX_ON_ERROR = value
    return old


@contextlib.contextmanager
def errors_as_nan():
    """While feh_jax traces its own programs: equinox runtime checks give NaN instead of a
    host callback (unless the environment sets `EQX_ON_ERROR`), so the program can be cached.
    The caller checks the values in Python."""
    if "EQX_ON_ERROR" in os.environ:
        yield
        return
    old = _set_equinox_on_error("nan")
    try:
        yield
    finally:
        if old is not None:
            _set_equinox_on_error(old)


# ---------------------------------------------------------------------------------------
# Exported (serialised) programs: a second process skips tracing and lowering.

_PLAIN = (str, int, float, bool, complex, type(None))


@functools.cache
def _fingerprint() -> str:
    """What an exported program depends on besides its arguments: the library versions and
    feh_jax's own source and data files (any edit invalidates every stored program)."""
    import importlib.metadata as md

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
    a = jax.typeof(x) if hasattr(jax, "typeof") else jax.core.get_aval(x)  # older jax
    return (tuple(a.shape), str(a.dtype), bool(getattr(a, "weak_type", False)))


class _Unkeyable(Exception):
    """A static argument with no stable key across processes."""


def _static_key(x):
    """A key for a static (non-array) argument that is the same in every process and
    differs for any two values that could trace differently; `_Unkeyable` otherwise."""
    if isinstance(x, _PLAIN):
        return (type(x).__name__, x)
    if isinstance(x, tuple | list):
        return (type(x).__name__, tuple(_static_key(v) for v in x))
    if isinstance(x, jax.tree_util.PyTreeDef):
        s = str(x)
        if "..." in s or " at 0x" in s:
            raise _Unkeyable(s)
        return ("treedef", s)
    if isinstance(x, np.dtype) or (isinstance(x, type) and issubclass(x, np.generic)):
        return ("dtype", str(np.dtype(x)))
    f = getattr(x, "f", None) if type(x).__name__ == "HashablePartial" else None
    if isinstance(x, functools.partial):
        f = x.func
    if f is not None:  # jax's HashablePartial (ravel_pytree's unravel) or functools.partial
        return (
            "partial",
            _static_key(f),
            _static_key(tuple(x.args)),
            tuple(sorted((k, _static_key(v)) for k, v in x.keywords.items()))
            if isinstance(x, functools.partial)
            else tuple(sorted((k, _static_key(v)) for k, v in x.kwargs.items())),
        )
    if callable(x) and _is_global(x):
        # A module's own function is the same object in every process (its code is keyed by
        # the library versions and feh_jax's source); a local one may close over values.
        # A user's function is not in feh_jax's source hash: its code is keyed too.
        return ("function", x.__module__, x.__qualname__, _code_key(x) if _is_users(x) else "")
    raise _Unkeyable(x)


def _code_key(fn) -> str:
    """`fn`'s own bytecode and constants (functions outside feh_jax are not in the source
    hash)."""
    code = getattr(fn, "__code__", None)
    return "" if code is None else hashlib.sha256(_code_bytes(code)).hexdigest()[:16]


def _code_bytes(code) -> bytes:
    # Nested code objects (lambdas) print with their address: their bytes instead. The
    # names: `jnp.sin` and `jnp.cos` differ only there.
    parts = [code.co_code, repr(code.co_names).encode()]
    for c in code.co_consts:
        parts.append(_code_bytes(c) if hasattr(c, "co_code") else repr(c).encode())
    return b"|".join(parts)


# Modules whose code is covered by the fingerprint's versions or feh_jax's source hash.
_LIBRARIES = (
    "feh_jax", "equinox", "diffrax", "jax", "jaxlib", "optax", "lineax", "optimistix",
    "interpax", "numpy", "builtins",
)  # fmt: skip


def _user_code_key(args) -> str:
    """A hash of the code of every class in `args` defined outside the libraries (an effect a
    user wrote): its name and fields print in the treedef, its methods do not, and an edit
    of them must not load the program traced from the old code."""
    import equinox as eqx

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
                if not issubclass(cls, eqx.Module) or cls in seen or not _is_users(cls):
                    continue
                seen[cls] = _class_code(cls)
            for f in dataclasses.fields(x):
                visit(getattr(x, f.name, None))

    visit(args)
    if not seen:
        return ""
    h = hashlib.sha256()
    for cls in sorted(seen, key=lambda c: f"{c.__module__}.{c.__qualname__}"):
        h.update(f"{cls.__module__}.{cls.__qualname__}".encode() + seen[cls])
    return "|user:" + h.hexdigest()[:16]


def _is_users(obj) -> bool:
    return (getattr(obj, "__module__", "") or "").split(".")[0] not in _LIBRARIES


def _class_code(cls) -> bytes:
    parts = []
    for name, v in sorted(vars(cls).items()):
        for f in (v, *(getattr(v, a, None) for a in ("fget", "__func__", "method"))):
            code = getattr(f, "__code__", None)
            if code is not None:
                parts.append(name.encode() + b"=" + _code_bytes(code))
    return b";".join(parts)


def _is_global(f) -> bool:
    import sys

    obj = sys.modules.get(getattr(f, "__module__", None) or "")
    for part in (getattr(f, "__qualname__", None) or "<>").split("."):
        obj = getattr(obj, part, None)
    return obj is f


def exported(fn):
    """Wrap `fn` (a pure function of pytrees, jitted with `eqx.filter_jit` semantics: arrays
    are traced, everything else is static) so that, while the persistent compilation cache
    is on ([`enable_compilation_cache`][]), its lowered program is stored on disk with
    `jax.export` and later processes load it instead of tracing `fn`.

    The stored program is keyed by the arguments' structure, shapes and dtypes, the static
    values, equinox's `EQX_ON_ERROR`, the backend and [`_fingerprint`][]. With the cache off,
    under a transformation, with several devices, or whenever the export fails (for example
    a host callback in the program), `fn` is traced and compiled as by `eqx.filter_jit`.
    The compiled program is named after `fn`, as the traced one is."""
    import equinox as eqx

    jitted = eqx.filter_jit(fn)
    programs: dict = {}  # key -> (jitted call of the Exported, output treedef); None: refused

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        if trace_state_clean():
            _memory_maps.guard()  # before XLA's mappings reach the kernel's cap
        if kwargs or _CACHE_DIR[0] is None or not _STORE[0] or jax.device_count() > 1:
            return jitted(*args, **kwargs)  # keyword calls: traced, as by eqx.filter_jit
        keyed = _program_key(fn, args)
        if keyed is None:
            return jitted(*args)
        key, leaves, dyn_tree, static = keyed
        if key not in programs:
            programs[key] = _load_or_export(fn, key, leaves, dyn_tree, static)
        prog = programs[key]
        if prog is None:
            return jitted(*args)
        call, out_tree = prog
        return jax.tree.unflatten(out_tree, call(*leaves))

    wrapper.jitted = jitted
    wrapper.programs = programs
    return wrapper


def _program_key(fn, args):
    """`(key, array leaves, their treedef, the static part)` of a call of `fn`, the key the
    same in every process for the same program; None where the call cannot be keyed (traced
    arguments, a static value without a stable key)."""
    import equinox as eqx
    from equinox import _errors

    dyn, static = eqx.partition(args, eqx.is_array)
    leaves, dyn_tree = jax.tree.flatten(dyn)
    st_leaves, st_tree = jax.tree.flatten(static)
    if any(isinstance(x, jax.core.Tracer) for x in leaves):
        return None
    try:
        st_key = [_static_key(x) for x in st_leaves]
    except _Unkeyable:
        return None
    structure = str(dyn_tree) + str(st_tree) + _user_code_key(args)
    # The static fields print in the treedefs: a summarised array ("...") or an object
    # printed by address could stand for different values under one key.
    if "..." in structure or " at 0x" in structure:
        return None
    key_src = repr(
        (
            fn.__module__,
            fn.__qualname__,
            _code_key(fn),
            structure,
            st_key,
            [_aval_key(x) for x in leaves],
            getattr(_errors, "EQX_ON_ERROR", None),
            jax.default_backend(),
            bool(jax.config.jax_enable_x64),
            _fingerprint(),
        )
    )
    return hashlib.sha256(key_src.encode()).hexdigest()[:40], leaves, dyn_tree, static


def _named_call(exp, name):
    """The stored program as a jitted call named `NAME_stored` (compile counts by name still
    find `NAME`; its trace, which only binds the stored program, is told apart)."""

    def call(*leaves):
        return exp.call(*leaves)

    call.__name__ = call.__qualname__ = f"{name}_stored"
    return jax.jit(call)


def _load_or_export(fn, key, leaves, dyn_tree, static):
    """(jitted call, output treedef) from the stored program, else export and store it;
    None where `fn` cannot be exported."""
    import equinox as eqx

    folder = Path(_CACHE_DIR[0]) / "exported"
    path = folder / f"{fn.__name__}-{key}.pkl"
    if path.exists():
        try:
            with open(path, "rb") as fh:
                skeleton, exp = pickle.load(fh)
            return _named_call(exp, fn.__name__), jax.tree.structure(skeleton)
        except Exception:  # a stale or damaged file: export afresh
            pass
    box = []

    def flat(*xs):
        out = fn(*eqx.combine(jax.tree.unflatten(dyn_tree, xs), static))
        out_leaves, out_tree = jax.tree.flatten(out)
        box.append(out_tree)
        return out_leaves

    specs = [jax.ShapeDtypeStruct(*_aval_key(x)[:2], weak_type=_aval_key(x)[2]) for x in leaves]
    try:
        exp = jax.export.export(jax.jit(flat))(*specs)
        # Pickled rather than `Exported.serialize()` (which needs the flatbuffers package);
        # the key holds jax's version, so the format never meets another jax. The VJP
        # closure does not pickle: the stored program is for calls outside `grad` only.
        exp = dataclasses.replace(exp, _get_vjp=None)
        out_tree = box[-1]
        # The output's structure as an instance with 0 for each array (equinox's treedefs do
        # not survive pickling; its Modules do).
        skeleton = jax.tree.unflatten(out_tree, [0] * out_tree.num_leaves)
        payload = pickle.dumps((skeleton, exp))
        if jax.tree.structure(pickle.loads(payload)[0]) != out_tree:
            return None
    except Exception:  # not exportable (host callback, non-array output, ...): trace as usual
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_bytes(payload)
        os.replace(tmp, path)
    except OSError as e:  # a read-only cache still runs, without the stored program
        warnings.warn(f"feh_jax: could not store the exported program {path}: {e}", stacklevel=3)
    # The same path as a later process (unpickled), so both compile one module.
    return _named_call(pickle.loads(payload)[1], fn.__name__), out_tree
