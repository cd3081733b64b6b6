"""Calibration by gradient descent through the spectral loss (Sec. 3.1, generalised).

`calibrate(model, campaign, free=[...])` fits any subset of the parameters to all records of
a campaign at once: the records are simulated in one `vmap` over their flow speeds (and
fluid densities), and the losses of [`feh_jax.spectral_loss`][] are summed.

**Parameter transforms.** The optimiser works on unconstrained, O(1) coordinates, as each
parameter's owner class declares it (its [`Coefficient`][]; see `feh_jax._fit`):

- positive parameters with a positive start (`m`, `St`) through their logarithm;
- signed ones (`gamma`, `k3`, `F_0`, `zeta_s`, `m_a`, `c_q`, `F_v`, any user coefficient)
  scaled by the start's magnitude or a typical one;
- `beta` through the *softening coordinate* $u$, with $\\beta = \\beta_{div}(1 - e^u)$.
  $\\beta_{div}$ is the value at which the rest position loses its static stability (from
  the Jacobian of the vector field at rest, at the campaign's largest $U$, recomputed as
  the other parameters move). Then $\\beta < \\beta_{div}$ for every $u$: the optimiser cannot
  step into divergence. Near divergence the linear frequency obeys
  $\\omega^2 \\propto \\beta_{div} - \\beta = \\beta_{div}e^u$, so $\\log f$ is nearly linear in
  $u$: this removes the bad conditioning of $f$ in $\\beta$. A start beyond divergence is
  moved to $0.99\\,\\beta_{div}$ with a message.
- force-table corrections (`table`) as a smooth correction field of the force coefficients
  $\\Delta C_D$, $\\Delta C_L$ on the $(U, \\alpha)$ grid (lift corrections vanish at
  $\\alpha = 0$, by symmetry), with a regulariser on their second differences and size.

**Weights.** The Gauss-Newton fit runs in two stages: equal weights find the basin, then
the frequency, amplitude and offset residuals of each record are weighted by the inverse
of their standard deviations ([`feh_jax._loss.noise_weights`][]), so that the optimum is
the weighted least-squares one that the adequacy test checks. The targets are the
features of windows of the simulation's length (`make_target(..., window=sim.window)`).

**Failure.** A simulation that fails (solver status, or a non-finite loss) gives a finite
penalty with a zero gradient, so a line search backs off; it never produces NaN.

**Uncertainty.** At the optimum, the Gauss-Newton approximation of the covariance,
$(J^TJ)^{-1}$, with $J$ the Jacobian of the per-record frequency and amplitude residuals
divided by their Cramer-Rao standard deviations for the record's noise (raised to the
scatter of the window mean where larger).
"""

from __future__ import annotations

import dataclasses
import json
import time

import equinox as eqx
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np

from ._adequacy import adequacy, shrunk_scatter
from ._compile import exported
from ._coordinates import Chart
from ._coordinates import chart as make_chart
from ._data import Campaign, Record, as_campaign
from ._fit import (
    FAILED,
    SimSettings,
    StopRule,
    gauss_newton_cov,
    levenberg_marquardt,
    penalise_failures,
    resolve_free,
    simulate_records,
)
from ._force_table import ForceTable
from ._jsonio import write_json
from ._loss import (
    LossSettings,
    make_target,
    noise_weights,
    spectral_features,
    spectral_residuals,
    stack_targets,
)
from ._model import Harvester
from ._params import model_from_dict, model_to_dict
from ._progress import Progress
from ._spectra import dominant_harmonic

__all__ = ["CalibrationResult", "calibrate"]

# A loss at or above PENALTY is a failed simulation (one failed record of R costs
# 3 FAILED^2 / R, see feh_jax._fit) or a non-finite one.
PENALTY = 1e4


@dataclasses.dataclass
class CalibrationResult:
    """What [`calibrate`][] found. Saves to and loads from JSON.

    **Fields:** `parameters` {name: value} (SI); `uncertainty` {name: std};
    `correlation` (names, matrix); `loss_initial`, `loss_final`; `history` (loss per
    iteration); `records` (per record: `U`, `frequency_measured_Hz`, `frequency_model_Hz`,
    `amplitude_measured_m`, `amplitude_model_m`, and the relative errors); `wall_time_s`;
    `iterations`; `converged` (the optimiser met its stopping criterion; a local minimum,
    a flat penalty or the iteration limit give False); `message` (why it stopped, and the
    adequacy verdict); `params` (the fitted params.json dict); `table` (the fitted table
    as {U, alpha_deg, F_D, F_L} lists, when corrected); `adequacy` (the goodness-of-fit
    test of each record's log frequency and log amplitude against their scatter between
    windows: `chi2`, `dof`, `p_value`, `explained`, `unexplained`, `verdict`, see
    [`feh_jax.adequacy`][]; None when a record holds fewer than two windows);
    `uncertainty_inflation` (the factor $\\sqrt{\\max(1, \\chi^2/\\nu)}$ already applied to
    `uncertainty`); `unidentifiable` (parameters the data do not determine, from a
    degenerate Jacobian: their uncertainty is infinite); `warnings`
    (validity warnings, written by the CLI).
    """

    parameters: dict
    uncertainty: dict
    correlation: dict
    loss_initial: float
    loss_final: float
    history: list
    records: list
    wall_time_s: float
    iterations: int
    converged: bool
    message: str
    params: dict
    table: dict | None = None
    adequacy: dict | None = None
    uncertainty_inflation: float = 1.0
    unidentifiable: list = dataclasses.field(default_factory=list)
    warnings: list = dataclasses.field(default_factory=list)

    @property
    def model(self) -> Harvester:
        return model_from_dict(self.params, source="calibration result")

    def force_table(self, fallback: ForceTable | None = None) -> ForceTable | None:
        if self.table is None:
            return fallback
        t = self.table
        return ForceTable(
            np.array(t["U"]),
            np.deg2rad(np.array(t["alpha_deg"])),
            np.array(t["F_D"]),
            np.array(t["F_L"]),
        )

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def save(self, path) -> None:
        """Write the result as strict JSON: an infinite or undetermined value is `null`."""
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path) -> CalibrationResult:
        with open(path) as fh:
            d = json.load(fh)
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"{path}: not a calibration.json, unknown keys {sorted(unknown)}")
        # Strict JSON writes inf and NaN as null: an unidentifiable parameter's uncertainty
        # is infinite, any other null one undetermined.
        bad = set(d.get("unidentifiable", ()))
        d["uncertainty"] = {
            k: (np.inf if k in bad else np.nan) if v is None else v
            for k, v in d.get("uncertainty", {}).items()
        }
        return cls(**d)


def _q_area(model: Harvester, table: ForceTable):
    """Dynamic pressure times reference area on the table grid (N per unit coefficient)."""
    return 0.5 * model.fluid.rho_f * table.U[:, None] ** 2 * model.vi.D * model.vi.span


def _corrected_table(table, model, dC):
    qa = _q_area(model, table)
    # Lift corrections vanish at alpha = 0: the VI is symmetric.
    dCL = dC[1].at[:, 0].set(0.0)
    return ForceTable(
        table.U, table.alpha, table.F_D + qa * dC[0], table.F_L + qa * dCL, method=table.method
    )


@jax.custom_vjp
def _sanitize(x):
    return x


def _sanitize_fwd(x):
    return x, None


def _sanitize_bwd(_, g):
    # A failed simulation's cotangents are NaN; zero them so the optimiser sees a flat,
    # high penalty instead of poisoning its state.
    return (jax.tree.map(lambda v: jnp.where(jnp.isfinite(v), v, 0.0), g),)


_sanitize.defvjp(_sanitize_fwd, _sanitize_bwd)


class _Problem(eqx.Module):
    """The calibration objective as a pytree: everything the jitted loss needs.

    `free` names the coordinates (the keys of `theta`); `chart` maps the scalar ones (in
    the order of `free`, `table` aside) to the model (see `feh_jax._coordinates`);
    `table_scale` is the scale of the force-table corrections."""

    model: Harvester
    table: ForceTable
    U: jnp.ndarray
    rho_f: jnp.ndarray
    w0: jnp.ndarray
    targets: object
    ts: jnp.ndarray
    mask: jnp.ndarray
    chart: Chart
    settings: LossSettings = eqx.field(static=True)
    sim: SimSettings = eqx.field(static=True)
    free: tuple = eqx.field(static=True)
    table_reg: tuple = eqx.field(static=True)
    forward: bool = eqx.field(static=True, default=False)
    weights: jnp.ndarray | None = None  # (R, 3) of `noise_weights`; None: all 1
    table_scale: float = eqx.field(static=True, default=0.1)

    def scalars(self):
        return [k for k in self.free if k != "table"]

    def physical(self, theta):
        """Map the optimiser's coordinates to the (model, table)."""
        x = jnp.stack([theta[k] for k in self.scalars()]) if self.scalars() else None
        model = self.model if x is None else self.chart.place(self.model, x)
        table = self.table
        if "table" in self.free:
            table = _corrected_table(table, model, theta["table"] * self.table_scale)
        if x is not None:
            model = self.chart.soften(model, table, x)
        return model, table

    def features(self, model, table):
        traj = simulate_records(
            model, table, self.U, self.rho_f, self.w0, self.ts, self.sim, self.forward
        )
        feats = jax.vmap(lambda w: spectral_features(self.ts, w, self.settings, mask=self.mask))(
            traj.w
        )
        return feats, traj

    def outputs(self, theta):
        """`(r, fr, w)`: the weighted residuals (the loss is their sum of squares), the
        frequency and amplitude residuals over their Cramer-Rao deviations (for the
        covariance), and the simulated records."""
        if not self.forward:  # reverse mode: NaN cotangents of failed lanes are zeroed
            theta = _sanitize(theta)
        model, table = self.physical(theta)
        feats, traj = self.features(model, table)
        t = self.targets
        fr = jnp.stack(
            [
                (feats["mean_freq"] - t.mean_freq) / t.sigma_f,
                (feats["amplitude"] - t.amplitude) / t.sigma_a,
            ],
            axis=1,
        ).ravel()
        wts = jnp.ones((self.U.shape[0], 3)) if self.weights is None else self.weights
        r = jax.vmap(lambda f, t, wt: spectral_residuals(f, t, self.settings, wt))(
            feats, self.targets, wts
        )
        r = penalise_failures(r, traj.result)[0] / jnp.sqrt(r.shape[0])
        r = r.ravel()
        if "table" in self.free:
            dC = theta["table"] * self.table_scale
            smooth, ridge = self.table_reg
            d2u = dC[:, 2:, :] - 2 * dC[:, 1:-1, :] + dC[:, :-2, :]
            d2a = dC[:, :, 2:] - 2 * dC[:, :, 1:-1] + dC[:, :, :-2]
            r = jnp.concatenate(
                [
                    r,
                    jnp.sqrt(smooth) * d2u.ravel(),
                    jnp.sqrt(smooth) * d2a.ravel(),
                    jnp.sqrt(ridge) * dC.ravel(),
                ]
            )
        return r, fr, traj.w

    def residuals(self, theta):
        return self.outputs(theta)[0]

    def loss(self, theta):
        total = jnp.sum(self.residuals(theta) ** 2)
        return jnp.where(jnp.isfinite(total), total, PENALTY)


# Module-level jitted functions: repeated calibrations of the same shapes compile once.
# One forward-mode pass gives the residuals, their Jacobian, the covariance rows and the
# simulated records, so a Gauss-Newton calibration compiles a single solver graph.
@exported
def _eval(prob, x, unravel):
    def f(y):
        r, fr, w = prob.outputs(unravel(y))
        return jnp.concatenate([r, fr]), (r, fr, w)

    J, aux = jax.jacfwd(f, has_aux=True)(x)
    return (J,) + aux


@exported
def _loss(prob, theta):
    return prob.loss(theta)


@exported
def _physical_jac(prob, x, unravel):
    """d(physical scalar parameters)/d(optimiser coordinates); beta_div couples them."""

    def phys(y):
        model, _ = prob.physical(unravel(y))
        return prob.chart.values(model)

    return jax.jacfwd(phys)(x)


def _levenberg_marquardt(problem, theta, max_iter, rule, bar):
    """Levenberg-Marquardt on the residual vector (the shared solver of `feh_jax._fit`, one
    lane), Jacobians by forward-mode AD.

    **Returns:** `(theta, LMResult)`; the result's `aux` holds the covariance rows'
    Jacobian and the records simulated at the returned point."""
    flat, unravel = jax.flatten_util.ravel_pytree(theta)

    def evaluate(x):
        J, r, fr, w = _eval(problem, jnp.asarray(x[0]), unravel)
        J, n = np.asarray(J), r.shape[0]
        return (
            np.asarray(r)[None],
            J[None, :n],
            (J[None, n:], np.asarray(w)[None], np.asarray(fr)[None]),
        )

    res = levenberg_marquardt(
        evaluate,
        np.asarray(flat)[None],
        np.eye(flat.shape[0])[None],
        max_iter,
        rule,
        lambda k, chi: bar.update(k, loss=float(chi[0])),
    )
    return unravel(jnp.asarray(res.theta[0])), res


def _make_optimizer(optimizer, learning_rate):
    # optax only for the first-order options: its import is 0.1-0.2 s of every CLI call.
    import optax

    if isinstance(optimizer, optax.GradientTransformation):
        return optimizer, False
    if optimizer == "adam":
        return optax.adam(learning_rate), False
    if optimizer == "lbfgs":
        return optax.lbfgs(), True
    raise ValueError(
        f"optimizer must be 'gauss-newton', 'adam', 'lbfgs' or an optax transformation, "
        f"got {optimizer!r}"
    )


def calibrate(
    model: Harvester,
    campaign: Campaign | Record,
    table: ForceTable | None = None,
    *,
    free=("gamma", "beta"),
    settings: LossSettings | None = None,
    sim: SimSettings | None = None,
    optimizer="gauss-newton",
    learning_rate=0.05,
    max_iter: int = 100,
    tol: float = 1e-12,
    patience: int = 10,
    table_reg=(1e-2, 1e-4),
    uncertainty: bool = True,
    progress: bool = True,
    log=None,
) -> CalibrationResult:
    """Fit the parameters named in `free` to every record of `campaign`.

    **Arguments:**

    - `model`: the starting [`Harvester`][]; its values are the starts.
    - `campaign`: a [`Campaign`][] (or one [`Record`][]).
    - `table`: the [`ForceTable`][] (default: the embedded one).
    - `free`: parameters by params.json path (`vi.m`, `effects.cubic_stiffness.k3`) or by
      a coefficient's bare name when it is unique in the model (`gamma`, `beta`, `m`, `k3`,
      a user effect's coefficient), and/or `table` for force-table corrections. Effect
      coefficients need the effect in the model.
    - `settings`, `sim`: [`LossSettings`][] and [`SimSettings`][].
    - `optimizer`: `"gauss-newton"` (default: Levenberg-Marquardt on the residuals, with
      forward-mode Jacobians, the second-order option), `"lbfgs"` (optax, zoom line search),
      `"adam"`, or any optax `GradientTransformation`.
    - `max_iter`, `tol`, `patience`: stop after `max_iter` steps (not converged), when the
      loss falls below `tol` or (Gauss-Newton) the Gauss-Newton step is below 1e-6 in every
      coordinate (converged, see [`feh_jax._fit.StopRule`][]), or when it has not improved
      by 2e-2 (Gauss-Newton) or 1e-3 (optax) for `patience` steps (a stall: not converged).
    - `table_reg`: `(smooth, ridge)` weights of the correction-field regulariser.
    - `uncertainty`: compute the Gauss-Newton covariance of the scalar parameters.
    - `progress`: show a progress bar on stderr.

    **Returns:** a [`CalibrationResult`][].
    """
    from ._defaults import model_table

    t_start = time.perf_counter()
    log = log or (lambda s: None)
    table = model_table("calibrate", model, table)
    campaign = as_campaign("calibrate", campaign)
    free = (free,) if isinstance(free, str) else tuple(free)
    if not free:
        raise ValueError("free must name at least one parameter")
    if len(set(free)) != len(free):
        raise ValueError(f"free names a parameter twice: {free}")
    found = dict(
        zip(
            [k for k in free if k != "table"],
            resolve_free(model, [k for k in free if k != "table"]),
            strict=True,
        )
    )
    settings = LossSettings() if settings is None else settings
    sim = SimSettings() if sim is None else sim

    # The targets are the features of windows of the simulation's length, so that both
    # sides carry the same leakage (the adequacy test compares the same windows).
    targets = [make_target(r, settings, window=sim.window) for r in campaign.records]
    ts, mask = sim.times()
    U = jnp.asarray([r.U for r in campaign.records])
    rho = jnp.asarray(
        [float(model.fluid.rho_f) if r.rho_f is None else r.rho_f for r in campaign.records]
    )
    w0 = jnp.asarray([float(t.amplitude) for t in targets])

    messages = []

    def note(msg):
        messages.append(msg)
        log(msg)

    scalar = [k for k in free if k != "table"]
    # Calibration measures the softening coordinate from divergence (centre=False): its
    # stopping rule's rtol |x| was set on that coordinate.
    chart = make_chart(model, [found[k] for k in scalar], table, jnp.max(U), centre=False, log=note)
    start = chart.start
    theta = {k: jnp.asarray(start[i]) for i, k in enumerate(scalar)}
    if "table" in free:
        theta["table"] = jnp.zeros((2, table.U.shape[0], table.alpha.shape[0]))
    soft = [k for k, kind in zip(scalar, chart.kinds, strict=True) if kind == "softening"]
    problem = _Problem(
        model=model,
        table=table,
        U=U,
        rho_f=rho,
        w0=w0,
        targets=stack_targets(targets),
        ts=ts,
        mask=mask,
        chart=chart,
        settings=settings,
        sim=sim,
        free=free,
        table_reg=tuple(table_reg),
        forward=optimizer == "gauss-newton",
        weights=jnp.ones((len(targets), 3)),
    )

    _, unravel = jax.flatten_util.ravel_pytree(theta)
    if optimizer == "gauss-newton":
        # The same compiled pass as the Levenberg-Marquardt steps (no second compile).
        loss_fn = lambda prob, th: float(
            np.sum(np.asarray(_eval(prob, jax.flatten_util.ravel_pytree(th)[0], unravel)[1]) ** 2)
        )
    else:
        loss_fn = _loss
    loss0 = float(loss_fn(problem, theta))
    # A start whose simulation escapes (no bounded oscillation: typical just below static
    # divergence) has no gradient; back beta off, doubling its margin to divergence.
    tries = 0
    while loss0 >= PENALTY and soft and tries < 8:
        theta = dict(theta, **{soft[0]: theta[soft[0]] + np.log(2.0)})
        loss0 = float(loss_fn(problem, theta))
        tries += 1
    if tries:
        b_now = float(problem.physical(theta)[0].get(found[soft[0]]))
        msg = (
            f"the start gave no bounded oscillation (the tip escaped); beta backed off "
            f"{tries} time(s) to {b_now:.4g}"
        )
        note(msg)
    if loss0 >= PENALTY:
        raise ValueError(
            "the starting model gives no bounded oscillation for at least one record "
            "(solver failure or escape); start closer to the data"
            + ("" if soft else ", or free beta")
        )
    theta_start = theta
    bar = Progress(max_iter, "calibrate", enabled=progress)
    if optimizer == "gauss-newton":
        # Two stages: equal weights find the basin (with the noise weights, 2e-3 on an
        # amplitude, a start 30 % off in gamma follows the frequencies into gamma < 0),
        # then the noise weights move to the weighted least-squares optimum, the one the
        # adequacy test checks (a few steps; the same compiled evaluation).
        # The basin needs no tight criterion; the reported stage is converged when its
        # Gauss-Newton step is below 1e-6 of the O(1) coordinates (far below their
        # uncertainty), and `patience` steps without a 2 % gain are a stall, not convergence.
        basin = StopRule(rel_gain=2e-2, patience=2, tol=tol, rtol=1e-3, atol=1e-3)
        theta, lm1 = _levenberg_marquardt(problem, theta, max_iter, basin, bar)
        problem = dataclasses.replace(problem, weights=jnp.asarray(noise_weights(targets)))
        rule = StopRule(rel_gain=2e-2, patience=patience, tol=tol)
        theta, lm = _levenberg_marquardt(
            problem, theta, max(max_iter - lm1.iterations, 1), rule, bar
        )
        loss0 = float(loss_fn(problem, theta_start))  # in the weights of the result
        history = [loss0] + lm.history[0]
        k, message = lm1.iterations + lm.iterations, lm.message()
        Jfr, w_fit, fr_fit = lm.aux[0][0], lm.aux[1][0], lm.aux[2][0]
        best = history[-1]
        converged = lm.converged()
    else:
        import optax

        opt, is_lbfgs = _make_optimizer(optimizer, learning_rate)

        @eqx.filter_jit
        def step(prob, opt, theta, state):
            if is_lbfgs:
                value, grad = optax.value_and_grad_from_state(prob.loss)(theta, state=state)
                updates, state = opt.update(
                    grad, state, theta, value=value, grad=grad, value_fn=prob.loss
                )
            else:
                value, grad = jax.value_and_grad(prob.loss)(theta)
                updates, state = opt.update(grad, state, theta)
            return optax.apply_updates(theta, updates), state

        state = opt.init(theta)
        history = [loss0]
        best, best_theta, stall = loss0, theta, 0
        converged, message = False, "max_iter reached"
        k = 0
        for k in range(1, max_iter + 1):
            new_theta, new_state = step(problem, opt, theta, state)
            value = float(loss_fn(problem, new_theta))
            if not np.isfinite(value) or value >= PENALTY:
                message = "a step failed (solver or non-finite loss); kept the best point"
                if optimizer != "adam":  # a user's transformation is never swapped for Adam
                    break
                learning_rate *= 0.5
                opt, _ = _make_optimizer("adam", learning_rate)
                state, theta = opt.init(best_theta), best_theta
                continue
            theta, state = new_theta, new_state
            history.append(value)
            bar.update(k, loss=value)
            stall = 0 if value < best * (1 - 1e-3) else stall + 1
            if value < best:
                best, best_theta = value, theta
            if value < tol:
                converged, message = True, f"loss below tol = {tol:g}"
                break
            if stall >= patience:
                # A stall is not a met criterion (first-order steps stall short of a minimum).
                message = f"not converged: no relative improvement above 1e-3 for {patience} steps"
                break
        theta = best_theta
        fwd = dataclasses.replace(problem, forward=True)
        J, r_, fr_fit, w_fit = _eval(fwd, jax.flatten_util.ravel_pytree(theta)[0], unravel)
        Jfr = np.asarray(J)[len(r_) :]
    bar.close(message)
    model_fit, table_fit = problem.physical(theta)
    flat_fit = jax.flatten_util.ravel_pytree(theta)[0]

    # Per-record frequencies and amplitudes of the fitted model, by harmonic fit.
    w_fit = np.asarray(w_fit)
    ts_np, mask_np = np.asarray(ts), np.asarray(mask) > 0
    records = []
    for i, r in enumerate(campaign.records):
        hm = r.harmonic()
        w = w_fit[i]
        if np.all(np.isfinite(w)) and np.std(w[mask_np]) > 0:
            hs = dominant_harmonic(ts_np[mask_np], w[mask_np])
        else:
            hs = {"frequency_Hz": float("nan"), "amplitude_m": float("nan")}
        records.append(
            {
                "name": r.name,
                "U": r.U,
                "frequency_measured_Hz": hm["frequency_Hz"],
                "frequency_model_Hz": hs["frequency_Hz"],
                "amplitude_measured_m": hm["amplitude_m"],
                "amplitude_model_m": hs["amplitude_m"],
                "frequency_error": abs(hs["frequency_Hz"] / hm["frequency_Hz"] - 1),
                "amplitude_error": abs(hs["amplitude_m"] / hm["amplitude_m"] - 1),
            }
        )

    params = {k: float(model_fit.get(found[k])) for k in scalar}
    n_fit = int(flat_fit.shape[0])
    fit_test = _adequacy(campaign, w_fit, ts_np, mask, sim, settings, n_fit)
    if fit_test is None:
        messages.append(
            f"the fit cannot be tested: a record is shorter than two windows of {sim.window:g} s"
        )
    if not converged:
        message += "; the parameters are not a converged fit"
    unc, corr = {k: float("nan") for k in scalar}, {"names": scalar, "matrix": None}
    unident = []
    if uncertainty and scalar:
        # Covariance in the optimiser's coordinates, mapped to the physical parameters.
        idx = unravel(jnp.arange(flat_fit.shape[0], dtype=float))
        cols = [int(idx[k]) for k in scalar]
        Jt = np.where(np.isfinite(Jfr), Jfr, 0.0)[:, cols]
        D = np.asarray(_physical_jac(problem, flat_fit, unravel))[:, cols]
        try:
            cov, std = gauss_newton_cov(Jt, D)
            with np.errstate(invalid="ignore", divide="ignore"):
                corr["matrix"] = (cov / np.outer(std, std)).tolist()
            scale = [max(abs(params[k]), model.info(found[k]).typical(params[k])) for k in scalar]
            unident = [k for k in unidentifiable(Jt, D, scalar) if k in scalar] + [
                k for k, s, sc in zip(scalar, std, scale, strict=True) if s < 1e-10 * sc
            ]
            unident = list(dict.fromkeys(unident))
            # Never below what the data support: inflated by sqrt(reduced chi2).
            if fit_test is not None and np.isfinite(fit_test.inflation):
                std = std * fit_test.inflation
            unc = {
                k: (float("inf") if k in unident else float(s))
                for k, s in zip(scalar, std, strict=True)
            }
        except np.linalg.LinAlgError:
            unident = list(scalar)
            unc = {k: float("inf") for k in scalar}
        if unident:
            messages.append(
                f"not identifiable from these data (degenerate Jacobian): {', '.join(unident)}; "
                "their uncertainty is reported as infinite"
            )
    if fit_test is not None and not fit_test.explained:
        messages.append(
            fit_test.verdict
            + (
                f"; uncertainties inflated by sqrt(reduced chi2) = {fit_test.inflation:.3g}"
                if np.isfinite(fit_test.inflation)
                else "; the uncertainties are not meaningful (nothing left to test them on)"
            )
        )

    table_out = None
    if "table" in free:
        table_out = {
            "U": np.asarray(table_fit.U).tolist(),
            "alpha_deg": np.asarray(table_fit.alpha_deg).round(10).tolist(),
            "F_D": np.asarray(table_fit.F_D).tolist(),
            "F_L": np.asarray(table_fit.F_L).tolist(),
        }
    return CalibrationResult(
        parameters=params,
        uncertainty=unc,
        correlation=corr,
        loss_initial=loss0,
        loss_final=float(best),
        history=[float(h) for h in history],
        records=records,
        wall_time_s=time.perf_counter() - t_start,
        iterations=k,
        converged=converged,
        message="; ".join([message] + messages),
        params=model_to_dict(model_fit),
        table=table_out,
        adequacy=None if fit_test is None else fit_test.to_dict() | {"verdict": fit_test.verdict},
        uncertainty_inflation=(
            fit_test.inflation
            if fit_test is not None and np.isfinite(fit_test.inflation) and uncertainty
            else 1.0
        ),
        unidentifiable=unident,
    )


def unidentifiable(J, D, names, rel=1e-8):
    """The parameters of `names` that the data do not determine: those with a loading above
    0.1 on a direction of the free coordinates whose singular value of `J` (n, p) is below
    `rel` times the largest, or whose row of `D` (q, p) (the chart's Jacobian) vanishes."""
    J = np.where(np.isfinite(J), np.asarray(J, float), 0.0)
    _, s, Vt = np.linalg.svd(J, full_matrices=True)
    s = np.concatenate([s, np.zeros(Vt.shape[0] - s.size)])
    null = Vt[s <= rel * max(float(s.max(initial=0.0)), 1e-300)]
    out = []
    D = np.asarray(D, float)
    for i, k in enumerate(names):
        load = np.abs(null @ D[i]) if null.size else np.zeros(1)
        if np.all(D[i] == 0) or np.max(load) > 0.1 * np.linalg.norm(D[i]):
            out.append(k)
    return out


def _adequacy(campaign, w_fit, ts, mask, sim, settings, n_params):
    """The goodness-of-fit test of the fitted records: the log frequency and log amplitude
    of each simulated window against the record's, over the record's own scatter between
    windows of the simulation's length (shrunk half-way to the pooled scatter, as in
    [`feh_jax.diagnose`][]), which holds the noise and the leakage of a finite window.

    **Returns:** an [`Adequacy`][], or None when a record holds fewer than two windows."""
    from ._signatures import record_signature, signature_program

    mus, sds, sims, names = [], [], [], []
    for i, r in enumerate(campaign.records):
        h = r.harmonic()
        lines = np.array([0.5 * h["frequency_Hz"]])  # unused: only features 0 and 1 count
        try:
            mu, sd, _ = record_signature(r, lines, h["amplitude_m"], sim.window, settings)
        except ValueError:
            return None
        w = np.asarray(w_fit[i])
        s = np.asarray(
            signature_program(
                jnp.asarray(ts),
                jnp.asarray(w),
                jnp.asarray(lines),
                jnp.asarray(float(h["amplitude_m"])),
                settings,
                mask,
                0.0,
            )
        )
        mus.append(mu[:2])
        sds.append(sd[:2])
        sims.append(s[:2] if np.all(np.isfinite(w)) else np.full(2, np.inf))
        names.append(r.name)
    mu, sd, sm = np.array(mus), np.array(sds), np.array(sims)
    if not np.all(np.isfinite(sd)):
        return None
    sigma = shrunk_scatter(sd) + 1e-12
    z = np.where(np.isfinite(sm), (sm - mu) / sigma, FAILED).ravel()
    labels = (["log_frequency", "log_amplitude"] * len(names), [n for n in names for _ in (0, 1)])
    test = adequacy(z, *labels, n_params)
    if test.dof <= 0:
        # As many parameters as residuals: a right model meets the data (chi2 near 0), so
        # a chi2 that fails even on one degree of freedom shows that it cannot.
        floor = adequacy(z, *labels, z.size - 1)
        if not floor.explained:
            return floor
    return test
