"""Where one `feh-jax` process spends its time (run by `benchmarks/cache.py --breakdown`).

    python benchmarks/cli_profile.py OUT.json sweep --U 0.55:0.70:128 --out sw

Runs the CLI in this process and writes OUT.json: the wall time of the imports
(`import jax`, `import feh_jax` and the CLI module), of the command, and JAX's own
`jax.monitoring` durations summed over the process: tracing to a jaxpr, lowering to MLIR,
and the backend compile (a persistent-cache hit counts its load there), with the number of
programs of each and the cache hits and misses; the rest of the command's time is execution
and Python on the host. With `FEH_JAX_PROFILE=1`, also the functions of the largest
cumulative time (cProfile).
"""

import json
import os
import sys
import time

# As the `feh-jax` console script (`_feh_jax_cli`) does, before equinox is imported.
os.environ.setdefault("EQX_ON_ERROR", "nan")
t_start = time.perf_counter()
import jax  # noqa: E402, F401

t_jax = time.perf_counter()
from jax import monitoring  # noqa: E402

_durations: dict = {}
_counts: dict = {}
_by_fun: dict = {}


def _on_duration(event, duration, fun_name=None, **_):
    d = _durations.setdefault(event, [0.0, 0])
    d[0] += duration
    d[1] += 1
    if fun_name is not None:
        f = _by_fun.setdefault((event, fun_name), [0.0, 0])
        f[0] += duration
        f[1] += 1


def _on_event(event, **_):
    _counts[event] = _counts.get(event, 0) + 1


monitoring.register_event_duration_secs_listener(_on_duration)
monitoring.register_event_listener(_on_event)

import feh_jax  # noqa: E402, F401

t_fj = time.perf_counter()
from feh_jax.cli import main  # noqa: E402

t_cli = time.perf_counter()

_NAMES = {
    "/jax/core/compile/jaxpr_trace_duration": "trace",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
    "/jax/core/compile/backend_compile_duration": "compile_or_load",
    "/jax/compilation_cache/cache_retrieval_time_sec": "cache_load",
    "/jax/compilation_cache/compile_time_saved_sec": "compile_time_saved",
}


def run(out, argv):
    prof = None
    if os.environ.get("FEH_JAX_PROFILE"):
        import cProfile

        prof = cProfile.Profile()
        prof.enable()
    t0 = time.perf_counter()
    try:
        main(argv, standalone_mode=False)
    finally:
        t1 = time.perf_counter()
        if prof is not None:
            prof.disable()
    rep = {
        "import_jax_s": t_jax - t_start,
        "import_feh_jax_s": t_fj - t_jax,
        "import_cli_s": t_cli - t_fj,
        "command_s": t1 - t0,
        "total_s": t1 - t_start,
        "jax": {_NAMES.get(k, k): {"seconds": v[0], "count": v[1]} for k, v in _durations.items()},
        "slowest": [
            {"stage": _NAMES.get(e, e), "function": f, "seconds": v[0], "count": v[1]}
            for (e, f), v in sorted(_by_fun.items(), key=lambda kv: -kv[1][0])[:25]
        ],
        "events": {k.rsplit("/", 1)[-1]: v for k, v in _counts.items() if "compilation_cache" in k},
    }
    if prof is not None:
        import pstats

        st = pstats.Stats(prof)
        rows = sorted(st.stats.items(), key=lambda kv: -kv[1][3])
        rep["cumulative"] = [
            {"function": f"{k[0].rsplit('/', 2)[-1]}:{k[1]}:{k[2]}", "cum_s": v[3]}
            for k, v in rows
            if "feh_jax" in k[0] or k[2] in ("_cache_read", "compile_or_get_cached")
        ][:40]
    with open(out, "w") as fh:
        json.dump(rep, fh, indent=2)


if __name__ == "__main__":
    run(sys.argv[1], sys.argv[2:])
