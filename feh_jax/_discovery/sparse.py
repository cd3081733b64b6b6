r"""Sparse regression of the learned force on a library of closed-form terms.

The learned force is sampled along the fitted trajectories (noise-free: the state is
known there) and regressed, by PySINDy's sequentially thresholded least squares (STLSQ),
on the columns

- polynomials of $w$, $\dot w$ to degree 3, and their scalings $U w$, $U\dot w$,
  $U^2 w$, $U^2\dot w$ (a flow-dependent stiffness or damping), and $1$, $U$, $U^2$;
- $|\dot w|\dot w$ (form drag), $\mathrm{sign}(\dot w)$ and $\tanh(\dot w/v)$ for
  $v$ = 1, 3 and 10 mm/s (dry friction: a polynomial in $\dot w$ only approximates it);
- at each residual line $f_l$, $\sin(2\pi f_l t)$ and $\cos(2\pi f_l t)$ **per record**:
  a record's time origin is arbitrary, so each record carries its own phase, and the term
  is the pair with a shared frequency and amplitude $\sqrt{a_r^2 + b_r^2}$.

Columns are scaled to unit RMS, so the threshold is a fraction of the force's RMS.
A *term* is a group of columns (a line's per-record pairs; the friction forms); a term is
chosen when any of its columns survives the thresholding.
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["Term", "friction_v", "library", "regress"]

_FRICTION_V = (1e-3, 3e-3, 1e-2)  # m/s


def friction_v(k: int) -> float:
    """The smoothing $v_s$ (m/s) of column `k` of the friction group: its tanh columns in
    order, then sign(dw), read as the tanh of the smallest $v_s$."""
    return _FRICTION_V[k] if k < len(_FRICTION_V) else _FRICTION_V[0]


@dataclasses.dataclass(frozen=True)
class Term:
    """A chosen term: its `kind` ("poly", "tanh", "line"), its NumPy `expression` in `w`,
    `dw`, `U`, `t` with the coefficient names of `coefficients` {name: start value (SI)};
    `scales` {name: typical value (SI)} where a start is zero (None: the starts)."""

    kind: str
    expression: str
    coefficients: dict
    columns: tuple
    scales: dict | None = None


def library(w, dw, U, t, rec, lines, n_rec):
    """`(X, names, groups)`: the library's columns at the samples (1-D arrays: tip
    displacement `w` m, velocity `dw` m/s, speed `U` m/s, time `t` s, record index `rec`),
    with the residual `lines` (Hz); `groups` {term key: column indices}."""
    cols, names, groups = [], [], {}

    def add(key, name, x):
        groups.setdefault(key, []).append(len(cols))
        cols.append(np.asarray(x, float))
        names.append(name)

    mono = {"w": w, "dw": dw, "w**2": w**2, "w*dw": w * dw, "dw**2": dw**2, "w**3": w**3,
            "w**2*dw": w**2 * dw, "w*dw**2": w * dw**2, "dw**3": dw**3}  # fmt: skip
    for nm, x in mono.items():
        add(nm, nm, x)
    for nm, x in {"U*w": U * w, "U*dw": U * dw, "U**2*w": U**2 * w, "U**2*dw": U**2 * dw}.items():
        add(nm, nm, x)
    for nm, x in {"1": np.ones_like(w), "U": U, "U**2": U**2}.items():
        add(nm, nm, x)
    add("abs(dw)*dw", "abs(dw)*dw", np.abs(dw) * dw)
    for v in _FRICTION_V:  # one term: dry friction, its smoothing read off the best column
        add("friction", f"tanh(dw/{v:g})", np.tanh(dw / v))
    add("friction", "sign(dw)", np.sign(dw))
    for j, f in enumerate(lines):
        for r in range(n_rec):
            on = (rec == r).astype(float)
            add(f"line{j}", f"sin_{j}_{r}", on * np.sin(2 * np.pi * f * t))
            add(f"line{j}", f"cos_{j}_{r}", on * np.cos(2 * np.pi * f * t))
    return np.stack(cols, axis=1), names, groups


def regress(X, y, threshold=0.05, alpha=1e-6):
    """The STLSQ coefficients (one per column, in the columns' units) of `y` on `X`, on
    columns scaled to unit RMS and a target scaled to unit RMS."""
    try:
        import pysindy as ps  # imported here only: a second of start-up elsewhere
    except ImportError:
        raise ImportError(
            "diagnose(..., discover=True) needs pysindy>=2.1: pip install 'pysindy>=2.1'"
        ) from None

    sx = np.sqrt(np.mean(X**2, axis=0)) + 1e-300
    sy = float(np.sqrt(np.mean(y**2))) or 1.0
    opt = ps.STLSQ(threshold=threshold, alpha=alpha, max_iter=50)
    opt.fit(X / sx, (y / sy)[:, None])
    return np.asarray(opt.coef_).reshape(-1) * sy / sx


def terms(coef, names, groups, lines, n_rec, rms) -> list:
    """The chosen terms, from the coefficients `coef` of the columns `names` in `groups`
    (`rms` the columns' RMS over the samples)."""
    out = []
    for key, idx in groups.items():
        c = coef[idx]
        if not np.any(c != 0):
            continue
        if key.startswith("line"):
            j = int(key[4:])
            a = c.reshape(n_rec, 2)
            amp = float(np.mean(np.hypot(a[:, 0], a[:, 1])))
            out.append(Term("line", "A * sin(2 * pi * f * t)",
                            {"A": amp, "f": float(lines[j])}, tuple(idx)))  # fmt: skip
        elif key == "friction":
            k = int(np.argmax(np.abs(c) * rms[idx]))
            v = friction_v(k)
            out.append(Term("tanh", "F_c * tanh(dw / v_s)", {"F_c": float(np.sum(c)), "v_s": v},
                            tuple(idx)))  # fmt: skip
        else:
            out.append(Term("poly", f"c * {key}", {"c": float(c[0])}, tuple(idx)))
    # The largest contributions to the force first.
    return sorted(
        out,
        key=lambda t: -float(np.sqrt(np.sum((coef[list(t.columns)] * rms[list(t.columns)]) ** 2))),
    )
