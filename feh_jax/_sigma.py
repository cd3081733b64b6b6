"""The reported uncertainty of a calibration: the statistical part and the simulation's own
error, combined by one rule.

**Statistical part.** Two estimates of the same error, of which the larger is kept, per
parameter: the Gauss-Newton covariance $C = (J^TJ)^{-1}$ of the whitened frequency and
amplitude residuals ([`gauss_newton_cov`][feh_jax._fit.gauss_newton_cov]), inflated by the
Birge ratio $s^2 = \\max(1, \\chi^2/\\nu)$ of the adequacy test when the fit is worse
than the scatter; and the sandwich covariance
$C_\\rho = C J^T\\mathrm{diag}(\\rho^2) J C$, the covariance of the same weighted
least-squares fit when row $i$'s noise is $\\rho_i \\ge 1$ times the deviation it was
whitened by. The whitening deviations are the Cramer-Rao bound or the scatter of the
mean over a record's windows, whichever is larger; over two windows that scatter is a
one-degree-of-freedom estimate, below a tenth of its true value with probability 8 %.
$\\rho$ compares them with the deviation that the record's white noise gives the target
feature, to first order ([`white_noise_sd`][feh_jax._sigma.white_noise_sd]): deterministic,
never small by chance. So $\\sigma_{stat} = \\max(s\\,\\sigma_C, \\sigma_{C_\\rho})$
(the correlations are those of $C_\\rho$): the Birge ratio and the white-noise model are two
estimates of one noise, and their product would count it twice.

**Numerical part.** A fit compares the records with a fixed-step simulation (Tsit5 of
`SimSettings.dt`). Where the step does not resolve the dynamics (a sharp nonlinearity such
as dry friction), the simulated features carry an error that does not average out with more
data: it biases the fit, and the bias can be many statistical deviations (issue 20: dry
friction of 2e-3 N at dt = 10 ms came back 0.4 % low from noise-free records; with 0.2 mm
of noise, 2 to 22 Gauss-Newton sigma from the truth over 20 seeds). It is measured by step
halving: the change $e = r_{dt/2}(\\hat x) - r_{dt}(\\hat x)$ of the weighted residuals that
the fit minimises (offsets included) when the same parameters are simulated at half the
step (for a 5th-order method, the error of $dt/2$ is 1/32 of that of $dt$). The optimum of
the finer simulation lies at $\\hat x + \\delta$, $\\delta = -(J_r^TJ_r)^{+}J_r^Te$ (one
Gauss-Newton step, $J_r$ the Jacobian of those residuals), and $\\delta$ is added to the
covariance as a systematic error:

$$\\Sigma = \\Sigma_{stat} + (D\\delta)(D\\delta)^T,$$

$\\Sigma_{stat}$ the statistical part mapped to the physical values by their Jacobian $D$;
so every reported $\\sigma$ is at least the Gauss-Newton one, and at least the shift that
halving the step would give. The estimate itself is left as fitted.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._compile import exported
from ._fit import SimSettings
from ._loss import spectral_features
from ._spectra import noise_variance, windows

__all__ = [
    "SIGMA_METHOD",
    "combined_sigma",
    "noise_ratio",
    "numerical_shift",
    "step_halving",
    "white_noise_sd",
]

SIGMA_METHOD = (
    "max(Gauss-Newton sigma x sqrt(max(1, chi2/dof)) of the adequacy test, sandwich sigma "
    "with the white-noise deviation of each feature), plus the step-halving shift of the "
    "parameters (the fixed-step simulation's error) in quadrature"
)


def numerical_shift(J, e) -> np.ndarray:
    """$\\delta = -(J^TJ)^{+}J^Te$ (p,): where the optimum moves when the whitened residuals
    change by `e` (n,), `J` (n, p) their Jacobian in the free coordinates (dimensionless)."""
    J = np.where(np.isfinite(J), np.asarray(J, float), 0.0)
    e = np.where(np.isfinite(e), np.asarray(e, float), 0.0)
    return -np.linalg.pinv(J.T @ J) @ (J.T @ e)


def combined_sigma(J, D, inflation=1.0, delta=None, rho=None):
    """`(cov, std, shift)`: the reported covariance of the physical values (module
    docstring), their standard deviations, and the step-halving shift $D\\delta$ (q,), in
    the physical units.

    **Arguments:** `J` (n, p) the Jacobian of the whitened residuals in the free
    coordinates; `D` (q, p) that of the physical values; `inflation` $s \\ge 1$ (a
    non-finite one is taken as 1: the caller reports such an uncertainty as meaningless);
    `delta` (p,) the step-halving shift of the free coordinates
    ([`numerical_shift`][feh_jax._sigma.numerical_shift]; None: no numerical part); `rho` (n,) the ratio, at least 1, of each row's noise to the deviation
    it was whitened by (None: all 1), for the sandwich covariance."""
    J = np.where(np.isfinite(J), np.asarray(J, float), 0.0)
    D = np.asarray(D, float)
    H = np.linalg.pinv(J.T @ J)
    rho = np.ones(J.shape[0]) if rho is None else np.asarray(rho, float)
    rho = np.maximum(np.where(np.isfinite(rho), rho, 1.0), 1.0)
    sand = D @ (H @ (J.T * rho**2) @ J @ H) @ D.T
    s = max(float(inflation), 1.0) if np.isfinite(inflation) else 1.0
    sd_sand = np.sqrt(np.maximum(np.diag(sand), 0.0))
    sd = np.maximum(s * np.sqrt(np.maximum(np.diag(D @ H @ D.T), 0.0)), sd_sand)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.nan_to_num(sand / np.outer(sd_sand, sd_sand))
    np.fill_diagonal(corr, 1.0)
    shift = np.zeros(D.shape[0]) if delta is None else D @ np.asarray(delta, float)
    cov = corr * np.outer(sd, sd) + np.outer(shift, shift)
    return cov, np.sqrt(np.maximum(np.diag(cov), 0.0)), shift


@exported
def _feature_grads(tw, ww, settings):
    """d(log mean frequency, log amplitude)/d(samples) of each window: (k, 2, n)."""

    def one(t, w):
        def f(x):
            g = spectral_features(t, x, settings)
            return jnp.log(jnp.stack([g["mean_freq"], g["amplitude"]]))

        return jax.jacrev(f)(w)

    return jax.vmap(one)(tw, ww)


def white_noise_sd(record, settings, window=None) -> np.ndarray:
    """The standard deviations (2,) of the log mean frequency and the log amplitude of a
    record's target ([`make_target`][feh_jax._loss.make_target]: the mean over its windows
    of `window` s) that its white measurement noise gives, to first order (the delta
    method): $\\mathrm{sd} = \\sigma_n\\sqrt{\\sum_j\\|\\nabla_w g_j\\|^2}/k$ over the $k$
    windows, $\\sigma_n^2$ the noise variance of [`noise_variance`][] (m^2). Deterministic:
    unlike the scatter over a few windows, it is never small by chance."""
    t, w = record.steady()
    fs = (len(t) - 1) / (t[-1] - t[0])
    if window is not None and 0 < int(round(window * fs)) <= len(t):
        tw, ww = windows(t, w, window, minimum=1)
    else:
        tw, ww = t[None], w[None]
    G = np.asarray(_feature_grads(jnp.asarray(tw), jnp.asarray(ww), settings))
    k = G.shape[0]
    return np.sqrt(noise_variance(t, w) * np.sum(G**2, axis=(0, 2))) / k


def noise_ratio(records, targets, settings, window) -> np.ndarray:
    """(2R,) per record, in the order of the covariance rows (frequency, amplitude): the
    ratio, at least 1, of the white-noise deviation of [`white_noise_sd`][] to the
    deviation the row is whitened by (`targets`, stacked [`SpectralTarget`][]s)."""
    rho = []
    for i, r in enumerate(records):
        sd = white_noise_sd(r, settings, window)
        rho += [
            float(targets.mean_freq[i]) * sd[0] / float(targets.sigma_f[i]),
            float(targets.amplitude[i]) * sd[1] / float(targets.sigma_a[i]),
        ]
    return np.maximum(np.asarray(rho), 1.0)


@exported
@eqx.filter_jit
def _residuals(prob, theta):
    return prob.outputs(theta)[0]


def step_halving(problem, theta, r):
    """$e$ (n,): the change of a calibration objective's weighted residuals `r` at `theta`
    (those it minimises, the offset and any regulariser included) when its simulation's
    step is halved (module docstring); None where the finer simulation fails. `problem` is
    the objective of `feh_jax._calibrate` (its `outputs` give the residuals first, its
    `sim` the [`SimSettings`][])."""
    sim = problem.sim
    fine = dataclasses.replace(
        problem,
        sim=SimSettings(dt=sim.dt / 2, transient=sim.transient, window=sim.window, fs=sim.fs),
    )
    e = np.asarray(_residuals(fine, theta)) - np.asarray(r)
    return e if np.all(np.isfinite(e)) else None
