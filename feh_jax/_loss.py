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
- **Amplitude.** $A = \\sqrt{2\\,\\mathrm{var}(w)}$ (phase-invariant); the measured one is
  corrected for the noise variance left by a harmonic fit, so noise does not bias it.
- **Offset** $\\mu$, the mean; and an optional **log spectrum** $\\ell$, Gaussian-smoothed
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

__all__ = [
    "LossSettings",
    "SpectralTarget",
    "spectral_features",
    "make_target",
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
    record's noise (a sine in white noise).
    """

    mean_freq: jnp.ndarray
    amplitude: jnp.ndarray
    offset: jnp.ndarray
    logspec: jnp.ndarray
    f0: jnp.ndarray
    sigma_f: jnp.ndarray
    sigma_a: jnp.ndarray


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
    mean = jnp.sum(mask * w) / n
    x = (w - mean) * hann
    freqs = settings.freqs()
    ph = 2 * jnp.pi * freqs[:, None] * (t - t[0])[None, :]
    re = jnp.cos(ph) @ x
    im = jnp.sin(ph) @ x
    power = (re**2 + im**2) / jnp.sum(hann) ** 2 * 4.0
    var = jnp.sum(mask * (w - mean) ** 2) / n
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


_features_program = exported(spectral_features)  # stored compiled (feh_jax._compile)


def make_target(record, settings: LossSettings) -> SpectralTarget:
    """The [`SpectralTarget`][] of a measured [`Record`][] (host-side, once)."""
    t, w = record.steady()
    h = record.harmonic()
    feats = _features_program(jnp.asarray(t), jnp.asarray(w), settings)
    sig = h["rms_residual_m"]
    n = len(t)
    T = t[-1] - t[0]
    a = max(h["amplitude_m"], 1e-12)
    # Remove the noise's share of the variance so the target amplitude is unbiased.
    var = max(np.var(w) - sig**2, 0.25 * np.var(w))
    return SpectralTarget(
        mean_freq=feats["mean_freq"],
        amplitude=jnp.asarray(np.sqrt(2 * var)),
        offset=feats["offset"],
        logspec=feats["logspec"],
        f0=jnp.asarray(h["frequency_Hz"]),
        sigma_f=jnp.asarray(np.sqrt(12.0) * sig / (2 * np.pi * a * np.sqrt(n) * T) + 1e-9),
        sigma_a=jnp.asarray(sig * np.sqrt(2.0 / n) + 1e-9),
    )


def spectral_residuals(feats: dict, target: SpectralTarget, settings: LossSettings):
    """Weighted residuals of one simulated record against its target; the loss is their
    sum of squares (see the module docstring). Shape `(3 + n_freq,)`, or `(3,)` when the
    log-spectrum weight is zero."""
    r = [
        jnp.sqrt(settings.w_f) * (feats["mean_freq"] - target.mean_freq) / target.f0,
        jnp.sqrt(settings.w_a) * jnp.log(feats["amplitude"] / target.amplitude),
        jnp.sqrt(settings.w_o) * (feats["offset"] - target.offset) / target.amplitude,
    ]
    r = jnp.stack(r)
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
