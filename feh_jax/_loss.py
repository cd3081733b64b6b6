"""A spectral loss between a measured and a simulated record, designed for gradient descent.

A plain L2 distance between |FFT| spectra is flat once two narrow peaks stop overlapping, and
rough in the parameters. This loss is a sum of squared, dimensionless residuals of the
steady part of the tip displacement:

$$\\mathcal L = w_f\\Big(\\frac{\\bar f_s-\\bar f_m}{f_m}\\Big)^2
  + w_a\\log^2\\frac{A_s}{A_m} + w_o\\Big(\\frac{\\mu_s-\\mu_m}{A_m}\\Big)^2
  + w_h\\,\\overline{\\big(\\ell_s - \\ell_m\\big)^2}.$$

- **Frequency: optimal transport.** $p \\propto |X(f)|^{2q}$ is the *sharpened, normalised
  power spectrum* on a fixed grid of frequencies, and $\\bar f = \\int f\\,p\\,df$ its mean.
  For two spectra of the same shape a distance $\\delta$ apart, the 1-Wasserstein (earth
  mover's) distance is $W_1 = |\\bar f_s - \\bar f_m| = |\\delta|$, however far apart the peaks
  are. So the loss is quadratic in a frequency error over the whole band, not only within a
  peak's width, and it is smooth (the signed mean difference has no kink at zero, unlike
  $W_1$ itself). Sharpening ($q = 2$) keeps the measurement's noise floor and the harmonics
  from pulling the mean: a 0.2 mm noise floor under an 8.9 mm line weighs 1e-6.
- **Amplitude.** $A = \\sqrt{2\\,\\mathrm{var}(w)}$ with the Hann-weighted variance
  (phase-invariant, also within a window that holds a non-integer number of periods); the
  measured one is corrected for the noise variance of the periodogram, so noise does not
  bias it.
- **Offset** $\\mu$, the Hann-weighted mean; and an optional **log spectrum** $\\ell$, Gaussian-smoothed
  (width 0.3 Hz), which sees harmonics and extra lines (off by default, $w_h = 0$).

$X(f)$ is the Hann-windowed discrete-time Fourier transform at the grid's frequencies. Every
term is independent of the record's length and sampling rate: the grid is physical (Hz), the
spectra are normalised and the amplitude is an RMS. It is invariant to phase.

**Transient and windows.** A measured record is taken as steady after its `discard`
fraction (0 by default: flume records start in the limit cycle). The simulation starts from
the measured amplitude and discards `SimSettings.transient` seconds (3 s by default, 11
periods at 3.6 Hz) before a window of `SimSettings.window` seconds (10 s); both windows
are Hann.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._compile import exported
from ._spectra import noise_variance, windows

__all__ = [
    "LossSettings",
    "SpectralTarget",
    "spectral_features",
    "make_target",
    "noise_weights",
    "spectral_residuals",
    "spectral_loss",
]


class LossSettings(eqx.Module):
    """Settings of the spectral loss (all static; SI units).

    **Fields:** `f_min`, `f_max` frequency band (Hz); `n_freq` grid points; `sharpen` the
    exponent $q$; `w_f`, `w_a`, `w_o`, `w_h` term weights; `smooth_Hz` the Gaussian width
    of the log-spectrum term (Hz); `floor` relative power floor of the log spectrum.
    """

    f_min: float = eqx.field(static=True, default=0.25)
    f_max: float = eqx.field(static=True, default=22.0)
    n_freq: int = eqx.field(static=True, default=1024)
    sharpen: float = eqx.field(static=True, default=2.0)
    w_f: float = eqx.field(static=True, default=1.0)
    w_a: float = eqx.field(static=True, default=1.0)
    w_o: float = eqx.field(static=True, default=1.0)
    w_h: float = eqx.field(static=True, default=0.0)
    smooth_Hz: float = eqx.field(static=True, default=0.3)
    floor: float = eqx.field(static=True, default=1e-6)

    def freqs(self):
        return jnp.linspace(self.f_min, self.f_max, self.n_freq)


class SpectralTarget(eqx.Module):
    """The features of one measured record, computed once.

    **Fields:** `mean_freq` (Hz) of the sharpened spectrum; `amplitude` (m,
    noise-corrected); `offset` (m); `logspec`; `f0` fitted fundamental (Hz); `sigma_f` (Hz)
    and `sigma_a` (m), the Cramer-Rao standard deviations of frequency and amplitude for the
    record's noise (a sine in white noise), and `sigma_o` (m) that of the offset; for a target
    of several windows, each is raised to the scatter of the window mean where larger.
    """

    mean_freq: jnp.ndarray
    amplitude: jnp.ndarray
    offset: jnp.ndarray
    logspec: jnp.ndarray
    f0: jnp.ndarray
    sigma_f: jnp.ndarray
    sigma_a: jnp.ndarray
    sigma_o: jnp.ndarray


def _gauss_smoother(freqs, width):
    d = freqs[:, None] - freqs[None, :]
    k = jnp.exp(-0.5 * (d / width) ** 2)
    return k / k.sum(axis=1, keepdims=True)


def spectral_features(t, w, settings: LossSettings, mask=None):
    """Differentiable spectral features of a uniformly sampled record (one sample).

    **Arguments:** `t` (s), `w` (m), the [`LossSettings`][], and a 0/1 `mask` selecting the
    window (default: all samples).

    **Returns:** dict with `mean_freq` (Hz), `amplitude` (m), `offset` (m), `logspec`, `power`.
    """
    t = jnp.asarray(t)
    w = jnp.asarray(w)
    if mask is None:
        mask = jnp.ones_like(t)
    n = jnp.sum(mask)
    # Hann window over the selected samples, whatever their position in the array.
    idx = jnp.cumsum(mask) - 1
    hann = mask * 0.5 * (1 - jnp.cos(2 * jnp.pi * (idx + 0.5) / n))
    # Hann-weighted moments: a plain mean over a window that holds a non-integer number
    # of periods depends on the phase at its start (2e-3 in the amplitude of a 10-s window
    # at 3.6 Hz); under the Hann weight it falls to 4e-6 (measured).
    hw = hann / jnp.sum(hann)
    mean = jnp.sum(hw * w)
    x = (w - mean) * hann
    freqs = settings.freqs()
    ph = 2 * jnp.pi * freqs[:, None] * (t - t[0])[None, :]
    re = jnp.cos(ph) @ x
    im = jnp.sin(ph) @ x
    power = (re**2 + im**2) / jnp.sum(hann) ** 2 * 4.0
    var = jnp.sum(hw * (w - mean) ** 2)
    amplitude = jnp.sqrt(2.0 * var + 1e-30)
    sharp = (power / (jnp.max(power) + 1e-300)) ** settings.sharpen + 1e-30
    p = sharp / jnp.sum(sharp)
    mean_freq = jnp.sum(p * freqs)
    df = freqs[1] - freqs[0]
    sm = _gauss_smoother(freqs, settings.smooth_Hz) @ (power / (2 * var + 1e-30))
    logspec = jnp.log(sm + settings.floor * df)
    return {
        "mean_freq": mean_freq,
        "amplitude": amplitude,
        "offset": mean,
        "logspec": logspec,
        "power": power,
    }


@exported  # stored compiled (feh_jax._compile)
def _window_features(tw, ww, settings: LossSettings):
    return jax.vmap(lambda a, b: spectral_features(a, b, settings))(tw, ww)


def make_target(record, settings: LossSettings, window: float | None = None) -> SpectralTarget:
    """The [`SpectralTarget`][] of a measured [`Record`][] (host-side, once).

    With `window` (s), the features are those of the estimator a simulation is compared
    with: [`spectral_features`][] of each non-overlapping window of that length (the
    geometric mean of the frequencies and amplitudes, the mean of the offsets and log
    spectra), so the target carries the same leakage as a simulated window; a record
    shorter than one window is taken whole, as without `window`. The amplitude is corrected
    for the measurement noise's share of the variance, $A^2 - 2\\sigma_n^2$, with $\\sigma_n^2$
    from the periodogram's median ([`noise_variance`][], which, unlike the residual
    of a harmonic fit, leaves the harmonics in, as the simulation has them)."""
    t, w = record.steady()
    h = record.harmonic()
    nv = noise_variance(t, w)
    fs = (len(t) - 1) / (t[-1] - t[0])
    if window is not None and 0 < int(round(window * fs)) <= len(t):
        tw, ww = windows(t, w, window, minimum=1)
    else:
        tw, ww = t[None], w[None]
    k = tw.shape[0]
    feats = _window_features(jnp.asarray(tw), jnp.asarray(ww), settings)
    # Remove the noise's share of the variance so the target amplitude is unbiased.
    a2 = np.asarray(feats["amplitude"]) ** 2
    amp = np.sqrt(np.maximum(a2 - 2 * nv, 0.25 * a2))
    f = np.exp(np.mean(np.log(np.asarray(feats["mean_freq"]))))
    A = np.exp(np.mean(np.log(amp)))
    sig = h["rms_residual_m"]
    n = len(t)
    T = t[-1] - t[0]
    a = max(h["amplitude_m"], 1e-12)
    # Cramer-Rao bounds, raised to the scatter between windows where there are several:
    # the window estimators are not efficient (the mean frequency scatters up to 6 times
    # the bound), and the target is their mean.
    sd = np.zeros(3)
    if k >= 2:
        cols = [np.log(np.asarray(feats["mean_freq"])), np.log(amp), np.asarray(feats["offset"])]
        sd = np.array([np.std(c, ddof=1) for c in cols]) / np.sqrt(k)
    return SpectralTarget(
        mean_freq=jnp.asarray(f),
        amplitude=jnp.asarray(A),
        offset=jnp.mean(feats["offset"]),
        logspec=jnp.mean(feats["logspec"], axis=0),
        f0=jnp.asarray(h["frequency_Hz"]),
        sigma_f=jnp.asarray(
            max(np.sqrt(12.0) * sig / (2 * np.pi * a * np.sqrt(n) * T), f * sd[0]) + 1e-9
        ),
        sigma_a=jnp.asarray(max(sig * np.sqrt(2.0 / n), A * sd[1]) + 1e-9),
        sigma_o=jnp.asarray(max(sig * np.sqrt(1.0 / n), sd[2]) + 1e-9),
    )


def noise_weights(targets) -> np.ndarray:
    """`(R, 3)` weights of the frequency, amplitude and offset residuals of R targets: the
    inverse of each feature's relative standard deviation ($\\sigma_f/f_0$, $\\sigma_a/A$,
    $\\sigma_\\mu/A$, Cramer-Rao), divided by that of the best-measured one (so the weights
    are at most 1 and the loss keeps the scale of a relative error). The weighted sum of
    squares is then $\\chi^2$ up to one factor, and its minimum the weighted least-squares
    (maximum-likelihood) fit: with equal weights, the amplitude's scatter (30-400 times the
    frequency's, relatively) is traded into the frequency at tens of its standard
    deviations."""
    s = np.array(
        [
            [
                float(t.sigma_f) / float(t.f0),
                float(t.sigma_a) / float(t.amplitude),
                float(t.sigma_o) / float(t.amplitude),
            ]
            for t in targets
        ]
    )
    return s.min() / s


def spectral_residuals(feats: dict, target: SpectralTarget, settings: LossSettings, weights=None):
    """Weighted residuals of one simulated record against its target; the loss is their
    sum of squares (see the module docstring). Shape `(3 + n_freq,)`, or `(3,)` when the
    log-spectrum weight is zero. `weights` (3,) multiply the frequency, amplitude and
    offset residuals (e.g. a row of [`noise_weights`][]; default 1)."""
    r = [
        jnp.sqrt(settings.w_f) * (feats["mean_freq"] - target.mean_freq) / target.f0,
        jnp.sqrt(settings.w_a) * jnp.log(feats["amplitude"] / target.amplitude),
        jnp.sqrt(settings.w_o) * (feats["offset"] - target.offset) / target.amplitude,
    ]
    r = jnp.stack(r)
    if weights is not None:
        r = r * jnp.asarray(weights)
    if settings.w_h > 0:
        rh = jnp.sqrt(settings.w_h / settings.n_freq) * (feats["logspec"] - target.logspec)
        r = jnp.concatenate([r, rh])
    return r


def spectral_loss(feats: dict, target: SpectralTarget, settings: LossSettings):
    """The loss of one simulated record against its target.

    **Returns:** `(loss, terms)` with `terms` a dict of the weighted terms.
    """
    r = spectral_residuals(feats, target, settings)
    terms = {
        "frequency": r[0] ** 2,
        "amplitude": r[1] ** 2,
        "offset": r[2] ** 2,
        "spectrum": jnp.sum(r[3:] ** 2),
    }
    return jnp.sum(r**2), terms


# Stacking targets lets a campaign's records be vmapped.
def stack_targets(targets):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *targets)
