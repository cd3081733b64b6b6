"""The CFD force table $F_D(U_\\infty, \\alpha)$, $F_L(U_\\infty, \\alpha)$ (Sec. 2.1, 2.3).

The paper's CFD grid: $U_\\infty$ from 0.567 to 0.693 m/s in steps of 0.0315 m/s and $\\alpha$
from 0 to 20 deg in steps of 5 deg, 25 points. Forces are time-averaged drag and lift on the
VI at rest, in newtons. Interpolation is 2-D with interpax (C1 local cubic by default).

**Extrapolation policy.** The table is never evaluated outside its grid (interpax would
return NaN there):

- in $U$, the forces are scaled by dynamic pressure from the nearest tabulated speed,
  $F(U, \\alpha) = F(U_c, \\alpha)(U/U_c)^2$ with $U_c$ the clipped speed: quasi-steady forces
  at fixed coefficients, the Reynolds number changing little ($Re\\simeq 10^4$);
- in $\\alpha$, the value at the edge is held (beyond 20 deg the lift is saturated).

Every simulation reports the fraction of its samples that fell outside the grid, and the
largest $|\\alpha_r|$: the paper's own validity check against 20 deg.
"""

from __future__ import annotations

import csv
import io
import os
from typing import ClassVar

import equinox as eqx
import interpax
import jax
import jax.numpy as jnp
import numpy as np

from ._coefficient import Coefficient
from ._inputs import read_text
from ._jsonio import write_csv

__all__ = ["ForceTable", "PAPER_U_GRID", "PAPER_ALPHA_GRID_DEG"]

PAPER_U_GRID = 0.567 + 0.0315 * np.arange(5)
PAPER_ALPHA_GRID_DEG = 5.0 * np.arange(5)

_COLUMNS = ("U", "alpha_deg", "F_D", "F_L")
# A speed beyond this many times the table's fastest is refused (`check_speed`): its forces
# would be the edge's scaled by (U/U_max)^2 over more than two orders of magnitude.
REACH = 10.0


class ForceTable(eqx.Module):
    """Drag and lift on the VI at rest on a rectangular $(U, \\alpha)$ grid.

    **Fields:**

    - `U`: flow speeds (m/s), shape `(nU,)`, increasing.
    - `alpha`: angles of attack (rad), shape `(na,)`, increasing, starting at exactly 0.
    - `F_D`: drag (N), shape `(nU, na)`, non-negative.
    - `F_L`: lift (N), shape `(nU, na)`.
    - `method`: interpax method name (static), `"cubic"` by default.
    """

    U: jnp.ndarray
    alpha: jnp.ndarray
    F_D: jnp.ndarray
    F_L: jnp.ndarray
    method: str = eqx.field(static=True, default="cubic")
    # The physical ranges refused at load (`check`): a wrong unit or exponent, not a design.
    meta: ClassVar[dict] = {
        "U": Coefficient(limits=(1e-3, 1e3), unit="m/s"),
        "F_D": Coefficient(limits=(0.0, 1e6), unit="N"),
        "F_L": Coefficient(limits=(-1e6, 1e6), unit="N"),
    }

    def __init__(self, U, alpha, F_D, F_L, method: str = "cubic"):
        U = jnp.asarray(U, dtype=float)
        alpha = jnp.asarray(alpha, dtype=float)
        F_D = jnp.asarray(F_D, dtype=float)
        F_L = jnp.asarray(F_L, dtype=float)
        if U.ndim != 1 or alpha.ndim != 1 or U.shape[0] < 2 or alpha.shape[0] < 2:
            raise ValueError(
                f"ForceTable: U and alpha must be 1-D grids of at least 2 points, "
                f"got shapes {U.shape} and {alpha.shape}"
            )
        want = (U.shape[0], alpha.shape[0])
        if F_D.shape != want or F_L.shape != want:
            raise ValueError(
                f"ForceTable: F_D and F_L must have shape (len(U), len(alpha)) = {want}, "
                f"got {F_D.shape} and {F_L.shape}"
            )
        if not isinstance(alpha, jax.core.Tracer) and float(np.asarray(alpha)[0]) != 0.0:
            raise ValueError(
                f"ForceTable: the alpha grid must start at 0 (negative angles follow by "
                f"symmetry), got alpha_deg[0] = {float(np.rad2deg(alpha[0]))}"
            )
        self.U, self.alpha, self.F_D, self.F_L, self.method = U, alpha, F_D, F_L, method

    @property
    def alpha_deg(self):
        return jnp.rad2deg(self.alpha)

    def edges(self) -> tuple[float, float, float]:
        """The grid's edges as host floats, for checks and reports outside any trace:
        `(U_min, U_max, alpha_max)` (m/s, m/s, rad). Read from the arrays on the host:
        indexing a device array (`self.U[0]`) runs a small compiled program for each shape."""
        U, alpha = np.asarray(self.U), np.asarray(self.alpha)
        return float(U[0]), float(U[-1]), float(alpha[-1])

    def interpolator(self) -> interpax.Interpolator2D:
        """Build the interpolant once, on the grid mirrored to negative angles.

        $F_D$ is extended as an even function of $\\alpha$ and $F_L - F_L(U, 0)$ as an odd one,
        so that the cubic interpolant is C1 across $\\alpha = 0$ with no `abs` or `sgn` at all;
        the third channel carries $F_L(U, 0)$, which a symmetric VI has equal to zero.
        """
        a, FD, FL = self.alpha, self.F_D, self.F_L
        FL0 = FL[:, :1]  # the grid starts at alpha = 0 (checked at construction)
        G = FL - FL0
        alpha_full = jnp.concatenate([-a[1:][::-1], a])
        FD_full = jnp.concatenate([FD[:, 1:][:, ::-1], FD], axis=1)
        G_full = jnp.concatenate([-G[:, 1:][:, ::-1], G], axis=1)
        FL0_full = jnp.broadcast_to(FL0, FD_full.shape)
        f = jnp.stack([FD_full, G_full, FL0_full], axis=-1)
        return interpax.Interpolator2D(self.U, alpha_full, f, method=self.method, extrap=True)

    def signed(self, U, alpha, interp: interpax.Interpolator2D | None = None, width=None):
        """Drag and signed lift at a signed angle: $F_D(U, |\\alpha|)$ and
        $\\mathrm{sgn}(\\alpha)F_L(U, |\\alpha|)$ (N), following the extrapolation policy.

        The sign acts only on the lift at zero incidence, $F_L(U, 0)$, through the smooth
        $\\tanh(\\alpha/\\varepsilon)$ of width `width` (rad); it is exact elsewhere.
        """
        from ._forcing import SIGN_WIDTH, smooth_sign

        interp = self.interpolator() if interp is None else interp
        width = SIGN_WIDTH if width is None else width
        Uc = jnp.clip(U, self.U[0], self.U[-1])
        ac = jnp.clip(alpha, -self.alpha[-1], self.alpha[-1])
        out = interp(Uc, ac) * (U / Uc) ** 2
        return out[..., 0], out[..., 1] + out[..., 2] * smooth_sign(alpha, width)

    def __call__(self, U, alpha, interp: interpax.Interpolator2D | None = None):
        """Evaluate the tabulated $(F_D, F_L)$ at $U$ (m/s) and an angle $\\alpha \\ge 0$ (rad), N."""
        F_D, F_L = self.signed(U, alpha, interp)
        return F_D, F_L

    def outside(self, U, alpha):
        """True where $(U, |\\alpha|)$ lies outside the tabulated grid."""
        a = jnp.abs(alpha)
        return (U < self.U[0]) | (U > self.U[-1]) | (a > self.alpha[-1])

    # ---------------------------------------------------------------- I/O
    def check(self):
        """Raise `ValueError` for non-finite entries, negative drag or a non-increasing grid."""
        for name in ("U", "alpha", "F_D", "F_L"):
            v = np.asarray(getattr(self, name))
            if not np.all(np.isfinite(v)):
                raise ValueError(f"force table: column {name} has non-finite values")
        for name in ("U", "alpha"):
            if np.any(np.diff(np.asarray(getattr(self, name))) <= 0):
                raise ValueError(f"force table: grid {name} must be strictly increasing")
        if np.any(np.asarray(self.U) <= 0):
            raise ValueError("force table: U must be > 0")
        if np.asarray(self.alpha)[0] < 0:
            raise ValueError(
                "force table: alpha_deg must start at >= 0 (negative alpha by symmetry)"
            )
        if np.any(np.asarray(self.F_D) < 0):
            i, j = np.argwhere(np.asarray(self.F_D) < 0)[0]
            raise ValueError(
                f"force table: negative drag F_D={float(self.F_D[i, j])} at "
                f"U={float(self.U[i])}, alpha_deg={float(self.alpha_deg[j])}"
            )
        U, alpha_deg = np.asarray(self.U), np.rad2deg(np.asarray(self.alpha))
        for name, info in self.meta.items():
            v = np.asarray(getattr(self, name))
            bad = np.argwhere((v < info.limits[0]) | (v > info.limits[1]))
            if len(bad):
                k = tuple(bad[0])
                at = (
                    "" if v.ndim == 1 else f" (at U={U[k[0]]:.6g}, alpha_deg={alpha_deg[k[1]]:.6g})"
                )
                try:
                    info.check_limits(f"force table: {name}", float(v[k]))
                except ValueError as e:
                    raise ValueError(f"{e}{at}") from None
        return self

    def check_speed(self, where: str, U: float) -> float:
        """`U` (m/s), or `ValueError` naming the table's range where `U` lies more than
        `REACH` (10) times beyond its fastest speed: the extrapolated forces there
        (module docstring) are no longer a model of anything."""
        U_lo, U_hi, _ = self.edges()
        if U > REACH * U_hi:
            raise ValueError(
                f"{where}: U = {U:.6g} m/s is far outside the force table's {U_lo:.6g}-"
                f"{U_hi:.6g} m/s (more than {REACH:g} times its fastest speed, where the forces "
                f"would be extrapolated by (U/U_max)^2); a speed in cm/s or mm/s? (m/s expected) "
                "Otherwise give a table that covers U"
            )
        return U

    @classmethod
    def from_csv(cls, path, method: str = "cubic") -> ForceTable:
        """Load a table from a CSV with the columns `U,alpha_deg,F_D,F_L` (m/s, deg, N, N)."""
        path = os.fspath(path)
        reader = csv.DictReader(io.StringIO(read_text(path), newline=""))
        cols = reader.fieldnames or []
        missing = [c for c in _COLUMNS if c not in cols]
        if missing:
            raise ValueError(f"{path}: missing column(s) {missing}; expected {list(_COLUMNS)}")
        rows = []
        for k, row in enumerate(reader, start=2):
            try:
                rows.append([float(row[c]) for c in _COLUMNS])
            except (TypeError, ValueError) as e:
                raise ValueError(f"{path}, line {k}: non-numeric value ({e})") from None
        if not rows:
            raise ValueError(f"{path}: no data rows")
        data = np.array(rows)
        if not np.all(np.isfinite(data)):
            k = int(np.argwhere(~np.all(np.isfinite(data), axis=1))[0, 0]) + 2
            raise ValueError(f"{path}, line {k}: non-finite value")
        Us, As = np.unique(data[:, 0]), np.unique(data[:, 1])
        if len(Us) * len(As) != len(data):
            raise ValueError(
                f"{path}: grid is not rectangular: {len(data)} rows for {len(Us)} U values x "
                f"{len(As)} alpha values"
            )
        FD = np.full((len(Us), len(As)), np.nan)
        FL = np.full_like(FD, np.nan)
        iu, ia = np.searchsorted(Us, data[:, 0]), np.searchsorted(As, data[:, 1])
        FD[iu, ia], FL[iu, ia] = data[:, 2], data[:, 3]
        if np.isnan(FD).any():
            raise ValueError(f"{path}: grid is not rectangular (duplicate (U, alpha) rows)")
        table = cls(Us, np.deg2rad(As), FD, FL, method=method)
        try:
            table.check()
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from None
        return table

    def to_csv(self, path) -> None:
        """Write the table as CSV with the columns `U,alpha_deg,F_D,F_L`."""
        U, A = np.asarray(self.U), np.asarray(self.alpha_deg)
        FD, FL = np.asarray(self.F_D), np.asarray(self.F_L)
        rows = (
            [repr(float(U[i])), repr(round(float(A[j]), 10))]
            + [repr(float(FD[i, j])), repr(float(FL[i, j]))]
            for i in range(len(U))
            for j in range(len(A))
        )
        write_csv(path, _COLUMNS, rows)  # atomically


def corrected_table(table: ForceTable, model, dC) -> ForceTable:
    """The table plus coefficient corrections `dC` (2, nU, nα) (drag, lift; dimensionless),
    scaled by the dynamic pressure times the VI's reference area, ½ρ_f U² D·span (N per unit
    coefficient, Eq. 6); `model` gives ρ_f (kg/m³), D and span (m)."""
    qa = 0.5 * model.fluid.rho_f * table.U[:, None] ** 2 * model.vi.D * model.vi.span
    # Lift corrections vanish at alpha = 0: the VI is symmetric.
    dCL = dC[1].at[:, 0].set(0.0)
    return ForceTable(
        table.U, table.alpha, table.F_D + qa * dC[0], table.F_L + qa * dCL, method=table.method
    )
