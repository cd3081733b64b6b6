"""Signatures: the features of a tip record that point to a missing physical effect.

Where [`feh_jax.spectral_loss`][] is built to steer a calibration, the signature is built to
*locate* a disagreement and to weigh it against the measurement's own scatter. Per record it
holds, in this order:

| feature | definition | what moves it |
|---|---|---|
| `log_frequency` | $\\log\\bar f$, the mean of the sharpened spectrum (Hz) | stiffness, mass, $\\beta$ |
| `log_amplitude` | $\\log A$, $A = \\sqrt{2\\,\\mathrm{var}\\,w}$ (m) | damping, $\\gamma$ |
| `offset` | $\\mu / A_{ref}$, the mean over a reference amplitude | a steady side force |
| `h2`, `h3` | $(|X(k\\bar f)|^2 - N)/|X(\\bar f)|^2$ for $k = 2, 3$ | asymmetry, cubic terms |
| `line_j` | $(|X(f_j)|^2 - N)/|X(\\bar f)|^2$ at the measured extra lines $f_j$ | forcing at other frequencies |

$N = \\sigma_n^2\\sum_n h_n^2$ is the expected power of white measurement noise of variance
$\\sigma_n^2$ under the Hann window $h$: subtracting it makes the power ratios of a noisy
record unbiased (zero for a pure sine in noise), so a noise-free simulation can match them.

$X(f)$ is the Hann-windowed discrete-time Fourier transform. Every feature is differentiable
in the record (the frequencies $k\\bar f$ move with $\\bar f$).

**Scatter.** A measured record is cut into non-overlapping windows of the simulation's
window length; the signature of the record is the mean over its windows, and the standard
deviation over windows (pooled over the records) is the scale against which a model's
mismatch is judged. It holds the camera noise and the leakage of a finite window, both of
which a simulated window of the same length also has. [`record_signature`][] and the
adequacy test never take it below the scatter that the noise alone gives a window's
feature, known from the noise variance ([`noise_scatter`][]): over a few windows the
measured scatter is often far below its true value (over two windows, a
one-degree-of-freedom estimate, below a twentieth of it with probability 4 %; for a ratio
near zero, an exponential, more often still). The diagnosis's fit weights floor only the
power ratios (`feh_jax._diagnosis.measure`).

**Extra lines** are peaks of the record's amplitude spectrum that are not near a multiple of
the fundamental (or its alias about a multiple of the sampling rate), with a power above the noise floor at a false-alarm probability of 1 % over
the whole band (for Gaussian noise the periodogram is exponential, so the threshold is
$\\ln(N_{bins}/0.01)$ times the mean noise power).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ._compile import exported
from ._loss import LossSettings, spectral_features
from ._spectra import amplitude_spectrum, noise_variance, windows

__all__ = [
    "FEATURES",
    "signature",
    "record_signature",
    "noise_scatter",
    "extra_lines",
    "noise_variance",
]

FEATURES = ("log_frequency", "log_amplitude", "offset", "h2", "h3")
# Tiny additive terms keep log and abs differentiable at zero.
_TINY = 1e-30


def _dtft_abs(t, x, f):
    """|X(f)| of the already windowed samples `x` at the (traced) frequency `f` (Hz)."""
    ph = 2 * jnp.pi * f * (t - t[0])
    re = jnp.sum(jnp.cos(ph) * x)
    im = jnp.sum(jnp.sin(ph) * x)
    return jnp.sqrt(re**2 + im**2 + _TINY)


def signature(t, w, lines, a_ref, settings: LossSettings | None = None, mask=None, noise_var=0.0):
    """The signature vector of one record (one sample; vmap for many).

    **Arguments:** `t` (s), `w` (m); `lines` extra-line frequencies (Hz, shape `(L,)`);
    `a_ref` reference amplitude for the offset (m); [`LossSettings`][] for the mean
    frequency; a 0/1 `mask` selecting the window (default all); `noise_var` the variance of
    the measurement noise (m^2; 0 for a simulation).

    **Returns:** shape `(5 + L,)`: the features of `FEATURES`, then one per line.
    """
    settings = LossSettings() if settings is None else settings
    t, w = jnp.asarray(t), jnp.asarray(w)
    if mask is None:
        mask = jnp.ones_like(t)
    base = spectral_features(t, w, settings, mask=mask)
    n = jnp.sum(mask)
    idx = jnp.cumsum(mask) - 1
    hann = mask * 0.5 * (1 - jnp.cos(2 * jnp.pi * (idx + 0.5) / n))
    x = (w - base["offset"]) * hann
    f = base["mean_freq"]
    noise = noise_var * jnp.sum(hann**2)
    p1 = _dtft_abs(t, x, f) ** 2
    harm = jnp.stack([(_dtft_abs(t, x, k * f) ** 2 - noise) / p1 for k in (2.0, 3.0)])
    lin = jax.vmap(lambda fl: (_dtft_abs(t, x, fl) ** 2 - noise) / p1)(jnp.asarray(lines))
    head = jnp.stack([jnp.log(f), jnp.log(base["amplitude"]), base["offset"] / a_ref])
    return jnp.concatenate([head, harm, lin])


def extra_lines(t, w, f0, max_lines=2, false_alarm=0.01, guard=0.08, f_max=None):
    """Spectral lines of a record that are not harmonics of its fundamental (host-side).

    **Arguments:** `t` (s), `w` (m); `f0` the fundamental (Hz); at most `max_lines`;
    `false_alarm` probability over the band; `guard` the relative half-width around each
    multiple of `f0` (and around 0) that is excluded; `f_max` band edge (Hz, default 0.45 of
    the sampling rate).

    **Returns:** a list of `{frequency_Hz, amplitude_m}`, strongest first; the frequency and
    amplitude are those of the maximum of the windowed spectrum between the bins.
    """
    t, w = np.asarray(t, float), np.asarray(w, float)
    fs = (len(t) - 1) / (t[-1] - t[0])
    f_max = 0.45 * fs if f_max is None else f_max
    f, amp = amplitude_spectrum(t, w)
    band = (f > 0) & (f < f_max)
    # Harmonics k f0 and their aliases |k f0 - m fs| are not extra lines.
    harm = np.arange(0, 9)[:, None] * f0 + np.arange(-3, 4)[None, :] * fs
    harm = np.abs(harm).ravel()
    near = np.min(np.abs(f[:, None] - harm[None, :]), axis=1) < guard * f0
    power = amp**2
    noise = np.median(power[band]) / np.log(2.0)  # mean of an exponential from its median
    thresh = np.log(band.sum() / false_alarm) * noise
    cand = band & ~near & (power > thresh)
    peaks = [
        i
        for i in np.flatnonzero(cand)
        if 0 < i < len(amp) - 1 and amp[i] >= amp[i - 1] and amp[i] >= amp[i + 1]
    ]
    peaks.sort(key=lambda i: -amp[i])
    return [_refine_line(t, w, f[i], f[1] - f[0]) for i in peaks[:max_lines]]


def _refine_line(t, w, f_bin, df, n_grid=41):
    """The line near the FFT bin `f_bin` (Hz), at the maximum of the Hann-windowed DTFT
    within one bin `df` of it: a line between bins is read a fraction of a bin off by the FFT,
    enough to start St of vortex shedding outside its narrow basin."""
    h = np.hanning(len(w))
    x = (w - w.mean()) * h
    fg = f_bin + np.linspace(-df, df, n_grid)
    X = np.abs(np.exp(-2j * np.pi * fg[:, None] * (t - t[0])[None, :]) @ x)
    k = int(np.clip(np.argmax(X), 1, n_grid - 2))
    # Parabola through the three grid points around the maximum (of |X|^2).
    a, b, c = X[k - 1] ** 2, X[k] ** 2, X[k + 1] ** 2
    d = 0.5 * (a - c) / (a - 2 * b + c) if (a - 2 * b + c) < 0 else 0.0
    f_pk = fg[k] + d * (fg[1] - fg[0])
    amp = 2.0 * np.abs(np.exp(-2j * np.pi * f_pk * (t - t[0])) @ x) / h.sum()
    return {"frequency_Hz": float(f_pk), "amplitude_m": float(amp)}


@exported
def _window_pair(tw, ww, lines, a_ref, settings, nv):
    """[`signature`][] of each window with and without the noise correction, one compiled
    (and stored) program."""

    def one(a, b):
        return (
            signature(a, b, lines, a_ref, settings, noise_var=nv),
            signature(a, b, lines, a_ref, settings),
        )

    return jax.vmap(one)(tw, ww)


def _window_signatures(record, lines, a_ref, window, settings):
    """The signature of every window of `window` s of a record, with and without the noise
    correction: `(corrected, raw)`, arrays `(n_windows, 5 + L)`."""
    t, w = record.steady()
    tw, ww = windows(t, w, window)
    nv = noise_variance(t, w)
    sig, raw = _window_pair(
        jnp.asarray(tw),
        jnp.asarray(ww),
        jnp.asarray(lines, dtype=float),
        jnp.asarray(a_ref, dtype=float),
        settings,
        jnp.asarray(nv, dtype=float),
    )
    return np.asarray(sig), np.asarray(raw)


@exported
def signature_program(t, w, lines, a_ref, settings, mask, noise_var):
    """[`signature`][] as one compiled (and stored) program, for host-side callers."""
    return signature(t, w, lines, a_ref, settings, mask=mask, noise_var=noise_var)


@exported
def _signature_grads(tw, ww, lines, a_ref, settings, nv):
    """d(signature)/d(samples) of each window: (k, F, n) ([`signature`][], noise-corrected)."""

    def one(t, w):
        return jax.jacrev(lambda x: signature(t, x, lines, a_ref, settings, noise_var=nv))(w)

    return jax.vmap(one)(tw, ww)


def noise_scatter(record, lines, a_ref, window, settings: LossSettings | None = None):
    r"""The standard deviation that the measurement noise alone gives each feature of one
    window of `window` s.

    **Frequency, amplitude, offset:** to first order (the delta method),
    $\sigma_j^2 = \sigma_n^2\,\overline{|\nabla_w g_j|^2}$, the squared gradient of the
    window's feature $g_j$ in its samples averaged over the record's windows, $\sigma_n^2$
    of [`noise_variance`][]. Over two windows the measured scatter of the offset came out 50
    times below it (issue 20), and the adequacy test called the true model a misfit.

    **Power ratios** (`h2`, `h3`, `line_j`), where the record holds no line: at a frequency
    where the record holds a line $S$, the windowed transform is
    $X = S + Z$ with $Z$ circular complex Gaussian, $E|Z|^2 = N$, so
    $$\mathrm{Var}\,|X|^2 = N^2 + 2|S|^2N \ge N^2,$$
    and over the fundamental's power $p_1$ the ratio scatters by at least $q = N/p_1$
    (exactly so without a line: $|Z|^2$ is exponential), whatever the leakage adds. $q$ is
    known from the noise variance of the whole record ([`noise_variance`][]); the scatter
    over a few windows is not: of three windows, one in ten gives a standard deviation below
    a third of the true one. (The $2|S|^2N$ term is left to the measured scatter: estimated
    from a ratio near zero, it would be biased high.)

    **Returns:** an array of shape `(5 + L,)`, in the features' units.
    """
    return _record_stats(record, lines, a_ref, window, settings)[3]


def _noise_floor(sig, raw, head):
    q = raw[:, 3:] - sig[:, 3:]  # N / p1, the same for every power ratio of a window
    return np.concatenate([head, np.sqrt(np.mean(q**2, axis=0))])


def _head_scatter(record, lines, a_ref, window, settings):
    """The delta-method scatter (3,) of a window's frequency, amplitude and offset
    ([`noise_scatter`][])."""
    settings = LossSettings() if settings is None else settings
    t, w = record.steady()
    nv = noise_variance(t, w)
    args = [jnp.asarray(x, dtype=float) for x in (*windows(t, w, window), lines, a_ref)]
    G = np.asarray(_signature_grads(*args, settings, jnp.asarray(nv, dtype=float)))[:, :3]
    return np.sqrt(nv * np.mean(np.sum(G**2, axis=2), axis=0))


def record_signature(record, lines, a_ref, window, settings: LossSettings | None = None):
    """Mean and standard deviation of a record's [`signature`][] over windows of `window` s,
    with the noise variance of [`noise_variance`][]. The standard deviation of a feature is
    never below the part that the noise alone gives it ([`noise_scatter`][]).

    **Returns:** `(mean, std, n_windows)`; arrays of shape `(5 + L,)`.
    """
    mean, std, n, floor = _record_stats(record, lines, a_ref, window, settings)
    return mean, np.maximum(std, floor), n


def _record_stats(record, lines, a_ref, window, settings):
    """`(mean, std, n_windows, noise_scatter)` from one pass over the windows: the
    signature's mean and its scatter over windows, that of a power ratio never below its
    [`noise_scatter`][] (the diagnosis's fit weights), and the whole [`noise_scatter`][]
    (which the adequacy test also applies to the frequency, amplitude and offset)."""
    sig, raw = _window_signatures(record, lines, a_ref, window, settings)
    floor = _noise_floor(sig, raw, _head_scatter(record, lines, a_ref, window, settings))
    std = sig.std(axis=0, ddof=1)
    std[3:] = np.maximum(std[3:], floor[3:])
    return sig.mean(axis=0), std, sig.shape[0], floor
