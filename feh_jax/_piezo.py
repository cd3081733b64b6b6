"""The piezoelectric patch and its load: Erturk & Inman's distributed-parameter unimorph,
projected on the modes in use.

A patch covering $x_1 \\le x \\le x_2$ of the beam collects the charge
$\\Gamma\\,[w'(x_2) - w'(x_1)]$, with $\\Gamma = \\bar e_{31}\\,b_p\\,h_{pc}$ (C):
$\\bar e_{31} = d_{31}/s_{11}^E$ is the plane-stress piezoelectric constant and $h_{pc}$ the
distance from the composite's neutral axis to the centre of the piezo layer. With
$\\theta_i = \\Gamma\\,[z_i'(x_2) - z_i'(x_1)]$ (C/m) and a resistive load $R$ (ohm) the modal
equation gains one force and one state $V$ (V):

$$\\mathbf M\\ddot{\\mathbf A} + \\mathbf K\\mathbf A = \\ldots - \\boldsymbol\\theta V,
  \\qquad C_p\\dot V + V/R = \\boldsymbol\\theta\\cdot\\dot{\\mathbf A}.$$

(Erturk & Inman, Smart Mater. Struct. 18 (2009) 025009, Eqs. 20-21; their $\\chi_r$ and
$\\kappa_r$ are $\\theta_r$ in mass-normalised modes.) The coupling is conservative: the power
$-\\theta V\\cdot\\dot{\\mathbf A}$ taken from the beam equals
$\\tfrac{d}{dt}\\tfrac12 C_pV^2 + V^2/R$.

**Open circuit** is `R = inf` (`null` in params.json): the circuit uses the conductance
$1/R$, which is exactly 0 there, so the vector field, its Jacobian and its gradients stay
finite (no NaN: the derivative of $1/R$ at inf is $-1/R^2 = 0$). With $V(0) = 0$ and $A(0)$
small, $C_pV = \\boldsymbol\\theta\\cdot\\mathbf A$ up to the initial offset, which gives the
open-circuit stiffening $\\mathbf K + \\boldsymbol\\theta\\boldsymbol\\theta^T/C_p$.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._beam import _as_float, cantilever_roots, mode_shape
from ._coefficient import Coefficient

__all__ = [
    "EPS0",
    "Electrical",
    "mode_slopes",
    "coupling_vector",
    "unimorph_section",
    "plane_stress_constants",
    "patch_coupling",
]

EPS0 = 8.8541878128e-12
"""Vacuum permittivity (F/m), CODATA 2018."""


class Electrical(eqx.Module):
    """The piezoelectric patch and its resistive load.

    **Fields** (SI, arrays so that grad and vmap see them):

    - `Gamma`: $\\Gamma = \\bar e_{31} b_p h_{pc}$ (C); its sign only sets the polarity of V.
    - `C_p`: the patch capacitance $\\bar\\varepsilon_{33}^S b_p (x_2 - x_1)/h_p$ (F), > 0.
    - `x1`, `x2`: the patch's ends along the beam, $0 \\le x_1 < x_2 \\le L$ (m).
    - `R`: the load (ohm), > 0; `inf` is the open circuit.
    """

    Gamma: jnp.ndarray = eqx.field(converter=_as_float)
    C_p: jnp.ndarray = eqx.field(converter=_as_float)
    x1: jnp.ndarray = eqx.field(converter=_as_float)
    x2: jnp.ndarray = eqx.field(converter=_as_float)
    R: jnp.ndarray = eqx.field(converter=_as_float, default=np.inf)
    # Fitted and designed in the coordinates these declare: the patch's start may be at the
    # clamp (x1 = 0) and Gamma's sign is a polarity, so both are signed.
    meta: ClassVar[dict] = {
        "Gamma": Coefficient(scale=1e-3),
        "C_p": Coefficient(transform="log", sign=1, positive=True),
        "x1": Coefficient(scale=1e-3, sign=1),
        "x2": Coefficient(transform="log", sign=1, positive=True),
        "R": Coefficient(transform="log", sign=1, positive=True),
    }

    @property
    def open_circuit(self):
        return jnp.isinf(self.R)

    @property
    def G(self):
        """The load conductance $1/R$ (S), exactly 0 in open circuit."""
        return 1.0 / self.R

    def check(self, L=None) -> Electrical:
        """Host-side validation of concrete values; raises `ValueError` naming the key."""
        for k in ("Gamma", "C_p", "x1", "x2"):
            v = np.asarray(getattr(self, k))
            if not np.all(np.isfinite(v)):
                raise ValueError(f"electrical.{k} must be finite, got {v}")
        if np.any(np.asarray(self.C_p) <= 0):
            raise ValueError(f"electrical.C_p must be > 0 F, got {np.asarray(self.C_p)}")
        R = np.asarray(self.R)
        if np.any(np.isnan(R)) or np.any(R <= 0):
            raise ValueError(f"electrical.R must be > 0 ohm (or null: open circuit), got {R}")
        x1, x2 = np.asarray(self.x1), np.asarray(self.x2)
        if np.any(x1 < 0) or np.any(x2 <= x1):
            raise ValueError(f"electrical: need 0 <= x1 < x2, got x1={x1}, x2={x2}")
        if L is not None and np.any(x2 > np.asarray(L) * (1 + 1e-12)):
            raise ValueError(f"electrical.x2 = {x2} m is beyond the beam's end L = {L} m")
        return self


def mode_slopes(x, L, n_modes: int):
    """$z_i'(x)$ (1/m) of the first `n_modes` cantilever modes at positions `x` (m).

    Traceable in `x` and `L` (the patch ends and the length can be designed by gradient).
    Returns shape `(n_modes,) + x.shape`.
    """
    xi = jnp.asarray(x) / L
    return jnp.stack(
        [mode_shape(xi, float(lam), 1, xp=jnp) / L for lam in cantilever_roots(n_modes)]
    )


def coupling_vector(el: Electrical, L, n_modes: int):
    """$\\theta_i = \\Gamma[z_i'(x_2) - z_i'(x_1)]$ (C/m), shape `(n_modes,)`."""
    return el.Gamma * (mode_slopes(el.x2, L, n_modes) - mode_slopes(el.x1, L, n_modes))


def unimorph_section(h_s, Y_s, h_p, Y_p, b=1.0, rho_s=None, rho_p=None) -> dict:
    """Lamination theory of a two-layer (substructure + piezo) section of width `b` (m).

    $$\\bar z = \\frac{Y_s h_s^2/2 + Y_p h_p(h_s + h_p/2)}{Y_s h_s + Y_p h_p},\\quad
      h_{pc} = h_s + h_p/2 - \\bar z,$$
    $$YI = \\frac b3\\left[Y_s\\left((h_s-\\bar z)^3 + \\bar z^3\\right)
          + Y_p\\left((h_s + h_p - \\bar z)^3 - (h_s - \\bar z)^3\\right)\\right].$$

    (Erturk & Inman 2009, Eq. 5, with the bottom of the substructure as origin.)

    **Arguments:** thicknesses `h_s`, `h_p` (m); moduli `Y_s`, `Y_p` (Pa); densities (kg/m^3).

    **Returns:** `z_bar` neutral axis above the bottom (m), `h_pc` (m), `YI` (N m^2), and
    `m` mass per length (kg/m) when both densities are given.
    """
    zb = (Y_s * h_s**2 / 2 + Y_p * h_p * (h_s + h_p / 2)) / (Y_s * h_s + Y_p * h_p)
    YI = (b / 3) * (
        Y_s * ((h_s - zb) ** 3 + zb**3) + Y_p * ((h_s + h_p - zb) ** 3 - (h_s - zb) ** 3)
    )
    out = {"z_bar": zb, "h_pc": h_s + h_p / 2 - zb, "YI": YI}
    if rho_s is not None and rho_p is not None:
        out["m"] = b * (rho_s * h_s + rho_p * h_p)
    return out


def plane_stress_constants(d31, s11E, eps33T_rel) -> dict:
    """Plane-stress (thin beam) constants from the catalogue's $d_{31}$, $s_{11}^E$,
    $\\varepsilon_{33}^T/\\varepsilon_0$:

    $$Y_p = 1/s_{11}^E,\\quad \\bar e_{31} = d_{31}/s_{11}^E,\\quad
      \\bar\\varepsilon_{33}^S = \\varepsilon_{33}^T - d_{31}^2/s_{11}^E.$$

    **Arguments:** `d31` (C/N), `s11E` (m^2/N), `eps33T_rel` (dimensionless).

    **Returns:** `Y_p` (Pa), `e31` (C/m^2), `eps33S` (F/m).
    """
    return {
        "Y_p": 1.0 / s11E,
        "e31": d31 / s11E,
        "eps33S": eps33T_rel * EPS0 - d31**2 / s11E,
    }


def patch_coupling(e31, eps33S, b_p, h_p, h_pc, length) -> dict:
    """$\\Gamma = \\bar e_{31} b_p h_{pc}$ (C) and $C_p = \\bar\\varepsilon_{33}^S b_p\\,\\ell/h_p$
    (F) of a patch of width `b_p`, thickness `h_p` and length `length` (m)."""
    return {"Gamma": e31 * b_p * h_pc, "C_p": eps33S * b_p * length / h_p}
