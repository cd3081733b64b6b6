"""The Hopf normal form of an equilibrium: the first Lyapunov coefficient and its cycle.

At an equilibrium $x_0$ with a pair of eigenvalues $\\pm i\\omega$, the first Lyapunov
coefficient $l_1$ (Kuznetsov, *Elements of Applied Bifurcation Theory*, Eq. 3.20) says on
which side of the Hopf point the cycle is born and how its amplitude grows
($\\propto\\sqrt{|\\Delta p/l_1|}$). [`feh_jax.continuation`][] starts a branch from it.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["hopf_normal_form", "hopf_cycle", "cycle_side", "default_args"]


def default_args(p, base):
    """The vector field's `args` at parameter value `p`: `(p, base)`."""
    return (p, base)


def _multilinear(F, x0, vecs):
    """The symmetric multilinear form $D^kF(x_0)[v_1, ..., v_k]$ by nested forward mode,
    extended to complex vectors by multilinearity (real and imaginary parts)."""

    def derivative(g, v):
        return lambda x: jax.jvp(g, (x,), (v,))[1]

    def real_form(vs):
        g = F
        for v in vs:
            g = derivative(g, v)
        return g(x0)

    out = 0.0
    parts = [(np.real(v), np.imag(v)) for v in vecs]
    for pick in itertools.product((0, 1), repeat=len(vecs)):
        vs = [jnp.asarray(parts[i][k]) for i, k in enumerate(pick)]
        out = out + (1j ** sum(pick)) * np.asarray(real_form(vs))
    return out


def hopf_normal_form(f, x0, p, make_args=None, base=None, dp=None):
    """The Hopf normal form at an equilibrium `x0` of `f(t, x, make_args(p, base))` with a
    pair of eigenvalues $\\pm i\\omega$ (Kuznetsov, *Elements of Applied Bifurcation Theory*,
    3rd ed., Eq. 3.20):

    $$l_1 = \\frac{1}{2\\omega}\\,\\mathrm{Re}\\Big(\\langle p, C(q,q,\\bar q)\\rangle
    - 2\\langle p, B(q, A^{-1}B(q,\\bar q))\\rangle
    + \\langle p, B(\\bar q, (2i\\omega - A)^{-1}B(q,q))\\rangle\\Big),$$

    with $Aq = i\\omega q$, $A^Tp = -i\\omega p$, $|q| = 1$, $\\langle p, q\\rangle = \\bar p^Tq = 1$,
    and $B$, $C$ the second and third derivatives of $f$ (nested `jax.jvp`). With
    $\\sigma' = d\\,\\mathrm{Re}\\lambda/dp$ (central difference of step `dp`), the cycle born at
    the Hopf point has $x \\approx 2\\,\\mathrm{Re}(z\\,q)$, $|z|^2 = -\\sigma'\\Delta p/(\\omega l_1)$,
    on the side of $p$ where this is positive: `"supercritical"` ($l_1 < 0$: a stable cycle
    where the rest is unstable) or `"subcritical"` ($l_1 > 0$).

    **Returns:** `{"omega", "l1", "dsigma_dp", "q", "criticality"}`.
    """
    make_args = default_args if make_args is None else make_args
    x0 = jnp.asarray(x0, dtype=float)

    def jac(p):
        return np.asarray(jax.jacfwd(lambda x: f(0.0, x, make_args(p, base)))(x0))

    A = jac(p)
    lam, V = np.linalg.eig(A)
    k = int(np.argmin(np.abs(lam.real) + 1e9 * (lam.imag <= 0)))
    om, q = float(lam[k].imag), V[:, k] / np.linalg.norm(V[:, k])
    mu, W = np.linalg.eig(A.T)
    pv = W[:, int(np.argmin(np.abs(mu + 1j * om)))]
    pv = pv / np.conj(np.vdot(pv, q))  # <p, q> = 1
    F = lambda x: f(0.0, x, make_args(p, base))  # noqa: E731
    n = A.shape[0]
    B = lambda a, b: _multilinear(F, x0, [a, b])  # noqa: E731
    c3 = _multilinear(F, x0, [q, q, np.conj(q)])
    t1 = np.linalg.solve(A, B(q, np.conj(q)))
    t2 = np.linalg.solve(2j * om * np.eye(n) - A, B(q, q))
    l1 = float(
        np.real(np.vdot(pv, c3) - 2 * np.vdot(pv, B(q, t1)) + np.vdot(pv, B(np.conj(q), t2)))
        / (2 * om)
    )
    h = dp if dp is not None else 1e-6 * max(abs(float(p)), 1.0)

    def sigma(pp):
        ev = np.linalg.eigvals(jac(pp))
        return float(ev[np.argmin(np.abs(ev - lam[k]))].real)

    ds = (sigma(p + h) - sigma(p - h)) / (2 * h)
    return {
        "omega": om,
        "l1": l1,
        "dsigma_dp": ds,
        "q": q,
        "criticality": "supercritical" if l1 < 0 else "subcritical",
    }


def cycle_side(nf) -> float:
    """The side of the Hopf point (+1 or -1 in p) where the normal form's cycle exists."""
    return 1.0 if -nf["dsigma_dp"] / (nf["omega"] * nf["l1"]) > 0 else -1.0


def hopf_cycle(nf, x0, dp, section=None):
    """The normal-form cycle of [`hopf_normal_form`][] at `dp` past the Hopf point:
    `(y0, T, radius)`: the state $x_0 + 2|z|\\,\\mathrm{Re}(q e^{i\\theta})$ with the phase
    $\\theta$ on the section $c\\cdot y = 0$ (`section`, default the last component), the period
    $2\\pi/\\omega$ and $|z|$; `None` when no cycle exists on that side
    ($-\\sigma'\\Delta p/(\\omega l_1) \\le 0$)."""
    r2 = -nf["dsigma_dp"] * dp / (nf["omega"] * nf["l1"])
    if not r2 > 0:
        return None
    r = float(np.sqrt(r2))
    q = nf["q"]
    c = np.eye(q.shape[0])[-1] if section is None else np.asarray(section, dtype=float)
    th = np.pi / 2 - np.angle(c @ q)  # c . q e^{i th} is imaginary: on the section
    y0 = np.asarray(x0, dtype=float) + 2 * r * np.real(q * np.exp(1j * th))
    return y0, 2 * np.pi / nf["omega"], r
