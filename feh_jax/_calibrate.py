"""Calibration by gradient descent through the spectral loss (Sec. 3.1, generalised).

`calibrate(model, campaign, free=[...])` fits any subset of the parameters to all records of
a campaign at once: the records are simulated in one `vmap` over their flow speeds (and
fluid densities), and the losses of [`feh_jax.spectral_loss`][] are summed.

**Coordinates.** The optimiser works on unconstrained, O(1) coordinates, as each
parameter's owner class declares it (its [`Coefficient`][]), through the one map of
`feh_jax._coordinates`: log for positive parameters, signed ones scaled by their start,
`beta` through the softening coordinate $\\beta = \\beta_{div}(1 - e^u)$, below static
divergence at the campaign's largest $U$ for every $u$. Force-table corrections (`table`)
are a smooth correction field of the force coefficients $\\Delta C_D$, $\\Delta C_L$ on the
$(U, \\alpha)$ grid (lift corrections vanish at $\\alpha = 0$, by symmetry), with a
regulariser on their second differences and size.

**Weights.** The Gauss-Newton fit runs in two stages: equal weights find the basin, then
the frequency, amplitude and offset residuals of each record are weighted by the inverse
of their standard deviations ([`feh_jax._loss.noise_weights`][]), so that the optimum is
the weighted least-squares one that the adequacy test checks. The targets are the
features of windows of the simulation's length (`make_target(..., window=sim.window)`).

**Failure.** A record whose simulation fails gets the one failure rule of `feh_jax._fit`
(a finite residual with a zero gradient, so a step into failure is refused); a NaN never
reaches the optimiser. **Uncertainty** and the adequacy test: `feh_jax._calibration_report`.
"""

from __future__ import annotations

import dataclasses
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _channel_fit as chf
from ._calibrate_sigma import sigma_inputs, step_corrected
from ._calibration_report import (
    CalibrationResult,
    fit_adequacy,
    no_signal_result,
    parameter_uncertainty,
    record_report,
    table_dict,
)
from ._compile import exported, ravel_pytree
from ._coordinates import Chart
from ._coordinates import chart as make_chart
from ._data import Campaign, Record, as_campaign
from ._defaults import table_or_default
from ._first_order import first_order
from ._fit import (
    SimSettings,
    StopRule,
    finite_cotangents,
    levenberg_marquardt,
    penalise_failures,
    resolve_free,
    simulate_records,
)
from ._force_table import ForceTable, corrected_table
from ._loss import (
    LossSettings,
    make_target,
    noise_weights,
    spectral_features,
    spectral_residuals,
    stack_targets,
)
from ._model import Harvester
from ._params import model_to_dict
from ._progress import Progress
from ._sigma import SIGMA_METHOD
from ._verdict import rest_growth, signal

__all__ = ["CalibrationResult", "calibrate"]

# A loss at or above PENALTY is a failed simulation (one failed record of R costs
# 3 FAILED^2 / R, see feh_jax._fit) or a non-finite one.
PENALTY = 1e4


class _Objective(eqx.Module):
    """The calibration objective as a pytree: everything the jitted loss needs.

    `free` names the coordinates (the keys of `theta`); `chart` maps the scalar ones (in
    the order of `free`, `table` aside) to the model (see `feh_jax._coordinates`);
    `table_scale` is the scale of the force-table corrections."""

    model: Harvester
    table: ForceTable
    U: jnp.ndarray
    rho_f: jnp.ndarray
    w0: jnp.ndarray
    targets: object
    ts: jnp.ndarray
    mask: jnp.ndarray
    chart: Chart
    settings: LossSettings = eqx.field(static=True)
    sim: SimSettings = eqx.field(static=True)
    free: tuple = eqx.field(static=True)
    table_reg: tuple = eqx.field(static=True)
    forward: bool = eqx.field(static=True, default=False)
    weights: jnp.ndarray | None = None  # (R, 3) of `noise_weights`; None: all 1
    table_scale: float = eqx.field(static=True, default=0.1)
    # Fitted channels, loads (ohm, NaN: the model's): feh_jax._channel_fit; w-only default.
    channels: tuple = eqx.field(static=True, default=("w",))
    loads: jnp.ndarray | None = None

    def scalars(self):
        return [k for k in self.free if k != "table"]

    def physical(self, theta):
        """Map the optimiser's coordinates to the (model, table)."""
        x = jnp.stack([theta[k] for k in self.scalars()]) if self.scalars() else None
        model = self.model if x is None else self.chart.place(self.model, x)
        table = self.table
        if "table" in self.free:
            table = corrected_table(table, model, theta["table"] * self.table_scale)
        if x is not None:
            model = self.chart.soften(model, table, x)
        return model, table

    def features(self, model, table):
        if self.channels != ("w",) or self.loads is not None:
            return chf.channel_features(self, model, table)
        traj = simulate_records(
            model, table, self.U, self.rho_f, self.w0, self.ts, self.sim, self.forward
        )
        feats = jax.vmap(lambda w: spectral_features(self.ts, w, self.settings, mask=self.mask))(
            traj.w
        )
        return feats, traj

    def outputs(self, theta):
        """`(r, fr, w)`: the weighted residuals (the loss is their sum of squares), the
        frequency and amplitude residuals over their Cramer-Rao deviations (for the
        covariance), and the simulated records."""
        if not self.forward:  # reverse mode: NaN cotangents of failed lanes are zeroed
            theta = finite_cotangents(theta)
        model, table = self.physical(theta)
        feats, traj = self.features(model, table)
        t = self.targets
        fr = jnp.stack(
            [
                (feats["mean_freq"] - t.mean_freq) / t.sigma_f,
                (feats["amplitude"] - t.amplitude) / t.sigma_a,
            ],
            axis=1,
        ).ravel()
        wts = jnp.ones((self.U.shape[0], 3)) if self.weights is None else self.weights
        r = jax.vmap(lambda f, t, wt: spectral_residuals(f, t, self.settings, wt))(
            feats, self.targets, wts
        )
        r, ok = penalise_failures(r, traj.result)
        r = (r / jnp.sqrt(r.shape[0])).ravel()
        if "table" in self.free:
            dC = theta["table"] * self.table_scale
            smooth, ridge = self.table_reg
            d2u = dC[:, 2:, :] - 2 * dC[:, 1:-1, :] + dC[:, :-2, :]
            d2a = dC[:, :, 2:] - 2 * dC[:, :, 1:-1] + dC[:, :, :-2]
            r = jnp.concatenate(
                [
                    r,
                    jnp.sqrt(smooth) * d2u.ravel(),
                    jnp.sqrt(smooth) * d2a.ravel(),
                    jnp.sqrt(ridge) * dC.ravel(),
                ]
            )
        # A failed record has no simulated window: a status (NaN), not a number to draw.
        return r, fr, jnp.where(ok[:, None], traj.w, jnp.nan)

    def residuals(self, theta):
        return self.outputs(theta)[0]

    def loss(self, theta):
        total = jnp.sum(self.residuals(theta) ** 2)
        return jnp.where(jnp.isfinite(total), total, PENALTY)


# Module-level jitted functions: repeated calibrations of the same shapes compile once.
# One forward-mode pass gives the residuals, their Jacobian, the covariance rows and the
# simulated records, so a Gauss-Newton calibration compiles a single solver graph.
@exported
def _eval(prob, x, unravel):
    def f(y):
        r, fr, w = prob.outputs(unravel(y))
        return jnp.concatenate([r, fr]), (r, fr, w)

    J, aux = jax.jacfwd(f, has_aux=True)(x)
    return (J,) + aux


@exported
def _loss(prob, theta):
    return prob.loss(theta)


@exported
@eqx.filter_jit
def _windows(prob, theta):
    return prob.outputs(theta)[2]


def _physical_jac(prob, x, unravel):
    """d(physical scalar parameters)/d(optimiser coordinates); beta_div couples them."""

    def phys(y):
        model, _ = prob.physical(unravel(y))
        return prob.chart.values(model)

    return jax.jacfwd(phys)(x)


def _levenberg_marquardt(problem, theta, max_iter, rule, bar):
    """Levenberg-Marquardt on the residual vector (the shared solver of `feh_jax._fit`, one
    lane), Jacobians by forward-mode AD.

    **Returns:** `(theta, LMResult)`; the result's `aux` holds the covariance rows'
    Jacobian and the records simulated at the returned point."""
    flat, unravel = ravel_pytree(theta)

    def evaluate(x):
        J, r, fr, w = _eval(problem, jnp.asarray(x[0]), unravel)
        J, n = np.asarray(J), r.shape[0]
        return (
            np.asarray(r)[None],
            J[None, :n],
            (J[None, n:], np.asarray(w)[None], np.asarray(fr)[None]),
        )

    res = levenberg_marquardt(
        evaluate,
        np.asarray(flat)[None],
        np.eye(flat.shape[0])[None],
        max_iter,
        rule,
        lambda k, chi: bar.update(k, loss=float(chi[0])),
    )
    return unravel(jnp.asarray(res.theta[0])), res


def calibrate(
    model: Harvester,
    campaign: Campaign | Record,
    table: ForceTable | None = None,
    *,
    free=("gamma", "beta"),
    settings: LossSettings | None = None,
    sim: SimSettings | None = None,
    optimizer="gauss-newton",
    learning_rate=0.05,
    max_iter: int = 100,
    tol: float = 1e-12,
    patience: int = 10,
    table_reg=(1e-2, 1e-4),
    uncertainty: bool = True,
    progress: bool = True,
    log=None,
) -> CalibrationResult:
    """Fit the parameters named in `free` to every record of `campaign`.

    **Arguments:**

    - `model`: the starting [`Harvester`][]; its values are the starts.
    - `campaign`: a [`Campaign`][] (or one [`Record`][]).
    - `table`: the [`ForceTable`][] (default: the embedded one).
    - `free`: parameters by params.json path (`vi.m`, `effects.cubic_stiffness.k3`) or by
      a coefficient's bare name when it is unique in the model (`gamma`, `beta`, `m`, `k3`,
      a user effect's coefficient), and/or `table` for force-table corrections. Effect
      coefficients need the effect in the model.
    - `settings`, `sim`: [`LossSettings`][] and [`SimSettings`][].
    - `optimizer`: `"gauss-newton"` (default: Levenberg-Marquardt on the residuals, with
      forward-mode Jacobians, the second-order option), `"lbfgs"` (optax, zoom line search),
      `"adam"`, or any optax `GradientTransformation`.
    - `max_iter`, `tol`, `patience`: stop after `max_iter` steps (not converged), when the
      loss falls below `tol` or (Gauss-Newton) the Gauss-Newton step is below 1e-6 in every
      coordinate (converged, see [`feh_jax._fit.StopRule`][]), or when it has not improved
      by 2e-2 (Gauss-Newton) or 1e-3 (optax) for `patience` steps (a stall: not converged).
    - `table_reg`: `(smooth, ridge)` weights of the correction-field regulariser.
    - `uncertainty`: compute the Gauss-Newton covariance of the scalar parameters.
    - `progress`: show a progress bar on stderr.

    **Returns:** a [`CalibrationResult`][].
    """
    t_start = time.perf_counter()
    log = log or (lambda s: None)
    table = table_or_default("calibrate", model, table)
    campaign = as_campaign("calibrate", campaign, table)
    free, found = _checked_free(model, free)
    settings = LossSettings() if settings is None else settings
    sim = SimSettings() if sim is None else sim
    messages = []
    campaign = chf.channel_campaign(campaign, model, messages) or campaign
    quiet = signal(campaign.records)[1]
    if quiet:  # nothing to fit: no record carries a cycle above its noise
        log(quiet)
        return no_signal_result(model, free, found, quiet, time.perf_counter() - t_start)

    def note(msg):
        messages.append(msg)
        log(msg)

    # The bar's clock runs from the call: compiling and the start's windows count too.
    bar = Progress(
        max_iter, "calibrate", enabled=progress, t0=t_start,
        first=f"compiling and simulating the start ({len(campaign.records)} record(s))",
    )  # fmt: skip
    gauss_newton = optimizer == "gauss-newton"
    problem, theta, targets = _objective(
        model, campaign, table, free, found, settings, sim, gauss_newton, table_reg, note
    )
    unravel = ravel_pytree(theta)[1]
    if gauss_newton:
        # The same compiled pass as the Levenberg-Marquardt steps (no second compile).
        loss_fn = lambda prob, th: float(
            np.sum(np.asarray(_eval(prob, ravel_pytree(th)[0], unravel)[1]) ** 2)
        )
    else:
        loss_fn = _loss
    theta, loss0 = _bounded_start(problem, theta, found, loss_fn, note)
    # The start's cycle at each speed and its rest growth rate: a record far below the
    # smallest cycle the model can hold is a unit error, not a fit (`_verdict.signal`).
    if gauss_newton:  # the compiled pass of the steps
        w_start = _eval(problem, ravel_pytree(theta)[0], unravel)[3]
    else:  # reverse mode: no forward Jacobian of its custom VJP
        w_start = _windows(problem, theta)
    a_start = (
        [
            d["amplitude_model_m"]
            for d in record_report(campaign, w_start, problem.ts, problem.mask)
        ],
        rest_growth(*problem.physical(theta), campaign.records),
    )
    for msg in chf.scale_warnings(campaign, a_start[0]) + chf.step_note(campaign, model, sim):
        note(msg)
    if gauss_newton:
        fit = _fit_gauss_newton(problem, theta, targets, loss_fn, max_iter, tol, patience, bar)
    else:
        fit = _fit_first_order(
            problem, theta, loss0, loss_fn, optimizer, learning_rate, max_iter, tol, patience, bar
        )
    bar.note("iterations done; the uncertainty and the adequacy of the fit")
    res = _result(fit, campaign, found, sim, settings, uncertainty, messages, t_start, a_start)
    bar.close(fit.message)  # after the result: the summary counts all of the call's time
    return res


def _checked_free(model, free):
    """`(free, found)`: the names of `free` as a tuple, and the params.json path of each
    scalar one (all but `table`)."""
    free = (free,) if isinstance(free, str) else tuple(free)
    if not free:
        raise ValueError("free must name at least one parameter")
    if len(set(free)) != len(free):
        raise ValueError(f"free names a parameter twice: {free}")
    scalar = [k for k in free if k != "table"]
    return free, dict(zip(scalar, resolve_free(model, scalar), strict=True))


def _objective(model, campaign, table, free, found, settings, sim, forward, table_reg, note):
    """`(objective, theta, targets)`: the calibration objective of `campaign`, its start
    coordinates and the records' targets."""
    # The targets are the features of windows of the simulation's length, so that both
    # sides carry the same leakage (the adequacy test compares the same windows).
    targets = [make_target(r, settings, window=sim.window) for r in campaign.records]
    ts, mask = sim.times()
    sources = getattr(campaign, "sources", campaign.records)  # the simulated records
    U = jnp.asarray([r.U for r in sources])
    rho = jnp.asarray([float(model.fluid.rho_f) if r.rho_f is None else r.rho_f for r in sources])
    scalar = [k for k in free if k != "table"]
    # Calibration measures the softening coordinate from divergence (centre=False): its
    # stopping rule's rtol |x| was set on that coordinate.
    chart = make_chart(model, [found[k] for k in scalar], table, jnp.max(U), centre=False, log=note)
    start = chart.start
    theta = {k: jnp.asarray(start[i]) for i, k in enumerate(scalar)}
    if "table" in free:
        theta["table"] = jnp.zeros((2, table.U.shape[0], table.alpha.shape[0]))
    objective = _Objective(
        model=model,
        table=table,
        U=U,
        rho_f=rho,
        w0=jnp.asarray(chf.start_amplitudes(model, campaign, targets)),
        targets=stack_targets(targets),
        ts=ts,
        mask=mask,
        chart=chart,
        settings=settings,
        sim=sim,
        free=free,
        table_reg=tuple(table_reg),
        forward=forward,
        weights=jnp.ones((len(targets), 3)),
        **chf.objective_fields(campaign),
    )
    return objective, theta, targets


def _bounded_start(problem, theta, found, loss_fn, note):
    """`(theta, loss)`: a start whose records all oscillate boundedly, beta backed off
    toward rest when the given one escapes.

    **Raises:** `ValueError` when no such start is found."""
    soft = [
        k
        for k, kind in zip(problem.scalars(), problem.chart.kinds, strict=True)
        if kind == "softening"
    ]
    loss0 = float(loss_fn(problem, theta))
    # A start whose simulation escapes (no bounded oscillation: typical just below static
    # divergence) has no gradient; back beta off, doubling its margin to divergence.
    tries = 0
    while loss0 >= PENALTY and soft and tries < 8:
        theta = dict(theta, **{soft[0]: theta[soft[0]] + np.log(2.0)})
        loss0 = float(loss_fn(problem, theta))
        tries += 1
    if tries:
        b_now = float(problem.physical(theta)[0].get(found[soft[0]]))
        note(
            f"the start gave no bounded oscillation (the tip escaped); beta backed off "
            f"{tries} time(s) to {b_now:.4g}"
        )
    if loss0 >= PENALTY:
        raise ValueError(
            "the starting model gives no bounded oscillation for at least one record "
            "(solver failure or escape); start closer to the data"
            + ("" if soft else ", or free beta")
        )
    return theta, loss0


@dataclasses.dataclass
class _Fit:
    """Where an optimiser stopped: the `objective` (in the weights of the result), its
    coordinates `theta`, `loss0` (at the start) and `best`, the loss `history`,
    `iterations`, the stop `message` and whether it `converged`; `Jfr` the covariance rows'
    Jacobian and `w_fit` the simulated records there."""

    objective: _Objective
    theta: dict
    loss0: float
    best: float
    history: list
    iterations: int
    message: str
    converged: bool
    Jfr: np.ndarray
    w_fit: np.ndarray
    rj: tuple | None = None  # the fit's own (residuals, Jacobian) there


def _fit_gauss_newton(problem, theta, targets, loss_fn, max_iter, tol, patience, bar) -> _Fit:
    """Levenberg-Marquardt in two stages (equal weights, then the noise weights)."""
    theta_start = theta
    # Two stages: equal weights find the basin (with the noise weights, 2e-3 on an
    # amplitude, a start 30 % off in gamma follows the frequencies into gamma < 0),
    # then the noise weights move to the weighted least-squares optimum, the one the
    # adequacy test checks (a few steps; the same compiled evaluation).
    # The basin needs no tight criterion; the reported stage is converged when its
    # Gauss-Newton step is below 1e-6 of the O(1) coordinates (far below their
    # uncertainty), and `patience` steps without a 2 % gain are a stall, not convergence.
    basin = StopRule(rel_gain=2e-2, patience=2, tol=tol, rtol=1e-3, atol=1e-3)
    theta, lm1 = _levenberg_marquardt(problem, theta, max_iter, basin, bar)
    problem = dataclasses.replace(problem, weights=jnp.asarray(noise_weights(targets)))
    rule = StopRule(rel_gain=2e-2, patience=patience, tol=tol)
    theta, lm = _levenberg_marquardt(problem, theta, max(max_iter - lm1.iterations, 1), rule, bar)
    loss0 = float(loss_fn(problem, theta_start))  # in the weights of the result
    history = [loss0] + lm.history[0]
    return _Fit(
        objective=problem,
        theta=theta,
        loss0=loss0,
        best=history[-1],
        history=history,
        iterations=lm1.iterations + lm.iterations,
        message=lm.message(),
        converged=lm.converged(),
        Jfr=lm.aux[0][0],
        w_fit=lm.aux[1][0],
        rj=(lm.r[0], lm.J[0]),
    )


def _fit_first_order(
    problem, theta, loss0, loss_fn, optimizer, learning_rate, max_iter, tol, patience, bar
) -> _Fit:
    """An optax optimiser on the loss (`feh_jax._first_order`); the best point is kept."""
    run = first_order(
        problem,
        theta,
        loss0,
        loss_fn,
        optimizer,
        learning_rate,
        max_iter=max_iter,
        tol=tol,
        patience=patience,
        penalty=PENALTY,
        bar=bar,
    )
    fwd = dataclasses.replace(problem, forward=True)
    flat, unravel = ravel_pytree(run.theta)
    J, r_, _, w_fit = _eval(fwd, flat, unravel)
    Jfr = np.asarray(J)[len(r_) :]
    return _Fit(
        problem,
        run.theta,
        loss0,
        run.best,
        run.history,
        run.iterations,
        run.message,
        run.converged,
        Jfr,
        w_fit,
        (np.asarray(r_), np.asarray(J)[: len(r_)]),
    )


def _result(fit, campaign, found, sim, settings, uncertainty, messages, t_start, a_start):
    """The [`CalibrationResult`][] of a finished fit: records, adequacy, uncertainty."""
    problem, theta = fit.objective, fit.theta
    model_fit, table_fit = problem.physical(theta)
    flat_fit, unravel = ravel_pytree(theta)
    scalar = problem.scalars()
    w_fit = np.asarray(fit.w_fit)
    # Only a displacement channel is bounded by the beam's length (a voltage is not a tip).
    L_beam = float(model_fit.beam.L)
    L = [
        None if isinstance(r, chf.ChannelView) and not r.channel.startswith("w") else L_beam
        for r in campaign.records
    ]
    records = record_report(campaign, w_fit, problem.ts, problem.mask, L)
    params = {k: float(model_fit.get(found[k])) for k in scalar}
    n_fit = int(flat_fit.shape[0])
    fit_test = fit_adequacy(
        campaign, w_fit, np.asarray(problem.ts), problem.mask, sim, settings, n_fit, L
    )
    unit = signal(campaign.records, *a_start)[1]
    if unit:  # the model cannot come down to the records: a unit, not a fit, is wrong
        fit_test = dataclasses.replace(fit_test, explained=False, reason=unit)
    message = fit.message
    if not fit.converged:
        message += "; the parameters are not a converged fit"
    unc, corr = {k: float("nan") for k in scalar}, {"names": scalar, "matrix": None}
    unident, extra = [], {}
    if uncertainty and scalar:
        # Covariance in the optimiser's coordinates, mapped to the physical parameters.
        idx = unravel(jnp.arange(flat_fit.shape[0], dtype=float))
        cols = [int(idx[k]) for k in scalar]
        D = np.asarray(_physical_jac(problem, flat_fit, unravel))[:, cols]
        typical = [c.typical(params[k]) for c, k in zip(problem.chart.info, scalar, strict=True)]
        num, noise, loss, Jfr = sigma_inputs(
            fit, campaign, cols, D, params, found, scalar, _levenberg_marquardt
        )
        unc, corr, unident, said, extra = parameter_uncertainty(
            Jfr, D, scalar, params, typical, fit_test, num, noise, loss
        )
        messages.extend(said)
        model_fit, params = step_corrected(model_fit, params, found, extra, unident, problem)
    if not fit_test.explained:
        messages.append(
            fit_test.verdict
            + (
                f"; uncertainties inflated by sqrt(reduced chi2) = {fit_test.inflation:.3g}"
                if np.isfinite(fit_test.inflation)
                else "; the uncertainties are not meaningful (nothing left to test them on)"
            )
        )
    inflated = np.isfinite(fit_test.inflation) and uncertainty
    channels, sweep = chf.channel_report(campaign, problem, fit, fit_test, sim, settings, n_fit)
    return CalibrationResult(
        parameters=params,
        uncertainty=unc,
        correlation=corr,
        loss_initial=fit.loss0,
        loss_final=float(fit.best),
        history=[float(h) for h in fit.history],
        records=records,
        wall_time_s=time.perf_counter() - t_start,
        iterations=fit.iterations,
        converged=fit.converged,
        message="; ".join([message] + messages),
        params=model_to_dict(model_fit),
        table=table_dict(table_fit) if "table" in problem.free else None,
        adequacy=fit_test.to_dict() | {"verdict": fit_test.verdict} | channels,
        uncertainty_inflation=fit_test.inflation if inflated else 1.0,
        unidentifiable=unident,
        fit_status="failed" if fit_test.failed else "fitted",
        load_sweep=sweep,
        sigma_method=SIGMA_METHOD if uncertainty and scalar else "",
        **extra,
    )
