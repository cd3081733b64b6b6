"""`feh-jax reproduce`: the paper's model on the embedded default data, end to end."""

from __future__ import annotations

import os
import time

import equinox as eqx
import numpy as np

from ._calibrate import calibrate
from ._data import Record
from ._defaults import PAPER, U_DEFAULT, default_model, default_table, reconstructed_record
from ._equivalent_beam import EquivalentBeamProblem, equivalent_beam
from ._fit_validity import check_fit
from ._jsonio import write_json
from ._power import power_balance
from ._simulate import simulate
from ._spectra import dominant_harmonic, oscillation
from ._validity import check_run

__all__ = ["reproduce", "format_table"]


def _rel(a, b):
    return abs(a - b) / abs(b)


def reproduce(
    out_dir, t1=45.0, fs=200.0, figures=True, log=print, calibrate_start=(1.5, 0.5), progress=True
) -> dict:
    """Run the default model, compare with the paper, write `reproduce.json` and figures.

    **Arguments:** `out_dir`; `t1` simulated time (s); `fs` output sampling (Hz);
    `figures` whether to draw Figs. 4, 5, 7; `log` a progress callback;
    `calibrate_start` the (gamma, beta) start as multiples of the paper's values for the
    calibration on the reconstructed record (None skips it).

    **Returns:** the `reproduce.json` dict.
    """
    os.makedirs(out_dir, exist_ok=True)
    t_start = time.perf_counter()
    model = default_model()
    table = default_table()

    log("[1/5] equivalent beam (Appendix A)")
    eq = _equivalent_beam_section(model)

    log("[2/5] modal constants (Eq. 13)")
    modal = model.galerkin()

    log(f"[3/5] simulating {t1:g} s at U = {U_DEFAULT} m/s, paper's gamma and beta")
    traj = simulate(model, U_DEFAULT, table, t1=t1, fs=fs, w0=1e-3, check=False)
    issues = check_run(model, traj, table, where="paper's model")
    if int(traj.result) != 0:
        raise RuntimeError(f"the default simulation failed (diffrax result {int(traj.result)})")
    osc = oscillation(traj)
    bal = power_balance(traj)

    log("[4/5] reconstructed record (Fig. 4)")
    t_rec, w_rec = reconstructed_record()
    rec = dominant_harmonic(t_rec, w_rec)

    calib = None
    if calibrate_start is not None:
        calib, fit_issues = _calibration_section(
            model, table, t_rec, w_rec, calibrate_start, log, progress
        )
        issues += fit_issues

    res = _results(eq, modal, model, table, traj, osc, bal, rec, issues)
    if calib is not None:
        res["calibration"] = calib
    if figures:
        _figures(out_dir, t_rec, w_rec, traj, bal)
    res["wall_time_s"] = time.perf_counter() - t_start
    write_json(os.path.join(out_dir, "reproduce.json"), res)
    return res


def _equivalent_beam_section(model) -> dict:
    """Appendix A's homogeneous beam for the default section, against Table A1."""
    beam, info = equivalent_beam(EquivalentBeamProblem(b=model.beam.b, L=model.beam.L))
    eq = {k: float(getattr(beam, k)) for k in ("E", "rho", "h", "b")}
    eq["kkt_residual"] = float(info["kkt_residual"])
    eq["relative_error_vs_table_A1"] = {
        k: _rel(eq[k], PAPER["table_A1"][k]) for k in ("E", "rho", "h")
    }
    return eq


def _calibration_section(model, table, t_rec, w_rec, calibrate_start, log, progress):
    """Calibrate gamma and beta on the reconstructed record from `calibrate_start` x the
    paper's values: the report's section and the fitted model's validity issues."""
    g0 = PAPER["gamma"] * calibrate_start[0]
    b0 = PAPER["beta"] * calibrate_start[1]
    log(f"[5/5] calibrating gamma, beta on the reconstructed record from ({g0:.4g}, {b0:.4g})")
    start = eqx.tree_at(lambda h: (h.effects[1].gamma, h.effects[2].beta), model, (g0, b0))
    record = Record(t=t_rec, w=w_rec, U=U_DEFAULT, name="reconstructed_fig4")
    cr = calibrate(start, record, free=("gamma", "beta"), table=table, log=log, progress=progress)
    r0 = cr.records[0]
    calib = {
        "start": {"gamma": g0, "beta": b0},
        "gamma": cr.parameters["gamma"],
        "beta": cr.parameters["beta"],
        "uncertainty": cr.uncertainty,
        "paper": {"gamma": PAPER["gamma"], "beta": PAPER["beta"]},
        "frequency_error": r0["frequency_error"],
        "amplitude_error": r0["amplitude_error"],
        "paper_frequency_error": PAPER["frequency_error"],
        "loss_initial": cr.loss_initial,
        "loss_final": cr.loss_final,
        "iterations": cr.iterations,
        "wall_time_s": cr.wall_time_s,
        "message": cr.message,
    }
    return calib, check_fit(cr.model, record, table)


def _results(eq, modal, model, table, traj, osc, bal, rec, issues) -> dict:
    """The `reproduce.json` sections of the simulation at the paper's gamma and beta."""
    return {
        "equivalent_beam": eq,
        "modal": modal,
        "paper_parameters": {
            "gamma": float(model.effect("fluid_beam_velocity").gamma),
            "beta": float(model.effect("fluid_beam_position").beta),
            "U": U_DEFAULT,
            "frequency_Hz": osc["frequency_Hz"],
            "amplitude_m": osc["amplitude_m"],
            "half_peak_to_peak_m": osc["half_peak_to_peak_m"],
            "frequency_error_vs_paper": _rel(osc["frequency_Hz"], PAPER["frequency_Hz"]),
            "amplitude_error_vs_paper": _rel(osc["amplitude_m"], PAPER["amplitude_m"]),
            "harmonics_m": osc["harmonics_m"],
        },
        "power_balance": {
            "P_f_to_b_W": bal["P_f_to_b_W"],
            "P_f_to_VI_W": bal["P_f_to_VI_W"],
            "relative_error": bal["relative_error"],
            "P_axial_tip_force_W": bal.get("P_axial_tip_force_W"),
            "closure_residual": bal["closure_residual"],
            "periods": bal["periods"],
            "paper_relative_error": PAPER["power_balance_error"],
        },
        "validity": {
            "max_abs_alpha_r_deg": float(np.rad2deg(traj.max_abs_alpha_r)),
            "max_tip_rotation_deg": osc["max_tip_rotation_deg"],
            "fraction_outside_table": float(traj.fraction_outside_table),
            "table_alpha_max_deg": float(np.rad2deg(table.edges()[2])),
            "paper_max_tip_rotation_deg": PAPER["max_tip_rotation_deg"],
        },
        "record": {
            "kind": "reconstructed, not measured",
            "frequency_Hz": rec["frequency_Hz"],
            "amplitude_m": rec["amplitude_m"],
        },
        "warnings": [str(i) for i in issues],
        "wall_time_s": None,
    }


def _figures(out_dir, t_rec, w_rec, traj, bal) -> None:
    """Figs. 4, 5 and 7 of the paper from the record and the simulation."""
    # matplotlib only when figures are drawn (start-up of `feh-jax reproduce --no-figures`).
    from . import plots

    plots.fig4_record(t_rec, w_rec, os.path.join(out_dir, "fig4_record.png"))
    plots.fig5_comparison(
        t_rec,
        w_rec,
        np.asarray(traj.t),
        np.asarray(traj.w),
        os.path.join(out_dir, "fig5_comparison.png"),
        rec_label="reconstructed record",
        mod_label="model (paper's gamma, beta)",
    )
    plots.fig7_power(traj, bal, os.path.join(out_dir, "fig7_power.png"))


def format_table(res: dict) -> str:
    """A short paper-against-model table for the terminal."""
    eq, pp, pb, va = (
        res["equivalent_beam"],
        res["paper_parameters"],
        res["power_balance"],
        res["validity"],
    )
    rows = [
        ("quantity", "paper", "feh_jax"),
        ("E (GPa), Table A1", "234", f"{eq['E'] / 1e9:.2f}"),
        ("rho (kg/m3), Table A1", "7171", f"{eq['rho']:.1f}"),
        ("h (mm), Table A1", "0.316", f"{eq['h'] * 1e3:.4f}"),
        ("f (Hz) at gamma, beta", "3.6", f"{pp['frequency_Hz']:.4f}"),
        ("a (mm) at gamma, beta", "8.9", f"{pp['amplitude_m'] * 1e3:.3f}"),
        ("power balance error", "4 %", f"{pb['relative_error'] * 100:.3f} %"),
        ("max tip rotation (deg)", "6", f"{va['max_tip_rotation_deg']:.2f}"),
        ("max |alpha_r| (deg) vs 20", "< 20", f"{va['max_abs_alpha_r_deg']:.2f}"),
    ]
    if "calibration" in res:
        c = res["calibration"]
        rows += [
            ("calibrated gamma", "0.0626", f"{c['gamma']:.4f}"),
            ("calibrated beta", "3.11", f"{c['beta']:.4f}"),
            ("calibrated f error", "0.1 %", f"{c['frequency_error'] * 100:.3f} %"),
        ]
    w0 = max(len(r[0]) for r in rows)
    return "\n".join(f"{a:<{w0}}  {b:>8}  {c:>10}" for a, b, c in rows)
