"""The batched-fit machinery of a diagnosis: the whitened residuals of a campaign at a
parameter vector (`CampaignResiduals`), and one batched Levenberg-Marquardt solve over
lanes (`LaneSolver`), each lane a choice of free coordinates and a start (a `Fit` back).

Lanes are padded to a fixed batch and a fixed width of the free block, so that every solve
of every stage reuses one compiled graph: the residuals and their forward-mode Jacobian in
the lane's free coordinates, `vmap`ped over lanes and records.
"""

from __future__ import annotations

import dataclasses
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._channel_fit import Signals, simulate_channels
from .._coordinates import Chart
from .._fit import SimSettings, StopRule, levenberg_marquardt, penalise_failures, simulate_records
from .._force_table import ForceTable
from .._loss import LossSettings
from .._model import Harvester
from .._progress import Progress
from .._signatures import signature

__all__ = ["CampaignResiduals", "Fit", "LaneSolver", "predict"]

# A gain below half a unit of chi^2 cannot change a decision taken at a threshold of
# several units.
_STOP = StopRule(rel_gain=1e-3, abs_gain=0.5, patience=2)


class CampaignResiduals(eqx.Module):
    """The whitened residuals of every record's signature at a parameter vector: the data,
    the full model (every candidate effect in it) and its `chart`.

    The records are speeds `U` (m/s), densities `rho_f` (kg/m^3), start amplitudes `w0` and
    reference amplitudes `a_ref` (m), tracked lines `lines` (Hz), the signature `target` and
    its `weight` (1/scatter, 0 where a feature does not count); `ts`, `mask` the simulated
    times (s) and the compared window."""

    model: Harvester
    table: ForceTable
    chart: Chart
    U: jnp.ndarray
    rho_f: jnp.ndarray
    w0: jnp.ndarray
    a_ref: jnp.ndarray
    lines: jnp.ndarray
    target: jnp.ndarray
    weight: jnp.ndarray
    ts: jnp.ndarray
    mask: jnp.ndarray
    settings: LossSettings = eqx.field(static=True)
    sim: SimSettings = eqx.field(static=True)
    # Forward-mode AD through the solver (the batched Jacobians); False for a gradient.
    forward: bool = eqx.field(static=True, default=True)
    # Fitted channels and loads (ohm, NaN: the model's) of a channel campaign: the rows of
    # `a_ref`, `lines`, `target`, `weight` are then its views (record-major, `_channel_fit`).
    channels: tuple = eqx.field(static=True, default=("w",))
    loads: jnp.ndarray | None = None

    @property
    def paths(self) -> tuple:
        return self.chart.paths

    def values(self, theta, active):
        """The (P,) physical values of the columns at `theta`."""
        return self.chart.values(self.chart.to_model(self.model, theta, self.table, active))

    def residuals(self, theta, active):
        """`(r, w)`: the flat whitened residuals and the simulated tip records; a record
        whose simulation failed has the failure residual on its compared features and a
        NaN window."""
        model = self.chart.to_model(self.model, theta, self.table, active)
        if self.channels == ("w",) and self.loads is None:
            tr = simulate_records(
                model, self.table, self.U, self.rho_f, self.w0, self.ts, self.sim, self.forward
            )
        else:  # each record's channels, one view each (the calibration's transform)
            result, sig = simulate_channels(
                model, self.table, self.U, self.rho_f, self.loads, self.w0, self.ts, self.sim,
                self.channels, forward=self.forward,
            )  # fmt: skip
            C = len(self.channels)
            tr = Signals(w=sig.reshape(-1, sig.shape[-1]), result=jnp.repeat(result, C))
        sig = functools.partial(signature, self.ts, settings=self.settings, mask=self.mask)
        s = jax.vmap(sig)(tr.w, self.lines, self.a_ref)
        r, ok = penalise_failures((s - self.target) * self.weight, tr.result, self.weight > 0)
        # A failed record has no simulated window: a status (NaN), not a number to draw.
        return r.ravel(), jnp.where(ok[:, None], tr.w, jnp.nan)


def _lane(residuals, x, theta, E, active):
    """One lane's residuals at `theta + E x`, twice: to differentiate and as they are."""
    r, w = residuals.residuals(theta + E @ x, active)
    return r, (r, w)


@eqx.filter_jit
def _evaluate(residuals, E, active, theta):
    """Residuals, their Jacobian in the free coordinates and the simulated windows, for a
    batch of lanes: `theta` (K, P), `E` (K, P, p) selecting p free coordinates."""
    jac = jax.jacfwd(functools.partial(_lane, residuals), has_aux=True)
    J, (r, w) = jax.vmap(jac, in_axes=(None, 0, 0, 0))(jnp.zeros(E.shape[2]), theta, E, active)
    return r, J, (w,)


@eqx.filter_jit
def _values(residuals, theta, E, active):
    """Physical values of all columns and their Jacobian in the free coordinates."""

    def one(th, e, act):
        f = lambda x: residuals.values(th + e @ x, act)
        return f(jnp.zeros(e.shape[1])), jax.jacfwd(f)(jnp.zeros(e.shape[1]))

    return jax.vmap(one)(theta, E, active)


@eqx.filter_jit
def predict(residuals, theta, active):
    """The (R, F) whitened residuals of one lane at `theta`."""
    r, _ = residuals.residuals(theta, active)
    return r.reshape(residuals.target.shape[0], -1)


@dataclasses.dataclass(frozen=True)
class Fit:
    """One fitted lane: the free paths `free`, coordinates `theta` (P,), `chi2`, whitened
    residuals `r` and their Jacobian `J` (n, p) in the p free coordinates, the simulated
    windows `w`, the physical values `values` (P,) of every column and their Jacobian `D`
    (P, p), the residuals `r_start` at the start, and the solver's `stop` code."""

    free: tuple
    theta: np.ndarray
    chi2: float
    r: np.ndarray
    J: np.ndarray
    w: np.ndarray
    values: np.ndarray
    D: np.ndarray
    r_start: np.ndarray
    stop: str


class LaneSolver:
    """The batched Levenberg-Marquardt solves of a diagnosis. Lanes are padded to a fixed
    batch of `k` lanes and `p_max` free coordinates, so that every solve of every stage
    reuses one compiled graph; the iterations feed one progress bar."""

    def __init__(self, residuals: CampaignResiduals, k, p_max, max_iter, bar: Progress):
        self.residuals, self.k, self.p_max = residuals, k, p_max
        self.max_iter, self.bar = max_iter, bar
        self.iterations = 0

    def batch(self, sets, fixed=None):
        """`(E, active)`: per lane, the (P, p_max) selection of its free coordinates and
        the (P,) mask of them and of its `fixed` paths (present at their values, not moved)."""
        paths = self.residuals.paths
        fixed = fixed or [()] * len(sets)
        E = np.zeros((len(sets), len(paths), self.p_max))
        act = np.zeros((len(sets), len(paths)), bool)
        for k, fr in enumerate(sets):
            for j, p in enumerate(fr):
                E[k, paths.index(p), j] = 1.0
            act[k] = [p in fr or p in fixed[k] for p in paths]
        return jnp.asarray(E), jnp.asarray(act)

    def active(self, free):
        return self.batch([free])[1][0]

    def solve(self, lanes, fixed=None) -> list:
        """Fit `lanes`, a sequence of `(free paths, start theta)`, each with the paths of
        `fixed` (per lane; None: none) present at their start values but not fitted;
        **returns** a `Fit` each."""
        fits, fixed = [], list(fixed or [()] * len(lanes))
        for c0 in range(0, len(lanes), self.k):
            chunk = list(lanes[c0 : c0 + self.k])
            pad = self.k - len(chunk)
            E, act = self.batch(
                [fr for fr, _ in chunk] + [()] * pad, fixed[c0 : c0 + self.k] + [()] * pad
            )
            th0 = np.stack([th for _, th in chunk] + [chunk[0][1]] * pad)
            base = self.iterations
            res = levenberg_marquardt(
                functools.partial(_evaluate, self.residuals, E, act),
                th0,
                E,
                self.max_iter,
                _STOP,
                lambda it, chi, b=base: self.bar.update(b + it, chi2=float(np.min(chi))),
            )
            self.iterations += res.iterations
            theta = jnp.asarray(res.theta)
            vals, D = (np.asarray(a) for a in _values(self.residuals, theta, E, act))
            fits += [_fit(res, i, fr, vals, D) for i, (fr, _) in enumerate(chunk)]
        return fits

    def close(self):
        self.bar.close("done")


def _fit(res, i, free, vals, D) -> Fit:
    """Lane `i` of a solve's result `res`, with `free` its p free paths."""
    p = len(free)
    return Fit(
        free=tuple(free),
        theta=res.theta[i].copy(),
        chi2=float(res.chi2[i]),
        r=res.r[i],
        J=res.J[i][:, :p],
        w=res.aux[0][i],
        values=vals[i],
        D=D[i][:, :p],
        r_start=res.r_start[i],
        stop=res.stop[i],
    )
