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
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import jax

__all__ = ["enable_compilation_cache", "bucket", "errors_as_nan"]

# Whether the persistent cache is on, and where (None: off).
_CACHE_DIR: list = [None]


def bucket(n: int, minimum: int = 64) -> int:
    """The padded size for `n` items: the smallest 2^k or 3·2^(k-1) >= n (at most a third
    wasted), and at least `minimum`."""
    n = max(int(n), int(minimum))
    p = 1 << (n - 1).bit_length()  # smallest power of two >= n
    return 3 * p // 4 if 3 * p // 4 >= n else p


def cache_dir() -> Path:
    """`$FEH_JAX_CACHE_DIR`, else `$XDG_CACHE_HOME/feh_jax`, else `~/.cache/feh_jax`."""
    if os.environ.get("FEH_JAX_CACHE_DIR"):
        return Path(os.environ["FEH_JAX_CACHE_DIR"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base).expanduser() / "feh_jax"


def enable_compilation_cache(path=None) -> Path | None:
    """Turn on JAX's persistent compilation cache for this process, in `path` (default
    [`cache_dir`][]: `~/.cache/feh_jax`), and keep equinox's runtime checks out of the
    compiled programs so that they can be cached (`EQX_ON_ERROR=nan` unless the environment
    sets `EQX_ON_ERROR`; feh_jax validates values in Python instead).

    `FEH_JAX_NO_CACHE=1` in the environment turns it off (returns None).

    **Returns:** the cache folder, or None when turned off.
    """
    if os.environ.get("FEH_JAX_NO_CACHE", "").strip() not in ("", "0"):
        return None
    path = Path(path).expanduser() if path is not None else cache_dir()
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    # Cache everything that took noticeable time: the small eager ops too add up at start-up.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.1)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    if "EQX_ON_ERROR" not in os.environ:
        _set_equinox_on_error("nan")
    _CACHE_DIR[0] = path
    return path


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
