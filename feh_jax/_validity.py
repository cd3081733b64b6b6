"""How far to trust a run: checks against what the model is valid for.

Every check returns [`ValidityIssue`][]s (code, message, value, limit). The Python API
emits them as [`ValidityWarning`][]s; the CLI prints them to stderr, records them as strings
in its JSON (`"warnings": [...]`) and, with `--strict`, turns any of them into an error.
These checks read numbers already computed, so [`feh_jax.simulate`][] runs them on its own
result; the check of a fitted model, which simulates, is [`feh_jax.check_fit`][]
(`feh_jax._fit_validity`, above the simulation).

The limits, and why:

| code | limit | why |
|---|---|---|
| `U_outside_table` | the table's U range | outside it the forces are scaled by dynamic pressure from the nearest tabulated speed, not computed |
| `outside_table` | 1 % of the samples | beyond the table's angles the edge value is held; 1 % is the sweep's `left_table` criterion |
| `tip_rotation` | 10° | the linear curvature w'' differs from the exact one by 1 − cos³θ: 1.6 % at the paper's 6°, 4.5 % at 10°, 17 % at the table's 20° |
| `deflection` | |w|/L at which mode 1 has turned the tip 10° (0.127 on the default) | the same small-deflection limit, for data that carry only w |
| `near_divergence` | U within 2 % of the static-divergence speed | a flume's U is known to about 1-2 %: closer than that, the run cannot be told from a divergent one |
| `past_divergence`, `diverged` | the static-divergence speed | past it the rest position is statically unstable; the tip runs to the table's edge or beyond L |
| `record_frequency` | a factor of 3 from the model's linear frequency at the record's U | the library's limit cycles stay near the linear frequency (3.6 Hz against 3.52 Hz on the default) |
| `record_amplitude` | the same |w|/L limit; beyond L, no cantilever tip moves that far | |
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

from ._compile import exported
from ._defaults import OLD_ORDER, table_in_order
from ._stability import linear_frequency, static_divergence

__all__ = [
    "ValidityWarning",
    "ValidityIssue",
    "check_values",
    "check_run",
    "validity",
    "deflection_limit",
    "check_record",
    "check_campaign",
    "warn",
]

FRACTION_OUTSIDE_LIMIT = 0.01
ROTATION_LIMIT_DEG = 10.0
DIVERGENCE_MARGIN = 0.02
FREQUENCY_FACTOR = 3.0


class ValidityWarning(UserWarning):
    """A run or a record lies outside what the model is valid for."""


@dataclasses.dataclass(frozen=True)
class ValidityIssue:
    """One violated validity limit: `code` (see the module table), `message` (plain
    language), `value` and `limit` (in the unit the message gives)."""

    code: str
    message: str
    value: float
    limit: float

    def __str__(self):
        return f"{self.code}: {self.message}"

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def warn(issues, stacklevel: int = 2) -> None:
    """Emit each issue as a [`ValidityWarning`][]."""
    for i in issues:
        warnings.warn(str(i), ValidityWarning, stacklevel=stacklevel + 1)


@exported
def _tip_ratio_program(model):
    modal = model.modal()
    return modal.dz_tip[0] * model.beam.L / modal.z_tip[0]


def _tip_ratio(model) -> float:
    """θ_tip/(w_tip/L) of mode 1: turns the rotation limit into a |w|/L limit."""
    return float(_tip_ratio_program(model))


def deflection_limit(model) -> float:
    """The |w|/L at which mode 1 turns the tip by `ROTATION_LIMIT_DEG`."""
    return float(np.deg2rad(ROTATION_LIMIT_DEG)) / _tip_ratio(model)


def _divergence_issues(U, divergence_velocity, past_divergence, diverged, where):
    """The `diverged`, `past_divergence` or `near_divergence` issue of a run at `U` (m/s)."""
    if past_divergence:
        Ud = "" if divergence_velocity is None else f" at U = {divergence_velocity:.4g} m/s"
        if diverged:
            msg = f"{where}: the tip diverged (static divergence{Ud}; this run has U = {U:.4g} m/s)"
        else:
            msg = (
                f"{where}: U = {U:.4g} m/s is past static divergence{Ud}: the rest position "
                f"is statically unstable"
            )
        limit = np.nan if divergence_velocity is None else divergence_velocity
        return [ValidityIssue("diverged" if diverged else "past_divergence", msg, U, limit)]
    if divergence_velocity is not None and U > (1 - DIVERGENCE_MARGIN) * divergence_velocity:
        return [
            ValidityIssue(
                "near_divergence",
                f"{where}: U = {U:.4g} m/s is within {DIVERGENCE_MARGIN:.0%} of static "
                f"divergence at U = {divergence_velocity:.4g} m/s; a small error in U changes "
                f"the result entirely",
                U / divergence_velocity,
                1 - DIVERGENCE_MARGIN,
            )
        ]
    return []


def check_values(
    *,
    U,
    table,
    L,
    w_limit,
    fraction_outside=None,
    max_rotation_rad=None,
    max_abs_w=None,
    divergence_velocity=None,
    past_divergence=False,
    solver_ok=True,
    where="run",
) -> list[ValidityIssue]:
    """The checks on numbers already computed (one simulation, or one sweep lane).

    **Arguments:** `U` (m/s); `table` the [`ForceTable`][]; `L` beam length (m); `w_limit`
    the |w|/L limit ([`deflection_limit`][]); `fraction_outside` share of samples outside
    the table; `max_rotation_rad`, `max_abs_w` (m) over the run; `divergence_velocity`
    (m/s or None) and `past_divergence` from [`static_divergence`][]; `solver_ok`.
    """
    out = []
    U = float(U)
    U_lo, U_hi, alpha_max = table.edges()
    inside_U = U_lo <= U <= U_hi
    if not inside_U:
        edge = U_lo if U < U_lo else U_hi
        out.append(
            ValidityIssue(
                "U_outside_table",
                f"{where}: U = {U:.4g} m/s lies outside the force table's {U_lo:.4g}-"
                f"{U_hi:.4g} m/s; the forces are scaled from the nearest tabulated speed",
                U,
                edge,
            )
        )
    big_w = max_abs_w is not None and np.isfinite(max_abs_w) and max_abs_w > L
    diverged = past_divergence and (big_w or not solver_ok)
    out += _divergence_issues(U, divergence_velocity, past_divergence, diverged, where)
    if not solver_ok and not diverged:
        out.append(
            ValidityIssue(
                "solver_failure", f"{where}: the solver failed (no steady result)", 1.0, 0.0
            )
        )
    if fraction_outside is not None and inside_U and fraction_outside > FRACTION_OUTSIDE_LIMIT:
        out.append(
            ValidityIssue(
                "outside_table",
                f"{where}: {fraction_outside:.1%} of the samples lie outside the force "
                f"table (|alpha_r| beyond {np.rad2deg(alpha_max):.0f} deg), "
                f"where the edge value is held; limit {FRACTION_OUTSIDE_LIMIT:.0%}",
                float(fraction_outside),
                FRACTION_OUTSIDE_LIMIT,
            )
        )
    if max_rotation_rad is not None and np.isfinite(max_rotation_rad):
        deg = float(np.rad2deg(max_rotation_rad))
        if deg > ROTATION_LIMIT_DEG:
            out.append(
                ValidityIssue(
                    "tip_rotation",
                    f"{where}: the tip turns by up to {deg:.1f} deg, beyond the "
                    f"{ROTATION_LIMIT_DEG:.0f} deg of the small-deflection beam (the paper's "
                    f"runs reach 6 deg)",
                    deg,
                    ROTATION_LIMIT_DEG,
                )
            )
    if max_abs_w is not None and np.isfinite(max_abs_w) and max_abs_w / L > w_limit:
        out.append(
            ValidityIssue(
                "deflection",
                f"{where}: |w| reaches {max_abs_w:.4g} m, {max_abs_w / L:.3g} of the beam's "
                f"L = {L:.4g} m, beyond the small-deflection limit |w|/L = {w_limit:.3g}",
                max_abs_w / L,
                w_limit,
            )
        )
    return out


def check_run(model, traj, table=None, where="run", divergence: dict | None = None):
    """All checks on one [`Trajectory`][] `traj` of `model` (a [`Harvester`][]) on `table`
    (a [`ForceTable`][]; default: the embedded one).

    `divergence` is [`static_divergence`][]'s answer when already computed.
    **Returns:** a list of [`ValidityIssue`][] (empty when the run is within the model).
    **Raises:** `TypeError` for the old order `(model, table, traj)`.
    """
    table = table_in_order("check_run", model, traj, table, args="traj", old=OLD_ORDER)
    U = float(traj.U)
    d = static_divergence(model, U, table) if divergence is None else divergence
    w = np.asarray(traj.w)
    rot = np.asarray(traj.out["rotation"])
    finite = np.isfinite(w)
    return check_values(
        U=U,
        table=table,
        L=float(model.beam.L),
        w_limit=deflection_limit(model),
        fraction_outside=float(traj.fraction_outside_table),
        max_rotation_rad=float(np.nanmax(np.abs(rot))) if np.isfinite(rot).any() else None,
        max_abs_w=float(np.abs(w[finite]).max()) if finite.any() else None,
        divergence_velocity=d["velocity"],
        past_divergence=d["past"],
        solver_ok=int(traj.result) == 0 and bool(finite.all()),
        where=where,
    )


validity = check_run  # the public name: fj.validity(model, traj, table)


def check_record(model, record, table=None, where=None, frequency=True) -> list[ValidityIssue]:
    """Whether a [`Record`][] lies within what `model` can produce at the record's U:
    its amplitude against the beam length (small-deflection limit, and L itself), and,
    with `frequency`, its frequency against the model's linear frequency (a factor of
    `FREQUENCY_FACTOR`) on `table` (a [`ForceTable`][]; default: the embedded one).

    **Raises:** `TypeError` for the old order `(model, table, record)`.
    """
    table = table_in_order("check_record", model, record, table, args="record", old=OLD_ORDER)
    where = where or f"record {record.name!r}"
    if record.w is None:  # other channels only (a voltage): no tip amplitude to check
        return []
    L = float(model.beam.L)
    t, w = record.steady()
    amp = 0.5 * float(np.max(w) - np.min(w))
    out = []
    lim = deflection_limit(model)
    if amp / L > lim:
        beyond = amp > L
        out.append(
            ValidityIssue(
                "record_amplitude",
                f"{where}: an amplitude of {amp:.4g} m against a beam of L = {L:.4g} m "
                f"(|w|/L = {amp / L:.3g}); "
                + (
                    "no cantilever tip moves farther than its length: is w normalised, or "
                    "in the wrong unit?"
                    if beyond
                    else f"the small-deflection model holds up to |w|/L = {lim:.3g}"
                ),
                amp / L,
                lim,
            )
        )
    if frequency:
        f_rec = record.harmonic()["frequency_Hz"]
        f_lin = linear_frequency(model, record.U, table)
        if f_lin is not None and not (1 / FREQUENCY_FACTOR <= f_rec / f_lin <= FREQUENCY_FACTOR):
            out.append(
                ValidityIssue(
                    "record_frequency",
                    f"{where}: the record oscillates at {f_rec:.3g} Hz, {f_rec / f_lin:.3g} "
                    f"times the model's linear frequency {f_lin:.3g} Hz at U = "
                    f"{record.U:.4g} m/s; the model cannot produce it",
                    f_rec / f_lin,
                    FREQUENCY_FACTOR,
                )
            )
    return out


def check_campaign(model, campaign, table=None, frequency=True) -> list[ValidityIssue]:
    """[`check_record`][] for every record of a [`Campaign`][] (or one [`Record`][]).

    **Raises:** `TypeError` for the old order `(model, table, campaign)`.
    """
    table = table_in_order("check_campaign", model, campaign, table, args="campaign", old=OLD_ORDER)
    recs = getattr(campaign, "records", (campaign,))
    return [i for r in recs for i in check_record(model, r, table, frequency=frequency)]
