"""The discrepancy workflow: locate where model and data disagree, name the missing effect,
add it, recalibrate, and repeat.

`diagnose(model, campaign)` does, per round:

1. **Calibrate** the current model's free parameters (the given model's, in round 0).
2. **Locate** the disagreement: per record and as trends over U, the
   [signature][feh_jax._signatures] of data and model (frequency, amplitude, offset, 2nd and
   3rd harmonics, extra spectral lines), each residual in units of the data's own scatter.
3. **Score** every candidate effect that the model lacks (the library's, and any effect
   instance passed in `candidates`, e.g. a user's subclass of `AbstractEffect`): add it, recalibrate
   its coefficients together with the free parameters, and compare by the **Bayesian
   information criterion**
   $$\\mathrm{BIC} = \\chi^2 + k\\ln n,\\qquad \\chi^2 = \\sum_{i,j}\\Big(\\frac{s_{ij}^{model}
   - s_{ij}^{data}}{\\sigma_{ij}}\\Big)^2,$$
   with $s_{ij}$ feature $j$ of record $i$, $\\sigma_{ij}$ its scatter over windows of the
   record, $n$ the number of residuals and $k$ the number of free parameters. The score of
   a candidate is $-\\Delta\\mathrm{BIC}$ against the recalibrated current model.
4. **Name** the best candidate if its score exceeds `threshold` (10: "very strong" evidence
   on the scale of Kass and Raftery, 1995). Candidates whose BIC is within `threshold` of
   the best are reported as **indistinguishable** from it; the one added is then the first
   with a physically admissible coefficient (no negative damping, mass or drag), in the
   library's order, and the workflow predicts the records (flow speeds) that would tell
   them apart.
5. **Add** it and go on until no candidate is significant or `max_effects` are named.
6. **Check** the result: a *swap check* puts each strong alternative in place of each named
   effect (it may replace it, or be reported as indistinguishable), and a *backward check*
   drops a named effect without which the BIC rises by less than `threshold`.

**Speed.** The model carries every candidate effect from the start, with zero
coefficients; a candidate is a choice of free coordinates. So all candidates of a round
are recalibrated together, in one compiled, `vmap`ped forward-mode Levenberg-Marquardt
step over candidates and records, and every round reuses the same compiled graph.

**Stages.** `diagnose` is a driver over six stages, each a function of typed records:
`_prepare_data` (the records' signature and scatter: a `_Data`), `_starts` (a `_Starts`),
`_round` and `_name` (one round of candidates: a `_Round` of `_Score`s, and the `_Step`
named, if any), `_swap_check`, `_backward_check`, and `_report` (the [`Diagnosis`][]).
Every fit is a `_Fit`, one lane of a batched solve of `_Solver` by the shared
Levenberg-Marquardt solver of `feh_jax._fit`.

**Starts from the data.** Coefficients start at zero (the effect absent), except where
the fit is not convex there: `St` of `vortex_shedding` starts from the extra spectral line
($St = f_{line}D/U$) and `F_v` from the line's amplitude through the linear forced response.
"""

from __future__ import annotations

import dataclasses
import json
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._adequacy import adequacy, line_pattern
from ._data import Campaign, Record, as_campaign
from ._effects import EFFECTS, AbstractEffect
from ._fit import (
    SimSettings,
    StopRule,
    chart_kind,
    gauss_newton_cov,
    levenberg_marquardt,
    resolve_free,
    simulate_record,
)
from ._force_table import ForceTable
from ._loss import LossSettings
from ._model import Harvester, divergence_beta
from ._params import model_to_dict
from ._progress import Progress
from ._signatures import FEATURES, _record_stats, extra_lines, signature

__all__ = ["DiagnoseSettings", "Diagnosis", "diagnose", "CANDIDATES"]

# Candidates: the effects of the library with coefficients. A user's effect instance may be
# passed alongside them; each coefficient's chart, sign and signature text come from its class.
CANDIDATES = tuple(n for n, c in EFFECTS.items() if c.coefficients)
_FAIL = 1e3  # residual (in scatter units) of a record whose simulation failed


@dataclasses.dataclass(frozen=True)
class DiagnoseSettings:
    """How `diagnose` simulates and decides.

    **Fields:** `dt` fixed Tsit5 step (s; default: 10 ms, or 12 steps per period of the
    fastest record's fundamental when that is shorter: at 6 steps per period, 10 ms at 14 Hz,
    the amplitude bias of the step was large enough for a spurious γ to be named);
    `transient` discarded (s); `window` simulated
    and measured window (s; records are cut into windows of this length to measure their
    scatter, so each record must be at least two windows long); `fs` sampling rate of the
    simulation (Hz, default: the highest of the records'); `threshold` the BIC difference
    that counts as significant; `max_effects`; `max_iter` Levenberg-Marquardt iterations
    per round; `max_lines` extra spectral lines tracked per record; `features` the
    signature features that enter chi^2 (of `FEATURES` and `"lines"`), or None (default):
    every feature that the records carry, the harmonics `h2`, `h3` only when one is
    detectable (its mean over windows above `detect` standard errors, from the scatter over
    windows but never below the noise's own, `noise_scatter`) in at least one record:
    a record reconstructed from a fitted sine has no harmonics to match. Features named
    explicitly enter as asked (aliased harmonics still never do). `n_sigma`: a candidate is
    named only when each coefficient that can vanish is more than `n_sigma` Gauss-Newton
    standard deviations from zero, besides its BIC drop and its declared plausible bounds.
    """

    dt: float | None = None
    transient: float = 3.0
    window: float = 10.0
    fs: float | None = None
    threshold: float = 10.0
    max_effects: int = 3
    max_iter: int = 30
    max_lines: int = 3
    features: tuple | None = None
    detect: float = 3.0
    n_sigma: float = 3.0


class _Problem(eqx.Module):
    """Everything one compiled evaluation needs: data, starts and the full model.

    The columns of `theta` are the parameters `paths` (params.json paths), with charts
    `kinds` (see `feh_jax._fit`), starts `v0` and scales `scale`; `off` marks the candidates'
    coefficients, which are zero (the effect absent) in a lane where they are not free."""

    model: Harvester
    table: ForceTable
    U: jnp.ndarray
    rho_f: jnp.ndarray
    w0: jnp.ndarray
    a_ref: jnp.ndarray
    lines: jnp.ndarray
    target: jnp.ndarray
    weight: jnp.ndarray
    ts: jnp.ndarray
    mask: jnp.ndarray
    v0: jnp.ndarray
    scale: jnp.ndarray
    off: jnp.ndarray
    u0: jnp.ndarray
    U_div: jnp.ndarray
    settings: LossSettings = eqx.field(static=True)
    sim: SimSettings = eqx.field(static=True)
    paths: tuple = eqx.field(static=True)
    kinds: tuple = eqx.field(static=True)

    def physical(self, theta, active):
        """The model at coordinates `theta` (P,); `active` (P,) marks the free ones."""
        model = self.model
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
                bdiv = divergence_beta(model, self.table, self.U_div)
                soft = bdiv * (1.0 - jnp.exp(self.u0 + theta[i]))
                rest = jnp.where(self.off[i], 0.0, self.v0[i])
                model = model.set(self.paths[i], jnp.where(active[i], soft, rest))
        return model

    def values(self, theta, active):
        model = self.physical(theta, active)
        return jnp.stack([model.get(p) for p in self.paths])

    def residuals(self, theta, active):
        model = self.physical(theta, active)

        def one(U, rho_f, w0, lines, a_ref):
            m = model.set("fluid.rho_f", rho_f)
            tr = simulate_record(m, self.table, U, w0, self.ts, self.sim, forward=True)
            s = signature(self.ts, tr.w, lines, a_ref, self.settings, mask=self.mask)
            return s, tr.w, tr.result

        s, w, res = jax.vmap(one)(self.U, self.rho_f, self.w0, self.lines, self.a_ref)
        r = (s - self.target) * self.weight
        ok = (res == 0) & jnp.all(jnp.isfinite(r), axis=1)
        r = jnp.where(ok[:, None], r, _FAIL * (self.weight > 0))
        return r.ravel(), w


@eqx.filter_jit
def _evaluate(prob, theta, E, active):
    """Residuals, their Jacobian in the free coordinates and the simulated windows, for a
    batch of candidates: `theta` (K, P), `E` (K, P, p) selecting p free coordinates."""

    def one(th, e, act):
        def f(x):
            r, w = prob.residuals(th + e @ x, act)
            return r, (r, w)

        J, (r, w) = jax.jacfwd(f, has_aux=True)(jnp.zeros(e.shape[1]))
        return r, J, w

    return jax.vmap(one)(theta, E, active)


@eqx.filter_jit
def _values(prob, theta, E, active):
    """Physical values of all keys and their Jacobian in the free coordinates."""

    def one(th, e, act):
        f = lambda x: prob.values(th + e @ x, act)
        return f(jnp.zeros(e.shape[1])), jax.jacfwd(f)(jnp.zeros(e.shape[1]))

    return jax.vmap(one)(theta, E, active)


# A gain below half a unit of chi^2 cannot change a decision taken at a threshold of
# several units.
_STOP = StopRule(rel_gain=1e-3, abs_gain=0.5, patience=2)


@dataclasses.dataclass
class Diagnosis:
    """What [`diagnose`][] found. Saves to JSON (`diagnosis.json`).

    **Fields:** `steps` (per named effect: `effect`, `coefficients`, `uncertainty`,
    `loss_before`, `loss_after`, `score`, `evidence`, `indistinguishable_from`, and the
    gaps); `named_effects`; `gap_initial`, `gap_final`; `verdict`; `disagreement` (the
    located mismatch of the calibrated starting model); `candidates` (every round's scores);
    `criterion`; `params` (the final params.json dict); `lines` (extra spectral lines per
    record); `wall_time_s`; `starts` (the data-derived starts, e.g. St from the lines);
    `removed` (steps named, then dropped by the backward check); `adequacy` (the
    goodness-of-fit test of the final model against the records' scatter: `chi2`, `dof`,
    `p_value`, `explained`, `unexplained` with z-scores, see [`feh_jax.adequacy`][]). A
    round's `best_not_named` holds a best candidate refused as insignificant or implausible,
    with its numbers.
    """

    steps: list
    named_effects: list
    gap_initial: dict
    gap_final: dict
    verdict: str
    disagreement: dict
    candidates: list
    criterion: str
    params: dict
    lines: list
    wall_time_s: float
    starts: dict = dataclasses.field(default_factory=dict)
    adequacy: dict = dataclasses.field(default_factory=dict)
    removed: list = dataclasses.field(default_factory=list)
    spectra: dict = dataclasses.field(default_factory=dict, repr=False)

    @property
    def model(self) -> Harvester:
        from ._params import model_from_dict

        return model_from_dict(self.params, source="diagnosis")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("spectra")
        return d

    def save(self, path) -> None:
        with open(path, "w") as fh:
            json.dump(self.to_dict(), fh, indent=2)
            fh.write("\n")


def _gap(chi, r, prob, sig_model, n_feat):
    """The gap of one fitted candidate: chi^2 and per-record errors."""
    target = np.asarray(prob.target)
    f_err = np.exp(sig_model[:, 0] - target[:, 0]) - 1.0
    a_err = np.exp(sig_model[:, 1] - target[:, 1]) - 1.0
    groups = _group_chi2(r.reshape(len(target), n_feat), n_feat)
    return {
        "chi2": float(chi),
        "chi2_per_residual": float(chi / max(np.count_nonzero(np.asarray(prob.weight)), 1)),
        "chi2_by_feature": groups,
        "frequency_error": [float(v) for v in f_err],
        "amplitude_error": [float(v) for v in a_err],
        "max_abs_frequency_error": float(np.max(np.abs(f_err))),
        "max_abs_amplitude_error": float(np.max(np.abs(a_err))),
    }


def _group_chi2(r2d, n_feat):
    names = list(FEATURES) + ["lines"] * (n_feat - len(FEATURES))
    out = {}
    for j, nm in enumerate(names):
        out[nm] = out.get(nm, 0.0) + float(np.sum(r2d[:, j] ** 2))
    return out


def _model_signature(r, prob):
    """Model features back from whitened residuals (where the weight is nonzero)."""
    W = np.asarray(prob.weight)
    R, F = W.shape
    rr = r.reshape(R, F)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(W > 0, rr / np.where(W > 0, W, 1.0), 0.0) + np.asarray(prob.target)
    return s


def _trend(U, y):
    """Least-squares slope of y against U (per m/s); 0 for a single speed."""
    U = np.asarray(U, float)
    if len(np.unique(U)) < 2:
        return 0.0
    return float(np.polyfit(U, y, 1)[0])


def diagnose(
    model: Harvester,
    campaign: Campaign | Record,
    table: ForceTable | None = None,
    *,
    free=None,
    candidates=None,
    settings: DiagnoseSettings | None = None,
    loss_settings: LossSettings | None = None,
    progress: bool = True,
    log=None,
) -> Diagnosis:
    """Find the effects that `model` lacks to explain `campaign` (see the module docstring).

    **Arguments:**

    - `model`: the starting [`Harvester`][]; its effects' coefficients are the starts.
    - `campaign`: a [`Campaign`][] or one [`Record`][]; each record must hold at least two
      windows of `settings.window` seconds of steady motion.
    - `table`: the [`ForceTable`][] (default: the embedded one).
    - `free`: parameters calibrated with every candidate, by params.json path or unique
      bare name (default: the coefficients of the model's own effects, e.g. `gamma` and
      `beta` for the paper's model; none for the VI-only base).
    - `candidates`: the effects to try: library names and/or effect instances, e.g. a
      user's subclass of [`AbstractEffect`][], whose field values are the starts
      (default: every effect of the library with coefficients that the model lacks).
    - `settings`: [`DiagnoseSettings`][]; `loss_settings`: the [`LossSettings`][] of the
      frequency feature.
    - `progress`: show a progress bar on stderr; `log`: a callable for messages.

    **Returns:** a [`Diagnosis`][].

    **Raises:** `ValueError` for an unknown candidate or free key, or records too short;
    `TypeError` for arguments of the wrong type.
    """
    t_start = time.perf_counter()
    log = log or (lambda s: None)
    setup = _setup(model, campaign, table, free, candidates, settings, loss_settings)
    data = _prepare_data(setup.campaign, setup.settings, setup.lset)  # the signature to match
    ctx = _context(setup, data, _starts(setup, data, log), progress)
    # Rounds: recalibrate the current model, score every candidate, name the best, add it.
    rounds, steps = [], []
    free, theta, remaining = setup.free, np.zeros(len(setup.paths)), ctx.starts.candidates
    for index in range(setup.settings.max_effects + 1):
        rnd = _round(ctx, index, free, theta, remaining, log)
        rounds.append(rnd)
        current = rnd.current
        step = _name(ctx, rnd, log)
        if step is None:
            break
        steps.append(step)
        current = step.fit
        free, theta = step.fit.free, step.fit.theta
        # An indistinguishable partner is the same term here: adding it later cannot help.
        remaining = tuple(
            c for c in remaining if c != step.effect and c not in step.indistinguishable_from
        )
        if len(steps) >= setup.settings.max_effects or not remaining:
            break
    # Check the result: swap in the strong alternatives, then drop what is not needed.
    steps, current = _swap_check(ctx, steps, current, log)
    steps, current = _backward_check(ctx, steps, current, log)
    ctx.solver.close()
    return _report(ctx, rounds, steps, current, t_start)


# ---------------------------------------------------------------- the records of the stages


@dataclasses.dataclass(frozen=True)
class _Setup:
    """The checked arguments of `diagnose`. `full` is `model` carrying every candidate
    effect as well (at its start values); `free` the paths recalibrated with every
    candidate; `candidates` the candidates' names; `paths` the columns of the parameter
    vector (the VI mass, `free`, and every coefficient of every effect), `cand_paths` the
    candidates' among them."""

    model: Harvester
    full: Harvester
    campaign: Campaign
    table: ForceTable
    free: tuple
    candidates: tuple
    paths: tuple
    cand_paths: frozenset
    settings: DiagnoseSettings
    lset: LossSettings

    def keys(self, name) -> tuple:
        """The params.json paths of the coefficients of effect `name`."""
        return tuple(f"effects.{name}.{k}" for k in self.full.effect(name).coefficients)

    @property
    def quiet(self) -> Harvester:
        """`full` with every candidate absent (zero coefficients)."""
        m = self.full
        for p in sorted(self.cand_paths):
            m = m.set(p, 0.0)
        return m


@dataclasses.dataclass(frozen=True)
class _Fit:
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


@dataclasses.dataclass(frozen=True)
class _Score:
    """A candidate of a round, fitted from its best start (`fit`): `score` = -dBIC against
    the round's current model, its `coefficients` with their uninflated deviations
    `uncertainty` and z-scores `z` (of those that can vanish), and the gates."""

    effect: str
    fit: _Fit
    score: float
    coefficients: dict
    uncertainty: dict
    z: dict
    admissible: bool
    significant: bool
    plausible: bool

    @property
    def nameable(self) -> bool:
        return self.admissible and self.significant and self.plausible

    def to_dict(self) -> dict:
        return {
            "effect": self.effect,
            "chi2": self.fit.chi2,
            "score": self.score,
            "coefficients": self.coefficients,
            "admissible": self.admissible,
            "uncertainty": self.uncertainty,
            "z": self.z,
            "significant": self.significant,
            "plausible": self.plausible,
            "nameable": self.nameable,
        }


@dataclasses.dataclass(frozen=True)
class _Round:
    """One round: the recalibrated current model `current`, the candidates' `scores`, and
    the best candidate refused (`best_not_named`, with its reason), if any."""

    index: int
    current: _Fit
    scores: tuple
    best_not_named: dict | None

    def to_dict(self) -> dict:
        d = {
            "round": self.index,
            "chi2_current": self.current.chi2,
            "k_current": len(self.current.free),
            "scores": [s.to_dict() for s in self.scores],
        }
        if self.best_not_named is not None:
            d["best_not_named"] = self.best_not_named
        return d


@dataclasses.dataclass(frozen=True)
class _Step:
    """A named effect: the fits `before` and `fit` (with it), its score and coefficients,
    the gaps and the per-feature evidence; the candidates it cannot be told from
    (`indistinguishable_from`, with the `discriminating_measurement`), and the nameable
    `alternatives` ((name, theta), ...) that the swap check tries in its place. The checks
    fill `swap_check`, `replaced`, `backward_delta_bic` and `removed`."""

    effect: str
    before: _Fit
    fit: _Fit
    score: float
    coefficients: dict
    uncertainty: dict
    evidence: dict
    indistinguishable_from: tuple
    inadmissible: tuple
    not_nameable: tuple
    alternatives: tuple
    gap_before: dict
    gap_after: dict
    discriminating_measurement: dict | None = None
    swap_check: tuple = ()
    replaced: dict | None = None
    backward_delta_bic: float | None = None
    removed: bool = False

    def to_dict(self) -> dict:
        """The step of `diagnosis.json` (without the final coefficients)."""
        d = {
            "effect": self.effect,
            "coefficients": self.coefficients,
            "uncertainty": self.uncertainty,
            "loss_before": self.before.chi2,
            "loss_after": self.fit.chi2,
            "score": self.score,
            "evidence": self.evidence,
            "indistinguishable_from": list(self.indistinguishable_from),
            "inadmissible": list(self.inadmissible),
            "not_nameable": list(self.not_nameable),
            "gap_before": self.gap_before,
            "gap_after": self.gap_after,
        }
        if self.discriminating_measurement is not None:
            d["discriminating_measurement"] = self.discriminating_measurement
        if self.swap_check:
            d["swap_check"] = {alt: {"chi2": c, "delta_bic": b} for alt, c, b in self.swap_check}
        if self.replaced is not None:
            d["replaced"] = self.replaced
        if self.backward_delta_bic is not None:
            d["backward_delta_bic"] = self.backward_delta_bic
        if self.removed:
            d["removed"] = True
        return d


class _Solver:
    """The batched Levenberg-Marquardt solves of a diagnosis. Lanes are padded to a fixed
    batch of `k` lanes and `p_max` free coordinates, so that every solve of every stage
    reuses one compiled graph; the iterations feed one progress bar."""

    def __init__(self, prob, k, p_max, max_iter, bar):
        self.prob, self.k, self.p_max, self.max_iter, self.bar = prob, k, p_max, max_iter, bar
        self.iterations = 0

    def batch(self, sets):
        """`(E, active)`: per lane, the (P, p_max) selection of its free coordinates and
        the (P,) mask of them."""
        paths = self.prob.paths
        E = np.zeros((len(sets), len(paths), self.p_max))
        act = np.zeros((len(sets), len(paths)), bool)
        for k, fr in enumerate(sets):
            for j, p in enumerate(fr):
                E[k, paths.index(p), j] = 1.0
            act[k] = [p in fr for p in paths]
        return jnp.asarray(E), jnp.asarray(act)

    def active(self, free):
        return self.batch([free])[1][0]

    def solve(self, lanes) -> list:
        """Fit `lanes`, a sequence of `(free paths, start theta)`; **returns** a `_Fit` each."""
        fits = []
        for c0 in range(0, len(lanes), self.k):
            chunk = list(lanes[c0 : c0 + self.k])
            pad = self.k - len(chunk)
            E, act = self.batch([fr for fr, _ in chunk] + [()] * pad)
            th0 = np.stack([th for _, th in chunk] + [chunk[0][1]] * pad)

            def ev(th, E=E, act=act):
                r, J, w = _evaluate(self.prob, jnp.asarray(th), E, act)
                return r, J, (w,)

            base = self.iterations
            res = levenberg_marquardt(
                ev,
                th0,
                E,
                self.max_iter,
                _STOP,
                lambda it, chi, b=base: self.bar.update(b + it, chi2=float(np.min(chi))),
            )
            self.iterations += res.iterations
            vals, D = (np.asarray(a) for a in _values(self.prob, jnp.asarray(res.theta), E, act))
            for i, (fr, _) in enumerate(chunk):
                p = len(fr)
                fits.append(
                    _Fit(
                        free=tuple(fr),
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
                )
        return fits

    def close(self):
        self.bar.close("done")


@dataclasses.dataclass(frozen=True)
class _Context:
    """What the stages after the starts read: the `setup`, the `data`, the `starts`, the
    compiled problem `prob` and its `solver`."""

    setup: _Setup
    data: _Data
    starts: _Starts
    prob: _Problem
    solver: _Solver

    def coefficients(self, row, name) -> dict:
        """The coefficients of effect `name`, by bare name, from a (P,) row."""
        paths = self.setup.paths
        return {p.rsplit(".", 1)[1]: float(row[paths.index(p)]) for p in self.setup.keys(name)}

    def uncertainty(self, fit) -> np.ndarray:
        """The (P,) deviations of a fit, inflated by its reduced chi^2 when above 1."""
        return gauss_newton_cov(fit.J, fit.D, fit.chi2, self.data.n_res - fit.J.shape[1])[1]

    def penalty(self, name) -> float:
        """The BIC's price of the coefficients of effect `name`."""
        return len(self.setup.keys(name)) * np.log(self.data.n_res)

    def rank(self, name) -> int:
        """The library's order (user effects after it): the first of a tie is preferred."""
        cands = self.setup.candidates
        return CANDIDATES.index(name) if name in CANDIDATES else len(CANDIDATES) + cands.index(name)

    def gap(self, fit) -> dict:
        return _gap(
            fit.chi2, fit.r, self.prob, _model_signature(fit.r, self.prob), self.data.n_feat
        )

    def discriminate(self, names, fits, log) -> dict:
        """Which speed tells the models of `fits` (named `names`) apart."""
        return _discriminate(
            self.prob,
            list(names),
            [f.theta for f in fits],
            [self.solver.active(f.free) for f in fits],
            self.data.sigma,
            self.data.a_ref,
            log,
        )


# ---------------------------------------------------------------- the stages


def _setup(model, campaign, table, free, candidates, settings, loss_settings) -> _Setup:
    """Check the arguments; build the model that carries every candidate."""
    from ._defaults import model_table

    table = model_table("diagnose", model, table)
    settings = DiagnoseSettings() if settings is None else settings
    lset = LossSettings() if loss_settings is None else loss_settings
    campaign = as_campaign("diagnose", campaign)
    if free is None:
        free = [f"effects.{e.name}.{k}" for e in model.effects for k in e.coefficients]
    free = resolve_free(model, list(free))
    cand_effects = _candidate_effects(set(model.effect_names), candidates)
    unknown = set(settings.features or ()) - set(FEATURES) - {"lines"}
    if unknown:
        raise ValueError(f"unknown features {sorted(unknown)}; known: {list(FEATURES) + ['lines']}")
    model.check()
    full = model
    for e in cand_effects:
        full = full.with_effect(e)

    def keys(e):
        return [f"effects.{e.name}.{k}" for k in e.coefficients]

    paths = tuple(dict.fromkeys(["vi.m", *free, *(p for e in full.effects for p in keys(e))]))
    return _Setup(
        model=model,
        full=full,
        campaign=campaign,
        table=table,
        free=tuple(free),
        candidates=tuple(e.name for e in cand_effects),
        paths=paths,
        cand_paths=frozenset(p for e in cand_effects for p in keys(e)),
        settings=settings,
        lset=lset,
    )


def _context(setup, data, starts, progress) -> _Context:
    """The compiled problem and its solver, from the setup, the data and the starts."""
    settings = setup.settings
    fs = settings.fs or float(max(50.0, data.fs_rec.max()))
    dt = settings.dt or float(min(1e-2, 1.0 / (12.0 * data.f0.max())))
    sim = SimSettings(dt=dt, transient=settings.transient, window=settings.window, fs=fs)
    ts, mask = sim.times()
    rho = [float(setup.model.fluid.rho_f) if r.rho_f is None else r.rho_f for r in data.records]
    prob = _Problem(
        model=setup.full,
        table=setup.table,
        U=jnp.asarray(data.U),
        rho_f=jnp.asarray(rho),
        w0=jnp.asarray(data.a_ref),
        a_ref=jnp.asarray(data.a_ref),
        lines=jnp.asarray(data.lines),
        target=jnp.asarray(data.target),
        weight=jnp.asarray(data.weight),
        ts=jnp.asarray(ts),
        mask=jnp.asarray(mask),
        v0=jnp.asarray(starts.v0),
        scale=jnp.asarray(starts.scale),
        off=jnp.asarray([p in setup.cand_paths for p in setup.paths]),
        u0=jnp.asarray(starts.u0),
        U_div=jnp.asarray(float(np.max(data.U))),
        settings=setup.lset,
        sim=sim,
        paths=setup.paths,
        kinds=tuple(starts.kinds),
    )
    # A fixed batch (every candidate's every start, and the current model) and a fixed width
    # of the free block: one compiled graph serves every round and check.
    n_keys = max([len(setup.keys(c)) for c in starts.candidates] or [1])
    p_max = len(setup.free) + settings.max_effects * n_keys
    k = 1 + sum(len(starts.starts[c]) for c in starts.candidates)
    bar = Progress(settings.max_iter * (settings.max_effects + 1), "diagnose", enabled=progress)
    return _Context(setup, data, starts, prob, _Solver(prob, k, p_max, settings.max_iter, bar))


def _round(ctx, index, free, theta, remaining, log) -> _Round:
    """Stage 3, one round: recalibrate the current model (lane 0) and, beside it, the model
    with each remaining candidate from each of its starts, all in one batched solve; score
    each candidate by its best start. A start that holds coefficients (`_Starts.hold`: the
    shedding frequency read off a spectral line) first fits the others with those held, in
    one batched solve before, so that the joint fit begins inside their narrow basin."""
    lanes, owner = [(tuple(free), theta.copy())], [None]
    for c in remaining:
        for over in ctx.starts.starts[c]:
            lanes.append((tuple(free) + ctx.setup.keys(c), ctx.starts.theta(theta, over)))
            owner.append(c)
    held = [
        i
        for i, c in enumerate(owner)
        if c is not None and set(ctx.starts.hold.get(c, ())) & set(lanes[i][0])
    ]
    if held:
        pre = ctx.solver.solve(
            [
                (tuple(p for p in lanes[i][0] if p not in ctx.starts.hold[owner[i]]), lanes[i][1])
                for i in held
            ]
        )
        for i, f in zip(held, pre, strict=True):
            lanes[i] = (lanes[i][0], f.theta.copy())
    fits = ctx.solver.solve(lanes)
    current = fits[0]
    scores = []
    for c in remaining:
        best = min((f for f, o in zip(fits, owner, strict=True) if o == c), key=lambda f: f.chi2)
        scores.append(_score(ctx, current, c, best))
    refused = None
    if scores:
        top = max(scores, key=lambda s: s.score)
        if not top.nameable:
            refused = _not_named(top.to_dict(), ctx.setup.settings)
            log(f"round {index}: {refused['reason']}")
    return _Round(index, current, tuple(scores), refused)


def _score(ctx, current, name, fit) -> _Score:
    """A candidate's score (-dBIC against `current`) and its gates."""
    full, paths = ctx.setup.full, ctx.setup.paths
    coefs = ctx.coefficients(fit.values, name)
    # Uninflated: the BIC, against which the gate acts, uses the same chi2.
    sd = ctx.coefficients(gauss_newton_cov(fit.J, fit.D)[1], name)
    z = {
        k: abs(v) / sd[k] if sd[k] > 0 else float("inf")
        for k, v in coefs.items()
        if full.info(f"effects.{name}.{k}").transform != "log"  # log: never zero
    }
    vals = {p: float(fit.values[paths.index(p)]) for p in ctx.setup.keys(name)}
    return _Score(
        effect=name,
        fit=fit,
        score=float(current.chi2 - fit.chi2 - ctx.penalty(name)),
        coefficients=coefs,
        uncertainty=sd,
        z=z,
        # A negative damping, mass or drag coefficient is not that effect.
        admissible=all(full.info(p).admissible(v) for p, v in vals.items()),
        significant=all(v > ctx.setup.settings.n_sigma for v in z.values()),
        # Within the bounds its class declares (e.g. added mass below a few VI masses).
        plausible=all(full.info(p).plausible(v) for p, v in vals.items()),
    )


def _name(ctx, rnd, log) -> _Step | None:
    """Stage 3, the decision: the candidate named in this round, or None. The best of the
    significant candidates; within `threshold` of it they are tied, and the first nameable
    one in the library's order is named."""
    thr = ctx.setup.settings.threshold
    sig = [s for s in rnd.scores if s.score > thr]
    nameable = [s for s in sig if s.nameable]
    if not nameable:
        return None
    best = max(sig, key=lambda s: s.score)
    tied = [s for s in sig if best.score - s.score < thr]
    if not any(s.nameable for s in tied):
        # The best explanations need an unphysical, insignificant or implausible
        # coefficient: name the best nameable one.
        best = max(nameable, key=lambda s: s.score)
        tied = [s for s in sig if abs(best.score - s.score) < thr]
    tied.sort(key=lambda s: (not s.nameable, ctx.rank(s.effect)))
    pick, cur = tied[0], rnd.current
    g_before, g_after = ctx.gap(cur), ctx.gap(pick.fit)
    evidence = {
        nm: {"chi2_before": g_before["chi2_by_feature"][nm], "chi2_after": v}
        for nm, v in g_after["chi2_by_feature"].items()
    }
    lead = max(evidence, key=lambda nm: evidence[nm]["chi2_before"] - evidence[nm]["chi2_after"])
    others = tuple(s.effect for s in tied[1:])
    step = _Step(
        effect=pick.effect,
        before=cur,
        fit=pick.fit,
        score=pick.score,
        coefficients=pick.coefficients,
        uncertainty=ctx.coefficients(ctx.uncertainty(pick.fit), pick.effect),
        evidence={
            "signature": type(ctx.setup.full.effect(pick.effect)).signature,
            "largest_reduction": lead,
            "chi2_by_feature": evidence,
        },
        indistinguishable_from=others,
        inadmissible=tuple(s.effect for s in tied if not s.admissible),
        not_nameable=tuple(s.effect for s in tied if not s.nameable),
        # Nameable candidates that closed at least half as much of the gap: checked again
        # at the end, in place of this effect, with everything else refitted.
        alternatives=tuple(
            (s.effect, s.fit.theta)
            for s in rnd.scores
            if s.nameable
            and s.effect != pick.effect
            and s.effect not in others
            and cur.chi2 - s.fit.chi2 >= 0.5 * (cur.chi2 - pick.fit.chi2)
        ),
        gap_before=g_before,
        gap_after=g_after,
        discriminating_measurement=(
            ctx.discriminate([s.effect for s in tied], [s.fit for s in tied], log)
            if others
            else None
        ),
    )
    log(
        f"round {rnd.index}: named {pick.effect} (score {pick.score:.1f}, chi2 "
        f"{cur.chi2:.4g} -> {pick.fit.chi2:.4g})"
        + (f"; indistinguishable from {list(others)}" if others else "")
    )
    return step


def _swap_check(ctx, steps, current, log):
    """Stage 4: an effect named early may have an equally good substitute once the later
    effects are in. Refit the final model with each named effect replaced by each of its
    alternatives; one that lowers the BIC replaces it (the order of the rounds favoured the
    effect named first); one within `threshold` is reported as indistinguishable.

    **Returns:** `(steps, current)`, updated."""
    thr = ctx.setup.settings.threshold
    named = [s.effect for s in steps]
    keys = ctx.setup.keys
    swaps = [
        # Start where the alternative was fitted, the effects named later still absent:
        # the path the workflow would have taken had it named the alternative.
        (j, alt, tuple(k for k in current.free if k not in keys(st.effect)) + keys(alt), th)
        for j, st in enumerate(steps)
        for alt, th in st.alternatives
        if alt not in named
    ]
    fits = ctx.solver.solve([(fr, th) for _, _, fr, th in swaps])
    steps = list(steps)
    best = None
    for (j, alt, _, _), fit in zip(swaps, fits, strict=True):
        st = steps[j]
        d_bic = float(fit.chi2 - current.chi2 + ctx.penalty(alt) - ctx.penalty(st.effect))
        st = dataclasses.replace(st, swap_check=st.swap_check + ((alt, fit.chi2, d_bic),))
        if d_bic < 0 and (best is None or d_bic < best[0]):
            best = (d_bic, j, alt, fit)
        if d_bic < thr:
            log(f"swap check: {alt} explains the data as well as {st.effect}")
            st = dataclasses.replace(
                st,
                indistinguishable_from=st.indistinguishable_from + (alt,),
                discriminating_measurement=ctx.discriminate([st.effect, alt], [current, fit], log),
            )
        steps[j] = st
    if best is None:
        return steps, current
    d_bic, j, alt, fit = best
    st, old = steps[j], steps[j].effect
    log(f"swap check: {alt} replaces {old} (BIC lower by {-d_bic:.1f})")
    tie = -d_bic < thr
    steps[j] = dataclasses.replace(
        st,
        effect=alt,
        coefficients=ctx.coefficients(fit.values, alt),
        evidence=dict(st.evidence, signature=type(ctx.setup.full.effect(alt)).signature),
        indistinguishable_from=tuple(c for c in st.indistinguishable_from if c != alt)
        + ((old,) if tie else ()),
        replaced={"effect": old, "delta_bic": d_bic},
        discriminating_measurement=(
            ctx.discriminate([alt, old], [fit, current], log) if tie else None
        ),
    )
    return steps, fit


def _backward_check(ctx, steps, current, log):
    """Stage 5: an effect named early can become unnecessary once later ones are in (it
    absorbed part of their signature). Refit without each named effect, and drop the one
    whose removal raises the BIC least, if by less than `threshold`.

    **Returns:** `(steps, current)`; a dropped step is last, marked `removed`."""
    if not steps:
        return steps, current
    paths, keys = ctx.setup.paths, ctx.setup.keys
    lanes = []
    for st in steps:
        th = current.theta.copy()
        for k in keys(st.effect):
            th[paths.index(k)] = 0.0  # the start value (the effect is off when not free)
        lanes.append((tuple(k for k in current.free if k not in keys(st.effect)), th))
    fits = ctx.solver.solve(lanes)
    d_bic = [
        float(f.chi2 - current.chi2 - ctx.penalty(st.effect))
        for st, f in zip(steps, fits, strict=True)
    ]
    steps = [
        dataclasses.replace(st, backward_delta_bic=db) for st, db in zip(steps, d_bic, strict=True)
    ]
    i = int(np.argmin(d_bic))
    if d_bic[i] >= ctx.setup.settings.threshold:
        return steps, current
    log(
        f"backward check: {steps[i].effect} is not needed once the others are in "
        f"(dBIC {d_bic[i]:.1f})"
    )
    dropped = dataclasses.replace(steps[i], removed=True)
    return [s for j, s in enumerate(steps) if j != i] + [dropped], fits[i]


def _report(ctx, rounds, steps, final, t_start) -> Diagnosis:
    """Stage 6: the final model, its gaps and adequacy, the verdict and the record."""
    setup, data, prob = ctx.setup, ctx.data, ctx.prob
    first = rounds[0].current
    raw = _gap(
        float(first.r_start @ first.r_start),
        first.r_start,
        prob,
        _model_signature(first.r_start, prob),
        data.n_feat,
    )
    gap_initial = ctx.gap(first)
    gap_initial["before_calibration"] = {
        k: raw[k] for k in ("chi2", "frequency_error", "amplitude_error")
    }
    sig0 = _model_signature(first.r, prob)
    disagreement = _locate(
        prob, sig0, data.target, data.sigma, data.valid, data.U, data.found, data.f0, data.a_ref
    )
    gap_final = ctx.gap(final)
    unc_f = ctx.uncertainty(final) if final.J.shape[1] else [0.0] * len(setup.paths)
    fitted = setup.full
    for i, p in enumerate(setup.paths):
        fitted = fitted.set(p, float(final.values[i]))
    kept = [s for s in steps if not s.removed]
    named = [s.effect for s in kept]
    for c in setup.candidates:
        if c not in named:
            fitted = fitted.without_effect(c)
    # The named effects' coefficients refitted together at the end, with their deviations.
    step_dicts = [
        dict(
            s.to_dict(),
            coefficients_final=ctx.coefficients(final.values, s.effect),
            uncertainty_final=ctx.coefficients(unc_f, s.effect),
        )
        for s in kept
    ]
    removed = [s.to_dict() for s in steps if s.removed]
    round_dicts = [r.to_dict() for r in rounds]
    names = list(FEATURES) + [f"line_{j}" for j in range(data.n_feat - len(FEATURES))]
    recs = data.records
    z_f = np.asarray(final.r).reshape(len(recs), data.n_feat)
    ii, jj = np.nonzero(data.valid)
    fit = adequacy(z_f[ii, jj], [names[j] for j in jj], [recs[i].name for i in ii], len(final.free))
    if not fit.explained and any(u["feature"].startswith("line") for u in fit.unexplained):
        pat = line_pattern(data.found, data.U)
        if pat:
            fit = dataclasses.replace(fit, patterns=(pat,))
    verdict = _verdict(named, step_dicts, round_dicts, gap_initial, gap_final, setup.settings, fit)
    if removed:
        verdict += (
            " Dropped by the backward check: "
            + ", ".join(
                f"{s['effect']} (BIC up by only {s['backward_delta_bic']:.1f} without it)"
                for s in removed
            )
            + "."
        )
    starts = ctx.starts
    ts, mask = (np.asarray(a) for a in (prob.ts, prob.mask))
    return Diagnosis(
        adequacy=fit.to_dict(),
        steps=step_dicts,
        named_effects=named,
        gap_initial=gap_initial,
        gap_final=gap_final,
        verdict=verdict,
        disagreement=disagreement,
        candidates=round_dicts,
        removed=removed,
        criterion=(
            f"BIC = chi2 + k ln n with n = {data.n_res} residuals; a candidate is named when it "
            f"lowers the BIC by more than {setup.settings.threshold:g}"
        ),
        params=model_to_dict(fitted),
        lines=[[dict(ln, U=float(data.U[i])) for ln in data.found[i]] for i in range(len(recs))],
        wall_time_s=time.perf_counter() - t_start,
        starts={
            c: (starts.shedding if c == "vortex_shedding" else v)
            for c, v in starts.starts.items()
            if v != [{}]
        },
        spectra={
            "t": ts[mask > 0],
            "initial": np.asarray(first.w)[:, mask > 0],
            "final": np.asarray(final.w)[:, mask > 0],
            "records": [r.steady() for r in recs],
            "U": data.U,
        },
    )


@dataclasses.dataclass(frozen=True)
class _Data:
    """The records and their signature (stage 1 of the diagnosis).

    **Fields:** `records`; `f0` (Hz) and `a_ref` (m), each record's fitted fundamental and
    amplitude; `lines` (R, L) the extra-line frequencies tracked (Hz; unused slots hold
    f0/2 with weight 0) and `found` the lines as found; `target` (R, F) the signature and
    `sigma` its scatter over windows, shrunk half-way to the pooled one; `valid` (R, F) the
    features that enter chi^2 and `weight` = valid / sigma; `n_feat`, `n_res` (the number of
    residuals); `fs_rec` (Hz) the records' sampling rates; `U` (m/s) their flow speeds."""

    records: tuple
    f0: np.ndarray
    a_ref: np.ndarray
    lines: np.ndarray
    found: list
    target: np.ndarray
    sigma: np.ndarray
    valid: np.ndarray
    weight: np.ndarray
    n_feat: int
    n_res: int
    fs_rec: np.ndarray
    U: np.ndarray


def _prepare_data(campaign, settings, lset) -> _Data:
    """Stage 1: the signature of every record, its scatter and the features that count."""
    recs = campaign.records
    harm = [r.harmonic() for r in recs]
    f0 = np.array([h["frequency_Hz"] for h in harm])
    a_ref = np.array([h["amplitude_m"] for h in harm])
    L = settings.max_lines
    lines = np.zeros((len(recs), L))
    line_ok = np.zeros((len(recs), L), bool)
    found = []
    for i, r in enumerate(recs):
        ls = extra_lines(*r.steady(), f0[i], max_lines=L)
        found.append(ls)
        for j, ln in enumerate(ls):
            lines[i, j], line_ok[i, j] = ln["frequency_Hz"], True
    lines = np.where(line_ok, lines, 0.5 * f0[:, None])  # an unused slot: weight 0 below
    stats = [
        _record_stats(r, lines[i], a_ref[i], settings.window, lset) for i, r in enumerate(recs)
    ]
    target, std, n_win, floor = (np.array(x) for x in zip(*stats, strict=True))
    n_feat = target.shape[1]
    fs_rec = np.array([r.fs for r in recs])
    valid = np.ones_like(target, bool)
    # A harmonic above 0.45 of the Nyquist rate of the record is aliased: not a feature.
    valid[:, 3] = 2 * f0 < 0.45 * fs_rec
    valid[:, 4] = 3 * f0 < 0.45 * fs_rec
    valid[:, 5:] = line_ok
    asked = settings.features
    if asked is None:
        # A harmonic enters only when some record carries it: its mean over the windows
        # above `detect` standard errors of that mean.
        sem = std[:, 3:5] / np.sqrt(np.array(n_win, float))[:, None]
        seen = np.abs(target[:, 3:5]) > settings.detect * sem
        asked = [nm for j, nm in enumerate(FEATURES) if j < 3 or np.any(seen[:, j - 3])]
        asked.append("lines")
    for j, nm in enumerate(FEATURES):
        valid[:, j] &= nm in asked
    valid[:, 5:] &= "lines" in asked
    # Shrink each record's scatter toward the pooled one: a few windows give a noisy std.
    pooled = np.sqrt(
        np.array(
            [np.mean(std[valid[:, j], j] ** 2) if valid[:, j].any() else 1.0 for j in range(n_feat)]
        )
    )
    sigma = np.sqrt(0.5 * std**2 + 0.5 * pooled[None, :] ** 2) + 1e-9
    # Shrunk toward records of less noise (per power of the fundamental), a power ratio's
    # sigma would fall below what the noise alone gives it in this record.
    sigma = np.maximum(sigma, floor)
    weight = np.where(valid, 1.0 / sigma, 0.0)
    n_res = int(valid.sum())
    return _Data(
        records=recs,
        f0=f0,
        a_ref=a_ref,
        lines=lines,
        found=found,
        target=target,
        sigma=sigma,
        valid=valid,
        weight=weight,
        n_feat=n_feat,
        n_res=n_res,
        fs_rec=fs_rec,
        U=np.array([r.U for r in recs]),
    )


@dataclasses.dataclass(frozen=True)
class _Starts:
    """Where every fit starts (stage 2): `v0` (P,) the start values of the parameter
    columns `paths`, their charts `kinds` and scales `scale`; `u0`, `bdiv0` the softening
    chart's offset and beta_div at the start; `starts` {candidate: [{path: value}, ...]} the
    starts tried per candidate ({} means the column values); `shedding` the lines' support
    of the shedding starts; `candidates` (vortex_shedding dropped without any extra line);
    `hold` {candidate: paths} held in a first fit (see [`_round`][])."""

    paths: tuple
    v0: np.ndarray
    kinds: tuple
    scale: np.ndarray
    u0: float
    bdiv0: float
    starts: dict
    shedding: list
    candidates: tuple
    hold: dict = dataclasses.field(default_factory=dict)

    def theta(self, theta, over) -> np.ndarray:
        """`theta` with the coordinates of the values `over` {path: value}."""
        th = theta.copy()
        for p, v in over.items():
            i = self.paths.index(p)
            if self.kinds[i] == "softening":
                th[i] = np.log(max(1.0 - v / self.bdiv0, 1e-6)) - self.u0
            elif self.kinds[i] == "log":
                th[i] = np.log(v / self.v0[i])
            else:
                th[i] = (v - self.v0[i]) / self.scale[i]
        return th


def _starts(setup, data, log) -> _Starts:
    """Stage 2: the starts, from the model's values and, for vortex shedding, the data."""
    full, quiet, paths, U = setup.full, setup.quiet, setup.paths, data.U
    candidates = list(setup.candidates)
    v0 = np.array([float(full.get(p)) for p in paths])
    starts = {c: [{}] for c in candidates}  # per candidate, the starts to try {path: value}
    shedding_support = []
    if "vortex_shedding" in candidates:
        sh = _shedding_starts(quiet, data.found, U, data.f0)
        if not sh:
            candidates.remove("vortex_shedding")
            starts.pop("vortex_shedding")
            log("vortex_shedding: no extra spectral line in any record; not a candidate")
        else:
            pv = {k: f"effects.vortex_shedding.{k}" for k in ("St", "F_v")}
            v0[paths.index(pv["St"])], v0[paths.index(pv["F_v"])] = sh[0]["St"], sh[0]["F_v"]
            starts["vortex_shedding"] = [{pv[k]: x[k] for k in pv} for x in sh]
            shedding_support = sh
            log(
                "vortex_shedding: starts from the extra lines, St = "
                + ", ".join(f"{x['St']:.4g}" for x in sh)
            )
    kinds = tuple(chart_kind(full, p, v0[i]) for i, p in enumerate(paths))
    scale = np.array([full.info(p).typical(v0[i]) for i, p in enumerate(paths)])
    ib = next((i for i, k in enumerate(kinds) if k == "softening"), None)
    u0, bdiv0 = 0.0, np.inf
    if ib is not None:
        bdiv0 = float(divergence_beta(quiet, setup.table, float(np.max(U))))
        if v0[ib] >= bdiv0:
            log(f"start beta {v0[ib]:.4g} is beyond divergence ({bdiv0:.4g}); using 0.99 beta_div")
            v0[ib] = 0.99 * bdiv0
        u0 = np.log(1.0 - v0[ib] / bdiv0)
    # The shedding frequency from a line is accurate to ~1 mHz, and its basin is that narrow:
    # chi2 rises 60-fold 0.2 % away (measured on the hidden-shedding proof case), so a joint
    # first step with F_v still off can leave it. St is held while F_v fits first.
    hold = {"vortex_shedding": ("effects.vortex_shedding.St",)} if shedding_support else {}
    return _Starts(
        paths, v0, kinds, scale, u0, bdiv0, starts, shedding_support, tuple(candidates), hold
    )


def _candidate_effects(own, candidates):
    """The candidate effect instances: library names (a default instance, zero
    coefficients) and/or effect instances (a user's subclass; its values are the starts)."""
    if candidates is None:
        candidates = [c for c in CANDIDATES if c not in own]
    out = []
    for c in candidates:
        if isinstance(c, str):
            if c not in CANDIDATES:
                raise ValueError(
                    f"unknown candidate {c!r}; candidates: {list(CANDIDATES)} or an "
                    "AbstractEffect instance"
                )
            c = EFFECTS[c]()
        elif not isinstance(c, AbstractEffect):
            raise TypeError(
                f"a candidate must be an effect name or an AbstractEffect, got {type(c).__name__}"
            )
        if not c.coefficients:
            raise ValueError(f"candidate {c.name!r} has no coefficients to fit")
        if c.name in own:
            raise ValueError(f"candidate {c.name!r} is already in the model")
        if c.name in [e.name for e in out]:
            raise ValueError(f"candidate {c.name!r} is given twice")
        out.append(c)
    return out


def _shedding_starts(full, found, U, f0, tol_Hz=0.08, k_max=4, n_starts=2):
    r"""Starts for `vortex_shedding` from the extra lines of the records.

    A shedding force at $f_v = St\,U/D$ shows in the tip record as a line at $f_v$ and as
    combination tones $|f_v \pm k f_0|$ with the limit cycle at $f_0$, and the tones are
    often stronger than the line itself. Every line of every record, read as such a tone
    ($|k| \le$ `k_max`), proposes an St; an St is supported by a record when one of its
    lines lies within `tol_Hz` of a tone of $St\,U/D$. The best-supported St values (records,
    then lines) are the starts, and each gets $F_v$ from the linear forced response of the
    mode at the matched line, $F_v = a\,\zeta\,|\omega_0^2-\omega_v^2|/z_1(L)^2$.
    """
    D = float(full.vi.D)
    modal = full.modal()
    z1, zeta = float(modal.z_tip[0]), float(modal.zeta)
    ks = np.arange(-k_max, k_max + 1)
    props = []
    for i, ls in enumerate(found):
        for ln in ls:
            fv = ln["frequency_Hz"] + ks * f0[i]
            props += [float(x * D / U[i]) for x in fv if x > 0.5]
    if not props:
        return []
    scored = []
    for St in props:
        recs, nlines, amps = 0, 0, []
        for j, ls in enumerate(found):
            fv = St * U[j] / D
            tones = np.abs(fv + ks * f0[j])
            hit = [ln for ln in ls if np.min(np.abs(tones - ln["frequency_Hz"])) < tol_Hz]
            recs += bool(hit)
            nlines += len(hit)
            # The line at f_v itself (k = 0), when seen, sets the force.
            direct = [ln for ln in ls if abs(ln["frequency_Hz"] - fv) < tol_Hz]
            if direct:
                dw2 = abs((2 * np.pi * f0[j]) ** 2 - (2 * np.pi * fv) ** 2)
                amps.append(direct[0]["amplitude_m"] * zeta * dw2 / z1**2)
        scored.append((recs, nlines, St, np.median(amps) if amps else None))
    scored.sort(key=lambda x: (-x[0], -x[1]))
    out = []
    for recs, nlines, St, Fv in scored:
        if any(abs(St / o["St"] - 1) < 0.02 for o in out):
            continue
        if Fv is None:  # no direct line: size the force from the strongest tone
            j = int(np.argmax([max([ln["amplitude_m"] for ln in ls], default=0) for ls in found]))
            a = max(ln["amplitude_m"] for ln in found[j])
            fv = St * U[j] / D
            Fv = a * zeta * abs((2 * np.pi * f0[j]) ** 2 - (2 * np.pi * fv) ** 2) / z1**2
        out.append({"St": float(St), "F_v": float(Fv), "support": [int(recs), int(nlines)]})
        if len(out) == n_starts:
            break
    return out


def _locate(prob, sig_model, target, sigma, valid, U, found, f0, a_ref):
    """The disagreement of the calibrated starting model, per record and as trends."""
    names = list(FEATURES) + [f"line_{j}" for j in range(target.shape[1] - len(FEATURES))]
    z = np.where(valid, (sig_model - target) / sigma, 0.0)
    per_record = []
    for i in range(len(U)):
        per_record.append(
            {
                "U": float(U[i]),
                "frequency_data_Hz": float(np.exp(target[i, 0])),
                "frequency_model_Hz": float(np.exp(sig_model[i, 0])),
                "amplitude_data_m": float(np.exp(target[i, 1])),
                "amplitude_model_m": float(np.exp(sig_model[i, 1])),
                "offset_data_m": float(target[i, 2] * a_ref[i]),
                "offset_model_m": float(sig_model[i, 2] * a_ref[i]),
                "h2_data": float(target[i, 3]),
                "h2_model": float(sig_model[i, 3]),
                "h3_data": float(target[i, 4]),
                "h3_model": float(sig_model[i, 4]),
                "extra_lines_Hz": [ln["frequency_Hz"] for ln in found[i]],
                "z": {nm: float(z[i, j]) for j, nm in enumerate(names) if valid[i, j]},
            }
        )
    dlogf = sig_model[:, 0] - target[:, 0]
    dloga = sig_model[:, 1] - target[:, 1]
    chi_feat = {nm: float(np.sum(z[:, j] ** 2)) for j, nm in enumerate(names)}
    worst = max(chi_feat, key=chi_feat.get)
    return {
        "per_record": per_record,
        "trends": {
            "frequency_error_per_mps": _trend(U, dlogf),
            "amplitude_error_per_mps": _trend(U, dloga),
            "offset_per_mps": _trend(U, sig_model[:, 2] - target[:, 2]),
        },
        "chi2_by_feature": chi_feat,
        "largest": worst,
        "records_with_extra_lines": int(sum(bool(x) for x in found)),
    }


def _discriminate(prob, names, thetas, actives, sigma, a_ref, log):
    """Which flow speed would tell tied candidates apart: their predicted signatures at
    speeds around the measured ones, in units of the data's scatter."""
    U = np.asarray(prob.U)
    # Candidate speeds: below the lowest measured (the stiffness terms differ most there)
    # and between the measured ones; none above the highest (divergence may lie there).
    grid = np.unique(np.round(np.concatenate([np.linspace(0.75, 1.0, 4) * U.min(), U]), 4))
    Rg = len(grid)
    pr = dataclasses.replace(
        prob,
        U=jnp.asarray(grid),
        rho_f=jnp.full(Rg, float(prob.rho_f[0])),
        w0=jnp.full(Rg, float(np.mean(a_ref))),
        a_ref=jnp.full(Rg, float(np.mean(a_ref))),
        lines=jnp.repeat(prob.lines[:1], Rg, axis=0),
        target=jnp.zeros((Rg, prob.target.shape[1])),
        weight=jnp.ones((Rg, prob.target.shape[1])),
    )
    preds = np.stack(
        [np.asarray(_predict(pr, jnp.asarray(t), a)) for t, a in zip(thetas, actives, strict=True)]
    )
    s_pooled = np.sqrt(np.mean(sigma**2, axis=0))
    # Per partner and speed, the better separated of frequency and amplitude, in sigma.
    sep = np.max(np.abs(preds[0][:, :2] - preds[1:][:, :, :2]) / s_pooled[:2], axis=2)

    def note(s_best, U_best):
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

    partners = {}
    for n, nm in enumerate(names[1:]):
        j = int(np.argmax(sep[n]))
        partners[nm] = {
            "U": float(grid[j]),
            "separation_sigma": float(sep[n, j]),
            "note": note(sep[n, j], grid[j]),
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


@eqx.filter_jit
def _predict(prob, theta, active):
    r, _ = prob.residuals(theta, active)
    return r.reshape(prob.U.shape[0], -1)


def _not_named(top, settings):
    """Why the best candidate of a round is not named, with its numbers."""
    why = []
    if top["score"] <= settings.threshold:
        why.append(f"its BIC drop {top['score']:.3g} is not above {settings.threshold:g}")
    coefs = ", ".join(
        f"{k} = {v:.3g} +- {top['uncertainty'][k]:.2g}" for k, v in top["coefficients"].items()
    )
    if not top["significant"]:
        zs = ", ".join(f"{k} at {v:.2g} sigma" for k, v in top["z"].items())
        why.append(f"not significant ({zs}; {settings.n_sigma:g} needed)")
    if not top["plausible"]:
        why.append("implausible (outside the bounds its effect declares)")
    if not top["admissible"]:
        why.append("of an unphysical sign")
    return {
        "effect": top["effect"],
        "score": top["score"],
        "coefficients": top["coefficients"],
        "uncertainty": top["uncertainty"],
        "z": top["z"],
        "reason": f"The best candidate, {top['effect']} ({coefs}), is not named: " + "; ".join(why),
    }


def _verdict(named, steps, rounds, gap_initial, gap_final, settings, fit=None):
    refused = [r["best_not_named"]["reason"] for r in rounds if "best_not_named" in r]
    tail = (" " + "; ".join(refused) + ".") if refused else ""
    if fit is not None and not fit.explained:
        tail += " Adequacy of the final model: " + fit.verdict + "."
    if not named:
        head = (
            "The model is adequate for these data"
            if fit is None or fit.explained
            else "No candidate effect of the library is named"
        )
        return (
            f"{head}: no candidate effect lowers the BIC by more than {settings.threshold:g} "
            f"with a significant, plausible coefficient (chi2 {gap_initial['chi2']:.4g} over "
            f"{len(gap_initial['frequency_error'])} record(s))." + tail
        )
    parts = []
    for s in steps:
        p = s["effect"]
        if s["indistinguishable_from"]:
            p += " (indistinguishable from " + ", ".join(s["indistinguishable_from"]) + ")"
        parts.append(p)
    return (
        "Named " + ", then ".join(parts) + f"; chi2 fell from {gap_initial['chi2']:.4g} to "
        f"{gap_final['chi2']:.4g}, the largest frequency error from "
        f"{100 * gap_initial['max_abs_frequency_error']:.3g} % to "
        f"{100 * gap_final['max_abs_frequency_error']:.3g} % and the largest amplitude error "
        f"from {100 * gap_initial['max_abs_amplitude_error']:.3g} % to "
        f"{100 * gap_final['max_abs_amplitude_error']:.3g} %." + tail
    )
