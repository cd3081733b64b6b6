"""Stage 6 of a diagnosis: the final model, its gaps and adequacy, the verdict, and the
[`Diagnosis`][] with its JSON text (`diagnosis.json`)."""

from __future__ import annotations

import dataclasses
import os
import time

import numpy as np

from .._adequacy import line_pattern
from .._bounded import row_status
from .._jsonio import write_json
from .._model import Harvester
from .._params import model_from_dict, model_to_dict
from .._verdict import judge, rest_growth, signal
from .channels import channel_adequacy
from .checks import Checked
from .context import Context
from .judge import Round
from .lanes import Fit
from .measure import Disagreement, gap
from .settings import Setup

__all__ = ["Diagnosis", "no_signal", "report"]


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
    with its numbers. `skipped`: the candidates passed that the model already carries
    (not tried). With `discover=True` on data the library leaves unexplained: `discovery`
    (`status`, e.g. "nothing learned"; `base`; the learned force's gap and size, `learned`;
    the sparse regression's proposal) and `discovered` (per
    kept term: `effect`, `expression`, `coefficients`, `sigma`, `delta_chi2`); `params` and
    `adequacy` are then the final model's (the calibrated start plus the discovered terms;
    `named_effects` is then empty and the library's picks are in `discovery["library_named"]`),
    and `save` writes
    their classes beside the JSON file (`discovered_effects.py`).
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
    skipped: list = dataclasses.field(default_factory=list)
    discovery: dict = dataclasses.field(default_factory=dict)
    discovered: list = dataclasses.field(default_factory=list)
    spectra: dict = dataclasses.field(default_factory=dict, repr=False)
    discovered_source: str = dataclasses.field(default="", repr=False)
    discovery_samples: dict = dataclasses.field(default_factory=dict, repr=False)

    @property
    def model(self) -> Harvester:
        return model_from_dict(self.params, source="diagnosis")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(dataclasses.replace(self, spectra={}, discovery_samples={}))
        for k in ("spectra", "discovered_source", "discovery_samples"):
            d.pop(k)
        return d

    def save(self, path) -> None:
        """Write `diagnosis.json` (strict JSON: an infinite z-score is written as null) and,
        when terms were discovered, `discovered_effects.py` beside it."""
        write_json(path, self.to_dict())
        self.save_effects(os.path.dirname(os.fspath(path)) or ".")

    def save_effects(self, folder) -> None:
        """Write `discovered_effects.py` into `folder` when terms were discovered."""
        if self.discovered_source:
            with open(os.path.join(folder, "discovered_effects.py"), "w") as f:
                f.write(self.discovered_source)


def report(
    ctx: Context, rounds: list[Round], located: Disagreement, checked: Checked, t_start: float
) -> Diagnosis:
    """The [`Diagnosis`][] of the judged `rounds`, the `located` disagreement of the
    calibrated starting model and the `checked` steps; `t_start` the `perf_counter` at the
    call (s)."""
    setup, data = ctx.setup, ctx.data
    first, final = rounds[0].current, checked.final
    # The start's amplitude (before any calibration) and rest growth rate: a record far below
    # the smallest cycle the model can hold is a unit error (`_verdict.signal`).
    a_start = np.exp(data.model_signature(first.r_start)[:, 1])
    growth = rest_growth(setup.model, setup.table, data.records)
    unit = signal(data.records, a_start, growth)[1]
    kept = [] if unit else [s for s in checked.steps if not s.removed]
    named = [s.effect for s in kept]
    if unit:
        final = first
    removed = [s.to_dict() for s in checked.steps if s.removed]
    round_dicts = [r.to_dict() for r in rounds]
    gap_initial, gap_final = _gap_initial(ctx, first), ctx.gap(final)
    fit = judge(
        data.records, final.w, *ctx.compare[:2], setup.lset, setup.settings.window,
        len(final.free), setup.settings.max_lines, lambda found: line_pattern(found, data.U),
        ctx.L,
    )  # fmt: skip
    if unit:
        fit = dataclasses.replace(fit, explained=False, reason=unit)
    # The named effects' coefficients refitted together at the end, with their deviations
    # by calibrate's rule, Birge-inflated where the final adequacy test says it misfits.
    unc_f = ctx.uncertainty(final, fit) if final.J.shape[1] else [0.0] * len(setup.paths)
    step_dicts = [
        dict(
            s.to_dict(),
            coefficients_final=ctx.coefficients(final.values, s.effect),
            uncertainty_final=ctx.coefficients(unc_f, s.effect),
        )
        for s in kept
    ]
    verdict = _verdict(named, step_dicts, round_dicts, gap_initial, gap_final, setup.settings, fit)
    proposal = ctx.proposal
    return Diagnosis(
        adequacy=fit.to_dict() | {"verdict": fit.verdict} | channel_adequacy(ctx, final),
        steps=step_dicts,
        named_effects=named,
        gap_initial=gap_initial,
        gap_final=gap_final,
        verdict=verdict + _removed_text(removed),
        disagreement=located.to_dict(),
        candidates=round_dicts,
        removed=removed,
        criterion=(
            f"BIC = chi2 + k ln n with n = {data.n_res} residuals; a candidate is named when it "
            f"lowers the BIC by more than {setup.settings.threshold:g}"
        ),
        params=model_to_dict(_fitted_model(ctx, final, named)),
        lines=[[dict(ln, U=float(data.U[i])) for ln in data.found[i]] for i in range(len(data.U))],
        wall_time_s=time.perf_counter() - t_start,
        starts={
            c: (proposal.shedding if c == "vortex_shedding" else v)
            for c, v in proposal.starts.items()
            if v != [{}]
        },
        spectra=_spectra(ctx, first, final),
        skipped=list(setup.skipped),
    )


def no_signal(setup: Setup, reason: str, t_start: float) -> Diagnosis:
    """The [`Diagnosis`][] of records that carry no cycle above their noise: nothing is
    fitted and nothing named; `params` is the given model."""
    return Diagnosis(
        steps=[],
        named_effects=[],
        gap_initial={},
        gap_final={},
        verdict="No effect is named: " + reason + ".",
        disagreement={},
        candidates=[],
        criterion="none: nothing was fitted",
        params=model_to_dict(setup.model),
        lines=[],
        wall_time_s=time.perf_counter() - t_start,
        adequacy={"explained": False, "status": "no signal", "verdict": reason},
        skipped=list(setup.skipped),
    )


def _gap_initial(ctx: Context, first: Fit) -> dict:
    """The gap of the calibrated starting model, with the one before its calibration."""
    raw = gap(ctx.data, float(first.r_start @ first.r_start), first.r_start)
    out = ctx.gap(first)
    out["before_calibration"] = {k: raw[k] for k in ("chi2", "frequency_error", "amplitude_error")}
    return out


def _fitted_model(ctx: Context, final: Fit, named) -> Harvester:
    """The final model: the full one at the final values, without the candidates not named."""
    setup = ctx.setup
    fitted = setup.full
    for i, p in enumerate(setup.paths):
        fitted = fitted.set(p, float(final.values[i]))
    for c in setup.candidates:
        if c not in named:
            fitted = fitted.without_effect(c)
    return fitted


def _spectra(ctx: Context, first: Fit, final: Fit) -> dict:
    """The compared windows of the records and of the initial and final models (plots)."""
    ts, mask = (np.asarray(a) for a in (ctx.residuals.ts, ctx.residuals.mask))
    L = ctx.L
    return {
        # A run that failed or left the bounded regime is not drawn (`feh_jax._bounded`).
        "status": {k: row_status(f.w, L) for k, f in (("initial", first), ("final", final))},
        "t": ts[mask > 0],
        "initial": np.asarray(first.w)[:, mask > 0],
        "final": np.asarray(final.w)[:, mask > 0],
        "records": [r.steady() for r in ctx.data.records],
        "U": ctx.data.U,
    }


def _bic_change(db) -> str:
    """How removing a step moves BIC, in words (a negative change is an improvement)."""
    return f"BIC up by only {db:.1f}" if db >= 0 else f"BIC lower by {-db:.1f}"


def _removed_text(removed) -> str:
    """The verdict's sentence on the steps dropped by the backward check."""
    if not removed:
        return ""
    return (
        " Dropped by the backward check: "
        + ", ".join(
            f"{s['effect']} ({_bic_change(s['backward_delta_bic'])} without it)" for s in removed
        )
        + "."
    )


def _verdict(named, steps, rounds, gap_initial, gap_final, settings, fit=None):
    refused = [r["best_not_named"]["reason"] for r in rounds if "best_not_named" in r]
    tail = (" " + "; ".join(refused) + ".") if refused else ""
    if fit is not None and fit.reason and not fit.failed and fit.dof > 0 and not fit.explained:
        return "No effect is named: " + fit.verdict + "."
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
