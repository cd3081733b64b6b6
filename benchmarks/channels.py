"""The full-size voltage-only calibration of issue 18: four speeds, 2 % noise, a known load.

The proof in `tests/test_channels.py` runs the same case on 30-s records; this one on
`--T` s records (60 by default) with the default settings, and at a step of R C_p / 16
(`--fine`), timing generation and calibration separately (one process: the calibration's
compilation is included). Writes `benchmarks/channels.json`.

    python benchmarks/channels.py [--T 60] [--fine] [--out benchmarks/channels.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import feh_jax as fj

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
from test_channels import R_LOAD, SPEEDS, channel_campaign, hidden_model  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--T", type=float, default=60.0, help="record length (s)")
    ap.add_argument("--fine", action="store_true", help="also at dt = R C_p / 16")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "channels.json"))
    a = ap.parse_args(argv)
    table = fj.default_table()
    truth = hidden_model(R_LOAD)
    free = ("gamma", "Gamma", "C_p")
    t0 = time.perf_counter()
    camp = channel_campaign(truth, table, SPEEDS, [R_LOAD], ["V"], T=a.T)
    t_gen = time.perf_counter() - t0
    runs = {}
    tau = R_LOAD * float(truth.electrical.C_p)
    for label, sim in [("dt_10ms", fj.SimSettings())] + (
        [("dt_RCp_16", fj.SimSettings(dt=tau / 16))] if a.fine else []
    ):
        t0 = time.perf_counter()
        res = fj.calibrate(fj.default_piezo_model(R_LOAD), camp, table, free=free, sim=sim,
                           progress=False)  # fmt: skip
        wall = time.perf_counter() - t0
        runs[label] = {
            "dt_s": sim.dt,
            "wall_s": wall,
            "parameters": res.parameters,
            "sigma": res.uncertainty,
            "error": {k: res.parameters[k] / float(truth.get(truth.resolve(k))) - 1 for k in free},
            "chi2": res.adequacy["chi2"],
            "dof": res.adequacy["dof"],
            "status": res.adequacy["status"],
            "converged": res.converged,
        }
        print(label, json.dumps(runs[label], indent=1))
    out = {"records": len(camp), "T_s": a.T, "generate_s": t_gen, "runs": runs}
    with open(a.out, "w") as fh:
        json.dump(out, fh, indent=1)
    print(f"generation {t_gen:.1f} s; wrote {a.out}")


if __name__ == "__main__":
    main()
