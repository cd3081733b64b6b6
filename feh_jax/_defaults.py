"""The embedded default data: model, force table and the reconstructed record.

The paper publishes neither its CFD table, nor the VI mass $m$, nor the flow speed of the
recorded run. The defaults are inferred in the open by `scripts/infer_defaults.py`
(see [`infer_defaults`][]); this module only loads what it wrote to
`feh_jax/data/`. The README lists the source of every value.
"""

from __future__ import annotations

import csv
import functools
import json
from importlib import resources

import numpy as np

from ._force_table import PAPER_ALPHA_GRID_DEG, PAPER_U_GRID, ForceTable
from ._params import load_params

__all__ = [
    "U_DEFAULT",
    "PAPER",
    "shell_coefficients",
    "coefficient_table",
    "data_path",
    "default_model",
    "default_table",
    "default_electrical",
    "default_piezo_model",
    "reconstructed_record",
    "provenance",
]

U_DEFAULT = 0.63
"""Default flow speed (m/s): the centre of the paper's CFD range (0.567-0.693 m/s)."""

PAPER = {
    "gamma": 0.0626,  # Sec. 3.1
    "beta": 3.11,  # Sec. 3.1
    "frequency_Hz": 3.6,  # Sec. 2.4, Fig. 4
    "amplitude_m": 0.0089,  # Sec. 2.4, Fig. 4
    "frequency_error": 0.001,  # Sec. 3.1, "an error of 0.1 %"
    "power_balance_error": 0.04,  # Sec. 3.2, "within a 4 % error"
    "max_tip_rotation_deg": 6.0,  # Sec. 2.4
    "table_A1": {"E": 234e9, "rho": 7171.0, "h": 0.316e-3},
}


def shell_coefficients(alpha, C_D0=2.3, C_Lmax=0.5, alpha_s_deg=7.0):
    """Force coefficients of a semicircular open shell, concave side facing the flow.

    $$C_D(\\alpha) = C_{D0}\\frac{1+\\cos\\alpha}{2},\\qquad
      C_L(\\alpha) = C_{L,max}\\tanh(\\alpha/\\alpha_s).$$

    $C_{D0} \\approx 2.3$ is the published 2-D drag of the concave-forward semicircular shell
    (Hoerner, Fluid-Dynamic Drag; Munson et al.). The $(1+\\cos\\alpha)/2$ factor is the
    frontal width of the rotated half-circle arc, $R(1+\\cos\\alpha)$, over $D$. The lift rises
    with $\\alpha$ and saturates at $\\alpha_s$; $C_{L,max}$ and $\\alpha_s$ are not published
    for this VI: $\\alpha_s$ is fitted (with $m$) to the recorded oscillation.

    **Arguments:** `alpha` (rad, >= 0); the coefficients; `alpha_s_deg` (deg).

    **Returns:** `(C_D, C_L)`, dimensionless.
    """
    alpha = np.asarray(alpha, float)
    return C_D0 * 0.5 * (1.0 + np.cos(alpha)), C_Lmax * np.tanh(alpha / np.deg2rad(alpha_s_deg))


def coefficient_table(
    C_D0=2.3,
    C_Lmax=0.5,
    alpha_s_deg=7.0,
    rho_f=1000.0,
    D=0.016,
    span=0.05,
    U=PAPER_U_GRID,
    alpha_deg=PAPER_ALPHA_GRID_DEG,
) -> ForceTable:
    """A [`ForceTable`][] on the paper's grid from [`shell_coefficients`][].

    $F = \\tfrac12\\rho_f U^2 C\\,D\\,s$ with the reference area $D\\times s$, $s$ the total
    span of the two wings (m). Units: kg/m^3, m, m/s, deg; forces in N.
    """
    U = np.asarray(U, float)
    alpha = np.deg2rad(np.asarray(alpha_deg, float))
    C_D, C_L = shell_coefficients(alpha, C_D0, C_Lmax, alpha_s_deg)
    q = 0.5 * rho_f * U[:, None] ** 2 * D * span
    return ForceTable(U, alpha, q * C_D[None, :], q * C_L[None, :])


def data_path(name: str):
    """Path of an embedded data file in `feh_jax/data/`."""
    return resources.files("feh_jax") / "data" / name


def default_model():
    """The default [`Harvester`][]: the paper's model at the paper's $\\gamma$, $\\beta$."""
    return load_params(data_path("params.json"))


def check_load(where: str, R):
    """`R` (ohm) as a float array, refused unless every value is > 0 (inf: open circuit): a
    negative or zero load gives max_steps or NaN deep in the solve instead."""
    Ra = np.asarray(R, dtype=float)
    bad = Ra[~(Ra > 0)]
    if bad.size:
        raise ValueError(
            f"{where}: the load R must be > 0 ohm (inf or None for open circuit), got "
            f"{float(bad.flat[0]):g}"
        )
    return Ra


def default_electrical(R=None):
    """The inferred PZT patch of the experiment ([`Electrical`][], from `electrical.json`;
    see [`feh_jax.infer_patch`][]) with the load `R` (ohm; None: open circuit).

    **Raises:** `ValueError` for R <= 0."""
    from ._piezo import Electrical

    d = json.loads(data_path("electrical.json").read_text())["electrical"]
    d["R"] = np.inf if R is None else float(check_load("default_electrical", R))
    return Electrical(**d)


def default_piezo_model(R=None):
    """The default [`Harvester`][] with the inferred patch and load `R` (ohm; None: open
    circuit). Its mechanical part is [`default_model`][] unchanged: the paper's equivalent
    beam is taken as the short-circuit structure, the patch adding
    $\\boldsymbol\\theta\\boldsymbol\\theta^T/C_p$ in open circuit (README, piezoelectric
    section).

    **Raises:** `ValueError` for R <= 0."""
    if R is not None:
        check_load("default_piezo_model", R)
    return default_model().with_electrical(default_electrical(R))


def default_table() -> ForceTable:
    """The default representative force table (see [`shell_coefficients`][])."""
    return ForceTable.from_csv(data_path("force_table.csv"))


@functools.cache
def _embedded_table() -> ForceTable:
    # Read once per process: a loop of simulate calls should not re-read the CSV.
    return default_table()


# The versions that took (model, table, ...) in the entry points reordered after 0.2, named
# by the TypeError of the old order.
OLD_ORDER = "up to 0.2"


def table_in_order(
    where: str, model, U, table, *, args: str = "U", old: str = "before 0.2"
) -> ForceTable:
    """The force table of a call `where(model, <args>, table)` made in the argument order of
    0.3 on: `table`, or the embedded one when it is None (see [`table_or_default`][]).

    **Arguments:** `U` the first argument after the model; `args` the names of the
    arguments between the model and the table (`"U"`, `"p_min, p_max"`, ...); `old` the
    versions that took `(model, table, <args>)`.

    **Raises:** `TypeError` when a [`ForceTable`][] is passed as the first of `args` (the
    old argument order), or as [`table_or_default`][] does.
    """
    if isinstance(U, ForceTable):
        first = args.split(",")[0]
        raise TypeError(
            f"{where}(model, {args}, table): a ForceTable was passed as {first}; the table "
            f"comes after {args} (versions {old} took (model, table, {args}))"
        )
    return table_or_default(where, model, table)


def table_or_default(where: str, model, table) -> ForceTable:
    """`table`, or the embedded force table when it is None, for an entry point `where`
    that takes a `model` and a `table` (both type-checked).

    **Raises:** `TypeError` when `model` is not a [`Harvester`][], or when `table` is
    neither None nor a [`ForceTable`][].
    """
    from ._model import Harvester

    if not isinstance(model, Harvester):
        raise TypeError(f"{where}: model must be a Harvester, got {type(model).__name__}")
    if table is None:
        return _embedded_table()
    if not isinstance(table, ForceTable):
        raise TypeError(f"{where}: table must be a ForceTable or None, got {type(table).__name__}")
    return table


def reconstructed_record():
    """The reconstructed record of Fig. 4 (NOT measured data): `(t, w)` in s and m.

    45 s at 60 frames/s of the paper's fitted sine (a = 8.9 mm, f = 3.6 Hz) plus Gaussian
    measurement noise of 0.2 mm; written by `scripts/infer_defaults.py`.
    """
    with open(data_path("reconstructed_fig4.csv"), newline="") as fh:
        rows = list(csv.DictReader(fh))
    return np.array([float(r["t"]) for r in rows]), np.array([float(r["w"]) for r in rows])


def provenance() -> dict:
    """What `scripts/infer_defaults.py` fitted and measured when it wrote the defaults."""
    return json.loads(data_path("provenance.json").read_text())
