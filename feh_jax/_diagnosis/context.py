"""What the stages of a diagnosis after the proposal share: the compiled residuals of the
campaign, their solver, and the arithmetic of coefficients, uncertainties and the BIC."""

from __future__ import annotations

import dataclasses
import functools
from types import SimpleNamespace

import jax.numpy as jnp
import numpy as np

from .._adequacy import adequacy
from .._bounded import BAD, row_status
from .._channel_fit import ChannelCampaign, objective_fields, start_amplitudes
from .._fit import SimSettings
from .._progress import Progress
from .._sigma import reported_sigma, signature_rows_covariance
from .lanes import CampaignResiduals, LaneSolver, predict
from .measure import Data, gap
from .propose import Proposal
from .settings import CANDIDATES, Setup

__all__ = ["Context", "build_context", "diagnose_bar"]


@dataclasses.dataclass(frozen=True)
class Context:
    """What the stages after the proposal read: the `setup`, the `data`, the `proposal`,
    the compiled `residuals` and their `solver`."""

    setup: Setup
    data: Data
    proposal: Proposal
    residuals: CampaignResiduals
    solver: LaneSolver

    def coefficients(self, row, name) -> dict:
        """The coefficients of effect `name`, by bare name, from a (P,) row."""
        paths = self.setup.paths
        return {p.rsplit(".", 1)[1]: float(row[paths.index(p)]) for p in self.setup.keys(name)}

    def uncertainty(self, fit, fit_test=None) -> np.ndarray:
        """The (P,) deviations of a fit by the rule that calibrate reports
        ([`reported_sigma`][feh_jax._sigma.reported_sigma]): the sandwich of its residuals
        with the white-noise covariance of the records' signatures, Birge-inflated where
        the adequacy test `fit_test` says the model misfits (None: the test of the fit's
        own chi^2 on its residuals)."""
        if fit_test is None:
            keep = self.data.weight.ravel() > 0
            n = int(keep.sum())
            fit_test = adequacy(np.asarray(fit.r)[keep], ["r"] * n, ["r"] * n, fit.J.shape[1])
        return reported_sigma(fit.J, fit.D, fit_test, self.noise)[1]

    @functools.cached_property
    def noise(self) -> np.ndarray | None:
        """The covariance of the whitened residuals that the records' white noise gives
        ([`signature_rows_covariance`][feh_jax._sigma.signature_rows_covariance])."""
        d, st = self.data, self.setup
        return signature_rows_covariance(
            d.records, d.lines, d.a_ref, d.weight, st.settings.window, st.lset
        )

    def penalty(self, name) -> float:
        """The BIC's price of the coefficients of effect `name`."""
        return len(self.setup.keys(name)) * np.log(self.data.n_res)

    def rank(self, name) -> int:
        """The library's order (user effects after it): the first of a tie is preferred."""
        cands = self.setup.candidates
        return CANDIDATES.index(name) if name in CANDIDATES else len(CANDIDATES) + cands.index(name)

    @property
    def compare(self) -> tuple:
        """`(ts, mask, settings)`: the simulated times (s), the compared window and the
        [`LossSettings`][] by which a model's windows are turned into features."""
        return np.asarray(self.residuals.ts), self.residuals.mask, self.setup.lset

    @property
    def L(self) -> float | None:
        """The beam's length (m), past which a tip run has left the bounded regime
        (`feh_jax._bounded`); None for a channel campaign, whose rows are not all tip
        displacements (only failures count there)."""
        if isinstance(self.setup.campaign, ChannelCampaign):
            return None
        return float(self.setup.model.beam.L)

    def gap(self, fit) -> dict:
        """The gap of `fit`; a record whose run failed or left the bounded regime has no
        errors (`feh_jax._bounded`)."""
        bad = [s in BAD for s in row_status(fit.w, self.L)]
        return gap(self.data, fit.chi2, fit.r, bad)

    def discriminate(self, names, fits, log) -> dict:
        """Which speed tells the models of `fits` (named `names`) apart."""
        actives = [self.solver.active(f.free) for f in fits]
        thetas = [f.theta for f in fits]
        return _discriminate(self.residuals, list(names), thetas, actives, self.data, log)


def build_context(setup: Setup, data: Data, proposal: Proposal, progress) -> Context:
    """The compiled residuals and their solver, from the setup, the data and the proposal;
    `progress` a bool, or the [`Progress`][feh_jax._progress.Progress] bar to use."""
    settings = setup.settings
    fs = settings.fs or float(max(50.0, data.fs_rec.max()))
    dt = settings.dt or float(min(1e-2, 1.0 / (12.0 * data.f0.max()), _circuit_step(setup)))
    sim = SimSettings(dt=dt, transient=settings.transient, window=settings.window, fs=fs)
    ts, mask = sim.times()
    sources = getattr(setup.campaign, "sources", data.records)  # the simulated records
    rho = [float(setup.model.fluid.rho_f) if r.rho_f is None else r.rho_f for r in sources]
    residuals = CampaignResiduals(
        model=setup.full,
        table=setup.table,
        chart=proposal.chart,
        U=jnp.asarray([r.U for r in sources]),
        rho_f=jnp.asarray(rho),
        w0=jnp.asarray(_start_amplitudes(setup, data)),
        a_ref=jnp.asarray(data.a_ref),
        lines=jnp.asarray(data.lines),
        target=jnp.asarray(data.target),
        weight=jnp.asarray(data.weight),
        ts=jnp.asarray(ts),
        mask=jnp.asarray(mask),
        settings=setup.lset,
        sim=sim,
        **objective_fields(setup.campaign),
    )
    # A fixed batch (every candidate's every start, and the current model) and a fixed width
    # of the free block: one compiled graph serves every round and check.
    n_keys = max([len(setup.keys(c)) for c in proposal.candidates] or [1])
    p_max = len(setup.free) + settings.max_effects * n_keys
    k = 1 + sum(len(proposal.starts[c]) for c in proposal.candidates)
    bar = progress if isinstance(progress, Progress) else diagnose_bar(settings, progress)
    solver = LaneSolver(residuals, k, p_max, settings.max_iter, bar)
    return Context(setup, data, proposal, residuals, solver)


def _circuit_step(setup) -> float:
    """A sixteenth of the circuit's shortest time constant $R C_p$ (s) over the loads of a
    channel campaign (as calibrate's note, `feh_jax._channel_fit.step_note`); inf without
    one. At 10 ms = R C_p / 4 a V-only campaign of the model itself was not explained
    (frequency off by 10 sigma; measured)."""
    campaign, el = setup.campaign, setup.model.electrical
    if not isinstance(campaign, ChannelCampaign) or campaign.loads is None:
        return float("inf")
    R = np.where(np.isnan(campaign.loads), float(el.R), campaign.loads)
    return float(np.min(R)) * float(el.C_p) / 16


def _start_amplitudes(setup, data):
    """(R,) start tip amplitudes (m): the records' own, or through the first mode from the
    first fitted channel of a channel campaign (`feh_jax._channel_fit.start_amplitudes`)."""
    if not isinstance(setup.campaign, ChannelCampaign):
        return data.a_ref
    targets = [SimpleNamespace(amplitude=a, f0=f) for a, f in zip(data.a_ref, data.f0, strict=True)]
    return start_amplitudes(setup.model, setup.campaign, targets)


def diagnose_bar(settings, enabled: bool, t0=None, first=None) -> Progress:
    """The progress bar of a diagnosis: every round's iterations; seconds from `t0`."""
    total = settings.max_iter * (settings.max_effects + 1)
    return Progress(total, "diagnose", enabled=enabled, t0=t0, first=first)


def _discriminate(residuals, names, thetas, actives, data, log):
    """Which flow speed would tell tied candidates apart: their predicted signatures at
    speeds around the measured ones, in units of the data's scatter."""
    U = np.asarray(residuals.U)
    # Candidate speeds: below the lowest measured (the stiffness terms differ most there)
    # and between the measured ones; none above the highest (divergence may lie there).
    grid = np.unique(np.round(np.concatenate([np.linspace(0.75, 1.0, 4) * U.min(), U]), 4))
    Rg, a = len(grid), float(np.mean(data.a_ref))
    C = len(residuals.channels)  # the views per speed (1: a tip record)
    at_grid = dataclasses.replace(
        residuals,
        U=jnp.asarray(grid),
        rho_f=jnp.full(Rg, float(residuals.rho_f[0])),
        w0=jnp.full(Rg, float(np.mean(residuals.w0))),
        a_ref=jnp.full(Rg * C, a),
        lines=jnp.repeat(residuals.lines[:1], Rg * C, axis=0),
        target=jnp.zeros((Rg * C, residuals.target.shape[1])),
        weight=jnp.ones((Rg * C, residuals.target.shape[1])),
        loads=None if residuals.loads is None else jnp.full(Rg, residuals.loads[0]),
    )
    preds = np.stack(
        [
            np.asarray(predict(at_grid, jnp.asarray(t), act))
            for t, act in zip(thetas, actives, strict=True)
        ]
    )
    s_pooled = np.sqrt(np.mean(data.sigma**2, axis=0))
    # Per partner and speed, the better separated of frequency and amplitude, in sigma.
    sep = np.max(np.abs(preds[0][:, :2] - preds[1:][:, :, :2]) / s_pooled[:2], axis=2)
    sep = sep.reshape(len(names) - 1, Rg, C).max(axis=2)  # the best separated view
    preds = preds[:, ::C]  # each speed's first view
    partners = {}
    for n, nm in enumerate(names[1:]):
        j = int(np.argmax(sep[n]))
        partners[nm] = {
            "U": float(grid[j]),
            "separation_sigma": float(sep[n, j]),
            "note": _separation_note(sep[n, j], grid[j], grid),
        }
    n_best = int(np.argmax(sep.max(axis=1)))
    j = int(np.argmax(sep[n_best]))
    out = {
        "U": float(grid[j]),
        "separation_sigma": float(sep[n_best, j]),
        "predictions": {
            nm: {
                "frequency_Hz": float(np.exp(preds[n][j, 0])),
                "amplitude_m": float(np.exp(preds[n][j, 1])),
            }
            for n, nm in enumerate(names)
        },
        "partners": partners,
        "note": "; ".join(f"{nm}: {v['note']}" for nm, v in partners.items()),
    }
    log(f"{names[0]} against " + out["note"])
    return out


def _separation_note(s_best, U_best, grid) -> str:
    """What the best separation `s_best` (sigma) at `U_best` (m/s) of the speeds `grid` means."""
    if s_best < 3.0:
        return (
            f"no tip record at any speed from {grid.min():.3g} to {grid.max():.3g} m/s "
            "separates them by 3 sigma: they act as the same term; only another kind of "
            "measurement (or a physical argument on the sign of the coefficient) decides"
        )
    return (
        f"a record at U = {U_best:.3g} m/s separates them by {s_best:.0f} sigma of the "
        "measured scatter"
    )
