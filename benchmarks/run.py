"""feh_jax against what a user would otherwise write: SciPy and a Numba RK4.

Run with `make bench` (installs scipy and numba) or
`python benchmarks/run.py --out bench_results [--quick]`. Writes `results.json` and
`results.md`. Every timing is the median of repeats measured in this one run on this
machine, and every claim is a ratio of two such medians; the machine is shared and noisy.

Peers:
- SciPy: `solve_ivp` (RK45) with `RectBivariateSpline` (bicubic) for the table, and
  `scipy.optimize.least_squares` with finite-difference Jacobians for calibration.
- Numba: a fixed-step RK4 of Eq. 12 (one mode) with the table pre-tabulated from feh_jax's
  own interpolant on a fine grid (bilinear), near the scalar hardware limit.

Matched accuracy: each method's frequency and amplitude of the limit cycle against a tight
reference (feh_jax adaptive Tsit5, rtol 1e-12), as relative errors.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import feh_jax as fj


def median_time(fn, repeats=5):
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def osc(t, w, discard=0.3):
    o = fj.dominant_harmonic(*fj.steady_part(np.asarray(t), np.asarray(w), discard))
    return o["frequency_Hz"], o["amplitude_m"]


# ---------------------------------------------------------------- constants of Eq. 12
def eq12_constants(model):
    md = model.modal()
    g = model.galerkin()
    return dict(
        zeta=g["zeta"],
        K=float(md.K[0, 0]),
        N12=g["N12"],
        z1=g["z1_L"],
        dz1=g["dz1_L"],
        w10=g["omega10"],
        gamma=float(model.effect("fluid_beam_velocity").gamma),
        beta=float(model.effect("fluid_beam_position").beta),
        kappa_per_U2=float(model.fluid.rho_f / model.beam.rhoS),
    )


# ---------------------------------------------------------------- SciPy peer
def scipy_peer(model, table):
    from scipy.integrate import solve_ivp
    from scipy.interpolate import RectBivariateSpline

    c = eq12_constants(model)
    a = np.asarray(table.alpha)
    U = np.asarray(table.U)
    FD, FL = np.asarray(table.F_D), np.asarray(table.F_L)
    af = np.concatenate([-a[1:][::-1], a])
    sD = RectBivariateSpline(U, af, np.concatenate([FD[:, 1:][:, ::-1], FD], 1))
    sL = RectBivariateSpline(U, af, np.concatenate([-FL[:, 1:][:, ::-1], FL], 1))
    Umin, Umax, amax = U[0], U[-1], a[-1]

    def rhs(t, y, Uinf, gamma, beta):
        A, Ad = y
        dw = c["z1"] * Ad
        Ur = np.hypot(Uinf, dw)
        ar = np.arctan(c["dz1"] * A) - np.arctan2(dw, Uinf)
        Uc = min(max(Ur, Umin), Umax)
        ac = min(max(ar, -amax), amax)
        s = (Ur / Uc) ** 2
        F_D, sF_L = sD(Uc, ac)[0, 0] * s, sL(Uc, ac)[0, 0] * s
        Fl = (-F_D * Uinf + sF_L * dw) / Ur
        Ft = (-F_D * dw - sF_L * Uinf) / Ur
        acc = (-c["N12"] * Fl * A - c["K"] * A + c["z1"] * Ft) / c["zeta"]
        acc += 2 * gamma * c["w10"] * Ad + beta * c["kappa_per_U2"] * Uinf**2 * A
        return [Ad, acc]

    def simulate(
        Uinf=0.63,
        T=45.0,
        fs=100.0,
        w0=1e-3,
        gamma=c["gamma"],
        beta=c["beta"],
        rtol=1e-8,
        atol=1e-10,
    ):
        ts = np.arange(int(T * fs) + 1) / fs
        sol = solve_ivp(
            rhs,
            (0, T),
            [w0 / c["z1"], 0.0],
            t_eval=ts,
            rtol=rtol,
            atol=atol,
            args=(Uinf, gamma, beta),
        )
        return ts, c["z1"] * sol.y[0]

    return simulate


# ---------------------------------------------------------------- Numba peer
def numba_peer(model, table):
    import numba

    c = eq12_constants(model)
    Ug = np.linspace(0.45, 0.80, 141)
    ag = np.linspace(-np.deg2rad(20), np.deg2rad(20), 321)
    interp = table.interpolator()
    G = jax.vmap(jax.vmap(lambda u, x: jnp.stack(table.signed(u, x, interp)), (None, 0)), (0, None))
    grid = np.asarray(G(jnp.asarray(Ug), jnp.asarray(ag)))  # (nU, na, 2)
    consts = np.array([c["zeta"], c["K"], c["N12"], c["z1"], c["dz1"], c["w10"], c["kappa_per_U2"]])

    @numba.njit(cache=False, fastmath=False)
    def lookup(Ur, ar):
        iu = (Ur - Ug[0]) / (Ug[1] - Ug[0])
        ia = (ar - ag[0]) / (ag[1] - ag[0])
        iu = min(max(iu, 0.0), len(Ug) - 1.000001)
        ia = min(max(ia, 0.0), len(ag) - 1.000001)
        i, j = int(iu), int(ia)
        fu, fa = iu - i, ia - j
        out0 = (
            (1 - fu) * (1 - fa) * grid[i, j, 0]
            + fu * (1 - fa) * grid[i + 1, j, 0]
            + (1 - fu) * fa * grid[i, j + 1, 0]
            + fu * fa * grid[i + 1, j + 1, 0]
        )
        out1 = (
            (1 - fu) * (1 - fa) * grid[i, j, 1]
            + fu * (1 - fa) * grid[i + 1, j, 1]
            + (1 - fu) * fa * grid[i, j + 1, 1]
            + fu * fa * grid[i + 1, j + 1, 1]
        )
        return out0, out1

    @numba.njit
    def acc(A, Ad, Uinf, gamma, beta):
        zeta, K, N12, z1, dz1, w10, kap = consts
        dw = z1 * Ad
        Ur = np.sqrt(Uinf * Uinf + dw * dw)
        ar = np.arctan(dz1 * A) - np.arctan2(dw, Uinf)
        F_D, sF_L = lookup(Ur, ar)
        Fl = (-F_D * Uinf + sF_L * dw) / Ur
        Ft = (-F_D * dw - sF_L * Uinf) / Ur
        return (
            (-N12 * Fl * A - K * A + z1 * Ft) / zeta
            + 2 * gamma * w10 * Ad
            + beta * kap * Uinf * Uinf * A
        )

    @numba.njit
    def run(Uinf, T, fs, w0, gamma, beta, dt):
        n_out = int(T * fs) + 1
        k = int(round(1.0 / (fs * dt)))
        out = np.empty(n_out)
        A, Ad = w0 / consts[3], 0.0
        out[0] = w0
        for m in range(1, n_out):
            for _ in range(k):
                k1a, k1v = Ad, acc(A, Ad, Uinf, gamma, beta)
                k2a, k2v = (
                    Ad + 0.5 * dt * k1v,
                    acc(A + 0.5 * dt * k1a, Ad + 0.5 * dt * k1v, Uinf, gamma, beta),
                )
                k3a, k3v = (
                    Ad + 0.5 * dt * k2v,
                    acc(A + 0.5 * dt * k2a, Ad + 0.5 * dt * k2v, Uinf, gamma, beta),
                )
                k4a, k4v = Ad + dt * k3v, acc(A + dt * k3a, Ad + dt * k3v, Uinf, gamma, beta)
                A += dt / 6 * (k1a + 2 * k2a + 2 * k3a + k4a)
                Ad += dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
            out[m] = consts[3] * A
        return out

    def simulate(Uinf=0.63, T=45.0, fs=100.0, w0=1e-3, gamma=c["gamma"], beta=c["beta"], dt=2e-3):
        return np.arange(int(T * fs) + 1) / fs, run(Uinf, T, fs, w0, gamma, beta, dt)

    return simulate


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="bench_results")
    ap.add_argument("--quick", action="store_true", help="fewer repeats and smaller sizes")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    rep = 3 if args.quick else 5
    n_sweep = 64 if args.quick else 256
    res = {
        "machine": {
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "jax": jax.__version__,
            "devices": [str(d) for d in jax.devices()],
            "dtype": "float64",
        }
    }
    model, table = fj.default_model(), fj.default_table()
    log = lambda s: print(s, flush=True)

    # -------------------------------------------------- reference and accuracy
    log("reference (adaptive Tsit5, rtol 1e-12)")
    ref = fj.simulate(model, 0.63, table, t1=45.0, fs=100.0, rtol=1e-12, atol=1e-14)
    f_ref, a_ref = osc(ref.t, ref.w)

    sp = scipy_peer(model, table)
    nb = numba_peer(model, table)
    nb(T=1.0)  # numba compile
    fixed = dict(adaptive=False, dt=1e-2)

    t0 = time.perf_counter()
    jax.block_until_ready(fj.simulate(model, 0.63, table, t1=45.0, fs=100.0).w)
    compile_adaptive = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(fj.simulate(model, 0.63, table, t1=45.0, fs=100.0, **fixed).w)
    compile_fixed = time.perf_counter() - t0

    methods = {
        "feh_jax Tsit5 adaptive (rtol 1e-8)": lambda: fj.simulate(
            model, 0.63, table, t1=45.0, fs=100.0
        ),
        "feh_jax Tsit5 fixed dt = 10 ms": lambda: fj.simulate(
            model, 0.63, table, t1=45.0, fs=100.0, **fixed
        ),
        "SciPy RK45 (rtol 1e-8)": lambda: sp(),
        "Numba RK4 dt = 2 ms": lambda: nb(),
    }
    single = {}
    for name, fn in methods.items():
        log(f"one 45-s run: {name}")
        out = fn()
        t, w = (out.t, out.w) if hasattr(out, "w") else out
        f, a = osc(t, w)
        run = lambda fn=fn: jax.block_until_ready(getattr(fn(), "w", 0))
        single[name] = {
            "median_s": median_time(run, rep),
            "frequency_rel_error": abs(f / f_ref - 1),
            "amplitude_rel_error": abs(a / a_ref - 1),
        }
    base = single["SciPy RK45 (rtol 1e-8)"]["median_s"]
    for v in single.values():
        v["speedup_vs_scipy"] = base / v["median_s"]
    res["compile_s"] = {"simulate_adaptive": compile_adaptive, "simulate_fixed": compile_fixed}
    res["single_45s_run"] = single

    # -------------------------------------------------- sweep
    Us = np.linspace(0.57, 0.64, n_sweep)
    log(f"sweep of {n_sweep} velocities")
    fj.sweep(model, Us, table, t1=30.0, critical=False)  # compile
    t_jax = median_time(
        lambda: fj.sweep(model, Us, table, t1=30.0, critical=False), max(1, rep // 2)
    )
    n_sp = 16 if args.quick else 32
    t_sp = median_time(lambda: [sp(Uinf=u, T=30.0, fs=50.0) for u in Us[:n_sp]], 1) * n_sweep / n_sp
    t_nb = median_time(lambda: [nb(Uinf=u, T=30.0, fs=50.0) for u in Us], max(1, rep // 2))
    res["sweep"] = {
        "lanes": n_sweep,
        "t1_s": 30.0,
        "feh_jax_vmap_sims_per_s": n_sweep / t_jax,
        "scipy_loop_sims_per_s": n_sweep / t_sp,
        "scipy_measured_on": n_sp,
        "numba_loop_sims_per_s": n_sweep / t_nb,
        "speedup_vs_scipy": t_sp / t_jax,
        "speedup_vs_numba": t_nb / t_jax,
    }
    sizes = [16, 64] if args.quick else [16, 64, 256]
    scaling = {}
    for n in sizes:
        u = np.linspace(0.57, 0.64, n)
        fj.sweep(model, u, table, t1=30.0, critical=False)
        scaling[n] = median_time(lambda u=u: fj.sweep(model, u, table, t1=30.0, critical=False), 1)
    res["sweep_scaling_s"] = scaling

    # -------------------------------------------------- gradient cost
    log("gradient cost")
    ts = jnp.asarray(np.arange(0, 13.0, 0.02))

    def J(p):
        g, b, FD, FL = p
        m = eqx.tree_at(lambda h: (h.effects[1].gamma, h.effects[2].beta), model, (g, b))
        tb = fj.ForceTable(table.U, table.alpha, FD, FL)
        return jnp.mean(fj.simulate(m, 0.63, tb, ts=ts, w0=8.9e-3, **fixed).w[150:] ** 2)

    p0 = (jnp.asarray(0.0626), jnp.asarray(3.11), table.F_D, table.F_L)
    f = jax.jit(J)
    g = jax.jit(jax.grad(J))
    jax.block_until_ready(f(p0))
    jax.block_until_ready(g(p0))
    tf = median_time(lambda: jax.block_until_ready(f(p0)), rep)
    tg = median_time(lambda: jax.block_until_ready(g(p0)), rep)
    res["gradient"] = {
        "forward_s": tf,
        "gradient_all_52_s": tg,
        "ratio": tg / tf,
        "finite_difference_52_ratio": 2 * 52,
        "note": "one reverse pass gives d/d(gamma, beta) and all 50 table entries",
    }

    # -------------------------------------------------- calibration time to solution
    log("calibration time to solution")
    t_rec, w_rec = fj.reconstructed_record()
    rec = fj.Record(t=t_rec, w=w_rec, U=0.63, name="fig4")
    start = eqx.tree_at(lambda h: (h.effects[1].gamma, h.effects[2].beta), model, (0.0939, 1.555))
    jax.clear_caches()
    t0 = time.perf_counter()
    cr = fj.calibrate(start, rec, table=table, progress=False, uncertainty=False)
    cold = time.perf_counter() - t0
    warm = median_time(
        lambda: fj.calibrate(start, rec, table=table, progress=False, uncertainty=False),
        max(1, rep // 2),
    )
    f_meas = rec.harmonic()["frequency_Hz"]

    # SciPy: least_squares with finite differences on (f, a) residuals of the SciPy model.
    from scipy.optimize import least_squares

    def resid(x):
        t, w = sp(T=13.0, fs=50.0, w0=8.9e-3, gamma=x[0], beta=x[1], rtol=1e-6, atol=1e-9)
        if not np.all(np.isfinite(w)) or np.ptp(w) == 0:
            return np.array([10.0, 10.0])
        fm, am = osc(t[t >= 3.0], w[t >= 3.0], 0.0)
        return np.array([fm / f_meas - 1, np.log(am / rec.harmonic()["amplitude_m"])])

    t0 = time.perf_counter()
    ls = least_squares(resid, x0=[0.0939, 1.555], x_scale=[0.05, 1.0], diff_step=1e-4, max_nfev=200)
    t_scipy = time.perf_counter() - t0
    res["calibration"] = {
        "feh_jax_cold_s": cold,
        "feh_jax_warm_s": warm,
        "feh_jax_frequency_error": cr.records[0]["frequency_error"],
        "feh_jax_parameters": cr.parameters,
        "feh_jax_iterations": cr.iterations,
        "scipy_least_squares_s": t_scipy,
        "scipy_parameters": ls.x.tolist(),
        "scipy_nfev": int(ls.nfev),
        "scipy_frequency_error": abs(float(resid(ls.x)[0])),
    }

    # -------------------------------------------------- record length
    log("scaling with record length")
    lengths = [15.0, 45.0, 135.0]
    res["run_vs_length_s"] = {}
    for T in lengths:
        jax.block_until_ready(fj.simulate(model, 0.63, table, t1=T, fs=100.0).w)
        res["run_vs_length_s"][T] = median_time(
            lambda T=T: jax.block_until_ready(fj.simulate(model, 0.63, table, t1=T, fs=100.0).w),
            rep,
        )

    with open(os.path.join(args.out, "results.json"), "w") as fh:
        json.dump(res, fh, indent=2, default=float)
    lines = [
        "# feh_jax benchmarks",
        "",
        f"machine: {res['machine']}",
        "",
        "| one 45-s run | median (s) | vs SciPy | f rel. err | a rel. err |",
        "|---|---|---|---|---|",
    ]
    for k, v in single.items():
        lines.append(
            f"| {k} | {v['median_s']:.4f} | {v['speedup_vs_scipy']:.1f}x | "
            f"{v['frequency_rel_error']:.1e} | {v['amplitude_rel_error']:.1e} |"
        )
    s = res["sweep"]
    lines += [
        "",
        f"sweep of {s['lanes']} velocities: feh_jax {s['feh_jax_vmap_sims_per_s']:.1f} sims/s, "
        f"SciPy {s['scipy_loop_sims_per_s']:.2f} sims/s, Numba {s['numba_loop_sims_per_s']:.1f} sims/s; "
        f"{s['speedup_vs_scipy']:.0f}x SciPy, {s['speedup_vs_numba']:.2f}x Numba",
        f"gradient / forward: {res['gradient']['ratio']:.2f} (all 52 parameters in one pass)",
        f"calibration (gamma, beta) cold {res['calibration']['feh_jax_cold_s']:.1f} s, warm "
        f"{res['calibration']['feh_jax_warm_s']:.1f} s; SciPy least_squares "
        f"{res['calibration']['scipy_least_squares_s']:.1f} s",
        f"compile: {res['compile_s']}",
        f"sweep scaling: {res['sweep_scaling_s']}",
        f"run vs record length: {res['run_vs_length_s']}",
    ]
    with open(os.path.join(args.out, "results.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
