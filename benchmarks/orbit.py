"""Periodic orbits against transients (issue 10). Ratios measured in one run, medians of
repeats, compilation timed separately. Writes benchmarks/orbit.json.

    PYTHONPATH=. python benchmarks/orbit.py
"""

from __future__ import annotations

import json
import statistics
import sys
import time

import jax
import numpy as np

import feh_jax as fj
from feh_jax._orbit import orbit_guess


def timed(fn, repeats=5):
    """Median wall time of `repeats` calls after one call that compiles."""
    jax.block_until_ready(jax.tree.leaves(fn()))
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        jax.block_until_ready(jax.tree.leaves(out))
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), out


def sweep_vs_scipy(model, table, lanes=128, scipy_runs=3):
    """The CLI's orbit sweep end to end in a fresh process (start-up, tracing and
    compilation included; once on an empty compilation cache, once on the cache it filled)
    against a SciPy loop of 45-s solve_ivp runs, timed on `scipy_runs` speeds and scaled to
    `lanes` (each SciPy run costs the same to within a few per cent)."""
    import os
    import subprocess
    import sys
    import tempfile

    sys.path.insert(0, os.path.dirname(__file__))
    from run import scipy_peer

    def cli(out, cache):
        t = time.perf_counter()
        subprocess.run(
            [
                sys.executable,
                "-c",
                "from feh_jax.cli import main; main()",
                "sweep",
                "--method",
                "orbit",
                "--U",
                f"0.55:0.64:{lanes}",
                "--no-figures",
                "--out",
                out,
                "--overwrite",  # the second call writes into the first one's folder
            ],
            check=True,
            capture_output=True,
            # The CLI's defaults (the stored programs on), whatever this shell sets.
            env={
                **{k: v for k, v in os.environ.items() if k != "FEH_JAX_STORE_PROGRAMS"},
                "FEH_JAX_CACHE_DIR": cache,
            },
        )
        return time.perf_counter() - t

    # An empty compilation cache (everything compiles), then the same cache filled by it.
    with tempfile.TemporaryDirectory() as out, tempfile.TemporaryDirectory() as cache:
        t_cold = cli(out, cache)
        t_cli = cli(out, cache)
        d = json.load(open(os.path.join(out, "sweep.json")))
    sim = scipy_peer(model, table)
    ts = []
    for U in np.linspace(0.55, 0.64, scipy_runs):
        t = time.perf_counter()
        sim(Uinf=float(U), T=45.0)
        ts.append(time.perf_counter() - t)
    t_scipy = statistics.median(ts) * lanes
    return {
        "lanes": lanes,
        "cli_orbit_sweep_s": t_cli,
        "cli_orbit_sweep_empty_cache_s": t_cold,
        "scipy_loop_s_extrapolated": t_scipy,
        "speedup": t_scipy / t_cli,
        "speedup_empty_cache": t_scipy / t_cold,
        "lanes_by_orbit": sum(m == "orbit" for m in d["method_used"]),
    }


def _ps_model(model):
    """The harvester with the Parkinson-Smith table and 20 % structural damping (a Hopf point
    at 0.268 m/s, folds of cycles at 0.330 and 0.489 m/s)."""
    return fj.Harvester(
        beam=model.beam, vi=model.vi, fluid=model.fluid, effects=(fj.StructuralDamping(0.2),)
    )


def equal_accuracy(model, table, U, *, w0, dt, fs, t_max, target=1e-4, n_steps=64):
    """The steady state at `U` by an orbit (the fewest steps per period of 24, 32, 48 and
    `n_steps` that meets `target`, seeded by the shortest transient of 0.3-2 s from which it
    still does, the seed included in its time)
    and by the shortest fixed-step transient whose fundamental amplitude (fitted over its
    last 10 periods) is within `target` of the reference orbit (1024 steps per period, seeded
    by a `t_max` transient from the same `w0`), found on one `t_max` run and then timed at
    that length. Also the 30-s transient's error and time. Compilation is outside the
    medians (each timed call is made once before)."""
    from feh_jax._spectra import dominant_harmonic

    g = orbit_guess(model, U, table, t1=t_max, dt=dt, w0=w0)
    ref = fj.harvester_orbit(model, U=U, table=table, y0=g[0], T=g[1], n_steps=1024)
    a_ref, T_ref = float(ref.harmonics_m(1)[0]), float(ref.T)
    mu = np.abs(np.asarray(ref.multipliers))
    mu2 = float(mu[np.argmax(np.abs(mu - 1.0))])

    def transient(t1):
        return fj.simulate(
            model, U=U, table=table, t1=t1, fs=fs, adaptive=False, dt=dt, w0=w0, throw=False
        )

    def error(tr, t_end):
        t, w = np.asarray(tr.t), np.asarray(tr.w)
        sel = (t > t_end - 10 * T_ref) & (t <= t_end + 1e-9)
        return abs(dominant_harmonic(t[sel], w[sel])["amplitude_m"] / a_ref - 1)

    long = transient(t_max)
    grid = [t for t in (5, 10, 20, 30, 45, 60, 90, 120, 180, 240, 360, 480, 720, 960) if t <= t_max]
    errs = {t: error(long, t) for t in grid}
    need = next((t for t in grid if all(errs[u] <= target for u in grid if u >= t)), None)

    def orbit(n, seed):
        g = orbit_guess(model, U, table, t1=seed, dt=dt, w0=w0)
        if g is None:  # too short a seed to find a period
            return None
        return fj.harvester_orbit(model, U=U, table=table, y0=g[0], T=g[1], n_steps=n)

    def meets(o):
        if o is None:
            return False
        ok = int(o.result) == 0 and abs(float(o.T) / T_ref - 1) < 1e-3  # the same cycle
        return ok and abs(float(o.harmonics_m(1)[0]) / a_ref - 1) <= target

    # Equal effort on both sides: the transient is the shortest that meets the target; the
    # orbit the coarsest (fewest steps per period of 24, 32, 48, `n_steps`) that does, from
    # the shortest seeding transient (0.3, 0.5, 1 or 2 s) from which it still does.
    n_steps = next((n for n in (24, 32, 48) if n < n_steps and meets(orbit(n, 2.0))), n_steps)
    seed = next((s for s in (0.3, 0.5, 1.0) if meets(orbit(n_steps, s))), 2.0)
    t_orb, orb = timed(lambda: orbit(n_steps, seed), repeats=9)
    e_orb = abs(float(orb.harmonics_m(1)[0]) / a_ref - 1)
    same = abs(float(orb.T) / T_ref - 1) < 1e-5
    t_30, tr30 = timed(lambda: transient(30.0), repeats=3)
    out = {
        "U": U,
        "dt_s": dt,
        "period_s": T_ref,
        "second_multiplier": mu2,
        "reference_stable": bool(ref.stable),
        "target_error": target,
        "orbit_s": t_orb,
        "orbit_error": e_orb,
        "orbit_on_the_reference_cycle": bool(same),
        "orbit_meets_target": bool(e_orb <= target),
        "orbit_n_steps": n_steps,
        "orbit_seed_s": seed,
        "transient_30s_s": t_30,
        "transient_30s_error": error(tr30, 30.0),
        "speedup_vs_30s": t_30 / t_orb,
        "transient_error_by_length": {str(t): e for t, e in errs.items()},
        "transient_length_for_target_s": need,
    }
    if need is not None:
        t_need, _ = timed(lambda: transient(float(need)), repeats=3)
        out["transient_for_target_s"] = t_need
        out["speedup_at_equal_accuracy"] = t_need / t_orb
    return out


def main():
    model, table = fj.default_model(), fj.default_table()
    res = {}
    if "--sweep" in sys.argv:
        res["sweep"] = sweep_vs_scipy(model, table)
        print(json.dumps(res["sweep"], indent=1), flush=True)
        with open("benchmarks/orbit_sweep.json", "w") as fh:
            json.dump(res, fh, indent=1)
            fh.write("\n")
        return
    ps, pst = _ps_model(model), fj.parkinson_smith_table()
    # The default at 0.63 m/s (3.6 Hz, the sweep's 10-ms step); the Parkinson-Smith harvester
    # (17 Hz, a 2-ms step) just past its Hopf point (0.2681 m/s) and just below its upper fold
    # of cycles (0.4893 m/s), on the small stable cycle (w0 below the unstable one).
    cases = {
        "default_0.63": (model, table, 0.63, dict(w0=1e-3, dt=1e-2, fs=50.0, t_max=240.0)),
        "near_onset": (ps, pst, 0.2685, dict(w0=1e-4, dt=2e-3, fs=500.0, t_max=480.0)),
        "near_fold": (ps, pst, 0.4892, dict(w0=3e-4, dt=2e-3, fs=500.0, t_max=480.0)),
    }
    for name, (m, tb, U, kw) in cases.items():
        res[name] = equal_accuracy(m, tb, U, **kw)
        print(name, json.dumps(res[name], indent=1), flush=True)

    # A whole branch through the Parkinson-Smith hysteresis loop (harvester, zeta_s = 0.2).
    def branch():
        return fj.harvester_continuation(ps, (0.2, 0.8), pst, n_steps=64, ds_max=0.08)

    t = time.perf_counter()
    br = branch()
    c_br = time.perf_counter() - t
    t_br, br = timed(branch, repeats=3)
    res["hysteresis_branch"] = {
        "warm_s": t_br,
        "cold_s": c_br,
        "points": len(br.p),
        "folds_U": [b["p"] for b in br.of_type("fold")],
    }
    print(json.dumps(res["hysteresis_branch"], indent=1), flush=True)
    with open("benchmarks/orbit.json", "w") as fh:
        json.dump(res, fh, indent=1)
        fh.write("\n")


if __name__ == "__main__":
    main()
