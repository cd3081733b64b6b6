"""How far to trust a fitted model: a run at each record's speed, checked and compared.

Above [`feh_jax.simulate`][] in the layers (it runs simulations), where
`feh_jax._validity` sits below it (the simulation emits its checks).
"""

from __future__ import annotations

from ._defaults import OLD_ORDER, table_in_order
from ._simulate import simulate
from ._validity import ValidityIssue, check_record, check_run

__all__ = ["check_fit"]


def check_fit(model, campaign, table=None, window=20.0, fs=50.0) -> list[ValidityIssue]:
    """The checks on a fitted `model` at each record's U: a run from the record's amplitude
    ([`check_run`][]) and the record against what the model produces ([`check_record`][]).
    What the CLI's `calibrate` and `diagnose` report on their final model.

    **Arguments:** `model` the [`Harvester`][]; `campaign` a [`Campaign`][] or one
    [`Record`][]; `table` the [`ForceTable`][] (default: the embedded one); `window` the
    simulated time (s) and `fs` its sampling rate (Hz).

    **Raises:** `TypeError` for the old order `(model, table, campaign)`.
    """
    table = table_in_order("check_fit", model, campaign, table, args="campaign", old=OLD_ORDER)
    out = []
    recs = getattr(campaign, "records", (campaign,))
    for r in recs:
        if r.w is None:  # other channels only: no measured tip amplitude to start from
            continue
        a = float(r.harmonic()["amplitude_m"])
        tr = simulate(model, r.U, table, t1=window, fs=fs, w0=a, throw=False, check=False)
        where = f"final model at record {r.name!r} (U = {r.U:.4g} m/s)"
        out += check_run(model, tr, table, where=where)
        out += check_record(model, r, table)
    return out
