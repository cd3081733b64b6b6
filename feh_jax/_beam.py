"""The cantilever: material, cross-section and its Euler-Bernoulli modes (Sec. 2.2, 2.5).

The eigenfunctions are those of the clamped-free Euler-Bernoulli beam in the standard
normalisation

$$z_i(x) = \\cosh\\lambda_i\\xi - \\cos\\lambda_i\\xi
          - \\sigma_i(\\sinh\\lambda_i\\xi - \\sin\\lambda_i\\xi),\\qquad \\xi = x/L,$$

$\\sigma_i = (\\cosh\\lambda_i + \\cos\\lambda_i)/(\\sinh\\lambda_i + \\sin\\lambda_i)$, with
$1 + \\cos\\lambda_i\\cosh\\lambda_i = 0$. Then $|z_i(L)| = 2$ and $(z_i, z_j) = L\\delta_{ij}$.

Dimensionless modal constants are pure numbers of a uniform cantilever, so they are computed
once in NumPy (float64) and then scaled by $L$ inside JAX, which keeps $L$ differentiable.
"""

from __future__ import annotations

import functools
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np

__all__ = [
    "Beam",
    "cantilever_roots",
    "tip_mass_root",
    "mode_shape",
    "ModalConstants",
    "modal_constants",
]


def _bisect(f, lo: float, hi: float, iters: int = 200) -> float:
    flo = f(lo)
    if flo * f(hi) > 0:
        raise ValueError(f"root not bracketed in [{lo}, {hi}]")
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        fm = f(mid)
        if fm == 0.0:
            return mid
        if (fm > 0) == (flo > 0):
            lo, flo = mid, fm
        else:
            hi = mid
    return 0.5 * (lo + hi)


@functools.cache
def cantilever_roots(n: int) -> np.ndarray:
    """The first `n` roots $\\lambda_i = \\beta_i L$ of $1 + \\cos\\lambda\\cosh\\lambda = 0$.

    **Arguments:**

    - `n`: number of roots, at least 1.

    **Returns:** a float64 NumPy array of shape `(n,)` (dimensionless); $\\lambda_1 = 1.8751040687$.
    """
    if int(n) != n or n < 1:
        raise ValueError(f"number of modes must be a positive integer, got {n!r}")
    # Divided by cosh so that the function stays O(1) for high modes.
    f = lambda lam: np.cos(lam) + 1.0 / np.cosh(lam)
    roots = []
    for i in range(1, int(n) + 1):
        c = (2 * i - 1) * np.pi / 2
        roots.append(_bisect(f, c - np.pi / 4, c + np.pi / 4))
    roots = np.array(roots)
    roots.setflags(write=False)
    return roots


def tip_mass_root(mu: float) -> float:
    """First root of the cantilever with a tip point mass (exact, no Galerkin truncation).

    $$1 + \\cos\\lambda\\cosh\\lambda
      + \\mu\\lambda(\\cos\\lambda\\sinh\\lambda - \\sin\\lambda\\cosh\\lambda) = 0,$$

    with $\\mu = m/(\\rho S L)$; the first natural angular frequency is then
    $a(\\lambda/L)^2$.

    **Arguments:**

    - `mu`: tip-mass ratio $m/(\\rho S L)$ (dimensionless), non-negative.

    **Returns:** $\\lambda$ (dimensionless).
    """
    if not np.isfinite(mu) or mu < 0:
        raise ValueError(f"tip-mass ratio mu must be finite and >= 0, got {mu!r}")
    f = lambda lam: (
        1.0 / np.cosh(lam) + np.cos(lam) + mu * lam * (np.cos(lam) * np.tanh(lam) - np.sin(lam))
    )
    return _bisect(f, 1e-6, float(cantilever_roots(1)[0]) + 1e-12)


def mode_shape(xi, lam: float, derivative: int = 0, xp=np):
    """Cantilever eigenfunction $z(\\xi)$ and its derivatives with respect to $\\xi = x/L$.

    Evaluated in a cancellation-free form: $\\cosh - \\sigma\\sinh$ is written with
    exponentials and $1 - \\sigma$ computed without subtracting two large numbers.

    **Arguments:**

    - `xi`: position(s) $x/L \\in [0, 1]$ (dimensionless), NumPy array.
    - `lam`: the root $\\lambda_i$.
    - `derivative`: 0 to 4, the order of $d^k z/d\\xi^k$.
    - `xp`: the array namespace, `numpy` (default) or `jax.numpy` (traceable in `xi`).

    **Returns:** an array of `xp` shaped like `xi`.
    """
    xi = xp.asarray(xi, dtype=np.float64)
    s, c = np.sin(lam), np.cos(lam)
    den = np.sinh(lam) + s
    one_m_sigma = (-np.exp(-lam) + s - c) / den
    sigma = 1.0 - one_m_sigma
    one_p_sigma = 2.0 - one_m_sigma
    t = lam * xi
    ep = 0.5 * one_m_sigma * xp.exp(t)
    em = 0.5 * one_p_sigma * xp.exp(-t)
    # d^k/dt^k of (cosh - sigma sinh) alternates ep +/- em; of (-cos + sigma sin) cycles.
    hyper = ep + em if derivative % 2 == 0 else ep - em
    sin_t, cos_t = xp.sin(t), xp.cos(t)
    trig = [
        -cos_t + sigma * sin_t,
        sin_t + sigma * cos_t,
        cos_t - sigma * sin_t,
        -sin_t - sigma * cos_t,
    ][derivative % 4]
    return lam**derivative * (hyper + trig)


class ModalConstants(eqx.Module):
    """Dimensionless Galerkin constants of the first `n` cantilever modes (Eq. 13).

    **Fields:**

    - `lam`: roots $\\lambda_i$, shape `(n,)`.
    - `z_tip`: $z_i(L)$, shape `(n,)`; $z_1(L) = 2$.
    - `dz_tip`: $z_i'(L)\\,L$, shape `(n,)`; $z_1'(L)L = 2.7530$.
    - `n11`: $(z_i, z_j)/L$, shape `(n, n)`; the identity.
    - `n12`: $(z_i, z_j'')\\,L$, shape `(n, n)`; $\\mathcal N_{12}L = 0.8582$ for $i=j=1$.
    """

    lam: np.ndarray
    z_tip: np.ndarray
    dz_tip: np.ndarray
    n11: np.ndarray
    n12: np.ndarray


@functools.cache
def modal_constants(n: int, quadrature_points: int = 256) -> ModalConstants:
    """Compute the Galerkin integrals of Eq. 13 by Gauss-Legendre quadrature.

    The eigenfunctions are entire functions, so the quadrature is exact to rounding for the
    default number of points and any mode count used in practice.

    **Arguments:**

    - `n`: number of modes.
    - `quadrature_points`: Gauss-Legendre nodes on $[0, 1]$.

    **Returns:** a [`ModalConstants`][].
    """
    lam = cantilever_roots(n)
    nodes, weights = np.polynomial.legendre.leggauss(quadrature_points)
    xi = 0.5 * (nodes + 1.0)
    wq = 0.5 * weights
    z = np.stack([mode_shape(xi, li) for li in lam])
    d2z = np.stack([mode_shape(xi, li, 2) for li in lam])
    n11 = (z * wq) @ z.T
    n12 = (z * wq) @ d2z.T
    z_tip = np.array([mode_shape(1.0, li) for li in lam])
    dz_tip = np.array([mode_shape(1.0, li, 1) for li in lam])
    return ModalConstants(lam=lam, z_tip=z_tip, dz_tip=dz_tip, n11=n11, n12=n12)


def _as_float(x):
    """Field converter: numeric parameters become float arrays, so grad and vmap see them."""
    return float_array(x)


from ._coefficient import Coefficient  # noqa: E402
from ._compile import float_array  # noqa: E402


def _size(low: float, high: float, unit: str) -> Coefficient:
    """A positive physical size fitted in its logarithm, refused at load outside
    `[low, high]` (broad: a wrong unit or exponent, not an unusual design)."""
    return Coefficient(transform="log", sign=1, positive=True, limits=(low, high), unit=unit)


class Beam(eqx.Module):
    """Homogeneous rectangular Euler-Bernoulli cantilever (the equivalent beam of Appendix A).

    **Fields** (SI units, array-valued so that `grad` and `vmap` see them):

    - `L`: length (m).
    - `b`: width of the section (m).
    - `h`: thickness (m).
    - `E`: Young's modulus (Pa).
    - `rho`: density (kg/m^3).
    """

    L: jnp.ndarray = eqx.field(converter=_as_float)
    b: jnp.ndarray = eqx.field(converter=_as_float)
    h: jnp.ndarray = eqx.field(converter=_as_float)
    E: jnp.ndarray = eqx.field(converter=_as_float)
    rho: jnp.ndarray = eqx.field(converter=_as_float)
    # Every beam constant is a positive physical size, fitted in its logarithm. The limits
    # span MEMS to metre-scale beams, gels (1 kPa) to diamond (1.2e12 Pa), aerogel to osmium.
    meta: ClassVar[dict] = {
        "L": _size(1e-5, 1e2, "m"),
        "b": _size(1e-6, 10.0, "m"),
        "h": _size(1e-7, 1.0, "m"),
        "E": _size(1e3, 1e13, "Pa"),
        "rho": _size(0.1, 1e5, "kg/m^3"),
    }

    @property
    def S(self):
        """Cross-section area $S = bh$ (m^2)."""
        return self.b * self.h

    @property
    def J(self):
        """Second moment of area $J = bh^3/12$ (m^4)."""
        return self.b * self.h**3 / 12.0

    @property
    def rhoS(self):
        """Mass per unit length $\\rho S$ (kg/m)."""
        return self.rho * self.S

    @property
    def EJ(self):
        """Bending stiffness $EJ$ (N m^2)."""
        return self.E * self.J

    @property
    def a(self):
        """$a = \\sqrt{EJ/(\\rho S)}$ (m^2/s), the coefficient of Eq. A2."""
        return jnp.sqrt(self.EJ / self.rhoS)

    def omega(self, n_modes: int = 1):
        """Natural angular frequencies without tip mass, $\\omega_{i0} = a(\\lambda_i/L)^2$ (rad/s).

        Eq. A2 with the exact roots (the paper's 1.875 is $\\lambda_1 = 1.8751040\\ldots$
        rounded). Returns shape `(n_modes,)`.
        """
        lam = jnp.asarray(cantilever_roots(n_modes))
        return self.a * (lam / self.L) ** 2

    @property
    def omega10(self):
        """$\\omega_{10}$ (rad/s), first natural angular frequency without tip mass (Eq. A2)."""
        return self.omega(1)[0]

    def static_tip_deflection(self, p_L):
        """Tip deflection under a tip point load, $w_L = p_L L^3/(3EJ)$ (Eq. A3), in m.

        **Arguments:** `p_L`: the load (N).
        """
        return p_L * self.L**3 / (3.0 * self.EJ)

    def check(self):
        """Raise `ValueError` naming the first non-physical field (host-side, concrete values)."""
        for name in ("L", "b", "h", "E", "rho"):
            v = np.asarray(getattr(self, name))
            if not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise ValueError(f"beam.{name} must be finite and > 0, got {v}")
        return self
