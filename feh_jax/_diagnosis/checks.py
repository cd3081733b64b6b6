"""Stage 5 of a diagnosis: check the named effects once the rounds are over. A *swap check*
puts each strong alternative in place of each named effect (it may replace it, or be
reported as indistinguishable), and a *backward check* drops a named effect without which
the BIC rises by less than `threshold`."""

from __future__ import annotations

import dataclasses

import numpy as np

from .context import Context
from .judge import Round
from .lanes import Fit

__all__ = ["Checked", "check"]


@dataclasses.dataclass(frozen=True)
class Checked:
    """The checked result: the `steps` (a dropped one last, marked `removed`) and the
    `final` fit of the model with the effects kept."""

    steps: tuple
    final: Fit


def check(ctx: Context, rounds: list[Round], log) -> Checked:
    """The swap check, then the backward check, of the steps that `rounds` named."""
    steps = [r.named for r in rounds if r.named is not None]
    last = rounds[-1]
    current = last.current if last.named is None else last.named.fit
    steps, current = _swap_check(ctx, steps, current, log)
    steps, current = _backward_check(ctx, steps, current, log)
    return Checked(tuple(steps), current)


def _swap_check(ctx, steps, current, log):
    """An effect named early may have an equally good substitute once the later effects
    are in. Refit the final model with each named effect replaced by each of its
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
    return _swap(ctx, steps, current, best, log)


def _swap(ctx, steps, current, best, log):
    """Put the best alternative `best` = (dBIC, step index, name, fit) in its step's place.

    **Returns:** `(steps, current)`, updated."""
    d_bic, j, alt, fit = best
    st, old = steps[j], steps[j].effect
    log(f"swap check: {alt} replaces {old} (BIC lower by {-d_bic:.1f})")
    tie = -d_bic < ctx.setup.settings.threshold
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
    """An effect named early can become unnecessary once later ones are in (it absorbed
    part of their signature). Refit without each named effect, and drop the one whose
    removal raises the BIC least, if by less than `threshold`.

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
