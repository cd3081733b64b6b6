"""Before/after timing of the open-model refactor (issue 9), measured in one run.

Runs the same child script twice, in fresh processes: once against a reference tree (a checkout of the code before the refactor, e.g. `git worktree add ../ref f7f18cb`) and once against this tree, and reports
medians and their ratio. The child does

1. the calibration of gamma and beta on the reconstructed record from (1.5 gamma, 0.5 beta),
   `repeats` times (the first compiles: reported apart);
2. one small diagnosis: 3 records (20 s, 60 frames/s, 0.2 mm noise) with a hidden lift
   offset, two candidates, one effect at most.

    python benchmarks/open_model.py --reference TREE [--repeats 3] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

CHILD = r"""
import json, sys, time
import equinox as eqx
import feh_jax as fj

model, table = fj.default_model(), fj.default_table()
t, w = fj.reconstructed_record()
rec = fj.Record(t=t, w=w, U=0.63, name="fig4")
start = eqx.tree_at(lambda h: (h.effects[1].gamma, h.effects[2].beta), model,
                    (1.5 * 0.0626, 0.5 * 3.11))
out = {"calibrate_s": [], "calibrate": None}
for _ in range(int(sys.argv[1])):
    t0 = time.perf_counter()
    res = fj.calibrate(start, rec, table=table, progress=False)
    out["calibrate_s"].append(time.perf_counter() - t0)
out["calibrate"] = {"parameters": res.parameters, "uncertainty": res.uncertainty,
                    "frequency_error": res.records[0]["frequency_error"],
                    "amplitude_error": res.records[0]["amplitude_error"],
                    "iterations": res.iterations}
truth = model.with_effect(fj.LiftOffset(F_0=2e-3))
camp = fj.synthetic_campaign(truth, table, (0.55, 0.59, 0.63), T=20.0, fs=60.0, noise=2e-4,
                             seed=4)
settings = fj.DiagnoseSettings(transient=2.0, window=6.0, max_effects=1)
t0 = time.perf_counter()
d = fj.diagnose(model, camp, table, candidates=["cubic_stiffness", "lift_offset"],
                settings=settings, progress=False)
out["diagnose_s"] = time.perf_counter() - t0
out["diagnose"] = {"named": d.named_effects,
                   "coefficients": [s["coefficients_final"] for s in d.steps],
                   "uncertainty": [s["uncertainty_final"] for s in d.steps],
                   "chi2_final": d.gap_final["chi2"]}
print("RESULT " + json.dumps(out))
"""


def run(tree, repeats):
    env = dict(os.environ, PYTHONPATH=tree, JAX_ENABLE_X64="1")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)  # both cold, no shared cache
    p = subprocess.run(
        [sys.executable, "-c", CHILD, str(repeats)],
        env=env,
        capture_output=True,
        text=True,
        cwd=tree,  # `python -c` puts the working folder first on sys.path
    )
    if p.returncode:
        raise RuntimeError(f"{tree}: {p.stderr[-3000:]}")
    line = next(x for x in p.stdout.splitlines() if x.startswith("RESULT "))
    return json.loads(line[7:])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--reference", required=True)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="benchmarks/open_model.json")
    a = ap.parse_args()
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    t0 = time.time()
    res = {"before": run(a.reference, a.repeats), "after": run(here, a.repeats)}
    for k in ("before", "after"):
        c = res[k]["calibrate_s"]
        res[k]["calibrate_cold_s"] = c[0]
        res[k]["calibrate_warm_median_s"] = statistics.median(c[1:]) if len(c) > 1 else None
    b, f = res["before"], res["after"]
    res["ratio_after_over_before"] = {
        "calibrate_cold": f["calibrate_cold_s"] / b["calibrate_cold_s"],
        "calibrate_warm": (f["calibrate_warm_median_s"] or 0) / (b["calibrate_warm_median_s"] or 1),
        "diagnose_cold": f["diagnose_s"] / b["diagnose_s"],
    }
    res["wall_s"] = time.time() - t0
    with open(a.out, "w") as fh:
        json.dump(res, fh, indent=2)
        fh.write("\n")
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
