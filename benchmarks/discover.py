"""Benchmarks of the discovery stage (issue 21): generated campaigns whose missing effect
is not in the library, diagnosed with `discover=True`.

Cases: `shake5`, a fixed-frequency tip force 4 mN sin(2 pi 5 Hz t) on the default model,
five speeds, 45-s records at 60 frames/s, every library candidate, the default settings
(the issue's timing case, < 15 min on the 2-core machine); `shake3`, the reduced test case
(three speeds, 20-s records, lift_offset the only candidate, 6-s windows); `friction3`
dry friction -F_c tanh(dw / 3 mm/s) in the reduced setting (F_c = 2 mN, or
`friction3:F_c`); `friction5` the same friction (2 mN) in `shake5`'s setting; `null3` the
default model's own data; `cubic3` cubic stiffness (in the library) in the reduced
setting. Per case: the expression found, chi2/dof before and after,
the frequency and amplitude errors, the R^2 of the discovered force against the hidden one
along the true trajectories (`fj.discovered_force_r2`: every record, whole), and the wall
time. `--always` runs the stage on explained records too (`DiscoverSettings(always=True)`:
on `null3` and `cubic3`, the check that nothing is learned; the case is stored as
`NAME+always`).

    python benchmarks/discover.py shake5 [--always] [--out benchmarks/discover.json]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import feh_jax as fj
from feh_jax._jsonio import write_json

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))
from test_discover import Friction, Shake  # noqa: E402  (the user effects of the tests)

U3 = (0.55, 0.59, 0.63)
U5 = (0.55, 0.57, 0.59, 0.61, 0.63)
FAST = fj.DiagnoseSettings(transient=2.0, window=6.0, max_effects=2)


def case(name, model, table):
    """`(campaign, diagnose keywords, truth)`: truth the hidden force's `model`, `hidden`
    expression, record length `T` and, for a shake, its `A` (N) and `f` (Hz)."""
    shake = model.with_effect(Shake(F_s=4e-3, f_s=5.0))
    line = {"model": shake, "hidden": "4e-3 * sin(2 * pi * 5.0 * t)", "A": 4e-3, "f": 5.0}
    reduced = {"candidates": ["lift_offset"], "settings": FAST}
    if name == "shake5":
        camp = fj.synthetic_campaign(shake, table, U5, T=45.0, fs=60.0, noise=2e-4, seed=21)
        return camp, {}, line | {"T": 45.0}
    if name == "shake3":
        camp = fj.synthetic_campaign(shake, table, U3, T=20.0, fs=60.0, noise=2e-4, seed=3)
        return camp, reduced, line | {"T": 20.0}
    if name == "friction5":
        truth = model.with_effect(Friction(F_c=2e-3, v_s=3e-3))
        camp = fj.synthetic_campaign(truth, table, U5, T=45.0, fs=60.0, noise=2e-4, seed=22)
        return camp, {}, {"model": truth, "hidden": "-0.002 * tanh(dw / 3e-3)", "T": 45.0}
    if name.startswith("friction3"):  # friction3 or friction3:F_c
        F_c = float(name.split(":")[1]) if ":" in name else 2e-3
        truth = model.with_effect(Friction(F_c=F_c, v_s=3e-3))
        camp = fj.synthetic_campaign(truth, table, U3, T=20.0, fs=60.0, noise=2e-4, seed=4)
        return camp, reduced, {"model": truth, "hidden": f"-{F_c!r} * tanh(dw / 3e-3)", "T": 20.0}
    if name == "null3":
        camp = fj.synthetic_campaign(model, table, U3, T=20.0, fs=60.0, noise=2e-4, seed=6)
        return camp, reduced, {}
    if name == "cubic3":
        truth = model.with_effect(fj.CubicStiffness(k3=1.5e6))
        camp = fj.synthetic_campaign(truth, table, U3, T=20.0, fs=60.0, noise=3e-4, seed=2)
        return camp, {"candidates": ["cubic_stiffness", "lift_offset"], "settings": FAST}, {}
    raise SystemExit(f"unknown case {name!r}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("case")
    ap.add_argument("--always", action="store_true")
    ap.add_argument("--out", default="benchmarks/discover.json")
    args = ap.parse_args()
    model, table = fj.default_model(), fj.default_table()
    camp, kw, truth = case(args.case, model, table)
    t0 = time.perf_counter()
    discover = fj.DiscoverSettings(always=True) if args.always else True
    d = fj.diagnose(model, camp, table, discover=discover, progress=True, log=print, **kw)
    wall = time.perf_counter() - t0
    out = {
        "named_effects": d.named_effects,
        "library_adequacy": {
            k: d.discovery.get("library_adequacy", d.adequacy).get(k)
            for k in ("chi2", "dof", "p_value", "status")
        },
        "learned": {k: v for k, v in d.discovery.get("learned", {}).items() if k != "adequacy"},
        "proposed": d.discovery.get("proposed"),
        "discovered": d.discovered,
        "status": d.discovery.get("status"),
        "adequacy": {k: d.adequacy.get(k) for k in ("chi2", "dof", "p_value", "status")},
        "wall_time_s": wall,
    }
    for term in d.discovered:
        c = term["coefficients"]
        if "f" in c and "f" in truth:
            out["frequency_error"] = c["f"] / truth["f"] - 1
            out["amplitude_error"] = abs(c["A"]) / truth["A"] - 1
    if d.discovered and truth:  # the discovered force along the true trajectories
        found = " + ".join(f"({t['expression']})" for t in d.discovered)
        f = [t["coefficients"]["f"] for t in d.discovered if "f" in t["coefficients"]]
        out["r2_true_trajectories"] = fj.discovered_force_r2(
            truth["model"], table, [r.U for r in camp.records], truth["hidden"], found,
            T=truth["T"], period=1 / f[0] if f else None,
        )  # fmt: skip
    path = pathlib.Path(args.out)
    allres = json.loads(path.read_text()) if path.exists() else {}
    allres[args.case + ("+always" if args.always else "")] = out
    write_json(path, allres, indent=1)  # atomic: a kill keeps the earlier cases
    print(json.dumps(out, indent=1, default=float))


if __name__ == "__main__":
    main()
