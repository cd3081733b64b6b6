"""The in-house Levenberg-Marquardt (`feh_jax._fit.levenberg_marquardt`) against optimistix's
(`optx.least_squares` with `optx.LevenbergMarquardt`, forward-mode Jacobians, `jac="fwd"`),
on the same residuals, in one run (issue 9, item 3).

1. **Calibration.** The embedded reconstructed record (Fig. 4, U = 0.63 m/s), gamma and beta
   free from 1.5 and 0.5 times the paper's values: the equal-weight residuals of
   `feh_jax.calibrate`'s first stage, in its coordinates (signed gamma, softening beta).
   The in-house solver is a host loop around one compiled forward-mode evaluation;
   optimistix's is one compiled `while_loop`. Both with rtol = atol = 1e-6 on the
   coordinates.
2. **Batched toy.** K lanes of Rosenbrock as least squares, r = (10 (y - x^2), 1 - x),
   from scattered starts, half of the lanes with only y free (x held: a per-lane mask, as
   the candidates of a diagnosis round): the in-house solver's batch against
   `jax.vmap` of `optx.least_squares`.

Reports median wall times of warm solves (compilation timed apart), iterations, and the
results of both (chi2, parameters). Ratios are of the same run only (the machine is shared).

    python benchmarks/lm_solvers.py [--repeats 3] [--out benchmarks/lm_solvers.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import equinox as eqx
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import optimistix as optx

import feh_jax as fj
from feh_jax import _calibrate as C
from feh_jax._coordinates import chart as make_chart
from feh_jax._fit import StopRule, levenberg_marquardt

RTOL = ATOL = 1e-6
GAMMA, BETA = "effects.fluid_beam_velocity.gamma", "effects.fluid_beam_position.beta"


def calibration_problem():
    model, table = fj.default_model(), fj.default_table()
    t, w = fj.reconstructed_record()
    rec = fj.Record(t=t, w=w, U=0.63, name="fig4")
    settings, sim = fj.LossSettings(), fj.SimSettings()
    target = fj.make_target(rec, settings, window=sim.window)
    g0, b0 = 1.5 * 0.0626, 0.5 * 3.11
    model = eqx.tree_at(lambda h: (h.effects[1].gamma, h.effects[2].beta), model, (g0, b0))
    ts, mask = sim.times()
    chart = make_chart(model, [GAMMA, BETA], table, 0.63, centre=False)
    prob = C._Objective(
        model=model,
        table=table,
        U=jnp.asarray([0.63]),
        rho_f=jnp.asarray([float(model.fluid.rho_f)]),
        w0=jnp.asarray([float(target.amplitude)]),
        targets=C.stack_targets([target]),
        ts=ts,
        mask=mask,
        chart=chart,
        settings=settings,
        sim=sim,
        free=("gamma", "beta"),
        table_reg=(0.0, 0.0),
        forward=True,
        weights=jnp.ones((1, 3)),
    )
    theta = {"gamma": jnp.asarray(chart.start[0]), "beta": jnp.asarray(chart.start[1])}
    return prob, theta


def physical(prob, x, unravel):
    m, _ = prob.physical(unravel(jnp.asarray(x)))
    return [float(m.get(p)) for p in prob.chart.paths]


def bench_calibration(repeats):
    prob, theta = calibration_problem()
    flat, unravel = jax.flatten_util.ravel_pytree(theta)

    def inhouse():
        def evaluate(x):
            J, r, _, _ = C._eval(prob, jnp.asarray(x[0]), unravel)
            J, n = np.asarray(J), r.shape[0]
            return np.asarray(r)[None], J[None, :n], ()

        rule = StopRule(rel_gain=2e-2, patience=10, rtol=RTOL, atol=ATOL)
        res = levenberg_marquardt(evaluate, np.asarray(flat)[None], np.eye(2)[None], 100, rule)
        return res.theta[0], res.iterations, res.stop[0]

    fn = lambda y, p: p.residuals(unravel(y))
    solver = optx.LevenbergMarquardt(rtol=RTOL, atol=ATOL)

    @eqx.filter_jit
    def optx_solve(p, y0):
        sol = optx.least_squares(
            fn, solver, y0, args=p, options=dict(jac="fwd"), max_steps=100, throw=False
        )
        return sol.value, sol.stats["num_steps"], sol.result == optx.RESULTS.successful

    def optimistix():
        y, n, ok = optx_solve(prob, flat)
        return np.asarray(y), int(n), "successful" if bool(ok) else "failed"

    def chi2(x):
        return float(np.sum(np.asarray(prob.residuals(unravel(jnp.asarray(x)))) ** 2))

    return _time_pair(inhouse, optimistix, repeats, chi2, lambda x: physical(prob, x, unravel))


def bench_toy(repeats, K=64):
    rng = np.random.default_rng(0)
    th0 = np.stack([rng.uniform(-2, 2, K), rng.uniform(-1, 3, K)], axis=1)
    yfree = np.arange(K) % 2 == 1  # these lanes hold x at its start
    E = np.stack([np.eye(2) if not f else np.array([[0.0, 0.0], [1.0, 0.0]]) for f in yfree])

    def resid(th):
        x, y = th[0], th[1]
        return jnp.stack([10 * (y - x**2), 1 - x])

    @jax.jit
    def evaluate_j(th, E):
        def one(t, e):
            f = lambda z: resid(t + e @ z)
            return f(jnp.zeros(2)), jax.jacfwd(f)(jnp.zeros(2))

        return jax.vmap(one)(th, E)

    def inhouse():
        def evaluate(th):
            r, J = evaluate_j(jnp.asarray(th), jnp.asarray(E))
            return np.asarray(r), np.asarray(J), ()

        rule = StopRule(rel_gain=0.0, patience=10, rtol=RTOL, atol=ATOL)
        res = levenberg_marquardt(evaluate, th0, E, 200, rule)
        return res.theta, res.iterations, res.stop

    solver = optx.LevenbergMarquardt(rtol=RTOL, atol=ATOL)

    @jax.jit
    def optx_all(th0, E):
        def one(t, e):
            fn = lambda z, _: resid(t + e @ z)
            sol = optx.least_squares(fn, solver, jnp.zeros(2), max_steps=200, throw=False)
            ok = sol.result == optx.RESULTS.successful
            return t + e @ sol.value, sol.stats["num_steps"], ok

        return jax.vmap(one)(th0, E)

    def optimistix():
        th, n, ok = optx_all(jnp.asarray(th0), jnp.asarray(E))
        return np.asarray(th), int(np.max(n)), [bool(o) for o in ok]

    def chi2(th):
        return float(np.max(np.asarray(jax.vmap(lambda t: jnp.sum(resid(t) ** 2))(th))))

    out = _time_pair(inhouse, optimistix, repeats, chi2, None)
    # Closed-form minima: (1, 1) with both free; y = x0^2 with only y free.
    truth = np.where(yfree[:, None], np.stack([th0[:, 0], th0[:, 0] ** 2], 1), 1.0)
    for name in ("inhouse", "optimistix"):
        th = np.asarray(out[name].pop("theta"))
        out[name]["max_error_vs_closed_form"] = float(np.max(np.abs(th - truth)))
        stops = out[name].pop("stop")
        out[name]["lanes_converged"] = int(
            sum(s in ("tol", "step") if isinstance(s, str) else bool(s) for s in stops)
        )
    out["lanes"] = K
    return out


def _time_pair(a, b, repeats, chi2_of, to_physical):
    out = {}
    for name, f in (("inhouse", a), ("optimistix", b)):
        t0 = time.perf_counter()
        theta, iters, stop = f()
        first = time.perf_counter() - t0
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            f()
            times.append(time.perf_counter() - t0)
        out[name] = {
            "first_s": first,
            "median_s": statistics.median(times),
            "iterations": iters,
            "chi2": chi2_of(jnp.asarray(theta)),
            "theta": np.asarray(theta).tolist(),
            "stop": stop,
        }
        if to_physical is not None:
            out[name]["gamma_beta"] = to_physical(theta)
    ratio = out["optimistix"]["median_s"] / out["inhouse"]["median_s"]
    out["ratio_optimistix_over_inhouse"] = ratio
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="benchmarks/lm_solvers.json")
    a = ap.parse_args()
    res = {"toy": bench_toy(a.repeats), "calibration": bench_calibration(a.repeats)}
    print(json.dumps(res, indent=2))
    with open(a.out, "w") as fh:
        json.dump(res, fh, indent=2)
        fh.write("\n")


if __name__ == "__main__":
    main()
