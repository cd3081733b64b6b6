"""Coverage of the sandwich sigma in the linearised calibration, over many seeds (issue 20).

`coverage.py` calibrates 50 campaigns per case; 50 seeds put a correct 2-sigma interval
(95.4 %) inside 90-98 % only about 88 % of the time, so a case outside the band may be
chance. This check needs no fit: to first order the error of the weighted least-squares
estimate is $e = B\\,\\delta y$, $B = -D(J_w^TJ_w)^{-1}J_w^TT_w$, with $\\delta y$ the change
of the records' target features (log mean frequency, log amplitude, offset; per record)
that the noise makes, $J_w$ the residuals' Jacobian at the truth in the fit's coordinates
and $T_w$ their derivative in the target features, both in the seed's own noise weights
(`noise_weights`, from its two windows' scatter: random), and $D$ the physical values'
Jacobian. The sandwich sigma of `feh_jax._sigma` is $\\sqrt{B\\Sigma B^T}$ with $\\Sigma$ the
delta-method covariance of the target features at the noisy record (`white_noise_cov`).
Per seed: $z = e/\\sigma$. Per case: the coverage of $|z| \\le 2$ over all seeds and per
block of 50 (block 0 holds the seeds of `coverage.py`), and the ratio of the mean
delta-method variance of each feature to its variance over the seeds. The campaigns are
those of `coverage.py` (the same truth, speeds, 20-s records at 60 frames/s, noise, and
the same noise for the same seed). It leaves out what the linearisation cannot see: the
fixed step's error, the Birge inflation, a fit that stops short.

    python benchmarks/coverage_linear.py [--seeds 1000] [--cases gamma_beta,...]

Writes `benchmarks/coverage_linear.json`.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np
from jax.flatten_util import ravel_pytree

import feh_jax as fj
from feh_jax._calibrate import _eval, _objective, _physical_jac
from feh_jax._data import Record
from feh_jax._fit import SimSettings, resolve_free
from feh_jax._jsonio import write_json
from feh_jax._loss import LossSettings, make_target, noise_weights
from feh_jax._sigma import white_noise_cov

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from coverage import cases  # noqa: E402

BLOCK = 50


def _features(target):
    return [np.log(float(target.mean_freq)), np.log(float(target.amplitude)), float(target.offset)]


def linear_case(case, table, seeds, T=20.0, noise=2e-4):
    """`{coverage, rms_z, median_abs_z, block_coverage, variance_ratio, ...}` of one case."""
    truth, _, free, U, values = case
    st, sim = LossSettings(), SimSettings()
    clean = fj.synthetic_campaign(truth, table, U, T=T, fs=60.0, noise=0.0, seed=0)
    found = dict(zip(free, resolve_free(truth, free), strict=True))
    prob, theta, tg0 = _objective(
        truth, clean, table, free, found, st, sim, True, (1, 1), lambda m: None
    )
    flat, unravel = ravel_pytree(theta)
    R = len(clean.records)
    J = np.asarray(_eval(prob, flat, unravel)[0])[: 3 * R] * np.sqrt(R)  # weights 1
    D = np.asarray(_physical_jac(prob, flat, unravel))
    y0 = np.concatenate([_features(t) for t in tg0])
    Y, Z, S_mean = [], [], np.zeros((3 * R, 3 * R))
    for seed in seeds:
        rng = np.random.default_rng(seed)  # the draws of `synthetic_campaign`
        recs = [
            Record(t=c.t, w=c.w + noise * rng.standard_normal(len(c.w)), U=c.U, name=c.name)
            for c in clean.records
        ]
        tg = [make_target(r, st, window=sim.window) for r in recs]
        w = noise_weights(tg).ravel()
        Traw, S = np.zeros((3 * R, 3 * R)), np.zeros((3 * R, 3 * R))
        for i, (t, r) in enumerate(zip(tg, recs, strict=True)):
            sl = slice(3 * i, 3 * i + 3)
            Traw[sl, sl] = np.diag(
                [-float(t.mean_freq) / float(t.f0), -1.0, -1.0 / float(t.amplitude)]
            )
            S[sl, sl] = white_noise_cov(r, st, sim.window, offset=True)
        Jw, Tw = w[:, None] * J, w[:, None] * Traw
        B = -D @ np.linalg.pinv(Jw.T @ Jw) @ Jw.T @ Tw
        y = np.concatenate([_features(t) for t in tg])
        Z.append((B @ (y - y0)) / np.sqrt(np.diag(B @ S @ B.T)))
        Y.append(y)
        S_mean += S / len(seeds)
    Z, Y = np.array(Z), np.array(Y)
    n_blk = len(seeds) // BLOCK
    blocks = np.abs(Z[: n_blk * BLOCK]).reshape(n_blk, BLOCK, -1) <= 2
    out = {}
    for j, k in enumerate(free):
        z = Z[:, j]
        out[k] = {
            "truth": values[k],
            "coverage_2sigma": float(np.mean(np.abs(z) <= 2)),
            "rms_z": float(np.sqrt(np.mean(z**2))),
            "median_abs_z": float(np.median(np.abs(z))),
            "block_coverage": [float(b) for b in blocks[:, :, j].mean(axis=1)],
            "blocks_in_band": int(
                np.sum(
                    (blocks[:, :, j].mean(axis=1) >= 0.9) & (blocks[:, :, j].mean(axis=1) <= 0.98)
                )
            ),
        }
    return {
        "seeds": len(seeds),
        "parameters": out,
        "delta_over_empirical_variance": list(np.diag(S_mean) / np.var(Y, axis=0, ddof=1)),
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=1000)
    ap.add_argument("--cases", default="gamma_beta,cubic_stiffness,lift_offset,user_friction")
    ap.add_argument("--out", default="benchmarks/coverage_linear.json")
    a = ap.parse_args()
    model, table = fj.default_model(), fj.default_table()
    allc, report = cases(model), {}
    for name in a.cases.split(","):
        t0 = time.perf_counter()
        report[name] = linear_case(allc[name], table, range(a.seeds))
        report[name]["total_s"] = time.perf_counter() - t0
        print(name, report[name], flush=True)
        write_json(a.out, report)


if __name__ == "__main__":
    main()
