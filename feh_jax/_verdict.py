"""One verdict for every command: does each record carry a limit cycle above its noise
(`signal`, before any fit), and does a fitted model explain the records (`judge`, the one
adequacy test that calibrate, diagnose and the CLI share).

**Signal.** A record carries a limit cycle when the largest line of its Hann amplitude
spectrum (below 0.45 of the sampling rate) rises above the noise floor estimated from the
record itself at a false-alarm probability of 1 % over the band: for Gaussian noise the
periodogram is exponential, so the threshold is $\\ln(N_{bins}/0.01)$ times the mean noise
power, the mean taken from the median (robust to the lines, which fill few bins).

**Unit check.** A record whose cycle is more than `UNIT_RATIO` = 10 times below the
smallest bounded cycle the model can hold at its speed ([`smallest_cycle`][]) is reported as
a likely unit error. That smallest cycle is over the free parameters' admissible range:
moving a damping-like coefficient toward the Hopf point takes the rest growth rate
$\\mu$ down to 0, where a supercritical cycle vanishes, so the bound comes from the record:
a cycle that a record of $T$ s holds as a steady one attracts within it, $2\\mu T \\ge 1$,
and the Hopf normal form's $a^2 \\propto \\mu$, extrapolated from the start's cycle $a_0$ at
its growth rate $\\mu_0$, gives $a_{min} = a_0\\sqrt{\\min(1, \\mu_{min}/|\\mu_0|)}$ with
$\\mu_{min} = 1/(2T)$: one rest-stability margin per record, no simulation. On the default
model at 0.63 m/s ($a_0$ = 8.9 mm at $\\mu_0$ = 22.8 1/s), $\\gamma$ moved to growth rates
5, 1 and 0.2 1/s gives cycles of 3.0, 2.1 and 2.0 mm against the extrapolated 4.2, 1.9 and
0.83 mm (measured): the extrapolation stays within a factor 1.4 above the real cycle and
falls far below it near the Hopf point (the real cycle does not vanish there); `UNIT_RATIO`
= 10 leaves a margin of 7 over that error.

**Judged features** (the same for data and model, whatever the command): the log frequency,
the log amplitude and the offset of every record; `h2` and `h3` where the harmonic lies
below 0.45 of the record's Nyquist rate (above, it is aliased: the record cannot carry it);
each extra line the record holds. The model's features are computed from its own simulated
windows, never copied from the data. The noise model is the scatter over windows, shrunk
half-way to the pooled scatter and never below the scatter that the noise alone gives a
window's feature ([`noise_scatter`][]: the delta method for the frequency, amplitude and
offset, $N/p_1$ for a power ratio).
A simulation that failed gives the status `failed`, zero degrees of freedom `cannot judge`.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ._adequacy import Adequacy, adequacy, shrunk_scatter
from ._bounded import BAD, row_status
from ._compile import float_array
from ._signatures import FEATURES, _record_stats, extra_lines, signature_program
from ._spectra import amplitude_spectrum
from ._stability import _margins_program

__all__ = [
    "UNIT_RATIO",
    "carried",
    "judge",
    "model_features",
    "record_lines",
    "rest_growth",
    "signal",
    "smallest_cycle",
]

UNIT_RATIO = 10.0
_FALSE_ALARM = 0.01


def _line(record) -> dict:
    """The largest spectral line of a record's steady part against its noise floor."""
    t, w = record.steady()
    f, amp = amplitude_spectrum(t, w)
    fs = (len(t) - 1) / (t[-1] - t[0])
    band = (f > 0) & (f < 0.45 * fs)
    power = np.where(band, amp**2, 0.0)
    noise = float(np.median(power[band]) / np.log(2.0)) if band.any() else 0.0
    thresh = np.log(max(band.sum(), 1) / _FALSE_ALARM) * noise
    k = int(np.argmax(power))
    return {
        "record": record.name,
        "line_Hz": float(f[k]),
        "line_amplitude_m": float(amp[k]),
        "threshold_m": float(np.sqrt(thresh)),
        "above_noise": bool(power[k] > thresh and power[k] > 0),
    }


def rest_growth(model, table, records) -> np.ndarray:
    """Per record the rest position's growth rate (1/s, the largest real part of the rest
    eigenvalues, [`feh_jax.rest_eigenvalues`][]) of `model` on `table` at the record's U
    and fluid density."""
    out = []
    for r in records:
        m = model if r.rho_f is None else model.set("fluid.rho_f", r.rho_f)
        out.append(float(_margins_program(m, table, float_array(r.U))[0]))
    return np.array(out)


def smallest_cycle(a_start, growth, T) -> np.ndarray:
    """The smallest bounded cycle (m) the model can hold in a record of `T` s (module
    docstring, unit check): $a_0\\sqrt{\\min(1, \\mu_{min}/|\\mu_0|)}$, $\\mu_{min} = 1/(2T)$,
    from the start's cycle `a_start` (m) at its rest growth rate `growth` (1/s)."""
    a, mu, T = (np.asarray(x, float) for x in (a_start, growth, T))
    mu_min = 1.0 / (2.0 * T)
    return a * np.sqrt(np.minimum(1.0, mu_min / np.maximum(np.abs(mu), 1e-300)))


def signal(records, model_amplitude=None, growth=None) -> tuple[list, str | None]:
    """Test, before any fit, whether each record carries a limit cycle above its noise.

    **Arguments:** `records`, a sequence of [`Record`][]; `model_amplitude`, per record the
    amplitude (m) that the model produces at its speed (None: not checked); `growth`, per
    record the start's rest growth rate (1/s, [`rest_growth`][]): the check is then against
    the smallest cycle the model can hold ([`smallest_cycle`][]), else against
    `model_amplitude` itself.

    **Returns:** `(lines, reason)`: per record its largest line and the noise threshold
    (`record`, `line_Hz`, `line_amplitude_m`, `threshold_m`, `above_noise`); `reason` None
    when every record carries a cycle the model can meet, else a sentence naming the
    records that do not ("no oscillation above the noise", "amplitude 1000x below anything
    the model produces: check the unit").
    """
    lines = [_line(r) for r in records]
    quiet = [ln for ln in lines if not ln["above_noise"]]
    if quiet:
        return lines, "; ".join(
            f"record {ln['record']!r}: no oscillation above the noise (its largest spectral "
            f"line, {ln['line_amplitude_m']:.3g} m at {ln['line_Hz']:.3g} Hz, is below the "
            f"{ln['threshold_m']:.3g} m that the noise reaches with probability 1 %)"
            for ln in quiet
        )
    if model_amplitude is None:
        return lines, None
    a_model = np.asarray(model_amplitude, float)
    T = [np.ptp(r.steady()[0]) for r in records]
    a_min = a_model if growth is None else smallest_cycle(a_model, growth, T)
    small = []
    for i, r in enumerate(records):
        a_data = float(r.harmonic()["amplitude_m"])
        if np.isfinite(a_min[i]) and a_min[i] > UNIT_RATIO * a_data:
            least = (
                ""
                if growth is None
                else f"; its smallest cycle in a {T[i]:.3g}-s record, the damping moved toward "
                f"the Hopf point, is {a_min[i]:.3g} m, {a_min[i] / a_data:.0f}x larger"
            )
            small.append(
                f"record {r.name!r}: amplitude {a_model[i] / a_data:.0f}x below anything the "
                f"model produces ({a_data:.3g} m against {a_model[i]:.3g} m at U = {r.U:g} m/s"
                f"{least}): check the unit"
            )
    return lines, ("; ".join(small) or None)


def record_lines(records, f0, max_lines):
    """`(lines, line_ok, found)`: the (R, L) extra lines tracked per record (Hz), which
    slots hold one, and the lines as found (unused slots hold f0/2)."""
    lines = np.zeros((len(records), max_lines))
    line_ok = np.zeros((len(records), max_lines), bool)
    found = []
    for i, r in enumerate(records):
        ls = extra_lines(*r.steady(), f0[i], max_lines=max_lines)
        found.append(ls)
        for j, ln in enumerate(ls):
            lines[i, j], line_ok[i, j] = ln["frequency_Hz"], True
    lines = np.where(line_ok, lines, 0.5 * np.asarray(f0, float)[:, None])
    return lines, line_ok, found


def carried(f0, fs, line_ok) -> np.ndarray:
    """The (R, 5 + L) features that each record can carry (module docstring)."""
    f0, fs = np.asarray(f0, float), np.asarray(fs, float)
    ok = np.ones((f0.size, len(FEATURES) + np.shape(line_ok)[1]), bool)
    ok[:, 3] = 2 * f0 < 0.45 * fs
    ok[:, 4] = 3 * f0 < 0.45 * fs
    ok[:, 5:] = line_ok
    return ok


def model_features(w, ts, mask, lines, a_ref, settings, L=None) -> np.ndarray:
    """The (R, 5 + L) signature of the model's simulated windows `w` (R, n) at times `ts`
    (s) over the compared `mask`, at each record's tracked `lines` (R, L) and reference
    amplitude `a_ref` (R,): computed from the model, never from the data; a record whose
    run failed or left the bounded regime (`feh_jax._bounded`: not finite, or past the
    beam's length `L` (m), None: not checked) gives a row of NaN."""
    w = np.asarray(w, float)
    out = np.full((w.shape[0], len(FEATURES) + np.shape(lines)[1]), np.nan)
    status = row_status(w, L)
    for i in range(w.shape[0]):
        if status[i] not in BAD:
            out[i] = np.asarray(
                signature_program(
                    jnp.asarray(ts), jnp.asarray(w[i]), jnp.asarray(lines[i], dtype=float),
                    jnp.asarray(float(a_ref[i])), settings, mask, 0.0,
                )
            )  # fmt: skip
    return out


def _cannot(reason, features=()) -> Adequacy:
    return Adequacy(
        chi2=float("nan"), dof=0, p_value=float("nan"), explained=False, unexplained=[],
        features=tuple(features), reason=reason,
    )  # fmt: skip


def judge(records, w, ts, mask, settings, window, n_params, max_lines=3, patterns=None, L=None):
    """The one adequacy test of a fitted model: its simulated windows `w` (R, n) at times
    `ts` (s) over the compared `mask`, against the records' signatures over windows of
    `window` s ([`LossSettings`][] `settings`), with `n_params` fitted parameters.

    `patterns`, when given, is called with the extra lines found per record and returns
    descriptions to add to a failed verdict; `L` (m) the beam's length, past which a run
    has left the bounded regime (`feh_jax._bounded`; None: only failures count). **Returns:** an [`Adequacy`][] whose `status`
    is `explained`, `not explained`, `cannot judge` (zero degrees of freedom, or a record
    shorter than two windows) or `failed` (a simulation failed or left the bounded regime).
    """
    w = np.asarray(w, float)
    status = row_status(w, L)
    failed = [r.name for r, st in zip(records, status, strict=True) if st in BAD]
    if failed:
        return Adequacy(
            chi2=float("nan"), dof=0, p_value=float("nan"), explained=False, unexplained=[],
            failed=tuple(failed),
        )  # fmt: skip
    harm = [r.harmonic() for r in records]
    f0 = np.array([h["frequency_Hz"] for h in harm])
    a_ref = np.array([h["amplitude_m"] for h in harm])
    lines, line_ok, found = record_lines(records, f0, max_lines)
    try:
        stats = [
            _record_stats(r, lines[i], a_ref[i], window, settings) for i, r in enumerate(records)
        ]
    except ValueError as e:
        return _cannot(f"the fit cannot be judged: {e}")
    target, std, _, floor = (np.array(x) for x in zip(*stats, strict=True))
    valid = carried(f0, [r.fs for r in records], line_ok)
    # Floored before the shrinkage too: a record's scatter far below its noise's would pull
    # the pooled one down.
    std = np.maximum(std, floor)
    sigma = np.maximum(shrunk_scatter(std, valid) + 1e-12, floor)
    model = model_features(w, ts, mask, lines, a_ref, settings, L)
    z = (model - target) / sigma
    valid &= np.isfinite(z)
    names = list(FEATURES) + [f"line_{j}" for j in range(lines.shape[1])]
    ii, jj = np.nonzero(valid)
    judged = tuple(nm for j, nm in enumerate(names) if valid[:, j].any())
    test = adequacy(
        z[ii, jj], [names[j] for j in jj], [records[i].name for i in ii], n_params,
        judged=judged,
    )  # fmt: skip
    if patterns is not None and not test.explained and test.dof > 0:
        if any(u["feature"].startswith("line") for u in test.unexplained):
            pat = patterns(found)
            if pat:
                test = dataclasses.replace(test, patterns=(pat,))
    return test
