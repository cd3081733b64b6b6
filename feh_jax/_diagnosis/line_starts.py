"""Starts from the residual spectral lines for a coefficient that declares itself a
frequency (`Coefficient.lines`): a user's fixed-frequency forcing, say. Vortex shedding
keeps its own starts (`propose.shedding_starts`), which also size its force."""

from __future__ import annotations

import numpy as np

from .._adequacy import chi2_sf
from .._spectra import noise_variance

__all__ = ["line_frequency", "line_starts"]


def line_starts(kind, found, U, f0, D, tol_Hz=0.08, k_max=4, n_starts=2) -> list:
    r"""The values a coefficient of kind `kind` (`"Hz"`: the line's frequency; `"strouhal"`:
    $f D/U$) takes at the records' extra lines, best supported first.

    A forcing at $f$ shows in the tip record as a line at $f$ and as combination tones
    $|f \pm k f_0|$ with the limit cycle at $f_0$ (Hz). Every line of every record, read as
    such a tone ($|k| \le$ `k_max`), proposes a value; a value is supported by a record when
    one of its lines lies within `tol_Hz` of a tone of the value's frequency there. Values
    are ranked by the records that support them, then by the records that show the forcing
    line itself ($k = 0$), then by the lines matched. `found`: per record the extra lines
    (`{"frequency_Hz", ...}`); `U` (m/s), `f0` (Hz) per record; `D` the VI size (m).

    **Returns:** up to `n_starts` values, none within 2 % of a better one.
    """
    U, f0 = np.asarray(U, float), np.asarray(f0, float)
    ks = np.arange(-k_max, k_max + 1)

    def to_value(f, u):
        return f if kind == "Hz" else f * D / u

    def to_freq(v, u):
        return v if kind == "Hz" else v * u / D

    props = [
        float(to_value(x, U[i]))
        for i, ls in enumerate(found)
        for ln in ls
        for x in ln["frequency_Hz"] + ks * f0[i]
        if x > 0.5
    ]
    scored = []
    for v in props:
        recs = direct = nlines = 0
        for j, ls in enumerate(found):
            f = to_freq(v, U[j])
            tones = np.abs(f + ks * f0[j])
            hit = [ln for ln in ls if np.min(np.abs(tones - ln["frequency_Hz"])) < tol_Hz]
            recs += bool(hit)
            nlines += len(hit)
            direct += any(abs(ln["frequency_Hz"] - f) < tol_Hz for ln in ls)
        scored.append((recs, direct, nlines, v))
    scored.sort(key=lambda x: (-x[0], -x[1], -x[2]))
    out = []
    for *_, v in scored:
        if any(abs(v / o - 1) < 0.02 for o in out):
            continue
        out.append(v)
        if len(out) == n_starts:
            break
    return out


def line_frequency(found, records, f, tol_Hz=0.08):
    r"""The frequency of a forcing line near `f` (Hz) measured from the records that show it
    directly, or None where fewer than two do.

    Each record's line (within `tol_Hz`) is read at the maximum of its Hann-windowed DTFT
    over the whole steady record ([`feh_jax.extra_lines`][]): a forced line sits at the
    forcing frequency exactly, and the whole record resolves it far better than the
    features' windows do (measured on the five-speed shake of `benchmarks/discover.py`: the
    refit through the windowed features left 5 Hz at -0.094 %, 2 of its sigma). For a line
    of amplitude $A_r$ (m) in white noise of variance $\sigma_n^2$ (m^2) the maximum of the
    windowed periodogram has the variance
    $\sigma_r^2 = 2\sigma_n^2\sum h_n^2\tau_n^2 / \big((2\pi A_r)^2(\sum h_n\tau_n^2)^2\big)$
    (Hz^2; $\tau_n$ the time from the record's middle, $h$ the Hann window); with $h = 1$
    it is the Cramér-Rao bound $24\sigma_n^2/((2\pi A_r)^2 N T^2)$. The records are
    weighted by $1/\sigma_r^2$; the sigma of the mean is $(\sum_r\sigma_r^{-2})^{-1/2}$,
    inflated by $\sqrt{\chi^2/(n-1)}$ when the records' scatter about the mean is
    significant ($p < 0.01$: the lines disagree beyond their noise). `found`: per record the
    extra lines (`{"frequency_Hz", "amplitude_m"}`); `records`: the `Record`s.

    **Returns:** `(f_hat, sigma)` (Hz).
    """
    x, wt = [], []
    for ls, rec in zip(found, records, strict=True):
        hit = [ln for ln in ls if abs(ln["frequency_Hz"] - f) < tol_Hz]
        if not hit:
            continue
        ln = min(hit, key=lambda h: abs(h["frequency_Hz"] - f))
        t, w = rec.steady()
        tau, h = t - 0.5 * (t[0] + t[-1]), np.hanning(len(t))
        var = (2 * noise_variance(t, w) * np.sum(h**2 * tau**2)
               / ((2 * np.pi * ln["amplitude_m"]) ** 2 * np.sum(h * tau**2) ** 2))  # fmt: skip
        x.append(ln["frequency_Hz"])
        wt.append(1.0 / var)
    if len(x) < 2:
        return None
    x, wt = np.asarray(x), np.asarray(wt)
    mean = float(np.sum(wt * x) / np.sum(wt))
    chi2, dof = float(np.sum(wt * (x - mean) ** 2)), len(x) - 1
    birge = np.sqrt(chi2 / dof) if chi2_sf(chi2, dof) < 0.01 else 1.0
    return mean, float(birge / np.sqrt(np.sum(wt)))
