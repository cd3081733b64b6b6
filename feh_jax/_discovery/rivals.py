r"""The proposal's rivals: single library terms that the sampled regression cannot tell
from the proposal, chosen between through the ODE.

Sampled along limit cycles, forms of different shape are nearly collinear. With
$|\dot w| \gg v_s$, dry friction $-F_c\tanh(\dot w/v_s)$ is a square wave at the cycle's
frequency; its fundamental is that of a viscous force $c\,\dot w$ with
$c = 4F_c/(\pi A\omega)$ (amplitude $A$, frequency $\omega$), and the two differ only by
the odd harmonics (the square wave's third is a third of its fundamental) and by how the
equivalent damping scales with the amplitude across speeds ($\propto 1/A$). A learned
force trained a few hundred steps is not faithful enough for the sparse regression to see
these differences (measured on `benchmarks/discover.py friction3`: the regression
proposed $\dot w$, $U\dot w$, $U^2\dot w$, whose refit ended at $\chi^2$ = 32.1 for 10
degrees of freedom), but the refit through the ODE does: it sees every harmonic and every
speed at once.

The rivals within the BIC threshold of the one kept are listed with it
(`indistinguishable`): the records cannot tell those forms apart (measured on
`benchmarks/discover.py friction3`, three 20-s records: $c|\dot w|\dot w$ left BIC 13.4 and
the hidden tanh 19.0, both explaining the records; on five 45-s records, `friction5`, the
tanh's BIC is 65 below it).

So when the refit of the proposed terms leaves the records unexplained, the rivals are
refitted through the ODE, each **alone** (with the proposal's line terms, which are not
rivals: a line is a frequency, not a shape), in one batched solve from the library's fit
with the rival's amplitude at zero (its first Gauss-Newton step is the linearised score
step; the least-squares value against the learned force is only its scale), and the rival
of least BIC, $\chi^2 + k\ln n$ ($k$ free coordinates, $n$ residuals), replaces the
proposal when the BIC of its final refit (the stage's keep rules) is lower. Where a term has a
step in the velocity (a tanh), the rivals and the final refit are solved at half the
diagnosis's fixed step: at a twelfth of the period the step crosses it blind (measured:
the true friction model left chi2 276 at the diagnosis's step, a tanh rival 265 against
the viscous proposal's 32; `feh_jax._discovery.stage._fine`). A rival is a library term ([`feh_jax._discovery.sparse`][]) that alone
describes at least `R2_MIN` of the learned force's variance along the sampled trajectories
(the line part of the regression removed): a term the samples cannot rule out. Rivals are
ranked by that $R^2$, at most `MAX_RIVALS` of them, one per *family*: a monomial and its
$U$- and $U^2$-scalings ($\dot w$, $U\dot w$, $U^2\dot w$) have one shape along each
record and stand for one physical form, so the family's best stands for it (measured on
`benchmarks/discover.py friction5`: without it the four places went to $|\dot w|\dot w$,
$\dot w$, $U\dot w$, $\dot w^3$, and the tanh, the hidden form, was left out). Nothing here names a particular force:
the friction forms are rivals of a viscous proposal because the samples make them so.
"""

from __future__ import annotations

import numpy as np

from .._diagnosis.lanes import LaneSolver
from .._progress import Progress
from .sparse import Term, friction_v, library
from .truth import r_squared

__all__ = ["MAX_RIVALS", "R2_MIN", "choose", "rivals"]

R2_MIN = 0.4  # of the learned force's variance that a rival describes alone
MAX_RIVALS = 4


def _term(key, k, c) -> Term:
    """The single term of column `k` of the group `key`, started at zero amplitude with the
    least-squares coefficient `c` (SI) as its scale."""
    if key == "friction":
        v = friction_v(k)
        return Term("tanh", "F_c * tanh(dw / v_s)", {"F_c": 0.0, "v_s": v}, (),
                    {"F_c": float(c), "v_s": v})  # fmt: skip
    return Term("poly", f"c * {key}", {"c": 0.0}, (), {"c": float(c)})


def _family(key: str) -> str:
    """The physical form of a library term: its monomial without the $U$-scaling."""
    for p in ("U**2*", "U*"):
        if key.startswith(p):
            return key[len(p) :]
    return "1" if key in ("U", "U**2") else key


def rivals(smp, r2_min=R2_MIN, max_n=MAX_RIVALS) -> list:
    """The rivals (module docstring) from the samples `smp` of the discovery stage (the
    learned force along the fitted trajectories and its sparse regression): a list of
    `(Term, R^2)`, the largest R^2 first."""
    n_rec = int(np.max(smp["rec"])) + 1
    X, _, groups = library(smp["w"], smp["dw"], smp["U"], smp["t"], smp["rec"], smp["lines"],
                           n_rec)  # fmt: skip
    y = np.asarray(smp["learned"], float)
    line_cols = [i for k, idx in groups.items() if k.startswith("line") for i in idx]
    if line_cols:  # the lines are not rivals of a shape: their part of the force removed
        y = y - X[:, line_cols] @ np.asarray(smp["coef"])[line_cols]
    sst = float(np.sum((y - y.mean()) ** 2))
    if not sst > 0:
        return []
    out = []
    for key, idx in groups.items():
        if key.startswith("line"):
            continue
        best = (-np.inf, 0, 0.0)
        for k, i in enumerate(idx):  # a group's best column stands for it
            x = X[:, i]
            xx = float(x @ x)
            if not xx > 0:
                continue
            c = float(x @ y) / xx
            r2 = r_squared(y, c * x)
            best = max(best, (r2, k, c))
        if best[0] >= r2_min:
            out.append((_term(key, best[1], best[2]), best[0], _family(key)))
    out.sort(key=lambda tr: -tr[1])
    seen, kept = set(), []
    for t, r2, fam in out:
        if fam not in seen:
            seen.add(fam)
            kept.append((t, r2))
    return kept[:max_n]


def choose(res, base_free, keys, n_lines, n_res, max_iter, log, labels, progress=True, held=()):
    """The rival of least BIC (module docstring): `res` the campaign's residuals with the
    `n_lines` line terms first and then the rivals as effects; `base_free` the base fit's
    free paths; `keys` each term's coefficient paths (lines first), those in `held` (the
    measured line frequencies) held at their start; `n_res` residuals.
    **Returns:** `(j, fit, bic, bics)` of the best rival (its index among the rivals) and
    every rival's BIC, or None."""
    lines = tuple(p for k in keys[:n_lines] for p in k if p not in held)
    sets = [tuple(base_free) + lines + tuple(k) for k in keys[n_lines:]]
    if not sets:
        return None
    P = len(res.paths)
    bar = Progress(max_iter, "discover: refitting the rivals alone", enabled=progress)
    solver = LaneSolver(res, len(sets), max(len(s) for s in sets), max_iter, bar)
    fits = solver.solve([(s, np.zeros(P)) for s in sets])
    solver.close()
    bic = [f.chi2 + len(f.free) * np.log(n_res) for f in fits]
    for lab, f, b in zip(labels, fits, bic, strict=True):
        log(f"discover: rival {lab}: chi2 {f.chi2:.4g}, BIC {b:.5g}")
    j = int(np.argmin(bic))
    return j, fits[j], bic[j], bic
