"""Stage 1 of a diagnosis: the records' signature and its scatter (`measure`), and where the
calibrated starting model disagrees with it (`locate`), per record and as trends over U.

Residuals are whitened: feature $j$ of record $i$ in units of its scatter $\\sigma_{ij}$
over windows of the record, so that $\\chi^2 = \\sum_{ij} r_{ij}^2$.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._adequacy import shrunk_scatter
from .._bounded import BAD, row_status
from .._channel_fit import ChannelView
from .._channels import channel_unit
from .._fit import FAILED
from .._signatures import FEATURES, _record_stats
from .._verdict import model_features, record_lines
from .settings import Setup

__all__ = ["Data", "Disagreement", "gap", "locate", "measure"]


@dataclasses.dataclass(frozen=True)
class Data:
    """The records and their signature.

    **Fields:** `records`; `f0` (Hz) and `a_ref` (m), each record's fitted fundamental and
    amplitude; `lines` (R, L) the extra-line frequencies tracked (Hz; unused slots hold
    f0/2 with weight 0) and `found` the lines as found; `target` (R, F) the signature and
    `sigma` its scatter over windows, shrunk half-way to the pooled one; `valid` (R, F) the
    features that enter chi^2 and `weight` = valid / sigma; `n_feat`, `n_res` (the number of
    residuals); `fs_rec` (Hz) the records' sampling rates; `U` (m/s) their flow speeds."""

    records: tuple
    f0: np.ndarray
    a_ref: np.ndarray
    lines: np.ndarray
    found: list
    target: np.ndarray
    sigma: np.ndarray
    valid: np.ndarray
    weight: np.ndarray
    n_feat: int
    n_res: int
    fs_rec: np.ndarray
    U: np.ndarray

    def model_signature(self, r) -> np.ndarray:
        """The model's (R, F) features back from whitened residuals `r` where the weight
        is nonzero; NaN where it is zero (no data value stands in for the model's) and on
        a record whose simulation failed (its residuals the failure penalty)."""
        W = self.weight
        rr = np.asarray(r).reshape(W.shape)
        failed = np.any((W > 0) & (np.abs(rr) == FAILED), axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(W > 0, rr / np.where(W > 0, W, 1.0), np.nan) + self.target
        return np.where(failed[:, None], np.nan, s)


def measure(setup: Setup) -> Data:
    """The signature of every record, its scatter and the features that count."""
    settings, recs = setup.settings, setup.campaign.records
    harm = [r.harmonic() for r in recs]
    f0 = np.array([h["frequency_Hz"] for h in harm])
    a_ref = np.array([h["amplitude_m"] for h in harm])
    lines, line_ok, found = record_lines(recs, f0, settings.max_lines)
    stats = [
        _record_stats(r, lines[i], a_ref[i], settings.window, setup.lset)
        for i, r in enumerate(recs)
    ]
    target, std, n_win, floor = (np.array(x) for x in zip(*stats, strict=True))
    n_feat = target.shape[1]
    fs_rec = np.array([r.fs for r in recs])
    valid = np.ones_like(target, bool)
    # A harmonic above 0.45 of the Nyquist rate of the record is aliased: not a feature.
    valid[:, 3] = 2 * f0 < 0.45 * fs_rec
    valid[:, 4] = 3 * f0 < 0.45 * fs_rec
    valid[:, 5:] = line_ok
    asked = settings.features
    if asked is None:
        # A harmonic enters only when some record carries it: its mean over the windows
        # above `detect` standard errors of that mean.
        sem = std[:, 3:5] / np.sqrt(np.array(n_win, float))[:, None]
        seen = np.abs(target[:, 3:5]) > settings.detect * sem
        asked = [nm for j, nm in enumerate(FEATURES) if j < 3 or np.any(seen[:, j - 3])]
        asked.append("lines")
    for j, nm in enumerate(FEATURES):
        valid[:, j] &= nm in asked
    valid[:, 5:] &= "lines" in asked
    # Shrink each record's scatter toward the pooled one: a few windows give a noisy std.
    sigma = shrunk_scatter(std, valid) + 1e-9
    # Shrunk toward records of less noise (per power of the fundamental), a power ratio's
    # sigma would fall below what the noise alone gives it in this record. The frequency,
    # amplitude and offset keep the measured scatter as their weight: a weight only steers
    # the fit (the reported sigma is the sandwich's, `feh_jax._sigma`), and the one
    # adequacy test (`feh_jax._verdict.judge`) floors them at the noise's own scatter.
    # Floored here too, the weaker frequency weight moved the fit of a hidden vortex
    # shedding (St, a basin narrower than 0.2 %) into a wrong basin, and the five-speed
    # dry friction's discovery kept 0.17 |dw| dw instead of the tanh.
    sigma = np.maximum(sigma, np.concatenate([np.zeros_like(floor[:, :3]), floor[:, 3:]], 1))
    weight = np.where(valid, 1.0 / sigma, 0.0)
    return Data(
        records=recs,
        f0=f0,
        a_ref=a_ref,
        lines=lines,
        found=found,
        target=target,
        sigma=sigma,
        valid=valid,
        weight=weight,
        n_feat=n_feat,
        n_res=int(valid.sum()),
        fs_rec=fs_rec,
        U=np.array([r.U for r in recs]),
    )


def gap(data: Data, chi2, r, bad=None) -> dict:
    """The gap of one fitted model, from its `chi2` and whitened residuals `r`: chi^2 (in
    all, per residual and per feature) and the per-record frequency and amplitude errors
    (NaN, null in JSON, on the records `bad` (R,) marks: failed or unbounded runs)."""
    sig_model = data.model_signature(r)
    if bad is not None:
        sig_model = np.where(np.asarray(bad, bool)[:, None], np.nan, sig_model)
    f_err = np.exp(sig_model[:, 0] - data.target[:, 0]) - 1.0
    a_err = np.exp(sig_model[:, 1] - data.target[:, 1]) - 1.0
    return {
        "chi2": float(chi2),
        "chi2_per_residual": float(chi2 / max(np.count_nonzero(data.weight), 1)),
        "chi2_by_feature": _group_chi2(np.asarray(r).reshape(len(data.target), data.n_feat)),
        "frequency_error": [float(v) for v in f_err],
        "amplitude_error": [float(v) for v in a_err],
        "max_abs_frequency_error": _max_abs(f_err),
        "max_abs_amplitude_error": _max_abs(a_err),
    }


def _max_abs(err) -> float:
    """The largest |error| over the records whose simulation did not fail (NaN if all did)."""
    err = np.abs(np.asarray(err))
    return float(np.max(err[np.isfinite(err)])) if np.isfinite(err).any() else float("nan")


def _group_chi2(r2d):
    names = list(FEATURES) + ["lines"] * (r2d.shape[1] - len(FEATURES))
    out = {}
    for j, nm in enumerate(names):
        out[nm] = out.get(nm, 0.0) + float(np.sum(r2d[:, j] ** 2))
    return out


@dataclasses.dataclass(frozen=True)
class Disagreement:
    """Where a model and the data disagree: `per_record` (data and model features, extra
    lines, z-scores), `trends` (errors per m/s), `chi2_by_feature`, the `largest` feature
    and `records_with_extra_lines`."""

    per_record: list
    trends: dict
    chi2_by_feature: dict
    largest: str
    records_with_extra_lines: int

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


# The key suffix of each channel unit (`feh_jax._channels.CHANNEL_UNITS`).
_UNIT_KEY = {"m": "m", "V": "V", "m/s^2": "m_s2"}


def locate(data: Data, fit, compare, L=None) -> Disagreement:
    """The disagreement of the model of `fit` (the calibrated starting model), per record
    and as trends over U: its features computed from its simulated windows by `compare`
    (`(ts, mask, settings)`), NaN (null) for a record whose simulation failed or left the
    bounded regime (past the beam's length `L`, m: `feh_jax._bounded`), its
    `model_status` saying which. Each row names its `record` and `channel`; the amplitude
    and offset keys end in the channel's `unit` (`amplitude_data_m`, `amplitude_data_V`,
    `amplitude_data_m_s2`)."""
    target, U, a_ref = data.target, data.U, data.a_ref
    s = model_features(fit.w, *compare[:2], data.lines, a_ref, compare[2], L)
    status = row_status(fit.w, L)
    names = list(FEATURES) + [f"line_{j}" for j in range(target.shape[1] - len(FEATURES))]
    ok = np.all(np.isfinite(s), axis=1)
    z = np.where(data.valid & ok[:, None], (s - target) / data.sigma, 0.0)
    # One meaning per key: an amplitude in volts is not `amplitude_data_m`.
    chans = [r.channel if isinstance(r, ChannelView) else "w" for r in data.records]
    units = [_UNIT_KEY[channel_unit(c)] for c in chans]
    per_record = [
        {
            "U": float(U[i]),
            "record": data.records[i].name,
            "channel": chans[i],
            "unit": units[i],
            "model_status": status[i] if status[i] in BAD or ok[i] else "failed",
            "frequency_data_Hz": float(np.exp(target[i, 0])),
            "frequency_model_Hz": float(np.exp(s[i, 0])),
            f"amplitude_data_{units[i]}": float(np.exp(target[i, 1])),
            f"amplitude_model_{units[i]}": float(np.exp(s[i, 1])),
            f"offset_data_{units[i]}": float(target[i, 2] * a_ref[i]),
            f"offset_model_{units[i]}": float(s[i, 2] * a_ref[i]),
            "h2_data": float(target[i, 3]),
            "h2_model": float(s[i, 3]),
            "h3_data": float(target[i, 4]),
            "h3_model": float(s[i, 4]),
            "extra_lines_Hz": [ln["frequency_Hz"] for ln in data.found[i]],
            "z": {nm: float(z[i, j]) for j, nm in enumerate(names) if data.valid[i, j] and ok[i]},
        }
        for i in range(len(U))
    ]
    chi_feat = {nm: float(np.sum(z[:, j] ** 2)) for j, nm in enumerate(names)}
    return Disagreement(
        per_record=per_record,
        trends={
            "frequency_error_per_mps": _trend(U[ok], (s - target)[ok, 0]),
            "amplitude_error_per_mps": _trend(U[ok], (s - target)[ok, 1]),
            "offset_per_mps": _trend(U[ok], (s - target)[ok, 2]),
        },
        chi2_by_feature=chi_feat,
        largest=max(chi_feat, key=chi_feat.get),
        records_with_extra_lines=int(sum(bool(x) for x in data.found)),
    )


def _trend(U, y):
    """Least-squares slope of y against U (per m/s); 0 for a single speed."""
    U = np.asarray(U, float)
    if len(np.unique(U)) < 2:
        return 0.0
    return float(np.polyfit(U, y, 1)[0])
