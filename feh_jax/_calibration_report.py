"""What a calibration reports: the result, per-record frequencies and amplitudes, the
adequacy test of the fit, and the parameters' uncertainty and identifiability.

**Uncertainty.** At the optimum, the Gauss-Newton approximation of the covariance,
$(J^TJ)^{-1}$, with $J$ the Jacobian of the per-record frequency and amplitude residuals
divided by their Cramer-Rao standard deviations for the record's noise (raised to the
scatter of the window mean where larger), mapped to the physical parameters by the chart's
Jacobian $D$ ([`gauss_newton_cov`][feh_jax._fit.gauss_newton_cov]) and inflated by
$\\sqrt{\\max(1, \\chi^2/\\nu)}$ of the adequacy test when the fit is worse than the scatter.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from ._bounded import BAD, row_status
from ._fit import gauss_newton_cov
from ._force_table import ForceTable
from ._jsonio import write_json
from ._model import Harvester
from ._params import model_from_dict, model_to_dict
from ._sigma import reported_sigma
from ._spectra import dominant_harmonic
from ._verdict import judge

__all__ = [
    "CalibrationResult",
    "fit_adequacy",
    "no_signal_result",
    "parameter_uncertainty",
    "unidentifiable",
]


@dataclasses.dataclass
class CalibrationResult:
    """What [`calibrate`][] found. Saves to and loads from JSON.

    **Fields:** `parameters` {name: value} (SI); `uncertainty` {name: std}, by the rule named in
    `sigma_method` (`feh_jax._sigma`);
    `correlation` (names, matrix); `loss_initial`, `loss_final`; `history` (loss per
    iteration); `records` (per record: `U`, `frequency_measured_Hz`, `frequency_model_Hz`,
    `amplitude_measured_m`, `amplitude_model_m`, and the relative errors); `wall_time_s`;
    `iterations`; `converged` (the optimiser met its stopping criterion; a local minimum,
    a flat penalty or the iteration limit give False); `message` (why it stopped, and the
    adequacy verdict); `params` (the fitted params.json dict); `table` (the fitted table
    as {U, alpha_deg, F_D, F_L} lists, when corrected); `adequacy` (the goodness-of-fit
    test of [`feh_jax._verdict.judge`][], the one that diagnose shares: `chi2`, `dof`,
    `p_value`, `explained`, `status`, `features`, `unexplained`, `verdict`);
    `uncertainty_inflation` (the factor $\\sqrt{\\max(1, \\chi^2/\\nu)}$ already applied to
    `uncertainty`); `numerical_error` {name: the shift of the parameter when the
    simulation's step is halved, included in `uncertainty`}; `sigma_inflation` {name: the
    reported `uncertainty` over the Gauss-Newton one, at least 1}; `unidentifiable` (parameters
    the data do not determine, from a degenerate Jacobian: their uncertainty is infinite);
    `warnings` (validity warnings, written by the CLI); `load_sweep` (records of one speed at
    several loads: the fitted model's P(R), `optimal_load_ohm` and its `sigma`, and the
    measured powers; `feh_jax._channel_fit.load_sweep`).
    """

    parameters: dict
    uncertainty: dict
    correlation: dict
    loss_initial: float
    loss_final: float
    history: list
    records: list
    wall_time_s: float
    iterations: int
    converged: bool
    message: str
    params: dict
    table: dict | None = None
    adequacy: dict | None = None
    uncertainty_inflation: float = 1.0
    unidentifiable: list = dataclasses.field(default_factory=list)
    warnings: list = dataclasses.field(default_factory=list)
    fit_status: str = "fitted"
    load_sweep: dict | None = None
    sigma_method: str = ""
    numerical_error: dict = dataclasses.field(default_factory=dict)
    sigma_inflation: dict = dataclasses.field(default_factory=dict)
    sigma_parts: dict = dataclasses.field(default_factory=dict)

    @property
    def model(self) -> Harvester:
        return model_from_dict(self.params, source="calibration result")

    def force_table(self, fallback: ForceTable | None = None) -> ForceTable | None:
        if self.table is None:
            return fallback
        t = self.table
        return ForceTable(
            np.array(t["U"]),
            np.deg2rad(np.array(t["alpha_deg"])),
            np.array(t["F_D"]),
            np.array(t["F_L"]),
        )

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def save(self, path) -> None:
        """Write the result as strict JSON: an infinite or undetermined value is `null`."""
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path) -> CalibrationResult:
        with open(path) as fh:
            d = json.load(fh)
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"{path}: not a calibration.json, unknown keys {sorted(unknown)}")
        # Strict JSON writes inf and NaN as null: an unidentifiable parameter's uncertainty
        # is infinite, any other null one undetermined.
        bad = set(d.get("unidentifiable", ()))
        d["uncertainty"] = {
            k: (np.inf if k in bad else np.nan) if v is None else v
            for k, v in d.get("uncertainty", {}).items()
        }
        return cls(**d)


def record_report(campaign, w_fit, ts, mask, L=None) -> list:
    """Per record: the measured and fitted frequency (Hz) and amplitude (m), by harmonic
    fit of the compared window (`mask`) of the simulated `w_fit` (R, n) at times `ts` (s),
    and their relative errors; `model_status` `ok`, `failed` or `unbounded` (past the
    beam's length `L`, m; `feh_jax._bounded`), the last two with null numbers."""
    w_fit = np.asarray(w_fit)
    ts, mask = np.asarray(ts), np.asarray(mask) > 0
    status = row_status(w_fit, L)
    records = []
    for i, r in enumerate(campaign.records):
        hm = r.harmonic()
        w = w_fit[i]
        if status[i] not in BAD and np.std(w[mask]) > 0:
            hs = dominant_harmonic(ts[mask], w[mask])
        else:
            hs = {"frequency_Hz": float("nan"), "amplitude_m": float("nan")}
        records.append(
            {
                "name": r.name,
                "model_status": status[i],
                "U": r.U,
                "frequency_measured_Hz": hm["frequency_Hz"],
                "frequency_model_Hz": hs["frequency_Hz"],
                "amplitude_measured_m": hm["amplitude_m"],
                "amplitude_model_m": hs["amplitude_m"],
                "frequency_error": abs(hs["frequency_Hz"] / hm["frequency_Hz"] - 1),
                "amplitude_error": abs(hs["amplitude_m"] / hm["amplitude_m"] - 1),
            }
        )
    return records


def parameter_uncertainty(
    Jfr, D, names, values, typical, fit_test, num=None, noise=None, loss=None
):
    """The uncertainty of the scalar parameters `names` at their fitted `values`, by the
    rule of `feh_jax._sigma` ([`combined_sigma`][feh_jax._sigma.combined_sigma]).

    **Arguments:** `Jfr` (n, p) the Jacobian of the covariance rows in their coordinates;
    `D` (p, p) the chart's Jacobian; `typical` per name the scale below which a deviation
    counts as zero; `fit_test` the [`Adequacy`][] of the fit, or None; `num` the
    simulation's error `(bias, sd, shifts)` of
    [`numerical_error`][feh_jax._sigma.numerical_error] (None: not measured); `noise`
    (n, n) the covariance of the whitened rows (None: the identity); `loss` `(J_r, C_r)`
    the Jacobian of the residuals the fit minimises and their noise covariance, for the
    sandwich (None: that of `Jfr` and `noise`).

    **Returns:** `(uncertainty {name: std}, correlation {names, matrix}, unidentifiable
    [names], messages, extra)`, `extra` = {`numerical_error`: {name: the extrapolated
    shift of the optimum to dt -> 0}, `sigma_inflation`: {name: reported over
    Gauss-Newton std}, `sigma_parts`: {name: {gauss_newton, sandwich, statistical,
    numerical, dt_half, dt_quarter}}}: an unidentifiable parameter's uncertainty is inf.
    """
    unc, corr = {k: float("nan") for k in names}, {"names": names, "matrix": None}
    extra, big = {"numerical_error": {}, "sigma_inflation": {}, "sigma_parts": {}}, []
    Jt = np.where(np.isfinite(Jfr), Jfr, 0.0)
    try:
        _, std_gn = gauss_newton_cov(Jt, D)
        # Birge-inflated only where the adequacy test says the model misfits.
        cov, std, parts = reported_sigma(Jt, D, fit_test, noise, num, loss)
        bias = None if num is None else num[0]
        with np.errstate(invalid="ignore", divide="ignore"):
            corr["matrix"] = (cov / np.outer(std, std)).tolist()
        scale = [max(abs(values[k]), t) for k, t in zip(names, typical, strict=True)]
        unident = [k for k in unidentifiable(Jt, D, names) if k in names] + [
            k for k, s, sc in zip(names, std_gn, scale, strict=True) if s < 1e-10 * sc
        ]
        unident = list(dict.fromkeys(unident))
        unc = {
            k: (float("inf") if k in unident else float(s)) for k, s in zip(names, std, strict=True)
        }
        if num is not None:
            parts = parts | {"dt_half": num[2][0], "dt_quarter": num[2][1]}
            extra["numerical_error"] = {k: float(v) for k, v in zip(names, bias, strict=True)}
            big = [
                f"{k} by {d:.3g}"
                for k, d, g in zip(names, bias, std_gn, strict=True)
                if k not in unident and abs(d) > g
            ]
        extra["sigma_parts"] = {
            k: {p: float(v[i]) for p, v in parts.items()} for i, k in enumerate(names)
        }
        with np.errstate(invalid="ignore", divide="ignore"):
            extra["sigma_inflation"] = {
                k: float(s / g) for k, s, g in zip(names, std, std_gn, strict=True)
            }
    except np.linalg.LinAlgError:
        unident = list(names)
        unc = {k: float("inf") for k in names}
    messages = []
    if big:
        messages.append(
            "the fixed-step simulation's error moves " + ", ".join(big) + " (extrapolated "
            "to dt -> 0 from dt/2 and dt/4; more than the Gauss-Newton sigma): included in "
            "the uncertainty; a smaller SimSettings.dt reduces it"
        )
    if unident:
        messages.append(
            f"not identifiable from these data (degenerate Jacobian): {', '.join(unident)}; "
            "their uncertainty is reported as infinite"
        )
    return unc, corr, unident, messages, extra


def table_dict(table: ForceTable) -> dict:
    """A force table as the JSON lists `{U, alpha_deg, F_D, F_L}` of a result."""
    return {
        "U": np.asarray(table.U).tolist(),
        "alpha_deg": np.asarray(table.alpha_deg).round(10).tolist(),
        "F_D": np.asarray(table.F_D).tolist(),
        "F_L": np.asarray(table.F_L).tolist(),
    }


def unidentifiable(J, D, names, rel=1e-8):
    """The parameters of `names` that the data do not determine: those with a loading above
    0.1 on a direction of the free coordinates whose singular value of `J` (n, p) is below
    `rel` times the largest, or whose row of `D` (q, p) (the chart's Jacobian) vanishes."""
    J = np.where(np.isfinite(J), np.asarray(J, float), 0.0)
    _, s, Vt = np.linalg.svd(J, full_matrices=True)
    s = np.concatenate([s, np.zeros(Vt.shape[0] - s.size)])
    null = Vt[s <= rel * max(float(s.max(initial=0.0)), 1e-300)]
    out = []
    D = np.asarray(D, float)
    for i, k in enumerate(names):
        load = np.abs(null @ D[i]) if null.size else np.zeros(1)
        if np.all(D[i] == 0) or np.max(load) > 0.1 * np.linalg.norm(D[i]):
            out.append(k)
    return out


def fit_adequacy(campaign, w_fit, ts, mask, sim, settings, n_params, L=None):
    """The goodness-of-fit test of the fitted records: [`feh_jax._verdict.judge`][], the one
    test that diagnose shares (the same features, the same noise model), on the simulated
    windows `w_fit` against the records' scatter between windows of the simulation's length;
    `L` (m) the beam's length, past which a run is `unbounded` (`feh_jax._bounded`).

    **Returns:** an [`Adequacy`][] (status `cannot judge` when a record holds fewer than two
    windows, `failed` when a simulation failed)."""
    return judge(campaign.records, w_fit, ts, mask, settings, sim.window, n_params, L=L)


def no_signal_result(model, free, found, reason, wall_time_s) -> CalibrationResult:
    """The result of a campaign with no cycle to fit: the start, marked as such."""
    names = [k for k in free if k != "table"]
    start = {k: float(model.get(found[k])) for k in names}
    return CalibrationResult(
        parameters=start,
        uncertainty={k: float("nan") for k in names},
        correlation={"names": names, "matrix": None},
        loss_initial=float("nan"),
        loss_final=float("nan"),
        history=[],
        records=[],
        wall_time_s=wall_time_s,
        iterations=0,
        converged=False,
        message="nothing was fitted: " + reason + "; the parameters are the start",
        params=model_to_dict(model),
        adequacy={"explained": False, "status": "no signal", "verdict": reason},
        fit_status="no signal",
    )
