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

**Stages.** `diagnose` calls seven stages in order, each a function from typed records to
a typed record (`feh_jax._diagnosis`, one module each): `measure` (the records' signature
and scatter: a `Data`), `propose` (the candidates and their starts: a `Proposal`), per
round `fit_round` (a `RoundFits`: the current model and every candidate fitted) and
`judge` (a `Round`: the scores and the effect named, a `Step`, if any), then `locate` (the
`Disagreement` of the calibrated starting model), `check` (the swap and backward checks: a
`Checked`) and `report` (the [`Diagnosis`][]). Every fit is a `Fit`, one lane of a batched
solve of `LaneSolver` by the shared Levenberg-Marquardt solver of `feh_jax._fit`.

**Starts from the data.** Coefficients start at zero (the effect absent), except where
the fit is not convex there: `St` of `vortex_shedding` starts from the extra spectral line
($St = f_{line}D/U$) and `F_v` from the line's amplitude through the linear forced response.
"""

from __future__ import annotations

import time

from ._data import Campaign, Record
from ._diagnosis.checks import check
from ._diagnosis.context import build_context, diagnose_bar
from ._diagnosis.judge import judge
from ._diagnosis.measure import locate, measure
from ._diagnosis.propose import propose
from ._diagnosis.report import Diagnosis, no_signal, report
from ._diagnosis.rounds import RoundStart, fit_round
from ._diagnosis.settings import CANDIDATES, DiagnoseSettings, check_arguments
from ._discovery.stage import DiscoverSettings, attach
from ._discovery.stage import discover as discover_stage
from ._force_table import ForceTable
from ._loss import LossSettings
from ._model import Harvester
from ._verdict import signal

__all__ = ["DiagnoseSettings", "DiscoverSettings", "Diagnosis", "diagnose", "CANDIDATES"]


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
    discover: bool | DiscoverSettings = False,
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
    - `discover`: when the final model leaves the records unexplained, learn the missing
      tip force and propose its closed form (`True` or a [`DiscoverSettings`][]; see
      `feh_jax._discovery`): the `discover` stage after the checks; with
      `DiscoverSettings(always=True)` on explained records too, from the final model.

    **Returns:** a [`Diagnosis`][].

    **Raises:** `ValueError` for an unknown candidate or free key, or records too short;
    `TypeError` for arguments of the wrong type.
    """
    t_start = time.perf_counter()
    log = log or (lambda s: None)
    setup = check_arguments(model, campaign, table, free, candidates, settings, loss_settings)
    for note in setup.notes:
        log(note)
    quiet = signal(setup.campaign.records)[1]
    if quiet:  # nothing to diagnose: no record carries a cycle above its noise
        log(quiet)
        return no_signal(setup, quiet, t_start)
    # The bar's clock runs from the call, and its first line comes before any compiling.
    bar = diagnose_bar(setup.settings, progress, t_start, "measuring the records, compiling")
    data = measure(setup)  # the signature to match
    ctx = build_context(setup, data, propose(setup, data, log), bar)
    # Rounds: recalibrate the current model, score every candidate, name the best, add it.
    rounds, start = [], RoundStart.first(ctx)
    while start is not None:
        rounds.append(judge(ctx, fit_round(ctx, start), log))
        start = start.after(rounds[-1].named, setup.settings.max_effects)
    located = locate(data, rounds[0].current, ctx.compare, ctx.L)
    checked = check(ctx, rounds, log)  # swap in the strong alternatives, drop the unneeded
    out = report(ctx, rounds, located, checked, t_start)
    ctx.solver.close()  # after the report: the bar's summary counts all of the call's time
    settings = discover if isinstance(discover, DiscoverSettings) else DiscoverSettings()
    status = out.adequacy.get("status")
    missing = status == "not explained"
    if discover and (missing or (settings.always and status == "explained")):
        # From the calibrated starting model: an effect named only to absorb part of the
        # missing force (vortex shedding for a shake) would hold the learned force's place.
        # On records the library explains (`always`), from its final model: what is left?
        base = rounds[0].current if missing else checked.final
        out = attach(out, discover_stage(ctx, base, settings, log, progress, missing))
        out.wall_time_s = time.perf_counter() - t_start
    return out
