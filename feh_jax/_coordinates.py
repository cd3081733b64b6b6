"""The optimiser's coordinates of free parameters: one map, declared by [`Coefficient`][].

Calibration, diagnosis and design move a few parameters, named by their params.json paths,
in unconstrained O(1) coordinates $x$, each as the class that owns it declares (its
[`Coefficient`][]):

- `"signed"`: value $= v_0 + s\\,x$, with $s$ the magnitude of the start $v_0$, or the
  declared typical scale when $v_0 = 0$ ([`Coefficient.typical`][feh_jax.Coefficient]);
- `"log"`: value $= v_0 e^x$, for a strictly positive parameter; a start that is not > 0
  falls back to the signed chart;
- `"softening"`: $\\beta = \\beta_{div}(1 - e^{u_0 + x})$, with $\\beta_{div}$ the value at
  which the rest position loses static stability at the speed `U_div`
  ([`feh_jax.divergence_beta`][]), recomputed from the other parameters as they move, so
  that $\\beta < \\beta_{div}$ for every $x$. Near divergence $\\omega^2 \\propto
  \\beta_{div} - \\beta = \\beta_{div}e^{u_0 + x}$: $\\log f$ is nearly linear in $x$.

$x = 0$ is the start of a signed or log coordinate. The softening coordinate is $x = 0$ at
the start with `centre=True` (the offset $u_0 = \\log(1 - \\beta_0/\\beta_{div})$ is in the
chart), or $x = \\log(1 - \\beta_0/\\beta_{div})$ with `centre=False` ($u_0 = 0$: calibration
measures it from divergence, where its stopping rule's `rtol |x|` was set). A start at or
beyond divergence is moved to `BETA_START` $\\beta_{div}$, with a message: the one home of
that rule.

A [`Chart`][feh_jax._coordinates.Chart] is an equinox Module (its starts and scales are
arrays, the paths and charts static), so it rides inside a jitted problem and is
differentiable in $x$.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._coefficient import Coefficient
from ._compile import exported
from ._model import Harvester, divergence_beta

__all__ = ["BETA_START", "Chart", "chart", "chart_kind"]

BETA_START = 0.99
"""A softening start at or beyond divergence moves to this fraction of $\\beta_{div}$."""

_divergence_beta = exported(divergence_beta)  # one stored program, not eager ops


def chart_kind(model: Harvester, path: str, start: float) -> str:
    """The coordinate chart of `path` for a fit that starts at `start`: its declared
    transform, with `"log"` falling back to `"signed"` for a start that is not > 0."""
    kind = model.info(path).transform
    return "signed" if kind == "log" and not start > 0 else kind


class Chart(eqx.Module):
    """The map between the physical values of the parameters `paths` and the optimiser's
    coordinates $x$ (P,) (module docstring).

    **Fields:** `paths` (params.json paths) and `kinds` (`"signed"`, `"log"`,
    `"softening"`); `info` their [`Coefficient`][]s; `v0` (P,) the start values (SI);
    `scale` (P,) the signed charts' scales (SI); `u0` (P,) the softening offsets (0
    elsewhere); `off` (P,) the coefficients that are zero (an effect absent) where they
    are not active; `U_div` (m/s) the speed of $\\beta_{div}$ and `bdiv0` its value at the
    start (inf without a softening coordinate)."""

    v0: jnp.ndarray
    scale: jnp.ndarray
    u0: jnp.ndarray
    off: jnp.ndarray
    U_div: jnp.ndarray
    bdiv0: jnp.ndarray
    paths: tuple = eqx.field(static=True)
    kinds: tuple = eqx.field(static=True)
    info: tuple = eqx.field(static=True)

    def place(self, model: Harvester, x, active=None) -> Harvester:
        """`model` with the signed and log coordinates of `x` (P,) set; `active` (P,) bool
        marks the free ones (None: all), and an inactive `off` coefficient is zero."""
        for i, (p, kind) in enumerate(zip(self.paths, self.kinds, strict=True)):
            if kind == "softening":
                continue
            if kind == "log":
                v = self.v0[i] * jnp.exp(x[i])
            else:
                v = self.v0[i] + self.scale[i] * x[i]
            if active is not None:
                v = jnp.where(self.off[i] & ~active[i], 0.0, v)
            model = model.set(p, v)
        return model

    def soften(self, model: Harvester, table, x, active=None) -> Harvester:
        """`model` (the other coordinates placed) with the softening coordinates of `x` set,
        below the divergence of `model` on `table`; an inactive one keeps its start (zero
        when `off`)."""
        for i, kind in enumerate(self.kinds):
            if kind != "softening":
                continue
            bdiv = divergence_beta(model, table, self.U_div)
            v = bdiv * (1.0 - jnp.exp(self.u0[i] + x[i]))
            if active is not None:
                v = jnp.where(active[i], v, jnp.where(self.off[i], 0.0, self.v0[i]))
            model = model.set(self.paths[i], v)
        return model

    def to_model(self, model: Harvester, x, table=None, active=None) -> Harvester:
        """The model at coordinates `x` (P,): [`place`][feh_jax._coordinates.Chart.place],
        then [`soften`][feh_jax._coordinates.Chart.soften] on `table` (needed only with a
        softening coordinate)."""
        return self.soften(self.place(model, x, active), table, x, active)

    def values(self, model: Harvester) -> jnp.ndarray:
        """The (P,) physical values of `paths` in `model` (SI)."""
        return jnp.stack([jnp.asarray(model.get(p), float) for p in self.paths])

    def to_coordinates(self, values, bdiv=None) -> np.ndarray:
        """The inverse map on the host: the coordinates (P,) of physical `values` (P,), a
        softening value measured against `bdiv` (default: `bdiv0`, the start's). A log
        coordinate of a value <= 0 is -inf: the value is off its chart (a coefficient held
        at zero, whose coordinate the caller does not use)."""
        bdiv = float(self.bdiv0) if bdiv is None else float(bdiv)
        v0, scale, u0 = (np.asarray(a, float) for a in (self.v0, self.scale, self.u0))
        x = np.zeros(len(self.paths))
        for i, kind in enumerate(self.kinds):
            v = float(values[i])
            if kind == "softening":
                x[i] = np.log(max(1.0 - v / bdiv, 1e-6)) - u0[i]
            elif kind == "log":
                x[i] = np.log(v / v0[i]) if v / v0[i] > 0 else -np.inf
            else:
                x[i] = (v - v0[i]) / scale[i]
        return x

    @property
    def start(self) -> np.ndarray:
        """The coordinates (P,) of the start values `v0`."""
        return self.to_coordinates(np.asarray(self.v0))

    @property
    def bounds(self) -> tuple:
        """`(low, high)`, each (P,): the declared plausible ranges (SI)."""
        return tuple(np.array([c.bounds[j] for c in self.info], float) for j in (0, 1))

    def admissible(self, values) -> np.ndarray:
        """(P,) bool: each value has its declared physical sign."""
        return np.array([c.admissible(float(v)) for c, v in zip(self.info, values, strict=True)])

    def plausible(self, values) -> np.ndarray:
        """(P,) bool: each value lies within its declared bounds."""
        return np.array([c.plausible(float(v)) for c, v in zip(self.info, values, strict=True)])


def chart(
    model: Harvester,
    paths,
    table=None,
    U_div=None,
    *,
    values=None,
    off=(),
    centre: bool = True,
    log=None,
) -> Chart:
    """The [`Chart`][feh_jax._coordinates.Chart] of the parameters `paths` of `model`.

    **Arguments:** `model`; `paths` (params.json paths, resolved); `table` and `U_div`
    (m/s): the force table and speed of $\\beta_{div}$, needed only when a path is a
    softening coordinate; `values` (P,): the start values (default: the model's); `off`:
    the paths of coefficients that are zero where not active (their zero is part of the
    rest model that sets $\\beta_{div}$ at the start); `centre`: the softening start at
    $x = 0$ (module docstring); `log(message)`: told when a start is moved below divergence.

    **Returns:** the chart, its start already below divergence.

    **Raises:** `ValueError` for a non-finite start, or when the rest position is statically
    unstable even at $\\beta = 0$ (no chart below divergence exists).
    """
    paths = tuple(paths)
    v0 = np.array([float(model.get(p)) for p in paths] if values is None else values, float)
    for p, v in zip(paths, v0, strict=True):
        if not np.isfinite(v):
            raise ValueError(f"{p} = {v} cannot be fitted (give a finite start)")
    info: tuple[Coefficient, ...] = tuple(model.info(p) for p in paths)
    kinds = tuple(chart_kind(model, p, v) for p, v in zip(paths, v0, strict=True))
    scale = np.array([c.typical(v) for c, v in zip(info, v0, strict=True)])
    u0, bdiv0 = np.zeros(len(paths)), np.inf
    soft = [i for i, k in enumerate(kinds) if k == "softening"]
    if soft:
        if table is None or U_div is None:
            raise ValueError("a softening coordinate (beta) needs the force table and U_div")
        rest = model
        for p, v in zip(paths, v0, strict=True):
            rest = rest.set(p, 0.0 if p in off else v)
        bdiv0 = float(_divergence_beta(rest, table, jnp.asarray(U_div, float)))
        if not np.isfinite(bdiv0) or bdiv0 <= 0:
            raise ValueError(
                "the rest position is statically unstable even at beta = 0; "
                "cannot parametrise beta below divergence"
            )
        for i in soft:
            if v0[i] >= bdiv0:
                if log is not None:
                    log(
                        f"start beta = {v0[i]:.4g} is beyond static divergence (beta_div = "
                        f"{bdiv0:.4g} at U = {float(U_div):.3g} m/s); starting from "
                        f"{BETA_START:g} beta_div"
                    )
                v0[i] = BETA_START * bdiv0
            if centre:
                u0[i] = np.log(1.0 - v0[i] / bdiv0)
    return Chart(
        v0=jnp.asarray(v0),
        scale=jnp.asarray(scale),
        u0=jnp.asarray(u0),
        off=jnp.asarray([p in off for p in paths], bool),
        U_div=jnp.asarray(np.inf if U_div is None else float(U_div)),
        bdiv0=jnp.asarray(bdiv0),
        paths=paths,
        kinds=kinds,
        info=info,
    )
