"""Coverage of the reported 2-sigma intervals (issue 20, item 5).

For each case, `--seeds` synthetic campaigns of one hidden truth (the same model, the same
speeds, 20-s records at 60 frames/s; only the noise realisation differs, seed 0, 1, ...)
are calibrated from one fixed start, the same for every seed and not tuned to the truth
(gamma, beta 30 % and 10 % off; an effect's coefficient at half its true value), with at
most 30 Levenberg-Marquardt iterations. The truth is inside when |estimate - truth| <= 2
sigma. Besides the reported sigma (`uncertainty`, the rule of `feh_jax._sigma`), the same
campaigns give the coverage of the Gauss-Newton sigma alone, of the rule before issue 20
(Gauss-Newton times the adequacy's sqrt(max(1, chi2/dof))) and of the reported one without
its step-halving term (`statistical`); the estimates do not depend on the rule. `calibrate`
takes one campaign at a time (no vmap over seeds), but every campaign of a case has the
same shapes, so its compiled programs are reused from the second seed on.

    python benchmarks/coverage.py [--seeds 50] [--cases gamma_beta,lift_offset,...]
        [--first-seed 0] [--case-seeds gamma_beta=300]

`--case-seeds` gives a case its own number of seeds (by default gamma_beta 300): 50 seeds
put a correct 2-sigma interval (95.4 %) inside 90-98 % only about 88 % of the time, and
gamma_beta, at 3 s a campaign, can afford more (`coverage_linear.py`: its seeds 0-49 are a quiet block).

Writes `benchmarks/coverage.json`: per case the coverage of each parameter, the number of
seeds, the median reduced chi2 of the adequacy test, the median Birge inflation, the
number of converged fits, the median time per campaign, and every campaign's numbers.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import equinox as eqx
import jax.numpy as jnp
import numpy as np

import feh_jax as fj
from feh_jax._jsonio import write_json

GAMMA, BETA = 0.0626, 3.11
# Whether `calibrate` reports the estimate moved by the extrapolated bias (feh_jax._sigma).
MOVED = True


class CoulombFriction(fj.AbstractEffect):
    """A user's effect: dry friction at the tip, $-F_c\\tanh(\\dot w_L/v_0)$ (N), smoothed
    over $v_0$ = 1 cm/s. No metadata: the library's defaults (signed, no bounds)."""

    name = "coulomb_friction"
    coefficients = ("F_c",)
    F_c: float = 0.0

    def force(self, ctx):
        return -self.F_c * jnp.tanh(ctx.dw_tip / 1e-2) * ctx.modal.z_tip


def _start_gb(model, g, b):
    return eqx.tree_at(lambda h: (h.effects[1].gamma, h.effects[2].beta), model, (g, b))


def cases(model):
    """`{name: (truth_model, start_model, free, U, truth {name: value})}`."""
    return {
        # The paper's calibration: gamma and beta from a start 30 % / 10 % off.
        "gamma_beta": (
            model,
            _start_gb(model, 1.3 * GAMMA, 0.9 * BETA),
            ("gamma", "beta"),
            (0.59, 0.63),
            {"gamma": GAMMA, "beta": BETA},
        ),
        "cubic_stiffness": (
            model.with_effect(fj.CubicStiffness(k3=2e6)),
            model.with_effect(fj.CubicStiffness(k3=1e6)),
            ("k3",),
            (0.57, 0.60, 0.63),
            {"k3": 2e6},
        ),
        "lift_offset": (
            model.with_effect(fj.LiftOffset(F_0=2e-3)),
            model.with_effect(fj.LiftOffset(F_0=1e-3)),
            ("F_0",),
            (0.57, 0.60, 0.63),
            {"F_0": 2e-3},
        ),
        # The user's case of issue 20: F_c = 2e-3 N hidden, 3 speeds, 0.2 mm noise.
        "user_friction": (
            model.with_effect(CoulombFriction(F_c=2e-3)),
            model.with_effect(CoulombFriction(F_c=1e-3)),
            ("F_c",),
            (0.57, 0.60, 0.63),
            {"F_c": 2e-3},
        ),
    }


def one(case, table, seed, T, noise):
    """One campaign of `case`, calibrated: per parameter the estimate, the reported sigma
    and its parts (`CalibrationResult.sigma_parts`: the Gauss-Newton sigma before any
    inflation, the sandwich and statistical sigma, the numerical sigma left after the
    extrapolation to dt -> 0, the shifts of the optimum to dt/2 and dt/4), the
    extrapolated `bias` of the fixed step, and the old rule (Gauss-Newton times the
    adequacy's sqrt(chi2/dof), the rule before issue 20)."""
    truth, start, free, U, _ = case
    camp = fj.synthetic_campaign(truth, table, U, T=T, fs=60.0, noise=noise, seed=seed)
    res = fj.calibrate(start, camp, table=table, free=free, progress=False, max_iter=30)
    infl = res.uncertainty_inflation
    out = {}
    for k in free:
        parts = res.sigma_parts[k]
        out[k] = {
            "estimate": res.parameters[k],
            "sigma": res.uncertainty[k],
            "bias": res.numerical_error.get(k, 0.0),
            "old_rule": parts["gauss_newton"] * infl,
        } | parts
    chi = res.adequacy.get("chi2", float("nan"))
    dof = res.adequacy.get("dof", 0)
    return out, {
        "reduced_chi2": chi / dof if dof else float("nan"),
        "inflation": infl,
        "converged": res.converged,
        "explained": bool(res.adequacy.get("explained")),
    }


def _binomial_interval(k, n):
    """The 95 % (Wilson) interval of a proportion k/n."""
    z, p = 1.96, k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return [float(c - h), float(c + h)]


def coverage(rows, truth):
    """Per parameter: the fraction of campaigns with |estimate - truth| <= 2 sigma for the
    reported sigma (with its 95 % binomial interval), and for the alternatives the same
    campaigns give: the Gauss-Newton sigma alone, the old rule, the statistical part alone,
    and the fitted (not bias-corrected) estimate with the bias added to sigma in
    quadrature; and the median |z|."""
    per = {}
    for k, v in truth.items():
        col = lambda key, k=k: np.array([r[k][key] for r in rows])
        est, bias = col("estimate"), col("bias")
        err = est - v
        fitted = est - bias if MOVED else est  # the optimum at the fit's own step
        inside = lambda e, s: float(np.mean(np.abs(e) <= 2 * s))
        inside_all = np.abs(err) <= 2 * col("sigma")
        n_in = int(np.sum(inside_all))
        stat, num = col("statistical"), col("numerical")
        per[k] = {
            "coverage_2sigma": n_in / len(rows),
            "coverage_2sigma_interval95": _binomial_interval(n_in, len(rows)),
            # per block of 50 seeds (the first: the seeds of a 50-seed run)
            "coverage_2sigma_per_50": [
                float(np.mean(b)) for b in np.split(inside_all, range(50, len(rows), 50))
            ],
            "coverage_2sigma_old_rule": inside(fitted - v, col("old_rule")),
            "coverage_2sigma_gauss_newton": inside(fitted - v, col("gauss_newton")),
            "coverage_2sigma_statistical": inside(fitted + bias - v, stat),
            "coverage_2sigma_bias_in_quadrature": inside(
                fitted - v, np.sqrt(stat**2 + num**2 + bias**2)
            ),
            "coverage_2sigma_bias_removed": inside(fitted + bias - v, np.sqrt(stat**2 + num**2)),
            "median_abs_z": float(np.median(np.abs(err) / col("sigma"))),
            "median_error": float(np.median(err)),
            "median_sigma": float(np.median(col("sigma"))),
            "median_bias": float(np.median(bias)),
            "median_numerical": float(np.median(num)),
            "sd_error_over_median_statistical": float(np.std(fitted + bias - v) / np.median(stat)),
        }
    return per


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument(
        "--first-seed", type=int, default=0, help="seeds first-seed, first-seed + 1, ..."
    )
    ap.add_argument(
        "--case-seeds",
        default="gamma_beta=300",
        help="per-case number of seeds (default gamma_beta=300: a cheap case, more seeds)",
    )
    ap.add_argument("--cases", default="gamma_beta,cubic_stiffness,lift_offset,user_friction")
    ap.add_argument("--T", type=float, default=20.0)
    ap.add_argument("--noise", type=float, default=2e-4)
    ap.add_argument("--out", default="benchmarks/coverage.json")
    a = ap.parse_args()
    from tqdm import tqdm

    model, table = fj.default_model(), fj.default_table()
    allc = cases(model)
    report = {}
    per_case = dict(kv.split("=") for kv in a.case_seeds.split(",") if kv)
    for name in a.cases.split(","):
        case = allc[name]
        n_seeds = int(per_case.get(name, a.seeds))
        t0 = time.perf_counter()
        rows, stats, times = [], [], []
        for seed in tqdm(range(a.first_seed, a.first_seed + n_seeds), desc=name):
            ts = time.perf_counter()
            r, s = one(case, table, seed, a.T, a.noise)
            times.append(time.perf_counter() - ts)
            rows.append(r)
            stats.append(s)
        per = coverage(rows, case[4])
        report[name] = {
            "seeds": n_seeds,
            "first_seed": a.first_seed,
            "speeds": list(case[3]),
            "T_s": a.T,
            "noise_m": a.noise,
            "parameters": per,
            "median_reduced_chi2": statistics.median(s["reduced_chi2"] for s in stats),
            "median_inflation": statistics.median(s["inflation"] for s in stats),
            "converged": sum(s["converged"] for s in stats),
            "median_campaign_s": statistics.median(times),
            "total_s": time.perf_counter() - t0,
            "campaigns": rows,
        }
        print(name, json.dumps({**report[name], "campaigns": "..."}, indent=1), flush=True)
        write_json(a.out, report)  # after each case: a long run keeps what it measured


if __name__ == "__main__":
    main()
