"""Stage 4 of a diagnosis, one round's decision: score every candidate by the BIC against
the recalibrated current model, gate it (admissible, significant, plausible), and name the
best, reporting the candidates it cannot be told from."""

from __future__ import annotations

import dataclasses

import numpy as np

from .._fit import gauss_newton_cov
from .context import Context
from .lanes import Fit
from .rounds import RoundFits

__all__ = ["Round", "Score", "Step", "judge", "not_named"]


@dataclasses.dataclass(frozen=True)
class Score:
    """A candidate of a round, fitted from its best start (`fit`): `score` = -dBIC against
    the round's current model, its `coefficients` with their uninflated deviations
    `uncertainty` and z-scores `z` (of those that can vanish), and the gates."""

    effect: str
    fit: Fit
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
class Step:
    """A named effect: the fits `before` and `fit` (with it), its score and coefficients,
    the gaps and the per-feature evidence; the candidates it cannot be told from
    (`indistinguishable_from`, with the `discriminating_measurement`), and the nameable
    `alternatives` ((name, theta), ...) that the swap check tries in its place. The checks
    fill `swap_check`, `replaced`, `backward_delta_bic` and `removed`."""

    effect: str
    before: Fit
    fit: Fit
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


@dataclasses.dataclass(frozen=True)
class Round:
    """One judged round: the recalibrated current model `current`, the candidates'
    `scores`, the best candidate refused (`best_not_named`, with its reason) and the
    `named` step, if any."""

    index: int
    current: Fit
    scores: tuple
    best_not_named: dict | None
    named: Step | None = None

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


def judge(ctx: Context, fits: RoundFits, log) -> Round:
    """Score every candidate of a round, say why the best is refused if it is, and name
    the effect of the round (or none)."""
    scores = tuple(_score(ctx, fits.current, c, f) for c, f in fits.best.items())
    refused = None
    if scores:
        top = max(scores, key=lambda s: s.score)
        if not top.nameable:
            refused = not_named(top.to_dict(), ctx.setup.settings)
            log(f"round {fits.index}: {refused['reason']}")
    rnd = Round(fits.index, fits.current, scores, refused)
    return dataclasses.replace(rnd, named=_name(ctx, rnd, log))


def _score(ctx, current, name, fit) -> Score:
    """A candidate's score (-dBIC against `current`) and its gates."""
    chart, paths, keys = ctx.proposal.chart, ctx.setup.paths, ctx.setup.keys(name)
    own = [paths.index(p) for p in keys]
    coefs = ctx.coefficients(fit.values, name)
    # Uninflated: the BIC, against which the gate acts, uses the same chi2.
    sd = ctx.coefficients(gauss_newton_cov(fit.J, fit.D)[1], name)
    z = {
        k: abs(v) / sd[k] if sd[k] > 0 else float("inf")
        for (k, v), i in zip(coefs.items(), own, strict=True)
        if chart.info[i].transform != "log"  # log: never zero
    }
    return Score(
        effect=name,
        fit=fit,
        score=float(current.chi2 - fit.chi2 - ctx.penalty(name)),
        coefficients=coefs,
        uncertainty=sd,
        z=z,
        # A negative damping, mass or drag coefficient is not that effect.
        admissible=bool(np.all(chart.admissible(fit.values)[own])),
        significant=all(v > ctx.setup.settings.n_sigma for v in z.values()),
        # Within the bounds its class declares (e.g. added mass below a few VI masses).
        plausible=bool(np.all(chart.plausible(fit.values)[own])),
    )


def _tied(ctx, scores):
    """The significant candidates (above `threshold`) tied with the best, the first
    nameable one in the library's order first; empty when none is nameable."""
    thr = ctx.setup.settings.threshold
    sig = [s for s in scores if s.score > thr]
    nameable = [s for s in sig if s.nameable]
    if not nameable:
        return []
    best = max(sig, key=lambda s: s.score)
    tied = [s for s in sig if best.score - s.score < thr]
    if not any(s.nameable for s in tied):
        # The best explanations need an unphysical, insignificant or implausible
        # coefficient: name the best nameable one.
        best = max(nameable, key=lambda s: s.score)
        tied = [s for s in sig if abs(best.score - s.score) < thr]
    tied.sort(key=lambda s: (not s.nameable, ctx.rank(s.effect)))
    return tied


def _name(ctx, rnd, log) -> Step | None:
    """The candidate named in this round, or None. The best of the significant candidates;
    within `threshold` of it they are tied, and the first nameable one in the library's
    order is named."""
    tied = _tied(ctx, rnd.scores)
    if not tied:
        return None
    pick, cur = tied[0], rnd.current
    g_before, g_after = ctx.gap(cur), ctx.gap(pick.fit)
    evidence = {
        nm: {"chi2_before": g_before["chi2_by_feature"][nm], "chi2_after": v}
        for nm, v in g_after["chi2_by_feature"].items()
    }
    lead = max(evidence, key=lambda nm: evidence[nm]["chi2_before"] - evidence[nm]["chi2_after"])
    others = tuple(s.effect for s in tied[1:])
    step = Step(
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


def not_named(top, settings):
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
