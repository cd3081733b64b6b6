"""A discovered force against the force hidden in generated records: both evaluated along
the true trajectories, every record over its whole length (the proofs of issue 21)."""

from __future__ import annotations

import numpy as np

from .._simulate import simulate

__all__ = ["align", "discovered_force_r2", "r_squared"]

# The names of a discovered term's NumPy expression (`diagnosis.json` `discovered`).
_NAMES = ("sin", "cos", "tanh", "exp", "abs", "sign", "sqrt", "pi")


def _force(f, w, dw, U, t):
    """The force (N) of `f`, a NumPy expression in `w`, `dw`, `U`, `t` or a callable."""
    if callable(f):
        return np.broadcast_to(np.asarray(f(w, dw, U, t), float), w.shape)
    ns = {"__builtins__": {}} | {k: getattr(np, k) for k in _NAMES}
    val = eval(f, ns, {"w": w, "dw": dw, "U": U, "t": t})  # noqa: S307  (the JSON's language)
    return np.broadcast_to(np.asarray(val, float), w.shape)


def r_squared(reference, fit) -> float:
    """$1 - \\sum(y - \\hat y)^2/\\sum(y - \\bar y)^2$ of `fit` against `reference`."""
    y = np.asarray(reference, float)
    sst = max(float(np.sum((y - y.mean()) ** 2)), 1e-300)
    return 1 - float(np.sum((y - np.asarray(fit, float)) ** 2)) / sst


def align(reference, found, w, dw, U, t, period=None):
    """`(force, tau)`: the force `found` (an expression or a callable, as in
    [`discovered_force_r2`][feh_jax.discovered_force_r2]) along one record's samples `w`
    (m), `dw` (m/s), `U` (m/s), `t` (s), at the time shift `tau` in [0, `period`) (s) that
    brings it closest to `reference` (N) in least squares (None: no shift)."""
    taus = [0.0] if period is None else np.linspace(0.0, period, 361)[:-1]
    sse = [np.sum((reference - _force(found, w, dw, U, t + tau)) ** 2) for tau in taus]
    tau = float(taus[int(np.argmin(sse))])
    if period is not None:  # refine on a grid a step wide around the best
        fine = tau + np.linspace(-1, 1, 41) * period / 360
        sse = [np.sum((reference - _force(found, w, dw, U, t + x)) ** 2) for x in fine]
        tau = float(fine[int(np.argmin(sse))]) % period
    return _force(found, w, dw, U, t + tau), tau


def discovered_force_r2(
    truth, table, U, hidden, found, *, T, fs=60.0, transient=10.0, w0=5e-3, period=None
) -> dict:
    r"""The $R^2$ of a discovered tip force against the hidden one, along the true
    trajectories: each record is simulated from `truth` as
    [`synthetic_campaign`][feh_jax.synthetic_campaign] generates it (noise-free), and over
    every record's whole length, pooled,
    $$R^2 = 1 - \frac{\sum_{r,k}\big(F_h(x_{rk}, t_{rk}) - F_d(x_{rk}, t_{rk} + \tau_r)\big)^2}
      {\sum_{r,k}\big(F_h(x_{rk}, t_{rk}) - \bar F_h\big)^2},\qquad x = (w, \dot w, U),$$
    with a time shift $\tau_r \in [0, $ `period`$)$ per record fitted as a nuisance (a
    record's time origin is arbitrary, so a term in $t$ carries its phase per record).

    **Arguments:**

    - `truth`: the [`Harvester`][feh_jax.Harvester] that generated the records, the hidden
      force in it; `table`: its [`ForceTable`][feh_jax.ForceTable].
    - `U`: the records' flow speeds (m/s).
    - `hidden`, `found`: the hidden and the discovered tip force (N), each a NumPy
      expression in `w` (m), `dw` (m/s), `U` (m/s), `t` (s) as `diagnosis.json`'s
      `discovered[i]["expression"]` (a sum of them for several terms), or a callable
      `f(w, dw, U, t)` of arrays.
    - `T`, `fs`, `transient`, `w0`: the records' length (s), frame rate (Hz), the cut
      transient (s) and the initial tip displacement (m), as given to `synthetic_campaign`.
    - `period`: the range (s) of the time shift, e.g. $1/f$ of a discovered line (None:
      no shift, for a force without $t$).

    **Returns:** `{"r2": pooled R^2, "r2_per_record": [...], "shift_s": [tau_r, ...]}`.
    """
    h_all, d_all, per, shifts = [], [], [], []
    for u in np.atleast_1d(np.asarray(U, float)):
        tr = simulate(truth, float(u), table, t1=transient + T, fs=fs, w0=w0, check=False)
        t = np.asarray(tr.t)
        keep = t >= transient
        t = t[keep]
        w, dw = np.asarray(tr.w)[keep], np.asarray(tr.out["dw"])[keep]
        h = _force(hidden, w, dw, u, t)
        d, tau = align(h, found, w, dw, u, t, period)
        h_all.append(h)
        d_all.append(d)
        shifts.append(tau)
        per.append(r_squared(h, d))
    h, d = np.concatenate(h_all), np.concatenate(d_all)
    return {"r2": r_squared(h, d), "r2_per_record": per, "shift_s": shifts}
