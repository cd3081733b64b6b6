"""Stage 3 of a diagnosis, one round's fits: recalibrate the current model and, beside it,
the model with each remaining candidate from each of its starts, all in one batched solve.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .context import Context
from .lanes import Fit

__all__ = ["RoundFits", "RoundStart", "fit_round"]


@dataclasses.dataclass(frozen=True)
class RoundStart:
    """Where round `index` starts: the current model's free paths `free` and coordinates
    `theta` (P,), and the candidates still `remaining`."""

    index: int
    free: tuple
    theta: np.ndarray
    remaining: tuple

    @classmethod
    def first(cls, ctx: Context) -> RoundStart:
        """Round 0: the given model, its free parameters at their starts."""
        setup = ctx.setup
        return cls(0, setup.free, np.zeros(len(setup.paths)), ctx.proposal.candidates)

    def after(self, step, max_effects: int) -> RoundStart | None:
        """The next round once this one named `step` (None: the search ends)."""
        if step is None or self.index + 1 >= max_effects:
            return None
        # An indistinguishable partner is the same term here: adding it later cannot help.
        remaining = tuple(
            c for c in self.remaining if c != step.effect and c not in step.indistinguishable_from
        )
        if not remaining:
            return None
        return RoundStart(self.index + 1, step.fit.free, step.fit.theta, remaining)


@dataclasses.dataclass(frozen=True)
class RoundFits:
    """The fits of round `index`: the recalibrated current model `current` and, per
    remaining candidate, its fit from its best start (`best`)."""

    index: int
    current: Fit
    best: dict


def fit_round(ctx: Context, start: RoundStart) -> RoundFits:
    """Fit the current model (lane 0) and every remaining candidate from every start. A
    start that holds coefficients (`Proposal.hold`: the shedding frequency read off a
    spectral line) first fits the others with those held, in one batched solve before, so
    that the joint fit begins inside their narrow basin."""
    setup, proposal = ctx.setup, ctx.proposal
    lanes, owner = [(tuple(start.free), start.theta.copy())], [None]
    for c in start.remaining:
        for over in proposal.starts[c]:
            lanes.append((tuple(start.free) + setup.keys(c), proposal.theta(start.theta, over)))
            owner.append(c)
    held = [
        i
        for i, c in enumerate(owner)
        if c is not None and set(proposal.hold.get(c, ())) & set(lanes[i][0])
    ]
    if held:
        pre = ctx.solver.solve(
            [
                (tuple(p for p in lanes[i][0] if p not in proposal.hold[owner[i]]), lanes[i][1])
                for i in held
            ],
            # A coefficient declared a frequency stays at its line while held (the
            # shedding St, held since before, is absent: its first fit is unchanged).
            [proposal.fix.get(owner[i], ()) for i in held],
        )
        for i, f in zip(held, pre, strict=True):
            lanes[i] = (lanes[i][0], f.theta.copy())
    fits = ctx.solver.solve(lanes)
    best = {
        c: min((f for f, o in zip(fits, owner, strict=True) if o == c), key=lambda f: f.chi2)
        for c in start.remaining
    }
    return RoundFits(start.index, fits[0], best)
