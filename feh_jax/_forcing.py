"""Quasi-steady forcing on the vibration inducer (Eqs. 7-10).

Given the tip kinematics, the relative flow and the relative angle of attack are (Eq. 8)

$$U_r = \\sqrt{U_\\infty^2 + \\dot w_L^2},\\qquad
  \\alpha_r = \\arctan w_L' - \\arcsin(\\dot w_L/U_r),$$

and the force $\\mathbf F_{dyn} = -F_D(U_r, |\\alpha_r|)\\,\\mathbf i_r
+ F_L(U_r, |\\alpha_r|)\\,\\mathbf k_r$ (Eq. 7), with the unit vectors of Eq. 9, has the
components (Eq. 10)

$$F_l = -F_D\\frac{U_\\infty}{U_r} + \\mathrm{sgn}(\\alpha_r)F_L\\frac{\\dot w_L}{U_r},\\qquad
  F_t = -F_D\\frac{\\dot w_L}{U_r} - \\mathrm{sgn}(\\alpha_r)F_L\\frac{U_\\infty}{U_r}.$$

**Safe forms.** $\\arcsin(\\dot w_L/U_r)$ equals $\\arctan(\\dot w_L/U_\\infty)$ exactly for
$U_\\infty>0$; `arctan2` is used, which has finite gradients everywhere.
$F_D(|\\alpha_r|)$ and $\\mathrm{sgn}(\\alpha_r)F_L(|\\alpha_r|)$ are evaluated without `abs`
or `sgn`: the table is interpolated on its grid mirrored to negative angles, $F_D$ even and
$F_L - F_L(0)$ odd ([`ForceTable.signed`][]), which is C1 across $\\alpha_r = 0$. Only a
non-zero lift at zero incidence, $F_L(U, 0)$, needs a sign; there $\\mathrm{sgn}$ is
$\\tanh(\\alpha_r/\\varepsilon)$ with $\\varepsilon$ = `SIGN_WIDTH` = 0.05 deg. A symmetric VI has
$F_L(0) = 0$ and the smoothing has no effect at all; `tests/test_forcing.py` shows that for
a table with $F_L(0) \\neq 0$ halving or doubling $\\varepsilon$ changes the limit cycle by
less than 1e-4 in frequency and amplitude.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

__all__ = ["SIGN_WIDTH", "smooth_sign", "relative_flow", "quasi_steady_force"]

SIGN_WIDTH = float(np.deg2rad(0.05))


def smooth_sign(x, width=SIGN_WIDTH):
    """$\\tanh(x/\\varepsilon)$: a smooth $\\mathrm{sgn}$ with finite gradients at 0."""
    return jnp.tanh(x / width)


def relative_flow(U, dw_tip, slope_tip):
    """Relative speed and angle of attack of the VI (Eq. 8).

    **Arguments:**

    - `U`: undisturbed flow speed $U_\\infty$ (m/s), > 0.
    - `dw_tip`: tip velocity $\\dot w(L, t)$ (m/s).
    - `slope_tip`: tip slope $w'(L, t)$ (dimensionless).

    **Returns:** `(U_r, alpha_r)` in m/s and rad.
    """
    U_r = jnp.sqrt(U**2 + dw_tip**2)  # U > 0, so the sqrt argument never reaches 0
    alpha_r = jnp.arctan(slope_tip) - jnp.arctan2(dw_tip, U)
    return U_r, alpha_r


def quasi_steady_force(table, interp, U, dw_tip, slope_tip, width=SIGN_WIDTH):
    """Longitudinal and transverse force on the VI, $F_l$ and $F_t$ (Eqs. 7-10).

    **Arguments:**

    - `table`: the [`ForceTable`][] (N); its [`ForceTable.signed`][] gives the drag and the
      signed lift.
    - `interp`: its prebuilt interpolant, `table.interpolator()`.
    - `U`: $U_\\infty$ (m/s).
    - `dw_tip`: $\\dot w(L,t)$ (m/s).
    - `slope_tip`: $w'(L,t)$.
    - `width`: $\\varepsilon$ of the smooth sign (rad).

    **Returns:** a dict with `F_l`, `F_t` (N), `U_r` (m/s), `alpha_r` (rad).
    """
    U_r, alpha_r = relative_flow(U, dw_tip, slope_tip)
    F_D, sF_L = table.signed(U_r, alpha_r, interp, width)
    F_l = (-F_D * U + sF_L * dw_tip) / U_r
    F_t = (-F_D * dw_tip - sF_L * U) / U_r
    return {"F_l": F_l, "F_t": F_t, "U_r": U_r, "alpha_r": alpha_r}
