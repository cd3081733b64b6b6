"""Spectra and harmonic analysis of tip-displacement records (host-side, NumPy).

These functions analyse finished records: the steady part, the amplitude spectrum, the
dominant harmonic (frequency, amplitude, offset), windows that hold a whole number of
periods, non-overlapping windows of a given length and the white-noise variance of a record
(what the targets of calibration and the scatter of a signature are measured on). The
differentiable spectral loss used for calibration lives in
`feh_jax._loss`.

**Steady part.** The transient is discarded by time: everything before
`t_start + discard * (t_end - t_start)` is dropped (default: the first half).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "steady_part",
    "amplitude_spectrum",
    "dominant_harmonic",
    "whole_periods",
    "windows",
    "noise_variance",
]


def steady_part(t, w, discard: float = 0.5):
    """The samples after the first `discard` fraction of the record (s, m)."""
    t, w = np.asarray(t), np.asarray(w)
    if not 0.0 <= discard < 1.0:
        raise ValueError(f"discard must be in [0, 1), got {discard}")
    keep = t >= t[0] + discard * (t[-1] - t[0])
    return t[keep], w[keep]


def amplitude_spectrum(t, w, window: str = "hann"):
    """One-sided amplitude spectrum of a uniformly sampled record.

    Normalised by the window's coherent gain, so a sine of amplitude $a$ (m) gives a peak
    of height $a$; the mean is removed first.

    **Returns:** `(f, amp)`: frequencies (Hz) and amplitudes (m).
    """
    t, w = np.asarray(t, float), np.asarray(w, float)
    n = len(w)
    dt = (t[-1] - t[0]) / (n - 1)
    win = np.hanning(n) if window == "hann" else np.ones(n)
    x = (w - w.mean()) * win
    amp = 2.0 * np.abs(np.fft.rfft(x)) / win.sum()
    return np.fft.rfftfreq(n, dt), amp


def dominant_harmonic(t, w, f_guess=None, n_harmonics: int = 3):
    """Least-squares fit of $c + \\sum_k a_k\\sin(2\\pi k f t + \\phi_k)$ to a record.

    The frequency starts at the Hann-windowed spectral peak (parabolic refinement) and is
    refined by Gauss-Newton on the full harmonic model.

    **Arguments:** `t` (s), `w` (m), optional `f_guess` (Hz), number of harmonics.

    **Returns:** a dict with `frequency_Hz`, `amplitude_m` (fundamental), `harmonics_m`
    (amplitudes of 1..n), `offset_m`, `rms_residual_m`.
    """
    t, w = np.asarray(t, float), np.asarray(w, float)
    if f_guess is None:
        f, amp = amplitude_spectrum(t, w)
        k = int(np.argmax(amp[1:])) + 1
        if 1 <= k < len(amp) - 1:
            la, lb, lc = np.log(amp[k - 1 : k + 2] + 1e-300)
            shift = 0.5 * (la - lc) / (la - 2 * lb + lc)
        else:
            shift = 0.0
        f_guess = f[k] + shift * (f[1] - f[0])
    freq = float(f_guess)
    tc = t - t.mean()

    def design(fr):
        cols = [np.ones_like(tc)]
        for k in range(1, n_harmonics + 1):
            cols += [np.sin(2 * np.pi * k * fr * tc), np.cos(2 * np.pi * k * fr * tc)]
        return np.stack(cols, axis=1)

    for _ in range(20):
        X = design(freq)
        c, *_ = np.linalg.lstsq(X, w, rcond=None)
        # d(model)/d(freq) for the Gauss-Newton step on the frequency alone.
        dm = np.zeros_like(tc)
        for k in range(1, n_harmonics + 1):
            s, co = c[2 * k - 1], c[2 * k]
            ph = 2 * np.pi * k * tc
            dm += s * ph * np.cos(ph * freq) - co * ph * np.sin(ph * freq)
        r = w - X @ c
        step = float(dm @ r / (dm @ dm + 1e-300))
        freq += step
        if abs(step) < 1e-12 * max(freq, 1.0):
            break
    X = design(freq)
    c, *_ = np.linalg.lstsq(X, w, rcond=None)
    harm = np.hypot(c[1::2], c[2::2])
    return {
        "frequency_Hz": float(freq),
        "amplitude_m": float(harm[0]),
        "harmonics_m": [float(h) for h in harm],
        "offset_m": float(c[0]),
        "rms_residual_m": float(np.sqrt(np.mean((w - X @ c) ** 2))),
    }


def whole_periods(t, w):
    """Indices `(i0, i1)` spanning a whole number of periods: first to last upward crossing.

    Crossings of the mean, each at the first sample after it. Returns `None` when fewer than
    two crossings exist (no oscillation).
    """
    w = np.asarray(w, float)
    x = w - w.mean()
    up = np.nonzero((x[:-1] < 0) & (x[1:] >= 0))[0] + 1
    if len(up) < 2:
        return None
    return int(up[0]), int(up[-1])


def oscillation(traj, discard: float = 0.5) -> dict:
    """Summary of the steady part of a [`Trajectory`][]: the fitted fundamental
    (`frequency_Hz`, `amplitude_m`), `half_peak_to_peak_m`, `offset_m`, `harmonics_m`,
    `max_tip_rotation_deg` and `max_abs_alpha_r_deg` (over the steady part)."""
    t, w = steady_part(np.asarray(traj.t), np.asarray(traj.w), discard)
    sel = np.asarray(traj.t) >= t[0]
    h = dominant_harmonic(t, w)
    h["half_peak_to_peak_m"] = float(0.5 * (w.max() - w.min()))
    h["max_tip_rotation_deg"] = float(
        np.rad2deg(np.abs(np.asarray(traj.out["rotation"])[sel]).max())
    )
    h["max_abs_alpha_r_deg"] = float(np.rad2deg(np.abs(np.asarray(traj.out["alpha_r"])[sel]).max()))
    return h


def noise_variance(t, w):
    """Variance (m^2) of the white measurement noise of a record, from the median of its
    Hann periodogram over the band: robust to the lines, which fill few bins.

    The periodogram of white noise is exponential with mean $\\sigma^2\\sum h_n^2$ (in
    $|X|^2$), and the median of an exponential is $\\ln 2$ times its mean.
    """
    t, w = np.asarray(t, float), np.asarray(w, float)
    _, amp = amplitude_spectrum(t, w)
    h = np.hanning(len(w))
    # amplitude_spectrum returns 2|X| / sum(h); back to |X|^2, then to the variance.
    X2 = (amp[1:] * h.sum() / 2.0) ** 2
    return float(np.median(X2) / np.log(2.0) / np.sum(h**2))


_COUNT = {1: "one", 2: "two"}


def windows(t, w, length, minimum=2):
    """Non-overlapping windows of `length` (s) of a uniformly sampled record `t` (s), `w`:
    `(t_win, w_win)` arrays `(n_win, n)`, the tail that fills no window dropped.

    **Raises:** `ValueError` when the record holds fewer than `minimum` windows."""
    fs = (len(t) - 1) / (t[-1] - t[0])
    n = int(round(length * fs))
    k = len(t) // n
    if k < minimum:
        raise ValueError(
            f"a record of {t[-1] - t[0]:.3g} s holds fewer than {_COUNT.get(minimum, minimum)} windows of "
            f"{length:g} s; "
            "the scatter of its signature cannot be measured (record longer, or shorten the "
            "simulation window)"
        )
    return t[: k * n].reshape(k, n), w[: k * n].reshape(k, n)
