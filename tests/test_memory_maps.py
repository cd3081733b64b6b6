"""The memory-map guard (`feh_jax.guard_memory_maps`): compiled programs hold memory mappings
until released; past a fraction of the kernel's cap the guard releases them, so a long-lived
process that calls it stays under the cap (beyond it XLA's CPU backend crashes the process).
It is opt-in: no feh_jax call clears the caller's compiled programs."""

import warnings

import jax
import jax.numpy as jnp
import pytest

import feh_jax as fj
from feh_jax import _memory_maps

pytestmark = pytest.mark.skipif(
    _memory_maps.count() is None or _memory_maps.limit() is None,
    reason="needs /proc/self/maps and vm.max_map_count (Linux)",
)


def _program(k):
    """A new program for each k (a new function object: never a cache hit in this process);
    one operation, so that it compiles in milliseconds."""
    return jax.jit(lambda x: x * (k + 1.0))


def test_count_and_limit_read_the_kernel():
    with open("/proc/sys/vm/max_map_count") as f:
        assert _memory_maps.limit() == int(f.read())
    n = _memory_maps.count()
    with open("/proc/self/maps") as f:
        # Python's own allocations may add a mapping between the two reads.
        assert abs(sum(1 for _ in f) - n) <= 2


def test_programs_hold_mappings_until_released(model, table):
    # A real program: small ones share pages and their count moves in lumps.
    run = lambda: fj.simulate(model, 0.63, table, t1=1.0, fs=50.0)
    _memory_maps.release()
    before = _memory_maps.count()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run()
    held = _memory_maps.count() - before
    assert held >= 200  # 705 measured in a fresh process
    _memory_maps.release()
    assert _memory_maps.count() - before < held / 2


def test_guard_releases_past_the_fraction_and_warns_once(monkeypatch):
    """The guard's rule on a count that grows by 100 a program (a stand-in for XLA's, whose
    small programs move it in lumps), under a cap of 2,000 at fraction 1/2."""
    x = jnp.linspace(0.0, 1.0, 64)
    state = {"n": 0}
    real_release = _memory_maps.release

    def release():
        real_release()
        state["n"] = 0

    monkeypatch.setattr(_memory_maps, "count", lambda: state["n"])
    monkeypatch.setattr(_memory_maps, "limit", lambda: 2000)
    monkeypatch.setattr(_memory_maps, "release", release)
    monkeypatch.setattr(_memory_maps, "_WARNED", [False])
    monkeypatch.setattr(_memory_maps, "STATS", {"peak": 0, "releases": 0})
    seen = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for k in range(25):
            _program(k)(x).block_until_ready()
            state["n"] += 100
            seen.append(fj.guard_memory_maps(0.5))
    # Released at 1,100 each time (past 1,000): after programs 11 and 22.
    assert [i for i, n in enumerate(seen) if n == 1100] == [10, 21]
    assert max(seen) == 1100
    assert _memory_maps.STATS == {"peak": 1100, "releases": 2}
    messages = [str(w.message) for w in caught if "memory mappings" in str(w.message)]
    assert len(messages) == 1 and "vm.max_map_count" in messages[0]  # once per process


def test_library_calls_never_clear_the_callers_programs(model, table, monkeypatch, compiles):
    # Even past the cap's fraction, a feh_jax call leaves the caller's compiled function in
    # JAX's caches: the guard runs only where it is called.
    monkeypatch.setattr(_memory_maps, "count", lambda: 10**9)
    mine = _program(200)
    x = jnp.linspace(0.0, 1.0, 64)
    mine(x).block_until_ready()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fj.simulate(model, 0.63, table, t1=1.0, fs=50.0)
    with compiles() as c:
        mine(x).block_until_ready()
    assert c.count() == 0
