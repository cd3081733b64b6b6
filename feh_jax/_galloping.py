"""The Parkinson-Smith square prism: a galloping force law with hysteresis, as a force table.

Parkinson & Smith (1964) fitted the quasi-steady transverse force coefficient of a square
prism as an odd polynomial of $t = \\tan\\alpha$,

$$C_{Fy} = A_1 t - A_3 t^3 + A_5 t^5 - A_7 t^7,\\quad
  (A_1, A_3, A_5, A_7) = (2.69, 168, 6270, 59900),$$

whose averaged (Krylov-Bogoliubov) amplitude equation has two stable cycles over a range of
flow speeds. [`parkinson_smith_table`][] turns it into a [`ForceTable`][] for the
harvester: with no drag, the transverse force of Eq. 10 is $F_t = -\\mathrm{sgn}(\\alpha_r)
F_L U_\\infty/U_r$, and $F_L(U_r, \\alpha) = \\tfrac12\\rho_f U_r^2 D\\,\\mathrm{span}\\,
C_{Fy}(\\tan\\alpha)\\cos\\alpha$ makes it $\\tfrac12\\rho_f U_\\infty^2 D\\,\\mathrm{span}\\,
C_{Fy}(\\tan\\alpha)$ ($U_\\infty = U_r\\cos\\alpha$), the prism's law.
"""

from __future__ import annotations

import numpy as np

from ._force_table import ForceTable

__all__ = ["PARKINSON_SMITH", "parkinson_smith_cfy", "parkinson_smith_table"]

PARKINSON_SMITH = (2.69, 168.0, 6270.0, 59900.0)


def parkinson_smith_cfy(tan_alpha, A=PARKINSON_SMITH):
    """$C_{Fy}(\\tan\\alpha)$ of the square prism (dimensionless)."""
    A1, A3, A5, A7 = A
    t = np.asarray(tan_alpha, dtype=float)
    return A1 * t - A3 * t**3 + A5 * t**5 - A7 * t**7


def parkinson_smith_table(
    U=None,
    alpha_max_deg=16.0,
    n_alpha=33,
    D=0.016,
    span=0.05,
    rho_f=1000.0,
    A=PARKINSON_SMITH,
):
    """A [`ForceTable`][] with the Parkinson-Smith law (no drag).

    **Arguments:** `U` the tabulated speeds (m/s; default 0.1 to 1.0 in 10); `alpha_max_deg`, `n_alpha` the angle
    grid (deg; the polynomial holds to about 16 deg and turns over beyond, so the edge value
    is held there); `D`, `span` the reference width and span (m); `rho_f` (kg/m^3); `A` the
    polynomial's coefficients.
    """
    U = np.linspace(0.1, 1.0, 10) if U is None else np.asarray(U, dtype=float)
    alpha = np.deg2rad(np.linspace(0.0, alpha_max_deg, n_alpha))
    q = 0.5 * rho_f * U[:, None] ** 2 * D * span
    F_L = q * parkinson_smith_cfy(np.tan(alpha), A)[None, :] * np.cos(alpha)[None, :]
    return ForceTable(U, alpha, np.zeros_like(F_L), F_L)
