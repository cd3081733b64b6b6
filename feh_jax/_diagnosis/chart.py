"""The coordinates of a diagnosis: the map between the parameter columns of a fit and the
physical values of the model, and back.

Every column is a params.json path with the chart its owner class declares (its
[`Coefficient`][], see `feh_jax._fit`): `"signed"` $v = v_0 + s\\,x$, `"log"`
$v = v_0 e^x$, `"softening"` $\\beta = \\beta_{div}(1 - e^{u_0 + x})$. A candidate's
coefficient (`off`) is zero, the effect absent, in a lane where it is not free. This module
is the one place of diagnosis that knows the charts.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._fit import chart_kind
from .._force_table import ForceTable
from .._model import Harvester, divergence_beta

__all__ = ["Chart", "make_chart"]


class Chart(eqx.Module):
    """The charts of the columns `paths`: their `kinds`, starts `v0` (P,) and scales
    `scale` (P,); `off` (P,) marks the candidates' coefficients; `u0` and `bdiv0` are the
    softening chart's offset and beta_div at the start, `U_div` (m/s) the speed at which
    beta_div is taken."""

    v0: jnp.ndarray
    scale: jnp.ndarray
    off: jnp.ndarray
    u0: jnp.ndarray
    bdiv0: jnp.ndarray
    U_div: jnp.ndarray
    paths: tuple = eqx.field(static=True)
    kinds: tuple = eqx.field(static=True)

    def model(self, base: Harvester, table: ForceTable, theta, active) -> Harvester:
        """`base` at coordinates `theta` (P,); `active` (P,) marks the free ones."""
        model = base
        for i, (p, kind) in enumerate(zip(self.paths, self.kinds, strict=True)):
            if kind == "softening":
                continue
            if kind == "log":
                v = self.v0[i] * jnp.exp(theta[i])
            else:
                v = self.v0[i] + self.scale[i] * theta[i]
            model = model.set(p, jnp.where(self.off[i] & ~active[i], 0.0, v))
        for i, kind in enumerate(self.kinds):
            if kind == "softening":
                # The chart beta = beta_div (1 - e^u) keeps a free beta below divergence.
                bdiv = divergence_beta(model, table, self.U_div)
                soft = bdiv * (1.0 - jnp.exp(self.u0 + theta[i]))
                rest = jnp.where(self.off[i], 0.0, self.v0[i])
                model = model.set(self.paths[i], jnp.where(active[i], soft, rest))
        return model

    def theta(self, theta, over) -> np.ndarray:
        """`theta` (host, (P,)) with the coordinates of the values `over` {path: value}."""
        th = theta.copy()
        v0, scale = np.asarray(self.v0), np.asarray(self.scale)
        u0, bdiv0 = float(self.u0), float(self.bdiv0)
        for p, v in over.items():
            i = self.paths.index(p)
            if self.kinds[i] == "softening":
                th[i] = np.log(max(1.0 - v / bdiv0, 1e-6)) - u0
            elif self.kinds[i] == "log":
                th[i] = np.log(v / v0[i])
            else:
                th[i] = (v - v0[i]) / scale[i]
        return th


def make_chart(full, quiet, table, paths, cand_paths, v0, U_div, log) -> Chart:
    """The charts of `paths` in `full` from the start values `v0` (P,). A start of beta at
    or beyond static divergence (of `quiet`, every candidate absent, at `U_div` m/s) moves
    to 0.99 beta_div."""
    v0 = np.array(v0, float)
    kinds = tuple(chart_kind(full, p, v0[i]) for i, p in enumerate(paths))
    scale = np.array([full.info(p).typical(v0[i]) for i, p in enumerate(paths)])
    ib = next((i for i, k in enumerate(kinds) if k == "softening"), None)
    u0, bdiv0 = 0.0, np.inf
    if ib is not None:
        bdiv0 = float(divergence_beta(quiet, table, U_div))
        if v0[ib] >= bdiv0:
            log(f"start beta {v0[ib]:.4g} is beyond divergence ({bdiv0:.4g}); using 0.99 beta_div")
            v0[ib] = 0.99 * bdiv0
        u0 = np.log(1.0 - v0[ib] / bdiv0)
    return Chart(
        v0=jnp.asarray(v0),
        scale=jnp.asarray(scale),
        off=jnp.asarray([p in cand_paths for p in paths]),
        u0=jnp.asarray(u0),
        bdiv0=jnp.asarray(bdiv0),
        U_div=jnp.asarray(U_div),
        paths=tuple(paths),
        kinds=kinds,
    )
