"""The kernel's memory-map limit, and releasing compiled programs before a process reaches it.

XLA's CPU backend (jaxlib 0.10.2) links every compiled program into the process with
several hundred memory mappings: 700 for one `simulate` program, more for a gradient. Linux
caps the mappings of one process (`vm.max_map_count`, 65,530 by default). Past the cap a new
program's `mmap` fails ("LLVM compilation error: Cannot allocate memory") and XLA then
crashes the whole process with a segmentation fault. A long-lived process that compiles or
loads many programs reaches the cap: a test worker, a notebook kernel, a long design study.
(Measured here: a process that loads the executables of this project's compilation cache
and keeps them crashes after 84 of them; at the 78th it held 61,700 mappings.)

JAX holds the compiled programs in its caches, so they are never unmapped. [`guard`][]
counts the mappings after new programs were made, and past `fraction` of the cap clears
JAX's caches (`jax.clear_caches`). The programs are then compiled again, or loaded from the
persistent compilation cache, when they are next called: slower, never wrong.
"""

from __future__ import annotations

import gc
import warnings

import jax

__all__ = ["count", "limit", "guard", "release"]

# Programs compiled or loaded since the last count (a jax.monitoring listener adds to it).
_NEW: list = [0]
# The guard's releases and the highest count it saw, for reports (the test suite prints them).
STATS = {"peak": 0, "releases": 0}
_WARNED: list = [False]
# Past this fraction of the cap a release is made: the largest program seen here (a
# calibration gradient) maps about 3,000, and a call can make several before the next count.
FRACTION = 0.5


def count() -> int | None:
    """The number of memory mappings of this process (`/proc/self/maps`); None where the
    system has no such file (not Linux)."""
    try:
        with open("/proc/self/maps", "rb") as f:
            return sum(1 for _ in f)
    except OSError:
        return None


def limit() -> int | None:
    """The kernel's cap on the memory mappings of one process (`vm.max_map_count`); None
    where it cannot be read."""
    try:
        with open("/proc/sys/vm/max_map_count") as f:
            return int(f.read().strip())
    except (OSError, ValueError):
        return None


def release() -> None:
    """Clear JAX's caches of traced and compiled programs and collect, so that XLA unmaps
    them; they are made again when next called."""
    jax.clear_caches()
    gc.collect()


def _listener(event: str, duration: float, **kwargs) -> None:
    # Fired for every program compiled or loaded from the persistent cache (jax/_src/pxla).
    if event == "/jax/core/compile/backend_compile_duration":
        _NEW[0] += 1


jax.monitoring.register_event_duration_secs_listener(_listener)


def guard(fraction: float = FRACTION) -> int | None:
    """Release compiled programs ([`release`][]) when this process holds more than
    `fraction` of the kernel's memory-map cap; count only if programs were made since the
    last call. Call it outside any trace: feh_jax's compiled entry points do. Warns once per
    process when it releases.

    **Returns:** the count of mappings before any release, or None when nothing was counted.
    """
    if not _NEW[0]:
        return None
    _NEW[0] = 0
    n, cap = count(), limit()
    if n is None or cap is None:
        return None
    STATS["peak"] = max(STATS["peak"], n)
    if n > fraction * cap:
        release()
        STATS["releases"] += 1
        if not _WARNED[0]:
            _WARNED[0] = True
            warnings.warn(
                f"feh_jax released JAX's compiled programs: this process held {n} memory "
                f"mappings of the kernel's cap of {cap} (vm.max_map_count), past which XLA "
                "crashes the process. They are compiled again, or loaded from the "
                "compilation cache, when next called (README, compilation).",
                RuntimeWarning,
                stacklevel=2,
            )
    return n
