"""The arguments of [`feh_jax.diagnose`][], checked: its settings and the candidates."""

from __future__ import annotations

import dataclasses

from .._channel_fit import channel_campaign
from .._data import Campaign, as_campaign
from .._defaults import table_or_default
from .._effects import EFFECTS, AbstractEffect
from .._fit import resolve_free
from .._force_table import ForceTable
from .._loss import LossSettings
from .._model import Harvester
from .._signatures import FEATURES

__all__ = ["CANDIDATES", "DiagnoseSettings", "Setup", "check_arguments"]

# Candidates: the effects of the library with coefficients. A user's effect instance may be
# passed alongside them; each coefficient's chart, sign and signature text come from its class.
CANDIDATES = tuple(n for n, c in EFFECTS.items() if c.coefficients)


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


@dataclasses.dataclass(frozen=True)
class Setup:
    """The checked arguments of `diagnose`. `full` is `model` carrying every candidate
    effect as well (at its start values); `free` the paths recalibrated with every
    candidate; `candidates` the candidates' names; `paths` the columns of the parameter
    vector (the VI mass, `free`, and every coefficient of every effect), `cand_paths` the
    candidates' among them."""

    model: Harvester
    full: Harvester
    campaign: Campaign  # a ChannelCampaign (views) when records fit other channels than w
    table: ForceTable
    free: tuple
    candidates: tuple
    paths: tuple
    cand_paths: frozenset
    settings: DiagnoseSettings
    lset: LossSettings
    skipped: tuple = ()
    notes: tuple = ()  # what reading the channels said (e.g. a column not fitted)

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


def check_arguments(model, campaign, table, free, candidates, settings, loss_settings) -> Setup:
    """Check the arguments of `diagnose`; build the model that carries every candidate.

    **Raises:** `ValueError` for an unknown candidate, feature or free key; `TypeError` for
    arguments of the wrong type."""
    table = table_or_default("diagnose", model, table)
    settings = DiagnoseSettings() if settings is None else settings
    lset = LossSettings() if loss_settings is None else loss_settings
    campaign = as_campaign("diagnose", campaign, table)
    # Records of other channels than w alone: one view per fitted channel (`_channel_fit`).
    notes: list = []
    campaign = channel_campaign(campaign, model, notes) or campaign
    if free is None:
        free = [f"effects.{e.name}.{k}" for e in model.effects for k in e.coefficients]
    free = resolve_free(model, list(free))
    cand_effects, skipped = _candidate_effects(set(model.effect_names), candidates)
    if settings.dt is not None and not settings.dt > 0:
        raise ValueError(f"DiagnoseSettings.dt must be a step > 0 s, got {settings.dt!r}")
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
    return Setup(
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
        skipped=tuple(skipped),
        notes=tuple(notes),
    )


def _candidate_effects(own, candidates):
    """`(effects, skipped)`: the candidate effect instances, library names (a default
    instance, zero coefficients) and/or effect instances (a user's subclass; its values are
    the starts), and the names of those skipped as already in the model, so that
    `[*CANDIDATES, MyEffect()]` composes with any model. Only candidates that all are in
    the model are refused: nothing would be tried."""
    if candidates is None:
        candidates = [c for c in CANDIDATES if c not in own]
    out, skipped = [], []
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
        if c.name in [e.name for e in out] or c.name in skipped:
            raise ValueError(f"candidate {c.name!r} is given twice")
        if c.name in own:
            skipped.append(c.name)
            continue
        out.append(c)
    if skipped and not out:
        raise ValueError(
            f"candidate(s) {skipped} are already in the model: no candidate left to try"
        )
    return out, skipped
