"""The reported uncertainty of a calibration (and of a diagnosis's final coefficients): the
statistical part and the simulation's own error, combined by one rule
([`reported_sigma`][feh_jax._sigma.reported_sigma]).

**Statistical part.** The covariance of the estimator the fit is, to first order: the
sandwich $C = H J_r^T\\Sigma_r J_r H$, $H = (J_r^TJ_r)^{+}$, of the residuals $r$ the fit
minimises (calibrate: per record its frequency, amplitude and offset terms, noise-weighted;
diagnose: the whitened signature), $J_r$ their Jacobian, and $\\Sigma_r$ the covariance that
the records' white measurement noise gives them
([`loss_noise_covariance`][feh_jax._sigma.loss_noise_covariance],
[`signature_rows_covariance`][feh_jax._sigma.signature_rows_covariance]): the delta
method through each feature's own gradient, $\\sigma_n^2\\sum_j\\nabla_w g_j\\nabla_w g_j^T/k^2$
over the $k$ windows ([`white_noise_cov`][feh_jax._sigma.white_noise_cov]), $\\sigma_n^2$
from the periodogram's median. It is deterministic, where the scatter over two windows is
a one-degree-of-freedom estimate (below a tenth of its true value with probability 8 %).
The residuals' own weights need not be the inverse noise: the sandwich is the covariance of
the weighted fit whatever its weights (a lift offset is measured mostly by the static
offset of the tip, a row that the Gauss-Newton covariance of the frequency and amplitude
rows leaves out). Where the adequacy test says the model misfits, the larger of $C$ and
the Gauss-Newton covariance of the whitened frequency and amplitude rows
([`gauss_newton_cov`][feh_jax._fit.gauss_newton_cov]) times the Birge ratio
$s^2 = \\chi^2/\\nu$ is kept (the misfit is noise that the white-noise model does not
know); where it explains the data, $C$ alone.

**Numerical part.** A fit compares the records with a fixed-step simulation (Tsit5 of
`SimSettings.dt`). Where the step does not resolve the dynamics (a sharp nonlinearity such
as dry friction), the simulated features carry an error that more data do not average out:
it biases the fit by many statistical deviations (issue 20: dry friction of 2e-3 N at
dt = 10 ms came back 0.4 % low from noise-free records). The same parameters are
simulated at $dt/2$; the change $e$ of the residuals gives where the optimum of the finer
simulation lies to first order, $\\hat x + \\delta$, $\\delta = -(J_r^TJ_r)^{+}J_r^Te$ (one
Gauss-Newton step), mapped to the physical values, $d = D\\delta$. Where no $|d|$ exceeds
the Gauss-Newton deviation the step resolves the dynamics: the estimate stays, and $|d|$ is
added to the covariance as a systematic error. Otherwise the linear step is not to be
trusted (a kink the step does not resolve makes the sensitivity $J_r$ at $dt$ wrong too;
for the user's friction the linear shift varied fourfold against a refit), and the fit is
redone from $\\hat x$ at $dt/2$ and at $dt/4$ (a few Levenberg-Marquardt steps each). The
shifts of the two optima, $d_1$ and $d_2$, give the observed order,
$q = (d_2 - d_1)/d_1 = 2^{-p}$, and Richardson's extrapolation the shift to $dt \\to 0$
([`richardson`][feh_jax._sigma.richardson]). The reported estimate is moved by it (the
bias removed: `numerical_error` is the move), and the extrapolated part $t$, inferred
rather than computed, is added to the covariance:

$$\\Sigma = \\Sigma_{stat} + tt^T.$$
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._compile import exported
from ._fit import SimSettings
from ._loss import spectral_features, spectral_residuals
from ._signatures import _signature_grads
from ._spectra import noise_variance, windows

__all__ = [
    "SIGMA_METHOD",
    "combined_sigma",
    "finer",
    "loss_noise_covariance",
    "noise_covariance",
    "numerical_error",
    "numerical_shift",
    "reported_sigma",
    "richardson",
    "signature_noise_cov",
    "signature_rows_covariance",
    "step_halving",
    "white_noise_cov",
    "white_noise_sd",
]

SIGMA_METHOD = (
    "sandwich sigma of the fitted residuals with the white-noise covariance of the features "
    "(delta method), the larger of it and Gauss-Newton sigma x sqrt(chi2/dof) where the "
    "adequacy test says the model misfits; plus the fixed-step simulation's error: the "
    "step-halving shift in quadrature where it is below the Gauss-Newton sigma, else the "
    "estimate moved to the optimum extrapolated to dt -> 0 from refits at dt/2 and dt/4 "
    "(Richardson, observed order), the extrapolated part in quadrature"
)


def numerical_shift(J, e) -> np.ndarray:
    """$\\delta = -(J^TJ)^{+}J^Te$ (p,): where the optimum moves when the whitened residuals
    change by `e` (n,), `J` (n, p) their Jacobian in the free coordinates (dimensionless)."""
    J = np.where(np.isfinite(J), np.asarray(J, float), 0.0)
    e = np.where(np.isfinite(e), np.asarray(e, float), 0.0)
    return -np.linalg.pinv(J.T @ J) @ (J.T @ e)


def richardson(d1, d2):
    """`(bias, sd, ratio)` (q,) each: the shift of the optimum from the fit's step $dt$ to
    $dt \\to 0$, extrapolated from the shifts `d1` to the optimum at $dt/2$ and `d2` to
    that at $dt/4$ (physical units), per value. With the observed ratio
    $q = (d_2 - d_1)/d_1$ ($2^{-p}$ for an error $C\\,dt^p$; 1/32 for Tsit5 on smooth
    dynamics, about 1/2 where a kink such as dry friction's makes it first order), the rest
    of the geometric series is $t = (d_2 - d_1)\\,q/(1-q)$ and `bias` $= d_2 + t$. The
    extrapolated part is not computed but inferred, so `sd` $= |t|$. Where $|q| \\ge 1$
    (the step halvings do not converge: no order can be observed), `bias` $= d_2$ and `sd`
    $= |d_1| + |d_2|$, the two shifts' sizes; where both shifts vanish, both are 0."""
    d1, d2 = np.asarray(d1, float), np.asarray(d2, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = np.where(d1 != 0, (d2 - d1) / np.where(d1 != 0, d1, 1.0), 0.0)
    ok = np.abs(q) < 1
    with np.errstate(invalid="ignore", divide="ignore"):
        tail = np.where(ok, (d2 - d1) * q / np.where(ok, 1 - q, 1.0), 0.0)
    bias = d2 + tail
    sd = np.where(ok, np.abs(tail), np.abs(d1) + np.abs(d2))
    return bias, sd, q


def combined_sigma(J, D, inflation=1.0, bias=None, noise=None, numerical=None, loss=None):
    """`(cov, std, parts)`: the reported covariance of the physical values (module
    docstring), their standard deviations and its parts {`gauss_newton`, `sandwich`,
    `statistical`, `numerical`} (q,) each, in the physical units.

    **Arguments:** `J` (n, p) the Jacobian of the whitened residuals in the free
    coordinates; `D` (q, p) that of the physical values; `inflation` $s$, the Birge ratio
    $\\sqrt{\\max(1, \\chi^2/\\nu)}$ of a fit the adequacy test says misfits (1 where it
    explains the data; a non-finite one is taken as 1: the caller reports such an
    uncertainty as meaningless); `noise` the covariance (n, n) of the whitened rows (a
    vector (n,): its diagonal's square roots; None: the identity, the Gauss-Newton
    covariance); `numerical` (q,) the simulation error left after the bias correction
    `bias` (q,) ([`richardson`][feh_jax._sigma.richardson]), whose direction it takes
    (None: none); `loss` `(J_r, C_r)`: the Jacobian (m, p) of the residuals the fit
    minimises and their noise covariance (m, m)
    ([`loss_noise_covariance`][feh_jax._sigma.loss_noise_covariance]), for the sandwich of
    the estimator the fit is (None: the sandwich of `J` and `noise`)."""
    J = np.where(np.isfinite(J), np.asarray(J, float), 0.0)
    D = np.asarray(D, float)
    H = np.linalg.pinv(J.T @ J)
    n = J.shape[0]
    R = np.eye(n) if noise is None else np.asarray(noise, float)
    if R.ndim == 1:
        R = np.diag(np.where(np.isfinite(R), R, 1.0) ** 2)
    R = np.where(np.isfinite(R), R, 0.0)
    if loss is not None:
        Jr = np.where(np.isfinite(loss[0]), np.asarray(loss[0], float), 0.0)
        Hr = np.linalg.pinv(Jr.T @ Jr)
        sand = D @ (Hr @ Jr.T @ np.asarray(loss[1], float) @ Jr @ Hr) @ D.T
    else:
        sand = D @ (H @ J.T @ R @ J @ H) @ D.T
    s = max(float(inflation), 1.0) if np.isfinite(inflation) else 1.0
    sd_gn = np.sqrt(np.maximum(np.diag(D @ H @ D.T), 0.0))
    sd_sand = np.sqrt(np.maximum(np.diag(sand), 0.0))
    sd = np.maximum(s * sd_gn, sd_sand) if s > 1 else sd_sand
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.nan_to_num(sand / np.outer(sd_sand, sd_sand))
    np.fill_diagonal(corr, 1.0)
    num = np.zeros(D.shape[0]) if numerical is None else np.asarray(numerical, float)
    if bias is not None:
        num = num * np.where(np.asarray(bias, float) < 0, -1.0, 1.0)
    cov = corr * np.outer(sd, sd) + np.outer(num, num)
    parts = {"gauss_newton": sd_gn, "sandwich": sd_sand, "statistical": sd, "numerical": num}
    return cov, np.sqrt(np.maximum(np.diag(cov), 0.0)), parts


@exported
def _feature_grads(tw, ww, settings):
    """d(log mean frequency, log amplitude, offset)/d(samples) of each window: (k, 3, n)."""

    def one(t, w):
        def f(x):
            g = spectral_features(t, x, settings)
            return jnp.stack([jnp.log(g["mean_freq"]), jnp.log(g["amplitude"]), g["offset"]])

        return jax.jacrev(f)(w)

    return jax.vmap(one)(tw, ww)


def white_noise_cov(record, settings, window=None, offset=False) -> np.ndarray:
    """The covariance (2, 2) of the log mean frequency and the log amplitude of a record's
    target ([`make_target`][feh_jax._loss.make_target]: the mean over its windows of
    `window` s) that its white measurement noise gives, to first order (the delta method):
    $\\Sigma = \\sigma_n^2\\sum_j\\nabla_w g_j\\nabla_w g_j^T/k^2$ over the $k$ windows,
    $\\sigma_n^2$ the noise variance of [`noise_variance`][] (m^2). Deterministic: unlike
    the scatter over a few windows, it is never small by chance. With `offset`, (3, 3):
    the offset (m) is the third feature."""
    t, w = record.steady()
    fs = (len(t) - 1) / (t[-1] - t[0])
    if window is not None and 0 < int(round(window * fs)) <= len(t):
        tw, ww = windows(t, w, window, minimum=1)
    else:
        tw, ww = t[None], w[None]
    G = np.asarray(_feature_grads(jnp.asarray(tw), jnp.asarray(ww), settings))
    G = G if offset else G[:, :2]
    k = G.shape[0]
    return noise_variance(t, w) * np.einsum("kin,kjn->ij", G, G) / k**2


def white_noise_sd(record, settings, window=None) -> np.ndarray:
    """The standard deviations (2,) of [`white_noise_cov`][feh_jax._sigma.white_noise_cov]
    (of the log mean frequency and the log amplitude of a record's target)."""
    return np.sqrt(np.maximum(np.diag(white_noise_cov(record, settings, window)), 0.0))


@exported
def _target_map(targets, settings, weights):
    """d(residuals)/d(log mean frequency, log amplitude, offset of the target) of each
    record at a vanishing residual: (R, m, 3), m the residuals per record."""

    def one(tgt, wt):
        def r(y):
            moved = eqx.tree_at(
                lambda t: (t.mean_freq, t.amplitude, t.offset),
                tgt,
                (jnp.exp(y[0]), jnp.exp(y[1]), y[2]),
            )
            feats = {
                "mean_freq": tgt.mean_freq,
                "amplitude": tgt.amplitude,
                "offset": tgt.offset,
                "logspec": tgt.logspec,
            }
            return spectral_residuals(feats, moved, settings, wt)

        y = jnp.stack([jnp.log(tgt.mean_freq), jnp.log(tgt.amplitude), tgt.offset])
        return jax.jacfwd(r)(y)

    return jax.vmap(one)(targets, weights)


def loss_noise_covariance(problem, records, window, n) -> np.ndarray | None:
    """(n, n): the covariance that the records' white noise gives the `n` residuals a
    calibration minimises (per record its frequency, amplitude and offset rows, over
    $\\sqrt R$; then any regulariser's rows, which carry no noise): $T_i\\Sigma_iT_i^T/R$ per
    record, $\\Sigma_i$ of [`white_noise_cov`][feh_jax._sigma.white_noise_cov] (with the
    offset) and $T_i$ the residuals' derivative in the target's features. None where the
    residuals are not laid out so (a log-spectrum term, whose noise is not modelled, or
    channel features)."""
    if problem.channels != ("w",) or problem.loads is not None:
        return None
    R = len(records)
    wts = jnp.ones((R, 3)) if problem.weights is None else problem.weights
    T = np.asarray(_target_map(problem.targets, problem.settings, wts))
    if T.shape[1] != 3 or 3 * R > n:
        return None
    C = np.zeros((n, n))
    for i, r in enumerate(records):
        S = white_noise_cov(r, problem.settings, window, offset=True)
        C[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] = T[i] @ S @ T[i].T / R
    return C


def noise_covariance(records, targets, settings, window) -> np.ndarray:
    """(2R, 2R), rows in the order of the covariance rows (per record: frequency,
    amplitude): the covariance of the whitened rows that the records' white noise gives
    ([`white_noise_cov`][feh_jax._sigma.white_noise_cov]), each row divided by the
    deviation it was whitened by (`targets`, stacked [`SpectralTarget`][]s). Block
    diagonal: the records' noises are independent."""
    R = np.zeros((2 * len(records), 2 * len(records)))
    for i, r in enumerate(records):
        scale = np.array(
            [
                float(targets.mean_freq[i]) / float(targets.sigma_f[i]),
                float(targets.amplitude[i]) / float(targets.sigma_a[i]),
            ]
        )
        R[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = (
            scale[:, None] * white_noise_cov(r, settings, window) * scale[None]
        )
    return R


def finer(problem, factor):
    """The calibration objective `problem` with its simulation's step divided by `factor`."""
    sim = problem.sim
    return dataclasses.replace(
        problem,
        sim=SimSettings(dt=sim.dt / factor, transient=sim.transient, window=sim.window, fs=sim.fs),
    )


@exported
@eqx.filter_jit
def _residuals(prob, theta):
    return prob.outputs(theta)[0]


def step_halving(problem, theta, r, factor=2):
    """$e$ (n,): the change of a calibration objective's weighted residuals `r` at `theta`
    (those it minimises, the offset and any regulariser included) when its simulation's
    step is divided by `factor` (module docstring); None where the finer simulation fails.
    `problem` is the objective of `feh_jax._calibrate` (its `outputs` give the residuals
    first, its `sim` the [`SimSettings`][])."""
    e = np.asarray(_residuals(finer(problem, factor), theta)) - np.asarray(r)
    return e if np.all(np.isfinite(e)) else None


def numerical_error(problem, theta, r, J, D, sd_gn, refit=None):
    """`(bias, sd, shifts)` in the physical units (q,): the fixed-step simulation's error
    of the estimate (module docstring). The linearised shift $d = D\\delta$ of the optimum
    when the step is halved, $\\delta = -(J^TJ)^{+}J^Te$, tells whether the step resolves
    the dynamics: where no $|d|$ exceeds the Gauss-Newton deviation `sd_gn` (q,), the
    estimate stays and `sd` $= |d|$; otherwise `refit()` gives the shifts (2, q) of the
    optima refitted at $dt/2$ and $dt/4$ (a linear step is not enough there: at $dt$ a
    kink the step does not resolve makes the sensitivity wrong too), and
    [`richardson`][feh_jax._sigma.richardson] extrapolates them to $dt \\to 0$ (`bias`,
    the move of the estimate, and `sd`). `r` (n,) the residuals the fit minimises at
    `theta`, `J` (n, p) their Jacobian in the reported free coordinates, `D` (q, p) the
    physical values' Jacobian in them; `shifts` (2, q), NaN where not refitted. None where
    a finer simulation fails."""
    e = step_halving(problem, theta, r, 2)
    if e is None:
        return None
    d = np.asarray(D) @ numerical_shift(J, e)
    shifts = np.array([d, np.full_like(d, np.nan)])
    if refit is None or np.all(np.abs(d) <= np.asarray(sd_gn)):
        return np.zeros_like(d), np.abs(d), shifts
    fine = refit()
    if fine is None or not np.all(np.isfinite(fine)):
        return None
    return (*richardson(fine[0], fine[1])[:2], np.asarray(fine))


def signature_noise_cov(record, lines, a_ref, window, settings) -> np.ndarray:
    """The covariance (F, F) that a record's white noise gives the mean of its
    [`signature`][] over windows of `window` s (the target of a diagnosis), to first
    order, as [`white_noise_cov`][feh_jax._sigma.white_noise_cov]; `lines` (Hz) and
    `a_ref` (m) as for the signature."""
    t, w = record.steady()
    nv = noise_variance(t, w)
    args = [jnp.asarray(x, dtype=float) for x in (*windows(t, w, window), lines, a_ref)]
    G = np.asarray(_signature_grads(*args, settings, jnp.asarray(nv, dtype=float)))
    return nv * np.einsum("kin,kjn->ij", G, G) / G.shape[0] ** 2


def signature_rows_covariance(records, lines, a_ref, weight, window, settings):
    """(R F, R F): the covariance that the records' white noise gives a diagnosis's
    whitened residuals ($(s - \\text{target})\\,W$ per record and feature, record-major;
    `weight` (R, F) the $W$, 0 where a feature does not count), by
    [`signature_noise_cov`][feh_jax._sigma.signature_noise_cov]. None where the records do
    not match the rows (a channel's views)."""
    W = np.asarray(weight, float)
    R, F = W.shape
    if len(records) != R:
        return None
    C = np.zeros((R * F, R * F))
    for i, r in enumerate(records):
        try:
            S = signature_noise_cov(r, lines[i], a_ref[i], window, settings)
        except (ValueError, AttributeError):  # too short, or not a plain record
            return None
        if S.shape != (F, F):
            return None
        C[i * F : (i + 1) * F, i * F : (i + 1) * F] = W[i][:, None] * S * W[i][None]
    return C


def reported_sigma(J, D, fit_test, noise=None, num=None, loss=None):
    """`(cov, std, parts)` of [`combined_sigma`][feh_jax._sigma.combined_sigma] by the one
    rule of this module, for calibrate and diagnose alike: Birge-inflated only where the
    adequacy test `fit_test` ([`Adequacy`][feh_jax.Adequacy]; None: not judged) says the
    model misfits; `num` `(bias, sd, ...)` of [`numerical_error`][feh_jax._sigma.numerical_error]
    (None: not measured); `noise`, `loss` as for `combined_sigma`."""
    misfit = fit_test is not None and not fit_test.explained
    infl = fit_test.inflation if misfit else 1.0
    bias, sd = (None, None) if num is None else num[:2]
    return combined_sigma(J, D, infl, bias, noise, sd, loss)
