"""The reported uncertainty of a calibration: the statistical part and the simulation's own
error, combined by one rule.

**Statistical part.** The Gauss-Newton covariance $C = (J^TJ)^{-1}$ of the whitened
frequency and amplitude residuals ([`gauss_newton_cov`][feh_jax._fit.gauss_newton_cov]),
inflated by the Birge ratio $s^2 = \\max(1, \\chi^2/\\nu)$ of the adequacy test when the
fit is worse than the scatter.

**Numerical part.** A fit compares the records with a fixed-step simulation (Tsit5 of
`SimSettings.dt`). Where the step does not resolve the dynamics (a sharp nonlinearity such
as dry friction), the simulated features carry an error that does not average out with more
data: it biases the fit, and the bias can be many statistical deviations (issue 20: dry
friction of 2e-3 N at dt = 10 ms came back 0.4 % low, 5 to 40 sigma). It is measured by step
halving: the whitened residuals $e = r_{dt/2}(\\hat x) - r_{dt}(\\hat x)$ of the same
parameters simulated at half the step (for a 5th-order method, the error of $dt/2$ is
1/32 of that of $dt$, so $e$ is the error of $dt$ to 3 %). The optimum of the finer
simulation lies at $\\hat x + \\delta$, $\\delta = -(J^TJ)^{+}J^Te$ (one Gauss-Newton step),
and $\\delta$ is added to the covariance as a systematic error:

$$\\Sigma = s^2\\,D C D^T + (D\\delta)(D\\delta)^T,$$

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
from ._fit import SimSettings, gauss_newton_cov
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
    "Gauss-Newton covariance x max(1, chi2/dof) of the adequacy test, plus the squared "
    "step-halving shift of the parameters (the fixed-step simulation's error)"
)


def numerical_shift(J, e) -> np.ndarray:
    """$\\delta = -(J^TJ)^{+}J^Te$ (p,): where the optimum moves when the whitened residuals
    change by `e` (n,), `J` (n, p) their Jacobian in the free coordinates (dimensionless)."""
    J = np.where(np.isfinite(J), np.asarray(J, float), 0.0)
    e = np.where(np.isfinite(e), np.asarray(e, float), 0.0)
    return -np.linalg.pinv(J.T @ J) @ (J.T @ e)


def combined_sigma(J, D, inflation=1.0, e=None, rho=None):
    """`(cov, std, shift)`: the reported covariance of the physical values (module
    docstring), their standard deviations, and the step-halving shift $D\\delta$ (q,), in
    the physical units.

    **Arguments:** `J` (n, p) the Jacobian of the whitened residuals in the free
    coordinates; `D` (q, p) that of the physical values; `inflation` $s \\ge 1$ (a
    non-finite one is taken as 1: the caller reports such an uncertainty as meaningless);
    `e` (n,) the change of the whitened residuals when the step is halved (None: no
    numerical part); `rho` (n,) the ratio, at least 1, of each row's noise to the deviation
    it was whitened by (None: all 1), giving the sandwich covariance
    $(J^TJ)^{-1}J^T\\mathrm{diag}(\\rho^2)J(J^TJ)^{-1}$."""
    if rho is None:
        cov, _ = gauss_newton_cov(J, D)
    else:
        Jc = np.where(np.isfinite(J), np.asarray(J, float), 0.0)
        H = np.linalg.pinv(Jc.T @ Jc)
        rho = np.maximum(np.where(np.isfinite(rho), np.asarray(rho, float), 1.0), 1.0)
        C = H @ (Jc.T * rho**2) @ Jc @ H
        cov = np.asarray(D) @ C @ np.asarray(D).T
    s = float(inflation) if np.isfinite(inflation) else 1.0
    cov = max(s, 1.0) ** 2 * cov
    D = np.asarray(D, float)
    shift = np.zeros(D.shape[0]) if e is None else D @ numerical_shift(J, e)
    cov = cov + np.outer(shift, shift)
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
def _rows(prob, theta):
    return prob.outputs(theta)[1]


def step_halving(problem, theta, fr):
    """$e$ (n,): the change of a calibration objective's covariance rows `fr` at `theta`
    when its simulation's step is halved (module docstring); None where the finer
    simulation fails. `problem` is the objective of `feh_jax._calibrate` (its `outputs`
    give the rows second, its `sim` the [`SimSettings`][])."""
    sim = problem.sim
    fine = dataclasses.replace(
        problem,
        sim=SimSettings(dt=sim.dt / 2, transient=sim.transient, window=sim.window, fs=sim.fs),
    )
    e = np.asarray(_rows(fine, theta)) - np.asarray(fr)
    return e if np.all(np.isfinite(e)) else None
