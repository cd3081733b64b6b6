"""Starts from the residual spectral lines for a coefficient that declares itself a
frequency (`Coefficient.lines`): a user's fixed-frequency forcing, say. Vortex shedding
keeps its own starts (`propose.shedding_starts`), which also size its force."""

from __future__ import annotations

import numpy as np

__all__ = ["line_starts"]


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
