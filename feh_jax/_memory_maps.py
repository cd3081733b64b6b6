"""The kernel's memory-map limit, and an opt-in release of compiled programs before a
long-lived process reaches it.

XLA's CPU backend (jaxlib 0.10.2) links every compiled program into the process with
several hundred memory mappings: 700 for one `simulate` program, more for a gradient. Linux
caps the mappings of one process (`vm.max_map_count`, 65,530 by default). Past the cap a new
program's `mmap` fails ("LLVM compilation error: Cannot allocate memory") and XLA then
crashes the whole process with a segmentation fault. A long-lived process that compiles or
loads many programs reaches the cap: a test worker, a notebook kernel, a long design study.
(Measured here: a process that loads the executables of this project's compilation cache
and keeps them crashes after 84 of them; at the 78th it held 61,700 mappings.)

JAX holds the compiled programs in its caches, so they are never unmapped.
[`guard_memory_maps`][] counts the mappings and, past `fraction` of the cap, clears JAX's
caches (`jax.clear_caches`), the caller's own compiled functions included. feh_jax never
calls it: a process that needs it calls it between pieces of work (feh_jax's test suite
does after every test). The programs are then compiled again, or loaded from the persistent
compilation cache, when they are next called: slower, never wrong. Raising the cap
(`sysctl vm.max_map_count=262144`) is the other way out.
"""

from __future__ import annotations

import gc
import warnings

import jax

__all__ = ["count", "limit", "guard_memory_maps", "release"]

# The releases made and the highest count seen, for reports (the test suite prints them).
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


def guard_memory_maps(fraction: float = FRACTION) -> int | None:
    """Release every compiled program of this process (`jax.clear_caches`, yours too) when
    it holds more than `fraction` of the kernel's memory-map cap (`vm.max_map_count`),
    past which XLA's CPU backend crashes the process. Opt-in: call it outside any trace,
    between pieces of work of a long-lived process (a loop over new shapes, a notebook);
    feh_jax never calls it. Warns once per process when it releases.

    **Arguments:** `fraction` of the cap past which to release (default 0.5).

    **Returns:** the count of mappings before any release, or None where the system does
    not report it (not Linux).
    """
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
                "compilation cache, when next called.",
                RuntimeWarning,
                stacklevel=2,
            )
    return n
