"""Benchmarks of the discrepancy workflow (issue 4).

1. **Confusion table.** Generated campaigns (3 speeds, 20-s records at 60 frames/s), one
   true effect each, with coefficients and noise varied over three settings per effect;
   the table counts which effect the workflow names first (or none).
2. **Timing.** A 5-record campaign (45-s records at 60 frames/s) with the default settings
   and every candidate: wall time of a cold run (compilation included) and of warm runs.

    python benchmarks/diagnose.py [--quick] [--out benchmarks/diagnose.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import feh_jax as fj

FAST = dict(transient=2.0, window=6.0)


def cases(model):
    vi = model.without_effect("fluid_beam_velocity").without_effect("fluid_beam_position")
    U3 = (0.55, 0.59, 0.63)
    Uw = (0.45, 0.55, 0.63)
    out = []
    scales = [(0.6, 1e-4, 11), (1.0, 2e-4, 12), (1.4, 3e-4, 13)]
    for s, noise, seed in scales:
        out += [
            ("none", model, model, U3, noise, seed),
            (
                "fluid_beam_position",
                vi,
                vi.with_effect(fj.FluidBeamPosition(beta=2.0 * s)),
                Uw,
                noise,
                seed,
            ),
            ("added_mass", vi, vi.with_effect(fj.AddedMass(m_a=3e-3 * s)), Uw, noise, seed),
            (
                "cubic_stiffness",
                model,
                model.with_effect(fj.CubicStiffness(k3=2e6 * s)),
                U3,
                noise,
                seed,
            ),
            (
                "quadratic_damping",
                model,
                model.with_effect(fj.QuadraticDamping(c_q=60.0 * s)),
                U3,
                noise,
                seed,
            ),
            ("lift_offset", model, model.with_effect(fj.LiftOffset(F_0=2e-3 * s)), U3, noise, seed),
            (
                "vortex_shedding",
                model,
                model.with_effect(fj.VortexShedding(F_v=1e-2 * s, St=0.3)),
                U3,
                noise,
                seed,
            ),
        ]
    return out


def confusion(table, quick=False):
    model = fj.default_model()
    rows = []
    cs = cases(model)
    if quick:
        cs = cs[7:14]
    for k, (true, start, truth, U, noise, seed) in enumerate(cs):
        camp = fj.synthetic_campaign(truth, table, U, T=20.0, fs=60.0, noise=noise, seed=seed)
        d = fj.diagnose(start, camp, table, settings=fj.DiagnoseSettings(**FAST), progress=False)
        first = d.named_effects[0] if d.named_effects else "none"
        rows.append(
            {
                "true": true,
                "named": d.named_effects,
                "first": first,
                "noise_m": noise,
                "chi2_initial": d.gap_initial["chi2"],
                "chi2_final": d.gap_final["chi2"],
                "wall_s": d.wall_time_s,
            }
        )
        print(
            f"[{k + 1}/{len(cs)}] true {true:22s} named {d.named_effects}  chi2 "
            f"{d.gap_initial['chi2']:.3g} -> {d.gap_final['chi2']:.3g}",
            flush=True,
        )
    labels = sorted({r["true"] for r in rows} | {r["first"] for r in rows})
    table_ = {
        t: {n: sum(r["true"] == t and r["first"] == n for r in rows) for n in labels}
        for t in labels
        if any(r["true"] == t for r in rows)
    }
    return rows, table_


def timing(table, repeats=2):
    model = fj.default_model()
    truth = model.with_effect(fj.CubicStiffness(k3=2e6))
    U5 = (0.55, 0.57, 0.59, 0.61, 0.63)
    camp = fj.synthetic_campaign(truth, table, U5, T=45.0, fs=60.0, noise=2e-4, seed=21)
    walls = []
    for _ in range(1 + repeats):
        t0 = time.perf_counter()
        d = fj.diagnose(model, camp, table, progress=False)
        walls.append(time.perf_counter() - t0)
    return {
        "records": len(U5),
        "candidates": len(d.candidates[0]["scores"]),
        "named": d.named_effects,
        "cold_s": walls[0],
        "warm_s": walls[1:],
        "warm_median_s": statistics.median(walls[1:]),
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="one setting per effect")
    ap.add_argument("--skip-confusion", action="store_true")
    ap.add_argument("--skip-timing", action="store_true")
    ap.add_argument("--out", default="benchmarks/diagnose.json")
    a = ap.parse_args()
    table = fj.default_table()
    out = {}
    if not a.skip_timing:
        out["timing"] = timing(table)
        print(json.dumps(out["timing"], indent=1), flush=True)
    if not a.skip_confusion:
        rows, conf = confusion(table, a.quick)
        out["runs"], out["confusion"] = rows, conf
        names = list(next(iter(conf.values())).keys())
        print("\ntrue \\ named first | " + " | ".join(names))
        for t, row in conf.items():
            print(f"{t} | " + " | ".join(str(row[n]) for n in names))
    with open(a.out, "w") as fh:
        json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
