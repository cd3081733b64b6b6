"""What calibration and diagnosis share: the parameters they may free, the optimiser's
coordinates, the simulation of one record, and the uncertainty of a fit.

**Coordinates.** Each free parameter is read by its params.json path and mapped to an
unconstrained, O(1) coordinate as its owner class declares (its [`Coefficient`][]), by the
one map of `feh_jax._coordinates` (a [`Chart`][feh_jax._coordinates.Chart]).

**One record.** Fixed-step Tsit5 of `SimSettings.dt` from the measured amplitude, sampled
over `transient + window` at `fs`, `throw=False` so that a failed lane reports its status;
[`simulate_records`][feh_jax._fit.simulate_records] maps it over a campaign's records.

**One failure rule.** A record whose simulation failed (solver status, or a non-finite
residual) has the residual `FAILED` = 1e3 on each compared feature
([`penalise_failures`][feh_jax._fit.penalise_failures]): finite, far beyond any fit's
(the residuals are relative errors or multiples of a scatter), and constant, so its
gradient is zero and a step into failure is refused rather than followed.

**One solver.** [`levenberg_marquardt`][feh_jax._fit.levenberg_marquardt] runs a batch of
independent least-squares lanes (every candidate of a diagnosis round, or the one problem
of a calibration) with one batched evaluation per iteration: per lane, a damped
Gauss-Newton step $(J^TJ + \\lambda\\,\\mathrm{diag}(J^TJ))\\,\\delta = -J^Tr$ in the lane's
free coordinates (a per-lane selection matrix $E$, so the parameter vector keeps one
shape), accepted when $\\chi^2$ falls ($\\lambda \\to \\lambda/3$), else $\\lambda \\to 4\\lambda$.
Each lane stops for a reason it reports as a code (`STOP`). It has converged when the
undamped Gauss-Newton step meets the Cauchy criterion of `StopRule` (`atol + rtol |x|`
per coordinate) or chi2 is below `tol`; a stall (the gain stayed below the rule's
threshold `patience` times), damping beyond `lam_max` (no step reduces $\\chi^2$), no
gradient (a failed simulation's flat penalty) and the iteration limit stop it as not
converged. The solver is a host loop around one compiled evaluation. It stays in-house on a
measurement (`benchmarks/lm_solvers.py`, both in one run): on the calibration of the
embedded record (gamma, beta, the same equal-weight residuals and coordinates, rtol = atol
= 1e-6), `optx.least_squares` with `optx.LevenbergMarquardt` and `jac="fwd"` reaches the
same point (gamma, beta equal to 3e-7) in 12-13 steps against 9-10, and its warm time was
0.91 and 1.77 times the in-house one in two runs on the shared machine: not faster, within
the noise. Only on cheap residuals (64 vmapped Rosenbrock lanes with masks) does its
compiled `while_loop` win, 9-15 times warm, the host loop's per-iteration overhead; the
fits here are simulation-bound. Moving to it would also need the per-lane stop codes
(stall, local minimum, flat penalty) and the host-side Jacobians that diagnosis reads.

**Uncertainty.** The Gauss-Newton covariance $(J^TJ)^{-1}$ in the free coordinates of the
whitened residuals, optionally inflated by the reduced $\\chi^2$ when the fit is worse than
the scatter, and mapped to physical values by their Jacobian $D$: $D (J^TJ)^{-1} D^T$.
"""

from __future__ import annotations

import dataclasses

# No `import diffrax` here but in the functions that trace with it: a process that loads
# stored programs (a warm CLI call) never needs it (README, compilation: start-up).
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._model import Harvester
from ._simulate import simulate

__all__ = [
    "SimSettings",
    "simulate_record",
    "simulate_records",
    "FAILED",
    "penalise_failures",
    "resolve_free",
    "gauss_newton_cov",
    "StopRule",
    "LMResult",
    "STOP",
    "levenberg_marquardt",
]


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


def simulate_record(
    model: Harvester,
    table,
    U,
    w0,
    ts,
    sim: SimSettings,
    forward=False,
    n=None,
    max_steps=None,
    dt=None,
):
    """One record's simulation (one sample; vmap outside): `U` (m/s), `w0` start tip
    displacement (m), `ts` (s). `forward` selects forward-mode AD through the solver
    (`diffrax.ForwardMode`, for `jax.jacfwd`). `n` is the number of real samples when `ts`
    is padded to a size bucket (`feh_jax._compile`); `max_steps` and `dt` (s, may be traced)
    override the settings'.
    **Returns:** a [`Trajectory`][]."""
    import diffrax

    return simulate(
        model,
        U=U,
        table=table,
        ts=ts,
        w0=w0,
        adaptive=False,
        dt=sim.dt if dt is None else dt,
        throw=False,
        max_steps=sim.max_steps() if max_steps is None else max_steps,
        adjoint=diffrax.ForwardMode() if forward else None,
        _n=n,
    )


def simulate_records(model: Harvester, table, U, rho_f, w0, ts, sim: SimSettings, forward=False):
    """The records of a campaign, one [`simulate_record`][feh_jax._fit.simulate_record] each
    in one `vmap`: `U` (R,) flow speeds (m/s), `rho_f` (R,) fluid densities (kg/m^3), `w0`
    (R,) start tip displacements (m), `ts` (s) the shared sample times.

    **Returns:** a batched [`Trajectory`][] (leading axis R)."""

    def one(U, rho_f, w0):
        m = model.set("fluid.rho_f", rho_f)
        return simulate_record(m, table, U, w0, ts, sim, forward)

    return jax.vmap(one)(U, rho_f, w0)


FAILED = 1e3
"""The residual, on each compared feature, of a record whose simulation failed."""


def penalise_failures(r, result, compared=None):
    """The one failure rule (module docstring): `r` (R, F) per-record residuals, `result`
    (R,) the solver statuses, `compared` (R, F) the features that count (None: all).

    **Returns:** `(r, ok)`: the residuals with each failed record's replaced by `FAILED` on
    its compared features (0 elsewhere), and the (R,) mask of records that did not fail."""
    ok = (result == 0) & jnp.all(jnp.isfinite(r), axis=1)
    fail = FAILED * (jnp.ones_like(r) if compared is None else jnp.asarray(compared, r.dtype))
    return jnp.where(ok[:, None], r, fail), ok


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


# Why a lane stopped, by code. Only the codes of `CONVERGED` mean that the stopping
# criterion was met: chi2 below `tol`, or the Cauchy criterion on the Gauss-Newton step
# ("step"). A stall (the gain stayed small), damping beyond lam_max (no step reduces chi2),
# a flat penalty and the iteration limit are failures to converge, whatever the point.
STOP = ("stalled", "tol", "step", "local_minimum", "no_gradient", "max_iter", "running")
CONVERGED = ("tol", "step")
STOP_MESSAGES = {
    "stalled": "not converged: the gain stalled before the Gauss-Newton step met rtol/atol",
    "tol": "converged (chi2 below tol)",
    "step": "converged (the Gauss-Newton step is below atol + rtol |x|)",
    "local_minimum": "not converged: no step reduces the loss (damping beyond its limit)",
    "no_gradient": "not converged: no gradient (a failed simulation's flat penalty)",
    "max_iter": "not converged: max_iter reached",
    "running": "not started",
}


@dataclasses.dataclass(frozen=True)
class StopRule:
    """When a lane stops.

    **Converged** (optimistix-style Cauchy termination, on the step the local linear
    model predicts): at an accepted point, the undamped Gauss-Newton step
    $\\delta = -(J^TJ)^+J^Tr$ is below `atol + rtol |x|` in every free coordinate (the
    coordinates are O(1) charts, see the module docstring), so the minimum lies within
    that distance; or chi2 is below `tol`.

    **Not converged:** an accepted step whose gain is below both `rel_gain` x chi2 and
    `abs_gain` counts as a stall (a rejected step with the damping above `lam_stall` too),
    and `patience` stalls in a row stop the lane; damping above `lam_max`; a failed
    simulation's flat penalty; the iteration limit."""

    rel_gain: float = 1e-3
    abs_gain: float = 0.0
    patience: int = 2
    tol: float = 0.0
    lam_stall: float = 1e3
    lam_max: float = 1e4
    rtol: float = 1e-6
    atol: float = 1e-6


def _gauss_newton_met(J, r, x, rule: StopRule) -> bool:
    """The Cauchy criterion of `StopRule` at one lane's point: `J` (n, p), `r` (n,), `x`
    (p,) the lane's free coordinates."""
    if not np.any(J):
        return False
    delta = np.linalg.lstsq(J, -r, rcond=None)[0]
    return bool(np.all(np.abs(delta) <= rule.atol + rule.rtol * np.abs(x)))


@dataclasses.dataclass
class LMResult:
    """Per lane: `theta` (K, P), `chi2` (K,), residuals `r` (K, n) and Jacobian `J` (K, n, p)
    at the returned points, `aux` (the evaluation's extra per-lane arrays there), `r_start`
    (residuals at the start), `history` (chi2 of each accepted point, per lane), `stop`
    (a code of `STOP` per lane); `iterations` (batched evaluations after the first)."""

    theta: np.ndarray
    chi2: np.ndarray
    r: np.ndarray
    J: np.ndarray
    aux: tuple
    r_start: np.ndarray
    history: list
    stop: list
    iterations: int

    def converged(self, k: int = 0) -> bool:
        return self.stop[k] in CONVERGED

    def message(self, k: int = 0) -> str:
        return STOP_MESSAGES[self.stop[k]]


def levenberg_marquardt(evaluate, theta, E, max_iter: int, rule: StopRule, on_iter=None):
    """Levenberg-Marquardt on a batch of K independent lanes (see the module docstring).

    **Arguments:** `evaluate(theta)` maps `theta` (K, P) to `(r (K, n), J (K, n, p), aux)`,
    `J` the Jacobian in each lane's p free coordinates and `aux` a tuple of (K, ...) arrays
    kept at the accepted points; `E` (K, P, p) maps the free coordinates to `theta`;
    `rule` a [`StopRule`][]; `on_iter(it, chi2)` is called after each iteration.

    **Returns:** an [`LMResult`][].
    """

    def ev(th):
        r, J, aux = evaluate(th)
        J = np.asarray(J, float)
        return np.array(r, float), np.where(np.isfinite(J), J, 0.0), [np.array(a) for a in aux]

    theta = np.array(theta, dtype=float)
    E = np.asarray(E, float)
    r, J, aux = ev(theta)
    r_start = r.copy()
    chi = np.sum(r**2, axis=1)
    K = theta.shape[0]
    lam = np.full(K, 1e-3)
    stall = np.zeros(K, int)
    stop = ["running"] * K
    # The lane's free coordinates (least-squares through its selection matrix).
    free = lambda k: np.linalg.lstsq(E[k], theta[k], rcond=None)[0] if np.any(E[k]) else 0.0
    for k in range(K):
        if not np.any(E[k]) or not np.any(J[k]):
            stop[k] = "no_gradient"
        elif chi[k] < rule.tol:
            stop[k] = "tol"
        elif _gauss_newton_met(J[k], r[k], free(k), rule):
            stop[k] = "step"
    history = [[float(c)] for c in chi]
    it = 0
    for it in range(1, max_iter + 1):
        live = [k for k in range(K) if stop[k] == "running"]
        if not live:
            it -= 1
            break
        steps = np.zeros((K, E.shape[2]))
        for k in live:
            H = J[k].T @ J[k]
            g = J[k].T @ r[k]
            A = H + lam[k] * np.diag(np.diag(H)) + 1e-12 * np.eye(len(g))
            steps[k] = np.linalg.lstsq(A, -g, rcond=None)[0]
        cand = theta + np.einsum("kpq,kq->kp", E, steps)
        rc, Jc, auxc = ev(cand)
        chic = np.sum(rc**2, axis=1)
        for k in live:
            if np.isfinite(chic[k]) and chic[k] < chi[k]:
                gain = chi[k] - chic[k]
                theta[k], r[k], J[k], chi[k] = cand[k], rc[k], Jc[k], chic[k]
                for a, ac in zip(aux, auxc, strict=True):
                    a[k] = ac[k]
                history[k].append(float(chi[k]))
                lam[k] = max(lam[k] / 3.0, 1e-9)
                stall[k] = stall[k] + 1 if gain < max(rule.rel_gain * chi[k], rule.abs_gain) else 0
                if chi[k] < rule.tol:
                    stop[k] = "tol"
                elif _gauss_newton_met(J[k], r[k], free(k), rule):
                    stop[k] = "step"
                elif stall[k] >= rule.patience:
                    stop[k] = "stalled"
            else:
                lam[k] *= 4.0
                stall[k] += lam[k] > rule.lam_stall
                if lam[k] > rule.lam_max:
                    stop[k] = "local_minimum"
                elif stall[k] >= rule.patience:
                    stop[k] = "stalled"
        if on_iter is not None:
            on_iter(it, chi)
    stop = ["max_iter" if s == "running" else s for s in stop]
    return LMResult(theta, chi, r, J, tuple(aux), r_start, history, stop, it)


@jax.custom_vjp
def finite_cotangents(x):
    """The identity whose gradient zeroes non-finite cotangents: a failed simulation's
    cotangents are NaN, and zeroing them lets the optimiser see a flat, high penalty instead
    of poisoning its state."""
    return x


def _finite_fwd(x):
    return x, None


def _finite_bwd(_, g):
    return (jax.tree.map(lambda v: jnp.where(jnp.isfinite(v), v, 0.0), g),)


finite_cotangents.defvjp(_finite_fwd, _finite_bwd)
