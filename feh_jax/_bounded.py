"""The bounded regime of a run: one definition for every verdict, JSON and figure.

A simulated run of a fitted model is one of

| status | when | what is reported |
|---|---|---|
| `failed` | the solver failed, or a sample is not finite | no number: `null` in JSON, no curve |
| `unbounded` | finite, but the tip passes the beam's length, $\\max|w| > L$ | no number: `null` in JSON, no curve |
| `past_small_deflection` | $\\max|w| / L$ beyond [`deflection_limit`][feh_jax._validity.deflection_limit] (mode 1 turns the tip 10°) | the numbers, marked: the linear beam does not hold there |
| `ok` | otherwise | the numbers |

No cantilever tip moves farther than its length (the limit of `feh_jax._validity`'s
`diverged` and `record_amplitude` checks): a run beyond it has left every oscillation the
model describes (the tip escaped: static divergence, or growth without a bounded cycle),
and its features (a "frequency" of 2e31 Hz, an amplitude of 400 m) are not the model's
answer but the escape's. The small-deflection limit is the model's validity, the one of
the `deflection` and `tip_rotation` warnings: a run past it keeps its numbers, with the
status saying that the linear beam no longer holds.
"""

from __future__ import annotations

import numpy as np

__all__ = ["BAD", "run_status", "row_status"]

BAD = ("failed", "unbounded")
"""The statuses that carry no number."""


def run_status(w, L, w_limit=None, solver_ok=True) -> str:
    """The status of one run (module table): its tip samples `w` (m) on a beam of length
    `L` (m); `w_limit` the small-deflection limit |w|/L (None: not checked); `solver_ok`
    False when the solver reported a failure."""
    w = np.asarray(w, float)
    if not solver_ok or w.size == 0 or not np.all(np.isfinite(w)):
        return "failed"
    peak = float(np.max(np.abs(w)))
    if L is not None and peak > float(L):
        return "unbounded"
    if L is not None and w_limit is not None and peak / float(L) > float(w_limit):
        return "past_small_deflection"
    return "ok"


def row_status(w, L, w_limit=None, mask=None) -> list:
    """[`run_status`][feh_jax._bounded.run_status] of each row of `w` (R, n), over the
    samples of `mask` (n,) > 0 (None: all); `L` (m) one length for all rows, or one per row
    (None: a row that is not a displacement, such as a voltage, has no length bound)."""
    w = np.atleast_2d(np.asarray(w, float))
    sel = np.ones(w.shape[1], bool) if mask is None else np.asarray(mask) > 0
    Ls = list(L) if isinstance(L, list | tuple) else [L] * len(w)
    return [run_status(row[sel], Lk, w_limit) for row, Lk in zip(w, Ls, strict=True)]
