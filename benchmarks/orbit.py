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
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        jax.block_until_ready(jax.tree.leaves(out))
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), out


def sweep_vs_scipy(model, table, lanes=128, scipy_runs=3):
    """The CLI's orbit sweep end to end (a fresh process: start-up and compilation included)
    against a SciPy loop of 45-s solve_ivp runs, timed on `scipy_runs` speeds and scaled to
    `lanes` (each SciPy run costs the same to within a few per cent)."""
    import os
    import subprocess
    import sys
    import tempfile

    sys.path.insert(0, os.path.dirname(__file__))
    from run import scipy_peer

    with tempfile.TemporaryDirectory() as out:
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
            ],
            check=True,
            capture_output=True,
        )
        t_cli = time.perf_counter() - t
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
        "scipy_loop_s_extrapolated": t_scipy,
        "speedup": t_scipy / t_cli,
        "lanes_by_orbit": sum(m == "orbit" for m in d["method_used"]),
    }


def main():
    model, table = fj.default_model(), fj.default_table()
    U = 0.63
    res = {}
    if "--sweep" in sys.argv:
        res["sweep"] = sweep_vs_scipy(model, table)
        print(json.dumps(res["sweep"], indent=1), flush=True)
        with open("benchmarks/orbit_sweep.json", "w") as fh:
            json.dump(res, fh, indent=1)
            fh.write("\n")
        return
    # Reference: the orbit at 1024 steps per period (converged to ~1e-9, see tests).
    ref = fj.harvester_orbit(model, U, table, n_steps=1024)
    f_ref, a_ref = float(ref.frequency_Hz), float(ref.amplitude_m)

    # The transient: 30 s, fixed 10-ms Tsit5 (the sweep's default), analysed like sweep.
    def transient():
        return fj.simulate(model, U, table, t1=30.0, fs=50.0, adaptive=False, dt=1e-2)

    t = time.perf_counter()
    jax.block_until_ready(transient().y)
    c_tr = time.perf_counter() - t
    t_tr, tr = timed(transient)
    o = fj.oscillation(tr, 0.5)
    e_tr = (abs(o["frequency_Hz"] / f_ref - 1), abs(o["half_peak_to_peak_m"] / a_ref - 1))

    # The orbit: seeded by a 2-s transient (included), Newton at 128 steps per period.
    def orbit():
        y0, T = orbit_guess(model, table, U, t1=2.0, dt=1e-2)
        return fj.harvester_orbit(model, U, table, y0=y0, T=T, n_steps=128)

    t = time.perf_counter()
    jax.block_until_ready(orbit().T)
    c_orb = time.perf_counter() - t
    t_orb, orb = timed(orbit)
    e_orb = (abs(float(orb.frequency_Hz) / f_ref - 1), abs(float(orb.amplitude_m) / a_ref - 1))
    res["steady_state"] = {
        "transient_30s_s": t_tr,
        "orbit_s": t_orb,
        "speedup": t_tr / t_orb,
        "transient_error_f_a": e_tr,
        "orbit_error_f_a": e_orb,
        "compile_transient_s": c_tr,
        "compile_orbit_s": c_orb,
    }
    print(json.dumps(res["steady_state"], indent=1), flush=True)

    # A whole branch through the Parkinson-Smith hysteresis loop (harvester, zeta_s = 0.2).
    ps = fj.Harvester(
        beam=model.beam, vi=model.vi, fluid=model.fluid, effects=(fj.StructuralDamping(0.2),)
    )
    pst = fj.parkinson_smith_table()

    def branch():
        return fj.harvester_continuation(ps, pst, (0.2, 0.8), n_steps=64, ds_max=0.08)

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
