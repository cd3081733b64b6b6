"""Calibration acceptance figures of issue 3, measured: `python benchmarks/acceptance.py`.

Synthetic records from the simulator (45 s, U = 0.63 m/s), starts away from the truth,
plus the reconstructed record. Writes bench_results/acceptance.json and prints a table.
"""

import json
import os
import sys
import time

import equinox as eqx
import numpy as np

import feh_jax as fj

G, B = 0.0626, 3.11


def synth(model, table, U, fs=60.0, noise=0.0, seed=0):
    tr = fj.simulate(model, U, table, t1=55.0, fs=fs, w0=8e-3)
    t, w = np.asarray(tr.t), np.asarray(tr.w)
    sel = t >= 10.0
    rng = np.random.default_rng(seed)
    return fj.Record(t=t[sel] - 10, w=w[sel] + noise * rng.standard_normal(sel.sum()), U=U)


def main(out="bench_results"):
    os.makedirs(out, exist_ok=True)
    model, table = fj.default_model(), fj.default_table()
    start = lambda g, b: eqx.tree_at(
        lambda h: (h.effects[1].gamma, h.effects[2].beta), model, (g, b)
    )
    clean = synth(model, table, 0.63)
    t, w = fj.reconstructed_record()
    cases = [
        ("noise-free, start (1.5 gamma, 0.5 beta)", clean, (1.5 * G, 0.5 * B)),
        (
            "noise-free, start (0.5 gamma, 1.08 beta), just below divergence",
            clean,
            (0.5 * G, 1.08 * B),
        ),
        ("noise-free, start 1.2 beta, beyond divergence", clean, (G, 1.2 * B)),
        ("0.2 mm noise, 30 frames/s", synth(model, table, 0.63, 30.0, 2e-4, 3), (1.5 * G, 0.5 * B)),
        ("0.2 mm noise, 60 frames/s", synth(model, table, 0.63, 60.0, 2e-4, 1), (1.5 * G, 0.5 * B)),
        ("reconstructed record", fj.Record(t=t, w=w, U=0.63), (1.5 * G, 0.5 * B)),
    ]
    rows = []
    for name, rec, (g0, b0) in cases:
        t0 = time.perf_counter()
        r = fj.calibrate(start(g0, b0), rec, table=table, progress=False)
        rows.append(
            {
                "case": name,
                "gamma": r.parameters["gamma"],
                "beta": r.parameters["beta"],
                "gamma_error": abs(r.parameters["gamma"] / G - 1),
                "beta_error": abs(r.parameters["beta"] / B - 1),
                "frequency_error": r.records[0]["frequency_error"],
                "amplitude_error": r.records[0]["amplitude_error"],
                "iterations": r.iterations,
                "wall_time_s": time.perf_counter() - t0,
                "message": r.message,
            }
        )
        print(
            f"{name}: gamma {rows[-1]['gamma_error']:.2%}, beta {rows[-1]['beta_error']:.4%}, "
            f"f {rows[-1]['frequency_error']:.2e}, a {rows[-1]['amplitude_error']:.2e}, "
            f"{rows[-1]['wall_time_s']:.1f} s",
            flush=True,
        )
    with open(os.path.join(out, "acceptance.json"), "w") as fh:
        json.dump(rows, fh, indent=2)


if __name__ == "__main__":
    main(*sys.argv[1:])
