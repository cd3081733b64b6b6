"""Calibration on every measured channel (`feh_jax._channels`), and load sweeps.

**One residual vector.** A record of C fitted channels is C *views* (one channel each, named
`<record>:<channel>`), each with the features of [`feh_jax.spectral_features`][] (frequency,
amplitude, offset) compared with the same channel of the record's one simulation. The views
enter the calibration as the records of a w-only one do: their targets, their Cramer-Rao
weights ([`feh_jax._loss.noise_weights`][]: each residual is relative, so every channel
is weighted by its own noise), the one adequacy test ([`feh_jax._verdict.judge`][], all
views at once, plus χ² per channel) and the one covariance. A noise level given in the
campaign replaces the record's estimate in the weights.

**Load.** Each record is simulated at its own load `R` (ohm; inf: open circuit; NaN: the
model's, which may be free as `electrical.R`).

**Load sweep.** Records of one speed at several loads give the fitted model's mean power
into the load, $P(R) = \\overline{V^2}/R$, on a grid of loads, and its optimum $R^*$: the
vertex of a parabola in $(\\ln R, \\ln P)$ through five loads within half a grid step of
the grid's best. Its statistical deviation is $\\sigma_{stat}^2 = g^T C g$,
$g = \\partial R^*/\\partial x$ by forward-mode AD through the simulations, $C$ the fit's
covariance in its coordinates (inflated as the parameters' are); the parabola's own error
is measured by the shift of the vertex through loads twice as far apart (a whole grid step
either side): `numerical_error`, added in quadrature, `sigma`. The measured powers are $\\overline{V^2}/R$ of each
record, less the noise's share $\\sigma_n^2/R$.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._channels import (
    _mode_values,
    channel_signal,
    check_channels,
    check_record_load,
    parse_channel,
    scale_warning,
    validate_channel,
)
from ._data import MIN_PERIODS, Campaign
from ._fit import SimSettings, simulate_record
from ._loss import spectral_features
from ._spectra import dominant_harmonic, noise_variance, steady_part

__all__ = ["ChannelView", "ChannelCampaign", "channel_campaign", "load_sweep"]


@dataclasses.dataclass(frozen=True)
class ChannelView:
    """One channel of one record, read as a record (`w` holds the channel's samples, in
    its unit): what the features, the targets and the adequacy test see."""

    t: np.ndarray
    w: np.ndarray
    U: float
    name: str
    channel: str
    source: str
    rho_f: float | None = None
    discard: float = 0.0
    noise: float | None = None

    @property
    def fs(self) -> float:
        return (len(self.t) - 1) / (self.t[-1] - self.t[0])

    def steady(self):
        return steady_part(self.t, self.w, self.discard)

    def harmonic(self) -> dict:
        h = dominant_harmonic(*self.steady())
        return h if self.noise is None else dict(h, rms_residual_m=float(self.noise))


@dataclasses.dataclass(frozen=True)
class ChannelCampaign(Campaign):
    """A campaign read channel by channel: `records` the views (record-major), `sources`
    the records, `channels` the fitted ones, `loads` (R,) per record (ohm, NaN: the
    model's)."""

    sources: tuple = ()
    channels: tuple = ("w",)
    loads: np.ndarray | None = None


def _fitted(model, r, notes):
    """The channels to fit of record `r`."""
    if r.fit is not None:
        return tuple(r.fit)
    chans = r.measured
    if model.electrical is None and "V" in chans and r.w is not None:  # V: an extra column
        notes.append(f"record {r.name!r}: column V not fitted (the model has no electrical block)")
        chans = tuple(c for c in chans if c != "V")
    return chans


def channel_campaign(campaign: Campaign, model, notes: list) -> ChannelCampaign | None:
    """`campaign` read channel by channel, or None when it is a plain w campaign (every
    record fits `w` alone at the model's load: the w-only path, unchanged).

    **Raises:** `ValueError` naming the record and the column for a channel the model
    cannot produce, a load without an electrical block, records that fit different
    channels, and a channel with too few periods."""
    recs = campaign.records
    fits = [_fitted(model, r, notes) for r in recs]
    if all(f == ("w",) for f in fits) and all(r.R is None for r in recs):
        return None
    chans = fits[0]
    for r, f in zip(recs, fits, strict=True):
        if set(f) != set(chans):
            raise ValueError(
                f"record {r.name!r} fits the channels {list(f)}, the campaign's first record "
                f"{list(chans)}: every record of a campaign must fit the same channels"
            )
        check_channels(model, chans, f"record {r.name!r}")
        check_record_load(model, r.R, f"record {r.name!r}")
    views = []
    for r in recs:
        for c in chans:
            validate_channel(r.t, c, r.channel(c), f"record {r.name!r}")
            v = ChannelView(
                t=r.t, w=r.channel(c), U=r.U, name=f"{r.name}:{c}", channel=c, source=r.name,
                rho_f=r.rho_f, discard=r.discard, noise=r.noise.get(c),
            )  # fmt: skip
            ts, _ = v.steady()
            periods = v.harmonic()["frequency_Hz"] * (ts[-1] - ts[0])
            if not periods >= MIN_PERIODS:
                raise ValueError(
                    f"record {r.name!r}, column {c}: the steady part holds {periods:.1f} "
                    f"periods; at least {MIN_PERIODS} are needed"
                )
            views.append(v)
    loads = np.array([np.nan if r.R is None else float(r.R) for r in recs])
    return ChannelCampaign(
        name=campaign.name, records=tuple(views), sources=tuple(recs), channels=chans,
        loads=loads if model.electrical is not None else None,
    )  # fmt: skip


def start_amplitudes(model, campaign: ChannelCampaign, targets) -> np.ndarray:
    """(R,) start tip displacements (m) of the simulations: the w target where w is
    fitted, else the first channel's amplitude through the first mode (`w@x`: $z_1(L)/z_1(x)$;
    `a_vi`: $1/\\omega^2$; `V`: $\\sqrt{G^2 + \\omega^2C_p^2}/(|\\theta_1|\\omega)$, the
    single-mode circuit)."""
    if not isinstance(campaign, ChannelCampaign):  # the w path: the targets' amplitudes
        return [float(t.amplitude) for t in targets]
    C = len(campaign.channels)
    first = campaign.channels[0]
    if "w" in campaign.channels:
        k = campaign.channels.index("w")
        return np.array([float(targets[i * C + k].amplitude) for i in range(len(campaign.sources))])
    out = []
    modal = model.modal()
    z1 = float(modal.z_tip[0])
    kind, x = parse_channel(first)
    for i in range(len(campaign.sources)):
        t = targets[i * C]
        A, om = float(t.amplitude), 2 * np.pi * float(t.f0)
        if kind == "a_vi":
            w0 = A / om**2
        elif kind == "w@":
            zx = abs(float(_mode_values(model, x)[0]))
            w0 = A * z1 / max(zx, 0.05 * z1)
        else:
            el = model.electrical
            R = campaign.loads[i]
            G = float(el.G) if np.isnan(R) else 1.0 / R
            th = abs(float(modal.theta[0]))
            w0 = z1 * A * np.sqrt(G**2 + (om * float(el.C_p)) ** 2) / (th * om)
        out.append(min(w0, 0.3 * float(model.beam.L)))
    return np.array(out)


class Signals(NamedTuple):
    """The simulated views: `w` (R*C, n) samples, `result` (R*C,) solver codes."""

    w: jnp.ndarray
    result: jnp.ndarray


def simulate_channels(model, table, U, rho_f, loads, w0, ts, sim, channels, forward=False):
    """Each record's one simulation ([`feh_jax._fit.simulate_record`][]) at its speed,
    density and load, and its `channels`: `(result (R,), signals (R, C, n))`."""
    loads = jnp.full(U.shape, jnp.nan) if loads is None else loads

    def one(U, rho_f, R, w0):
        m = model.set("fluid.rho_f", rho_f)
        if m.electrical is not None:
            m = m.set("electrical.R", jnp.where(jnp.isnan(R), m.electrical.R, R))
        tr = simulate_record(m, table, U, w0, ts, sim, forward)
        return tr.result, jnp.stack([channel_signal(m, table, tr, c) for c in channels])

    return jax.vmap(one)(U, rho_f, loads, w0)


def channel_features(prob, model, table):
    """`(feats, Signals)` of every view of the objective `prob` (the calibration's)."""
    result, sig = simulate_channels(
        model, table, prob.U, prob.rho_f, prob.loads, prob.w0, prob.ts, prob.sim,
        prob.channels, prob.forward,
    )  # fmt: skip
    C = len(prob.channels)
    sig = sig.reshape(-1, sig.shape[-1])
    feats = jax.vmap(lambda w: spectral_features(prob.ts, w, prob.settings, mask=prob.mask))(sig)
    return feats, Signals(w=sig, result=jnp.repeat(result, C))


def step_note(campaign, model, sim) -> list:
    """A note when the fixed step is coarse against the circuit's time constant $RC_p$ of
    a record's load (fewer than 16 steps per time constant: on a w+V campaign at 5e5 ohm,
    dt = 10 ms = RC_p/4 biased Gamma and C_p by 2 % while the residuals passed the
    test, and dt = RC_p/16 found all four free parameters within 1.2 sigma; measured)."""
    if not isinstance(campaign, ChannelCampaign) or campaign.loads is None:
        return []
    R = np.where(np.isnan(campaign.loads), float(model.electrical.R), campaign.loads)
    tau = float(np.min(R)) * float(model.electrical.C_p)
    if not sim.dt > tau / 16:
        return []
    return [
        f"the fixed step dt = {sim.dt:g} s is coarse against the circuit's time constant "
        f"R C_p = {tau:.3g} s; for an accurate fit pass sim=SimSettings(dt={tau / 16:.2g}) (CLI: --dt)"
    ]


def objective_fields(campaign) -> dict:
    """The calibration objective's `channels` and `loads` (none for a w campaign)."""
    if not isinstance(campaign, ChannelCampaign):
        return {}
    loads = None if campaign.loads is None else jnp.asarray(campaign.loads)
    return {"channels": campaign.channels, "loads": loads}


def scale_warnings(campaign, a_start) -> list:
    """Warnings for the views whose amplitude is far above the start model's."""
    if not isinstance(campaign, ChannelCampaign):
        return []
    out = []
    for v, a in zip(campaign.records, a_start, strict=True):
        msg = scale_warning(v.source, v.channel, float(v.harmonic()["amplitude_m"]), float(a))
        if msg:
            out.append(msg)
    return out


def per_channel(campaign: ChannelCampaign, judge_views) -> dict:
    """χ², dof, p and the verdict of each channel's views alone (`judge_views(views, rows)`
    runs the one adequacy test on a subset, with no parameter subtracted)."""
    out = {}
    C = len(campaign.channels)
    for k, c in enumerate(campaign.channels):
        rows = list(range(k, len(campaign.records), C))
        a = judge_views([campaign.records[i] for i in rows], rows)
        out[c] = {"chi2": a.chi2, "dof": a.dof, "p_value": a.p_value, "status": a.status}
    return out


def measured_powers(campaign: ChannelCampaign) -> list:
    """Per record with a V channel and a finite load: $\\overline{V^2}/R$ (W) of its steady
    part, less the noise's share."""
    out = []
    for r, R in zip(campaign.sources, campaign.loads, strict=True):
        if "V" not in r.measured or not np.isfinite(R):
            continue
        t, V = steady_part(r.t, r.channel("V"), r.discard)
        nv = r.noise["V"] ** 2 if "V" in r.noise else noise_variance(t, V)
        out.append({"record": r.name, "R_ohm": float(R), "P_W": float((np.mean(V**2) - nv) / R)})
    return out


def _vertex(logR, logP):
    """The vertex (in ln R) of the least-squares parabola through the points."""
    A = jnp.stack([logR**2, logR, jnp.ones_like(logR)], axis=1)
    c = jnp.linalg.lstsq(A, logP)[0]
    return -c[1] / (2 * c[0])


def _powers(model, table, U, rho_f, w0, loads, ts, mask, sim, C_p, forward=False):
    """Mean power into each of `loads` (ohm) over the compared window (W), each run at a
    fixed step that resolves its circuit: $\\min(dt, RC_p/16)$ with `C_p` (F) concrete."""
    steps = np.minimum(sim.dt, np.asarray(loads) * C_p / 16)
    n = 2 * int(np.ceil((sim.transient + sim.window) / steps.min())) + 16

    def one(R, dt):
        m = model.set("fluid.rho_f", rho_f).set("electrical.R", R)
        tr = simulate_record(m, table, U, w0, ts, sim, forward, max_steps=n, dt=dt)
        return jnp.sum(mask * tr.out["P_el"]) / jnp.sum(mask)

    return jax.vmap(one)(jnp.asarray(loads), jnp.asarray(steps))


_SETTLE = 10.0  # s


def load_sweep(campaign, prob, physical, x, cov_x, n_grid=11) -> dict | None:
    """The load sweep of a fitted campaign (module docstring), or None when the records
    do not sweep the load of a V channel at one speed.

    **Arguments:** `prob` the calibration objective; `physical(x)` its `(model, table)` at
    the coordinates `x` (p,); `cov_x` (p, p) their covariance.

    **Returns:** `{optimal_load_ohm, sigma, U, R_ohm, P_model_W, measured}`."""
    if not isinstance(campaign, ChannelCampaign) or "V" not in campaign.channels:
        return None
    finite = campaign.loads[np.isfinite(campaign.loads)] if campaign.loads is not None else []
    speeds = {r.U for r in campaign.sources}
    if len(set(finite)) < 2 or len(speeds) != 1:
        return None
    i0 = int(np.argmin(np.abs(np.log(campaign.loads) - np.log(np.median(finite)))))
    U, rho, w0 = prob.U[i0], prob.rho_f[i0], prob.w0[i0]
    model, table = physical(x)
    # The steady power: each load's cycle settles from the record's amplitude for at least
    # _SETTLE s (at the fit's 3 s, the vertex sat 1.2 % below the steady one, measured).
    s0 = prob.sim
    sim = SimSettings(dt=s0.dt, transient=max(s0.transient, _SETTLE), window=s0.window, fs=s0.fs)
    ts, mask = sim.times()
    # Each load runs at a step of R C_p / 16 or finer (`_powers`): at most 50 times the
    # settings' steps, which bounds the grid from below.
    low = max(finite.min() / 4, 16 * sim.dt / (50 * float(model.electrical.C_p)))
    grid = np.geomspace(low, max(finite.max() * 4, 4 * low), n_grid)
    C_p = float(model.electrical.C_p)
    P = _powers(model, table, U, rho, w0, grid, ts, mask, sim, C_p)
    P = np.asarray(P)
    if not np.any(np.isfinite(P)):
        raise ValueError("the fitted model's simulations failed at every load of the sweep")
    k = int(np.clip(np.nanargmax(P), 2, n_grid - 3))
    step = np.log(grid[1] / grid[0])

    def opt(y, width):
        fine = np.exp(np.log(grid[k]) + step * width * np.linspace(-1.0, 1.0, 5))
        m, tb = physical(y)
        p = _powers(m, tb, U, rho, w0, fine, ts, mask, sim, C_p, forward=True)
        return _vertex(jnp.log(fine), jnp.log(p))

    g, ln_opt = jax.jacfwd(lambda y: (v := opt(y, 0.5), v), has_aux=True)(x)
    g, R_opt = np.asarray(g), float(np.exp(ln_opt))
    # The parabola's own error: its vertex moves by about this between half-widths.
    num = R_opt * abs(float(opt(x, 1.0)) - float(ln_opt))
    sd = R_opt * float(np.sqrt(max(g @ cov_x @ g, 0.0))) if cov_x is not None else float("nan")
    return {
        "optimal_load_ohm": R_opt,
        "sigma": float(np.hypot(sd, num)),
        "sigma_statistical": sd,
        "numerical_error": num,
        "U": float(U),
        "R_ohm": grid.tolist(),
        "P_model_W": P.tolist(),
        "measured": measured_powers(campaign),
    }


def channel_report(campaign, problem, fit, fit_test, sim, settings, n_fit):
    """`(adequacy additions, load sweep)` of a finished fit: `{"channels": {c: χ², dof, p,
    status}}` and [`load_sweep`][feh_jax._channel_fit.load_sweep]; `({}, None)` for a
    w-only campaign."""
    if not isinstance(campaign, ChannelCampaign):
        return {}, None
    from ._compile import ravel_pytree
    from ._verdict import judge

    w_fit, ts = np.asarray(fit.w_fit), np.asarray(problem.ts)

    def judge_views(views, rows):
        return judge(views, w_fit[rows], ts, problem.mask, settings, sim.window, 0)

    chans = per_channel(campaign, judge_views)
    flat, unravel = ravel_pytree(fit.theta)
    Jt = np.where(np.isfinite(fit.Jfr), np.asarray(fit.Jfr, float), 0.0)
    infl = fit_test.inflation if np.isfinite(fit_test.inflation) else 1.0
    cov_x = np.linalg.pinv(Jt.T @ Jt) * infl**2
    try:
        sweep = load_sweep(campaign, problem, lambda y: problem.physical(unravel(y)), flat, cov_x)
    except (ValueError, np.linalg.LinAlgError) as e:  # reported, never hiding the fit
        sweep = {"error": str(e)}
    return {"channels": chans}, sweep
