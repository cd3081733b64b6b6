"""The inputs of a calibration's reported uncertainty (`feh_jax._sigma`) from a finished
fit, and the estimate moved by the fixed-step simulation's extrapolated bias."""

from __future__ import annotations

import numpy as np

from ._fit import StopRule, gauss_newton_cov
from ._progress import Progress
from ._sigma import finer, loss_noise_covariance, noise_covariance, numerical_error

__all__ = ["sigma_inputs", "step_corrected"]


def sigma_inputs(fit, campaign, cols, D, params, found, scalar, solve):
    """`(num, noise, loss, Jfr)` for [`parameter_uncertainty`][]: the simulation's error
    (`feh_jax._sigma.numerical_error`, with the refits at dt/2 and dt/4 where the step
    does not resolve the dynamics), the white-noise covariance of the covariance rows, the
    Jacobian and noise covariance of the residuals the fit minimises, and the covariance
    rows' Jacobian; `solve` the Levenberg-Marquardt of `feh_jax._calibrate`. Where the fit was redone at dt/4, the Jacobians are that fit's: a step
    that does not resolve the dynamics makes the sensitivities at dt wrong too."""
    problem, theta = fit.objective, fit.theta
    sim, records = problem.sim, campaign.records
    noise = noise_covariance(records, problem.targets, problem.settings, sim.window)
    Jfr = np.asarray(fit.Jfr)[:, cols]
    if fit.rj is None:
        return None, noise, None, Jfr
    r, Jr = np.asarray(fit.rj[0]), np.asarray(fit.rj[1])[:, cols]
    fine = {}

    def refit():
        d, fine["lm"] = _finer_optima(problem, theta, params, found, scalar, solve)
        return d

    num = numerical_error(problem, theta, r, Jr, D, gauss_newton_cov(Jfr, D)[1], refit)
    if num is not None and "lm" in fine:
        Jr, Jfr = np.asarray(fine["lm"].J[0])[:, cols], np.asarray(fine["lm"].aux[0][0])[:, cols]
    Cr = loss_noise_covariance(problem, records, sim.window, len(r))
    return num, noise, None if Cr is None else (Jr, Cr), Jfr


def _finer_optima(problem, theta, params, found, scalar, solve):
    """`(shifts, lm)`: the shifts (2, q) of the physical optimum when the fit is redone
    from `theta` with the simulation's step halved and quartered (a few
    Levenberg-Marquardt steps each; None where a refit fails), and the quartered fit's
    `LMResult`."""
    out = []
    for f in (2, 4):
        fine = finer(problem, f)
        rule = StopRule(rel_gain=2e-2, patience=2)
        th, lm = solve(fine, theta, 10, rule, Progress(10, "", enabled=False))
        model = fine.physical(th)[0]
        out.append([float(model.get(found[k])) - params[k] for k in scalar])
    d = np.array(out)
    return (d if np.all(np.isfinite(d)) else None), lm


def step_corrected(model, params, found, extra, unident, problem):
    """The estimate moved to the fit's optimum extrapolated to dt -> 0 (`feh_jax._sigma`:
    the fixed-step simulation's bias removed); `(model, params)`. Not for an unidentifiable
    value, nor where the move would take a positive (log-charted) one to zero or below."""
    params = dict(params)
    chart = problem.chart
    logs = {p for p, kind in zip(chart.paths, chart.kinds, strict=True) if kind == "log"}
    for k, b in extra.get("numerical_error", {}).items():
        v = params[k] + b
        if np.isfinite(v) and k not in unident and not (found[k] in logs and v <= 0):
            params[k] = float(v)
            model = model.set(found[k], v)
    return model, params
