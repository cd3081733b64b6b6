"""The `discover` stage of a diagnosis, after the rounds and checks: learn the missing tip
force, propose its closed form, refit it through the ODE, and keep what is significant.

The stage starts from the calibrated starting model (round 0's), not from the library's
final one: on data the library does not explain, an effect named only to absorb part of
the missing force (vortex shedding and added mass for a 5-Hz shake, measured on the
five-speed benchmark: the learned force then stopped at chi2 3530 with the line at a
fifth of its force) would hold the learned force's place. The final model is the starting
model with the kept terms; the library's names stay in the report.

1. **Residual lines**: the tracked extra lines that the starting model misses (their feature
   more than `n_sigma` of the scatter off), read as forcings at a fixed frequency
   (`feh_jax._diagnosis.line_starts`), each started with the amplitude of the linear forced
   response that gives the line. A line that two or more records show directly has its
   frequency *measured* from them over their whole length
   ([`feh_jax._diagnosis.line_starts.line_frequency`][], with its sigma) and held there in
   every fit below; the others are fitted.
2. **Learned force** ([`feh_jax._discovery.learned`][]), trained through the ODE with the
   final fit's parameters fixed; its adequacy is an upper bound on what a closed form does.
3. **Sparse regression** ([`feh_jax._discovery.sparse`][]) of the learned force sampled along
   the fitted trajectories.
4. **Refit** of the chosen terms (each an effect, [`feh_jax._discovery.closed_form`][])
   through the ODE together with the final fit's free parameters, in one batched solve with
   each term left out in turn. A term is kept when its amplitude is more than `n_sigma`
   Gauss-Newton deviations from zero and leaving it out raises chi^2 by more than the BIC's
   `threshold` plus its price $k\\ln n$; the kept terms are refitted alone when some are
   dropped. That fit is redone at half the fixed step (`_step_check`): its values are
   reported, with the shift in quadrature in their sigma (`sigma_numerical`), and the
   final model is judged by the one adequacy test.
5. **Rivals** ([`feh_jax._discovery.rivals`][]): when that final model leaves the records
   unexplained, the library terms that the samples cannot tell from the proposal are
   refitted alone through the ODE, and the one of least BIC takes the proposal's place
   (steps 4's rules) when its BIC is lower.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .._adequacy import line_pattern
from .._coordinates import chart
from .._diagnosis.lanes import LaneSolver
from .._diagnosis.line_starts import line_frequency, line_starts
from .._fit import gauss_newton_cov, simulate_records
from .._progress import Progress
from .._verdict import judge
from .closed_form import HEADER, class_source, effect_classes, expression
from .evidence import learned_size
from .learned import init_learned, train
from .rivals import choose, rivals
from .sparse import Term, library, regress, terms
from .truth import align, r_squared

__all__ = ["DiscoverSettings", "Discovery", "discover"]

# The coefficient of a term whose distance from zero makes it significant.
_AMPLITUDE = {"line": "A", "tanh": "F_c", "poly": "c"}


@dataclasses.dataclass(frozen=True)
class DiscoverSettings:
    """How the discovery stage learns and regresses: `steps` Adam steps at rate `lr` and
    network penalty `lam` (module `feh_jax._discovery.learned`); `width`, `depth` of the
    network; `threshold` of the sparse regression (a fraction of the learned force's RMS);
    `max_terms` terms refitted at most (the largest first); `max_iter` of the refit;
    `always`: run the stage on records that the library's model explains too (from that
    model, not the calibrated start), to show that nothing is learned where nothing is
    missing (by default the stage runs only when the library leaves them unexplained)."""

    steps: int = 150
    lr: float = 2e-3
    lam: float = 1.0
    width: int = 16
    depth: int = 2
    threshold: float = 0.05
    max_terms: int = 3
    max_iter: int = 30
    always: bool = False


@dataclasses.dataclass
class Discovery:
    """What the stage found: `status`; `learned` (the learned force's chi2 and adequacy,
    and the residual lines it started from); `proposed` (the sparse regression's terms,
    with the R^2 of the closed form against the learned force); `discovered` (the kept
    terms: `expression`, `coefficients`, `sigma`, `sigma_numerical`, `delta_chi2`,
    `measured`: the coefficients measured from the records, step 1; `indistinguishable`:
    the rival forms within the BIC threshold of a rival kept, step 5); `source` (the text of
    discovered_effects.py); `fit`, `adequacy`, `model` of the final model (None when
    nothing is kept); `samples` (the learned force and the chosen closed form,
    the kept terms', along the fitted trajectories, for the figures); `start`: from the calibrated start (False: from the
    library's final model, `always`)."""

    status: str
    learned: dict = dataclasses.field(default_factory=dict)
    proposed: list = dataclasses.field(default_factory=list)
    discovered: list = dataclasses.field(default_factory=list)
    source: str = ""
    fit: object = None
    adequacy: object = None
    model: object = None
    samples: dict = dataclasses.field(default_factory=dict)
    start: bool = True
    held: dict = dataclasses.field(default_factory=dict)  # measured line f (Hz): sigma (Hz)

    def to_dict(self) -> dict:
        base = "calibrated start" if self.start else "library's final model"
        return {"status": self.status, "base": base, "learned": self.learned,
                "proposed": self.proposed}  # fmt: skip


def residual_lines(ctx, final) -> tuple:
    """`(f, A, held)`: the fixed-frequency lines (Hz) that the final fit misses, the tip
    force (N) that gives each through the linear forced response, and `{f: sigma}` (Hz) of
    those measured from the records (module docstring, step 1)."""
    data, n_sigma = ctx.data, ctx.setup.settings.n_sigma
    r = np.asarray(final.r).reshape(data.weight.shape)[:, 5:]
    missed = [
        [
            ln
            for j, ln in enumerate(data.found[i])
            if data.valid[i, 5 + j] and abs(r[i, j]) > n_sigma
        ]
        for i in range(len(data.U))
    ]
    if not any(missed):
        return [], [], {}
    D = float(ctx.setup.full.vi.D)
    need = max(1, (len(data.U) + 1) // 2)  # a line of the rig is seen in most records
    modal = ctx.setup.full.modal()
    z1, zeta = float(modal.z_tip[0]), float(modal.zeta)
    out_f, out_a, held = [], [], {}
    for f in line_starts("Hz", missed, data.U, data.f0, D, n_starts=2):
        amps = [
            ln["amplitude_m"]
            * zeta
            * abs((2 * np.pi * data.f0[i]) ** 2 - (2 * np.pi * f) ** 2)
            / z1**2
            for i, ls in enumerate(missed)
            for ln in ls
            if abs(ln["frequency_Hz"] - f) < 0.08
        ]
        if len(amps) >= need:
            if (m := line_frequency(missed, data.records, f)) is not None:
                f, held[m[0]] = m
            out_f.append(f)
            out_a.append(float(np.median(amps)))
    return out_f, out_a, held


def discover(ctx, final, settings: DiscoverSettings, log, progress=True, start=True) -> Discovery:
    """The stage (module docstring) from the diagnosis context `ctx` and its `final` fit:
    the calibrated start's (`start`) or the library's final model's (`settings.always`)."""
    setup, data = ctx.setup, ctx.data
    f_lines, a_lines, held = residual_lines(ctx, final)
    log("discover: residual lines " + (", ".join(
        f"{f:.6g} Hz" + (f" (+- {held[f]:.2g}, measured)" if f in held else "") for f in f_lines
    ) or "none"))  # fmt: skip
    nu = data.n_res - len(final.free)  # chi2's expected value: training stops there
    if not f_lines and final.chi2 <= nu:  # train's stop at its first step, not compiled
        learned = {"chi2_start": final.chi2, "chi2": final.chi2, "chi2_target": float(nu),
                   "steps": 0, "chi2_base": final.chi2, "force_rms_N": 0.0}  # fmt: skip
        status = _nothing_learned(final.chi2, [final.chi2], nu, ctx)
        log("discover: " + status)
        return Discovery(status, learned, start=start)
    theta, f_lines, a_lines = _line_prefit(ctx, final, f_lines, a_lines, held, settings, log,
                                           progress)  # fmt: skip
    lf = init_learned(setup.full, data.U, data.f0, data.a_ref, f_lines, a_lines,
                      settings.width, settings.depth, free_f=[f not in held for f in f_lines])  # fmt: skip
    res = dataclasses.replace(ctx.residuals, model=setup.full.with_effect(lf), forward=False)
    E, act = ctx.solver.batch([final.free])
    theta, active = jnp.asarray(theta), act[0]
    E = E[0][:, : len(final.free)]
    lf, theta, hist = train(res, theta, active, E, lf, _grid(data), steps=settings.steps,
                            lr=settings.lr, lam=settings.lam, target=nu, progress=progress)  # fmt: skip
    res = dataclasses.replace(res, model=setup.full.with_effect(lf))
    w_learned = np.asarray(res.residuals(theta, active)[1])
    ts, mask = ctx.compare[:2]
    adq = _judge(ctx, w_learned, len(final.free))
    learned = {"lines_Hz": [float(f) for f in np.asarray(lf.frequencies)],
               "line_amplitudes_N": [float(a) for a in np.asarray(lf.amplitudes)],
               "lines_measured": [{"frequency_Hz": f, "sigma_Hz": s} for f, s in held.items()],
               "chi2_start": hist[0], "chi2": min(hist), "chi2_target": float(nu),
               "steps": len(hist) - (hist[-1] <= nu), "adequacy": adq.to_dict()}  # fmt: skip
    log(
        f"discover: the learned force takes chi2 from {hist[0]:.4g} to {min(hist):.4g}; lines "
        + ", ".join(f"{f:.5g} Hz ({a:.3g} N)" for f, a in zip(learned["lines_Hz"],
                                                            learned["line_amplitudes_N"], strict=True))
    )  # fmt: skip
    smp = _sample(res, theta, active, lf, np.asarray(lf.frequencies))
    learned["chi2_base"] = float(final.chi2)
    out = Discovery("nothing discovered", learned, [], samples=smp, start=start, held=held)
    learned |= learned_size(res, theta, active, lf, smp, setup.full)
    if (status := _nothing_learned(final.chi2, hist, nu, ctx)) is not None:
        out.status = status
        log("discover: " + status)
        return out
    proposed = terms(smp["coef"], smp["names"], smp["groups"], smp["lines"], len(data.U),
                     smp["rms"])[: settings.max_terms]  # fmt: skip
    out.proposed = [{"expression": t.expression, "start": t.coefficients} for t in proposed]
    if not proposed:
        log("discover: the sparse regression keeps no term")
        return out
    log("discover: proposed " + "; ".join(t.expression for t in proposed))
    values = np.asarray(res.values(theta, active))  # the trained fit's parameters
    found = _refit(ctx, final, values, proposed, settings, out, log, progress)
    found = _rival_refit(ctx, final, proposed, found, settings, log, progress)
    if found.discovered:
        found.samples = _chosen_samples(found.samples, found.discovered)
    return found


def _chosen_samples(smp, discovered) -> dict:
    """The samples with the kept terms' closed form as `closed` and its `r2` against the
    learned force (each record at the time shift that aligns a term in t: its phase is a
    nuisance); the sparse regression's under `regression`, `r2_regression`."""
    expr = " + ".join(f"({d['expression']})" for d in discovered)
    f = [d["coefficients"]["f"] for d in discovered if "f" in d["coefficients"]]
    F, rec, out = np.asarray(smp["learned"]), np.asarray(smp["rec"]), np.empty(len(smp["rec"]))
    for r in np.unique(rec):
        on = rec == r
        x = [np.asarray(smp[k])[on] for k in ("w", "dw", "U", "t")]
        out[on] = align(F[on], expr, *x, 1.0 / min(f) if f else None)[0]
    r2 = r_squared(F, out)
    return smp | {"closed": out, "r2": r2, "regression": smp["closed"], "r2_regression": smp["r2"]}


def _nothing_learned(chi2_base, hist, nu, ctx):
    """Why nothing was learned, or None: no step taken (chi^2 at most its expected value
    `nu` from the start), or a chi^2 drop from `chi2_base` below the price of one term
    (`_kept`'s threshold plus ln n): a closed form does no better than the learned force,
    so none could be kept."""
    drop = chi2_base - min(hist)
    price = ctx.setup.settings.threshold + np.log(ctx.data.n_res)
    if len(hist) == 1 and drop <= 0:
        return (f"nothing learned: chi2 {hist[0]:.4g} is at most its expected value {nu} "
                "already (the records are fitted to their noise)")  # fmt: skip
    if drop <= price:
        return (f"nothing learned: the learned force lowers chi2 by {drop:.3g}, less than "
                f"one term's price {price:.3g} (threshold + ln n)")  # fmt: skip
    return None


def _grid(data):
    """States (w m, dw m/s, U m/s) on which the network's output is penalised."""
    a, f = float(np.mean(data.a_ref)), float(np.mean(data.f0))
    g = np.linspace(-1.3, 1.3, 7)
    W, V, U = np.meshgrid(g * a, g * 2 * np.pi * f * a, data.U, indexing="ij")
    return np.stack([W.ravel(), V.ravel(), U.ravel()], axis=1)


def _sample(res, theta, active, lf, lines) -> dict:
    """The learned force along the fitted trajectories (compared window), its regression."""
    model = res.chart.to_model(res.model, theta, res.table, active)
    tr = simulate_records(model, res.table, res.U, res.rho_f, res.w0, res.ts, res.sim)
    modal = model.modal()
    N = model.n_modes
    keep = np.asarray(res.mask) > 0
    w = np.asarray(tr.w)[:, keep]
    dw = np.asarray(tr.y[..., N : 2 * N] @ modal.z_tip)[:, keep]
    R = w.shape[0]
    t = np.broadcast_to(np.asarray(res.ts)[keep], w.shape)
    U = np.broadcast_to(np.asarray(res.U)[:, None], w.shape)
    rec = np.broadcast_to(np.arange(R)[:, None], w.shape)
    flat = [np.ravel(x) for x in (w, dw, U, t, rec)]
    F = np.asarray(jax.vmap(lf.tip_force)(*(jnp.asarray(x) for x in flat[:4])))
    X, names, groups = library(*flat, lines, R)
    coef = regress(X, F)
    closed = X @ coef
    r2 = r_squared(F, closed)
    return {"w": flat[0], "dw": flat[1], "U": flat[2], "t": flat[3], "rec": flat[4],
            "learned": F, "closed": closed, "r2": r2, "coef": coef, "names": names,
            "groups": groups, "lines": lines, "rms": np.sqrt(np.mean(X**2, axis=0))}  # fmt: skip


def _judge(ctx, w, n_free):
    data, setup = ctx.data, ctx.setup
    ts, mask, lset = ctx.compare
    return judge(data.records, w, ts, mask, lset, setup.settings.window, n_free,
                 setup.settings.max_lines, lambda found: line_pattern(found, data.U))  # fmt: skip


def _refit(ctx, final, values, proposed, settings, out: Discovery, log, progress) -> Discovery:
    """Refit the `proposed` terms through the ODE (module docstring, step 4), from the
    parameter `values` (P,) of the trained fit."""
    setup = ctx.setup
    res, effects, full, keys, new, paths = _with_terms(ctx, values, proposed, log)
    held = _held(proposed, keys, out.held)
    all_free = tuple(final.free) + tuple(p for p in new if p not in held)
    lanes = [(all_free, np.zeros(len(paths)))] + [
        (tuple(p for p in all_free if p not in k), np.zeros(len(paths))) for k in keys
    ]
    bar = Progress(settings.max_iter * 2, "discover: refitting", enabled=progress)
    solver = LaneSolver(res, len(lanes), len(all_free), settings.max_iter, bar)
    fits = solver.solve(lanes)
    kept = _kept(ctx, fits, proposed, keys, paths, setup.settings, log)
    if not kept:
        solver.close()
        out.status = "nothing discovered: no proposed term is significant"
        return out
    best = fits[0]
    if len(kept) < len(proposed):
        drop = {p for j, k in enumerate(keys) if j not in kept for p in k}
        best = solver.solve([(tuple(p for p in all_free if p not in drop), np.zeros(len(paths)))])[
            0
        ]
    solver.close()
    if best.chi2 > final.chi2 - setup.settings.threshold:  # no better than without them
        log(f"discover: the refit's chi2 {best.chi2:.4g} does not improve on {final.chi2:.4g}")
        out.status = "nothing discovered: the refitted terms do not improve the fit"
        return out
    # Reported: the fit at half the step, its deviations by the rule that calibrate and
    # diagnose report (`Context.uncertainty`) with the step's error in quadrature. `out.fit`
    # stays at the stage's step, where the rivals' BIC is compared with it.
    fine, num = _step_check(res, best, log, progress)
    out.adequacy = _judge(ctx, fine.w, len(fine.free))
    std = np.hypot(ctx.uncertainty(fine, out.adequacy), num)
    val = dict(zip(paths, fine.values, strict=True))
    sig = dict(zip(paths, std, strict=True)) | held
    source, model = HEADER, full
    for j, t in enumerate(proposed):
        e = effects[j]
        if j not in kept:
            model = model.without_effect(e.name)
            continue
        coef = {k: float(val[f"effects.{e.name}.{k}"]) for k in t.coefficients}
        source += class_source(t, j + 1, coef)
        out.discovered.append({"effect": e.name, "expression": expression(t, coef),
                               "coefficients": coef,
                               "sigma": {k: float(sig[f"effects.{e.name}.{k}"]) for k in coef},
                               "sigma_numerical": {k: float(num[paths.index(f"effects.{e.name}.{k}")])
                                                   for k in coef},
                               "delta_chi2": kept[j],
                               "measured": [k for k in coef if f"effects.{e.name}.{k}" in held],
                               "indistinguishable": []})  # fmt: skip
    effect_classes(source)  # the classes as written, fitted values their defaults
    for p, v in val.items():
        if p in model.parameter_paths():
            model = model.set(p, float(v))
    for c in setup.candidates:  # the candidates not in the final fit are absent
        if not set(setup.keys(c)) & set(best.free):
            model = model.without_effect(c)
    out.status = "discovered"
    out.source, out.fit, out.model = source, best, model
    log("discover: kept " + "; ".join(d["expression"] for d in out.discovered))
    return out


def _step_check(res, best, log, progress):
    """The final fit `best` of the residuals `res` redone at half the fixed step, from its
    optimum: a forced response is sensitive to the step (measured on `benchmarks/discover.py
    shake5`: at the diagnosis's 9.5 ms the line's force came out 4.0196e-3 N, at half of it
    4.0113e-3 N, 2.3 of its statistical sigma lower, and chi^2 fell from 31.5 to 16.3).
    **Returns:** `(fit, num)`: the fit at half the step and the (P,) shift of the values,
    the numerical error left at the finer step for an order of one or more; `best` and NaN
    where the finer fit fails."""
    sim = dataclasses.replace(res.sim, dt=res.sim.dt / 2)
    fine = dataclasses.replace(res, sim=sim)
    bar = Progress(10, "discover: the kept terms at half the step", enabled=progress)
    solver = LaneSolver(fine, 1, len(best.free), 10, bar)
    fit = solver.solve([(best.free, np.asarray(best.theta))])[0]
    solver.close()
    num = np.abs(np.asarray(fit.values) - np.asarray(best.values))
    if not (np.isfinite(fit.chi2) and np.all(np.isfinite(num))):
        log("discover: the refit at half the step failed; its numerical error is not known")
        return best, np.full(len(num), np.nan)
    log(f"discover: at half the step ({sim.dt:.3g} s) chi2 {best.chi2:.4g} -> {fit.chi2:.4g}")
    return fit, num


def _bic(fit, n_res):
    return fit.chi2 + len(fit.free) * np.log(n_res)


def _rival_refit(ctx, final, proposed, found, settings, log, progress) -> Discovery:
    """`found`, or, when it leaves the records unexplained, the proposal's rival of least
    BIC in the proposal's place ([`feh_jax._discovery.rivals`][]) when its final model's
    BIC is lower; the rivals are listed in `proposed` either way."""
    if found.adequacy is not None and found.adequacy.explained:
        return found
    cands = rivals(found.samples)
    if not cands:
        return found
    lines = [t for t in proposed if t.kind == "line"]
    alts = [t for t, _ in cands]
    log("discover: the proposal leaves the records unexplained; its rivals: "
        + "; ".join(f"{t.expression} (R^2 {r:.3f})" for t, r in cands))  # fmt: skip
    # From the library's fit, each rival at zero: the trained fit's parameters carry what
    # the network's viscous part took from them (measured: a tanh started there stopped at
    # chi2 4027, from the library's fit at 265).
    base = np.asarray(final.values)
    res, _, _, keys, _, paths = _with_terms(_fine(ctx, alts), base, lines + alts, log)
    n_res = ctx.data.n_res
    j, fit, bic, bics = choose(res, final.free, keys, len(lines), n_res, settings.max_iter, log,
                               [t.expression for t in alts], progress,
                               set(_held(lines, keys, found.held)))  # fmt: skip
    # Forms within the BIC threshold of the best: the records cannot tell them apart.
    close = [alts[i].expression for i, b in enumerate(bics)
             if i != j and b - bic < ctx.setup.settings.threshold]  # fmt: skip
    now = _bic(found.fit if found.fit is not None else final, n_res)
    found.proposed += [{"expression": t.expression, "start": t.coefficients, "rival_r2": r}
                       for t, r in cands]  # fmt: skip
    if not bic < now:
        log(f"discover: no rival lowers the BIC {now:.5g} (best {bic:.5g})")
        return found
    # The chosen rival and the lines, started at their values in its refit.
    val = dict(zip(paths, fit.values, strict=True))
    picked = [dataclasses.replace(t, coefficients={c: float(val[p]) for c, p in
                                                   zip(t.coefficients, k, strict=True)})
              for t, k in zip(lines + [alts[j]], keys[: len(lines)] + [keys[len(lines) + j]],
                              strict=True)]  # fmt: skip
    log(
        f"discover: the rival {alts[j].expression} (BIC {bic:.5g}) replaces the proposal ({now:.5g})"
    )
    fresh = dataclasses.replace(found, status="nothing discovered", discovered=[], source="",
                                fit=None, adequacy=None, model=None)  # fmt: skip
    again = _refit(_fine(ctx, picked), final, np.asarray(fit.values)[: len(base)], picked,
                   settings, fresh, log, progress)  # fmt: skip
    if not (again.fit is not None and _bic(again.fit, n_res) < now):
        return found
    for d in again.discovered:  # the rival is the term after the lines
        if d["effect"] == f"discovered_{len(lines) + 1}":
            d["indistinguishable"] = close
    if close:
        log(f"discover: {alts[j].expression} is indistinguishable by BIC from: " + "; ".join(close))
    return again


def _fine(ctx, terms):
    """`ctx` with half its fixed step when a term has a step in the velocity (a tanh): the
    step of the diagnosis (a twelfth of the period) crosses it blind (measured on
    `benchmarks/discover.py friction3`: the true model leaves chi2 276 at 9.5 ms, 17.7 at
    half of it, 13.6 at a quarter)."""
    if not any(t.kind == "tanh" for t in terms):
        return ctx
    sim = ctx.residuals.sim
    sim = dataclasses.replace(sim, dt=sim.dt / 2)
    return dataclasses.replace(ctx, residuals=dataclasses.replace(ctx.residuals, sim=sim))


def _with_terms(ctx, values, proposed, log):
    """The campaign's residuals with the `proposed` terms as effects (their starts), the
    columns `values` (P,) the starts of the diagnosis's own."""
    setup, data = ctx.setup, ctx.data
    source = HEADER + "".join(class_source(t, i + 1) for i, t in enumerate(proposed))
    classes = effect_classes(source)
    effects = [classes[f"discovered_{i + 1}"](**t.coefficients) for i, t in enumerate(proposed)]
    full = setup.full
    for e in effects:
        full = full.with_effect(e)
    keys = [tuple(f"effects.{e.name}.{k}" for k in e.coefficients) for e in effects]
    new = [p for k in keys for p in k]
    paths = tuple(setup.paths) + tuple(new)
    v0 = np.concatenate([values, [t.coefficients[k] for t in proposed for k in t.coefficients]])
    # A term left out is its amplitude at zero; its shape (v_s, f) stays at its start, so
    # that no 0 * tanh(0 / 0) makes a NaN.
    amps = {
        f"effects.{e.name}.{_AMPLITUDE[t.kind]}" for e, t in zip(effects, proposed, strict=True)
    }
    ch = chart(full, paths, setup.table, float(np.max(data.U)), values=v0,
               off=set(setup.cand_paths) | amps, log=log)  # fmt: skip
    res = dataclasses.replace(ctx.residuals, model=full, chart=ch)
    return res, effects, full, keys, new, paths


def _held(terms, keys, held) -> dict:
    """`{path: sigma}` (Hz) of the line terms' frequencies measured from the records
    (`held`, `{f: sigma}`): held at their measured value in every fit."""
    out = {}
    for t, k in zip(terms, keys[: len(terms)], strict=True):
        f = t.coefficients.get("f") if t.kind == "line" else None
        for m, s in held.items():
            if f is not None and np.isclose(f, m, rtol=1e-9, atol=0):
                out[next(p for p in k if p.endswith(".f"))] = s
    return out


def _line_prefit(ctx, base, f_lines, a_lines, held, settings, log, progress):
    """Least squares (Levenberg-Marquardt) of the Fourier part alone with the base fit's
    free parameters, before the network: a line's force and the limit cycle's parameters
    are stiff for a first-order optimiser (Adam oscillated between chi2 3e5 and 3e4 on the
    five-speed shake). The frequencies are held in a first solve, the measured ones
    (`held`) in both. **Returns:** `(theta,
    f, A)`: the base chart's coordinates and the lines' frequencies (Hz) and forces (N)."""
    if not f_lines:
        return base.theta, f_lines, a_lines
    lines = [Term("line", "A * sin(2 * pi * f * t)", {"A": a, "f": f}, ())
             for f, a in zip(f_lines, a_lines, strict=True)]  # fmt: skip
    res, _, _, keys, new, paths = _with_terms(ctx, base.values, lines, log)
    amps = tuple(k[0] for k in keys)
    free = tuple(base.free) + amps
    bar = Progress(settings.max_iter * 2, "discover: fitting the lines", enabled=progress)
    solver = LaneSolver(res, 1, len(free) + len(keys), settings.max_iter, bar)
    th = solver.solve([(free, np.zeros(len(paths)))], [tuple(k[1] for k in keys)])[0].theta
    hold = set(_held(lines, keys, held))
    fit = solver.solve([(tuple(base.free) + tuple(p for p in new if p not in hold), th)])[0]
    solver.close()
    log(f"discover: the lines alone take chi2 from {base.chi2:.4g} to {fit.chi2:.4g}")
    val = dict(zip(paths, fit.values, strict=True))
    theta = np.asarray(base.theta).copy()
    x = ctx.residuals.chart.to_coordinates(fit.values[: len(ctx.setup.paths)])
    for p in base.free:
        i = ctx.setup.paths.index(p)
        theta[i] = x[i]
    return theta, [val[k[1]] for k in keys], [val[k[0]] for k in keys]


def _kept(ctx, fits, proposed, keys, paths, settings, log) -> dict:
    """{term index: delta chi2} of the terms kept: significant amplitude, and a chi^2 rise
    without them above the threshold plus their BIC price."""
    full = fits[0]
    std = gauss_newton_cov(full.J, full.D, full.chi2, ctx.data.n_res - full.J.shape[1])[1]
    kept = {}
    for j, t in enumerate(proposed):
        amp = f"effects.discovered_{j + 1}.{_AMPLITUDE[t.kind]}"
        i = paths.index(amp)
        z = abs(full.values[i]) / max(std[i], 1e-300)
        dchi = fits[j + 1].chi2 - full.chi2
        price = settings.threshold + len(keys[j]) * np.log(ctx.data.n_res)
        ok = z > settings.n_sigma and dchi > price
        log(f"discover: {t.expression}: z = {z:.3g}, delta chi2 = {dchi:.4g}"
            + ("" if ok else " (dropped)"))  # fmt: skip
        if ok:
            kept[j] = float(dchi)
    return kept


def attach(diagnosis, found: Discovery):
    """`diagnosis` with the stage's findings: `discovery`, `discovered`, and, when a term
    is kept, the final model's `params` and `adequacy` and a sentence in the verdict."""
    from .._params import model_to_dict

    diagnosis.discovery = found.to_dict() | {"library_adequacy": dict(diagnosis.adequacy)}
    diagnosis.discovered = found.discovered
    diagnosis.discovery_samples = found.samples
    learned = found.learned.get("adequacy", {})
    if found.status.startswith("nothing learned"):
        diagnosis.verdict += f" Discovery (on the library's final model): {found.status}."
        return diagnosis
    if learned:
        diagnosis.verdict += (
            f" Discovery: a learned tip force takes chi2 from {found.learned['chi2_start']:.4g} to "
            f"{found.learned['chi2']:.4g} ({learned.get('status', '')})"
        )
    if not found.discovered:
        diagnosis.verdict += f"; {found.status}." if learned else ""
        return diagnosis
    diagnosis.discovered_source = found.source
    # The final model is the calibrated start plus the discovered terms: the library's
    # picks are not in it, so they are listed apart, not as named effects (from the
    # library's final model, `always`, they stay in it).
    diagnosis.discovery["library_named"] = list(diagnosis.named_effects)
    if found.start:
        diagnosis.named_effects = []
    diagnosis.params = model_to_dict(found.model)
    diagnosis.adequacy = found.adequacy.to_dict() | {"verdict": found.adequacy.verdict}
    diagnosis.verdict += (
        "; discovered "
        + "; ".join(
            f"{d['expression']} (delta chi2 {d['delta_chi2']:.4g}"
            + "".join(
                f"; {k} = {d['coefficients'][k]:.6g} +- {d['sigma'][k]:.2g} measured from"
                " the records' lines"
                for k in d.get("measured", ())
            )  # fmt: skip
            + (
                f"; the records cannot tell it from {', '.join(d['indistinguishable'])} (BIC)"
                if d.get("indistinguishable")
                else ""
            )  # fmt: skip
            + ")"
            for d in found.discovered
        )
        + f"; the final model: {found.adequacy.verdict}."
    )
    return diagnosis
