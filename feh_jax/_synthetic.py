"""Generated campaigns: simulated records with camera-like sampling and noise.

They are the proof data of the discrepancy workflow: a campaign from a model that holds an
effect the starting model lacks. Each record is a steady window of the limit cycle (the
transient is cut), sampled at `fs` like a camera, plus white Gaussian noise.
"""

from __future__ import annotations

import numpy as np

from ._bounded import run_status
from ._data import Campaign, Record
from ._force_table import ForceTable
from ._model import Harvester
from ._simulate import simulate

__all__ = ["synthetic_campaign"]


def synthetic_campaign(
    model: Harvester,
    table: ForceTable,
    U,
    *,
    T: float = 30.0,
    fs: float = 60.0,
    noise: float = 2e-4,
    transient: float = 10.0,
    w0: float = 5e-3,
    seed: int = 0,
    name: str = "synthetic",
) -> Campaign:
    """A [`Campaign`][] of one record per flow speed in `U` (m/s).

    **Arguments:** `T` record length (s) after a `transient` (s) that is cut; `fs` frame
    rate (Hz); `noise` standard deviation of the tip measurement (m); `w0` initial tip
    displacement (m); `seed` of the noise.

    **Raises:** `ValueError` when a simulation fails or leaves a bounded motion.
    """
    rng = np.random.default_rng(seed)
    records = []
    for u in np.atleast_1d(np.asarray(U, float)):
        tr = simulate(model, float(u), table, t1=transient + T, fs=fs, w0=w0, throw=False)
        t, w = np.asarray(tr.t), np.asarray(tr.w)
        keep = t >= transient
        # The one bounded regime of every verdict and figure (`feh_jax._bounded`).
        status = run_status(w[keep], float(model.beam.L), solver_ok=int(tr.result) == 0)
        if status == "failed":
            raise ValueError(f"the simulation at U = {u:g} m/s failed (result {int(tr.result)})")
        if status == "unbounded":
            raise ValueError(
                f"at U = {u:g} m/s the tip left any bounded oscillation (|w| reached "
                f"{np.max(np.abs(w[keep])):.3g} m > L = {float(model.beam.L):.3g} m): "
                "static divergence or escape"
            )
        wn = w[keep] + noise * rng.standard_normal(keep.sum())
        records.append(
            Record(
                t=t[keep] - t[keep][0], w=wn, U=float(u), name=f"{name}_U{u:.3f}".replace(".", "p")
            )
        )
    return Campaign(name=name, records=tuple(records))
