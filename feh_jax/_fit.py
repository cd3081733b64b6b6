"""What calibration and diagnosis share: the parameters they may free, the optimiser's
coordinates, the simulation of one record, and the uncertainty of a fit.

**Coordinates.** Each free parameter is read by its params.json path and mapped to an
unconstrained, O(1) coordinate $x$ as its owner class declares (its [`Coefficient`][]):

- `"signed"`: value $= v_0 + s\\,x$, with $s$ the magnitude of the start $v_0$ (or the
  declared typical scale when $v_0 = 0$);
- `"log"`: value $= v_0 e^x$ (positive parameters with a positive start; a zero start falls
  back to the signed chart);
- `"softening"`: $\\beta = \\beta_{div}(1 - e^{u_0 + x})$, below static divergence for every
  $x$ (see [`feh_jax.divergence_beta`][]).

**One record.** Fixed-step Tsit5 of `SimSettings.dt` from the measured amplitude, sampled
over `transient + window` at `fs`, `throw=False` so that a failed lane reports its status.

**Uncertainty.** The Gauss-Newton covariance $(J^TJ)^{-1}$ in the free coordinates of the
whitened residuals, optionally inflated by the reduced $\\chi^2$ when the fit is worse than
the scatter, and mapped to physical values by their Jacobian $D$: $D (J^TJ)^{-1} D^T$.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._model import Harvester
from ._simulate import simulate

__all__ = ["SimSettings", "simulate_record", "resolve_free", "chart_kind", "gauss_newton_cov"]


class SimSettings(eqx.Module):
    """How a record is simulated for a fit: fixed-step Tsit5 of `dt` (s) from the measured
    amplitude, `transient` (s) discarded, then a `window` (s) sampled at `fs` (Hz).

    At the default dt = 10 ms the limit cycle's frequency and amplitude differ from a tight
    adaptive solve by 8e-6 and 6e-6 (measured on the default model).
    """

    dt: float = eqx.field(static=True, default=1e-2)
    transient: float = eqx.field(static=True, default=3.0)
    window: float = eqx.field(static=True, default=10.0)
    fs: float = eqx.field(static=True, default=50.0)

    def max_steps(self) -> int:
        # Generous headroom over the fixed step count (see the README on adjoints).
        return 2 * int(np.ceil((self.transient + self.window) / self.dt)) + 16

    def times(self):
        """`(ts, mask)`: the sample times (s) and the 0/1 mask of the compared window."""
        n = int(round((self.transient + self.window) * self.fs)) + 1
        ts = np.arange(n) / self.fs
        return jnp.asarray(ts), jnp.asarray((ts >= self.transient).astype(float))


def simulate_record(model: Harvester, table, U, w0, ts, sim: SimSettings, forward=False):
    """One record's simulation (one sample; vmap outside): `U` (m/s), `w0` start tip
    displacement (m), `ts` (s). `forward` selects forward-mode AD through the solver
    (`diffrax.ForwardMode`, for `jax.jacfwd`). **Returns:** a [`Trajectory`][]."""
    return simulate(
        model,
        table,
        U,
        ts=ts,
        w0=w0,
        adaptive=False,
        dt=sim.dt,
        throw=False,
        max_steps=sim.max_steps(),
        adjoint=diffrax.ForwardMode() if forward else None,
    )


def resolve_free(model: Harvester, keys) -> list[str]:
    """The params.json paths of `keys` (paths or bare coefficient names) in `model`.

    **Raises:** `TypeError` for a non-string; `ValueError` ("cannot calibrate ...") for an
    unknown key, a coefficient of an effect the model lacks, or a key named twice.
    """
    paths = []
    for k in keys:
        try:
            paths.append(model.resolve(k))
        except ValueError as e:
            raise ValueError(f"cannot calibrate {k!r}: {e}") from None
    if len(set(paths)) != len(paths):
        raise ValueError(f"free names a parameter twice: {list(keys)}")
    return paths


def chart_kind(model: Harvester, path: str, start: float) -> str:
    """The coordinate chart of `path` for a fit that starts at `start`: its declared
    transform, with `"log"` falling back to `"signed"` for a start that is not > 0."""
    kind = model.info(path).transform
    return "signed" if kind == "log" and not start > 0 else kind


def gauss_newton_cov(J, D, chi2=None, dof=None):
    """`(cov, std)`: the covariance $D(J^TJ)^{-1}D^T$ of the physical values and their
    standard deviations. `J` (n, p): Jacobian of the whitened residuals in the free
    coordinates; `D` (q, p): Jacobian of the q physical values in them. With `chi2` and
    `dof`, the covariance is inflated by $\\max(1, \\chi^2/\\mathrm{dof})$."""
    J = np.where(np.isfinite(J), np.asarray(J, float), 0.0)
    cov = np.linalg.pinv(J.T @ J)
    if chi2 is not None:
        cov = cov * max(1.0, float(chi2) / max(int(dof), 1))
    cov = np.asarray(D) @ cov @ np.asarray(D).T
    return cov, np.sqrt(np.maximum(np.diag(cov), 0.0))
